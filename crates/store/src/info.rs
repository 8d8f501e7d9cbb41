//! What the database reports about itself, and the counts behind the service's metrics.

use crate::Store;
use crate::error::Result;
use crate::types::*;
use std::path::Path;

impl Store {
    /// Connection settings and schema version as the database reports them.
    pub async fn info(&self) -> Result<StoreInfo> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        let journal_mode: String = sqlx::query_scalar("PRAGMA journal_mode")
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        let foreign_keys: i64 = sqlx::query_scalar("PRAGMA foreign_keys")
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        let synchronous: i64 = sqlx::query_scalar("PRAGMA synchronous")
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        let busy_timeout_ms: i64 = sqlx::query_scalar("PRAGMA busy_timeout")
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        let schema_version: i64 = sqlx::query_scalar("SELECT schema_version FROM app_meta WHERE id = 1")
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        let sqlite_version: String = sqlx::query_scalar("SELECT sqlite_version()")
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        Ok(StoreInfo {
            path: self.path().map(Path::to_path_buf),
            journal_mode,
            foreign_keys: foreign_keys != 0,
            synchronous,
            busy_timeout_ms,
            schema_version,
            sqlite_version,
        })
    }

    /// Jobs by state, over every study (every state listed, zeros included).
    pub async fn job_counts(&self) -> Result<Vec<(JobState, i64)>> {
        let rows: Vec<(String, i64)> = sqlx::query_as("SELECT state, count(*) FROM jobs GROUP BY state")
            .fetch_all(&self.pool)
            .await
            .map_err(self.e())?;
        let mut out: Vec<(JobState, i64)> = JobState::ALL.iter().map(|s| (*s, 0)).collect();
        for (state, n) in rows {
            let st: JobState = self.parse("jobs.state", &state)?;
            if let Some(e) = out.iter_mut().find(|(s, _)| *s == st) {
                e.1 = n;
            }
        }
        Ok(out)
    }
}
