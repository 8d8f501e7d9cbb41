//! Stored artifacts: trained policies (sha256-checked), training metrics, rotor tables.

use crate::error::{Result, StoreError};
use crate::{Store, sha256_hex};

impl Store {
    /// The candidate's policy: (policy id, sha256 hex, bytes), the hash checked
    /// against the bytes (`Corrupt` on mismatch). `NotFound` if the candidate
    /// does not exist or has no policy.
    pub async fn policy_bytes(&self, candidate: i64) -> Result<(i64, String, Vec<u8>)> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        self.require_candidate(&mut conn, candidate).await?;
        let row = sqlx::query(
            "SELECT p.id, p.sha256, p.bytes FROM candidates c JOIN policies p ON p.id = c.policy_id \
             WHERE c.id = ?1",
        )
        .bind(candidate)
        .fetch_optional(&mut *conn)
        .await
        .map_err(self.e())?
        .ok_or(StoreError::NotFound {
            what: "policy of candidate",
            id: candidate,
        })?;
        let id: i64 = self.get(&row, "id")?;
        let sha: String = self.get(&row, "sha256")?;
        let bytes: Vec<u8> = self.get(&row, "bytes")?;
        let actual = sha256_hex(&bytes);
        if actual != sha {
            return Err(self.corrupt(
                format!("policy {id} of candidate {candidate}"),
                format!("stored sha256 {sha}, bytes hash to {actual}"),
            ));
        }
        Ok((id, sha, bytes))
    }

    /// `(candidate id, policy SHA-256)` of every candidate of the study with a stored policy,
    /// by candidate id (the bytes are not read); `NotFound` if the study does not exist.
    pub async fn policy_digests(&self, study: i64) -> Result<Vec<(i64, String)>> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        self.study_status(&mut conn, study).await?;
        sqlx::query_as(
            "SELECT c.id, p.sha256 FROM candidates c JOIN policies p ON p.id = c.policy_id \
             WHERE c.study_id = ?1 ORDER BY c.id",
        )
        .bind(study)
        .fetch_all(&mut *conn)
        .await
        .map_err(self.e())
    }

    /// The candidate's training metric lines in order; `NotFound` if the
    /// candidate does not exist.
    pub async fn training_metrics(&self, candidate: i64) -> Result<Vec<String>> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        self.require_candidate(&mut conn, candidate).await?;
        sqlx::query_scalar("SELECT json FROM training_metrics WHERE candidate_id = ?1 ORDER BY seq")
            .bind(candidate)
            .fetch_all(&mut *conn)
            .await
            .map_err(self.e())
    }

    /// Stores a rotor table under `hash`; an existing entry is kept as it is. Returns whether
    /// this call stored it.
    pub async fn put_rotor_table(&self, hash: &str, bytes: &[u8], now: i64) -> Result<bool> {
        let done =
            sqlx::query("INSERT OR IGNORE INTO rotor_tables (hash, bytes, created_at) VALUES (?1, ?2, ?3)")
                .bind(hash)
                .bind(bytes)
                .bind(now)
                .execute(&self.writer)
                .await
                .map_err(self.e())?;
        Ok(done.rows_affected() == 1)
    }

    /// Whether a rotor table is stored under `hash` (without reading its bytes).
    pub async fn has_rotor_table(&self, hash: &str) -> Result<bool> {
        let found: Option<i64> = sqlx::query_scalar("SELECT 1 FROM rotor_tables WHERE hash = ?1")
            .bind(hash)
            .fetch_optional(&self.pool)
            .await
            .map_err(self.e())?;
        Ok(found.is_some())
    }

    /// The rotor table stored under `hash`, if any.
    pub async fn rotor_table(&self, hash: &str) -> Result<Option<Vec<u8>>> {
        sqlx::query_scalar("SELECT bytes FROM rotor_tables WHERE hash = ?1")
            .bind(hash)
            .fetch_optional(&self.pool)
            .await
            .map_err(self.e())
    }
}
