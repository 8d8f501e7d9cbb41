//! Studies: creation, listing, status changes (terminal studies accept none).

use crate::error::{Result, StoreError, invalid};
use crate::types::*;
use crate::{Store, u64_from_db, u64_to_db};
use sqlx::sqlite::SqliteConnection;

impl Store {
    /// Inserts a running study; returns its id.
    pub async fn create_study(&self, s: &NewStudy) -> Result<i64> {
        if s.population == 0 {
            return Err(invalid("new study", "population must be at least 1"));
        }
        let reference = match &s.reference_point {
            Some(r) => {
                if let Some(x) = r.iter().find(|x| !x.is_finite()) {
                    return Err(invalid(
                        "new study",
                        format!("reference point has a non-finite value {x}"),
                    ));
                }
                Some(serde_json::to_string(r).map_err(|e| invalid("reference point", e.to_string()))?)
            }
            None => None,
        };
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO studies (name, config_toml, config_json, seed, population, generations, \
             status, reference_point_json, optimizer_state_json, created_at, updated_at, owner) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, 'running', ?7, ?8, ?9, ?9, ?10) RETURNING id",
        )
        .bind(&s.name)
        .bind(&s.config_toml)
        .bind(&s.config_json)
        .bind(u64_to_db(s.seed))
        .bind(i64::from(s.population))
        .bind(i64::from(s.generations))
        .bind(reference)
        .bind(&s.optimizer_state_json)
        .bind(s.now)
        .bind(&s.owner)
        .fetch_one(&self.writer)
        .await
        .map_err(self.e())?;
        Ok(id)
    }

    /// Every study, oldest first.
    pub async fn list_studies(&self) -> Result<Vec<StudySummary>> {
        self.list_studies_page(None, None, u32::MAX).await
    }

    /// At most `limit` studies with ids above `after` (of `owner` only, when given), oldest
    /// first.
    pub async fn list_studies_page(
        &self,
        owner: Option<&str>,
        after: Option<i64>,
        limit: u32,
    ) -> Result<Vec<StudySummary>> {
        let rows = sqlx::query(
            "SELECT id, name, owner, status, population, generations, created_at, updated_at \
             FROM studies WHERE id > ?1 AND (?3 IS NULL OR owner = ?3) ORDER BY id LIMIT ?2",
        )
        .bind(after.unwrap_or(0))
        .bind(i64::from(limit))
        .bind(owner)
        .fetch_all(&self.pool)
        .await
        .map_err(self.e())?;
        rows.iter()
            .map(|row| {
                Ok(StudySummary {
                    id: self.get(row, "id")?,
                    name: self.get(row, "name")?,
                    owner: self.get(row, "owner")?,
                    status: self.parse("studies.status", &self.get::<String>(row, "status")?)?,
                    population: self.get_u32(row, "population")?,
                    generations: self.get_u32(row, "generations")?,
                    created_at: self.get(row, "created_at")?,
                    updated_at: self.get(row, "updated_at")?,
                })
            })
            .collect()
    }

    /// Who owns study `id` (`None` before schema 5); `NotFound` if there is no such study. One
    /// primary-key read, for checking access before a heavier one.
    pub async fn study_owner(&self, id: i64) -> Result<Option<String>> {
        let row: Option<(Option<String>,)> = sqlx::query_as("SELECT owner FROM studies WHERE id = ?1")
            .bind(id)
            .fetch_optional(&self.pool)
            .await
            .map_err(self.e())?;
        row.map(|r| r.0).ok_or(StoreError::NotFound { what: "study", id })
    }

    /// The study of candidate `id` and its owner; `NotFound` if there is no such candidate.
    pub async fn candidate_owner(&self, id: i64) -> Result<(i64, Option<String>)> {
        let row: Option<(i64, Option<String>)> = sqlx::query_as(
            "SELECT s.id, s.owner FROM candidates c JOIN studies s ON s.id = c.study_id WHERE c.id = ?1",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await
        .map_err(self.e())?;
        row.ok_or(StoreError::NotFound {
            what: "candidate",
            id,
        })
    }

    /// A value that changes whenever anything a study page shows changes: the study row, its
    /// candidates and its jobs (`study`), or every study (`None`). Cheap (aggregates over
    /// indexed columns): live pages poll it.
    pub async fn change_stamp(&self, study: Option<i64>) -> Result<String> {
        let (a, b, c, d): (i64, i64, i64, i64) = match study {
            Some(id) => sqlx::query_as(
                "SELECT (SELECT coalesce(max(updated_at), 0) FROM studies WHERE id = ?1), \
                 (SELECT coalesce(max(updated_at), 0) FROM candidates WHERE study_id = ?1), \
                 (SELECT coalesce(max(updated_at), 0) FROM jobs WHERE study_id = ?1), \
                 (SELECT count(*) FROM candidates WHERE study_id = ?1)",
            )
            .bind(id),
            None => sqlx::query_as(
                "SELECT (SELECT coalesce(max(updated_at), 0) FROM studies), \
                 (SELECT coalesce(max(updated_at), 0) FROM candidates), \
                 (SELECT coalesce(max(updated_at), 0) FROM jobs), \
                 (SELECT count(*) FROM studies)",
            ),
        }
        .fetch_one(&self.pool)
        .await
        .map_err(self.e())?;
        Ok(format!("{a}.{b}.{c}.{d}"))
    }

    /// One study with its progress counts; `NotFound` if there is none.
    pub async fn study(&self, id: i64) -> Result<StudyRow> {
        let row = sqlx::query(
            "SELECT s.*, \
             (SELECT count(*) FROM generations g WHERE g.study_id = s.id AND g.status = 'completed') \
               AS generations_completed, \
             (SELECT count(*) FROM candidates c WHERE c.study_id = s.id \
               AND c.status IN ('evaluated', 'infeasible', 'failed')) AS candidates_evaluated \
             FROM studies s WHERE s.id = ?1",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await
        .map_err(self.e())?
        .ok_or(StoreError::NotFound { what: "study", id })?;
        let reference: Option<String> = self.get(&row, "reference_point_json")?;
        let reference_point = reference
            .map(|r| {
                serde_json::from_str::<Vec<f64>>(&r)
                    .map_err(|e| self.corrupt("studies.reference_point_json", e.to_string()))
            })
            .transpose()?;
        let candidates_evaluated: i64 = self.get(&row, "candidates_evaluated")?;
        Ok(StudyRow {
            id: self.get(&row, "id")?,
            name: self.get(&row, "name")?,
            owner: self.get(&row, "owner")?,
            config_toml: self.get(&row, "config_toml")?,
            config_json: self.get(&row, "config_json")?,
            seed: u64_from_db(self.get(&row, "seed")?),
            population: self.get_u32(&row, "population")?,
            generations: self.get_u32(&row, "generations")?,
            status: self.parse("studies.status", &self.get::<String>(&row, "status")?)?,
            failure_reason: self.get(&row, "failure_reason")?,
            reference_point,
            optimizer_state_json: self.get(&row, "optimizer_state_json")?,
            created_at: self.get(&row, "created_at")?,
            updated_at: self.get(&row, "updated_at")?,
            generations_completed: self.get_u32(&row, "generations_completed")?,
            candidates_evaluated: candidates_evaluated as u64,
        })
    }

    pub(crate) async fn study_status(&self, conn: &mut SqliteConnection, id: i64) -> Result<StudyStatus> {
        let s: Option<String> = sqlx::query_scalar("SELECT status FROM studies WHERE id = ?1")
            .bind(id)
            .fetch_optional(&mut *conn)
            .await
            .map_err(self.e())?;
        let s = s.ok_or(StoreError::NotFound { what: "study", id })?;
        self.parse("studies.status", &s)
    }

    pub(crate) async fn require_running(&self, conn: &mut SqliteConnection, id: i64) -> Result<()> {
        let status = self.study_status(conn, id).await?;
        if status != StudyStatus::Running {
            return Err(invalid(
                format!("study {id}"),
                format!("is {status}, not running"),
            ));
        }
        Ok(())
    }

    /// Moves a running study to `status` (same status again: no change).
    /// A terminal study accepts no change. Completing requires that no job is
    /// queued or leased; failing or cancelling cancels those jobs (and their
    /// candidates, but a raced candidate past its first rung stays evaluated with the
    /// rung before's result) in the same transaction. `reason` is stored as
    /// `failure_reason`.
    pub async fn set_study_status(
        &self,
        id: i64,
        status: StudyStatus,
        reason: Option<&str>,
        now: i64,
    ) -> Result<()> {
        let mut tx = self.begin().await?;
        let current = self.study_status(&mut tx, id).await?;
        if current == status {
            return Ok(());
        }
        if current.is_terminal() {
            return Err(invalid(
                format!("study {id}"),
                format!("is {current}; cannot become {status}"),
            ));
        }
        match status {
            StudyStatus::Running => unreachable!("current is running and differs from status"),
            StudyStatus::Completed => {
                let open: i64 = sqlx::query_scalar(
                    "SELECT count(*) FROM jobs WHERE study_id = ?1 AND state IN ('queued', 'leased')",
                )
                .bind(id)
                .fetch_one(&mut *tx)
                .await
                .map_err(self.e())?;
                if open > 0 {
                    return Err(invalid(
                        format!("study {id}"),
                        format!("cannot complete: {open} jobs are still queued or leased"),
                    ));
                }
            }
            StudyStatus::Failed | StudyStatus::Cancelled => {
                // A raced candidate between rungs keeps the result of the rung it finished
                // (stored, with its policy and fidelity): evaluated, not cancelled.
                sqlx::query(
                    "UPDATE candidates SET status = CASE WHEN EXISTS (SELECT 1 FROM jobs j \
                     WHERE j.candidate_id = candidates.id AND j.rung > 0) THEN 'evaluated' ELSE 'cancelled' END, \
                     updated_at = ?2 WHERE id IN \
                     (SELECT candidate_id FROM jobs WHERE study_id = ?1 AND state IN ('queued', 'leased'))",
                )
                .bind(id)
                .bind(now)
                .execute(&mut *tx)
                .await
                .map_err(self.e())?;
                sqlx::query(
                    "UPDATE jobs SET state = 'cancelled', lease_owner = NULL, lease_expires_at = NULL, \
                     updated_at = ?2 WHERE study_id = ?1 AND state IN ('queued', 'leased')",
                )
                .bind(id)
                .bind(now)
                .execute(&mut *tx)
                .await
                .map_err(self.e())?;
            }
        }
        sqlx::query("UPDATE studies SET status = ?2, failure_reason = ?3, updated_at = ?4 WHERE id = ?1")
            .bind(id)
            .bind(status.as_str())
            .bind(reason)
            .bind(now)
            .execute(&mut *tx)
            .await
            .map_err(self.e())?;
        tx.commit().await.map_err(self.e())
    }

    /// Cancels a running study and its queued/leased jobs in one transaction
    /// (already cancelled: no change; completed or failed: `InvalidState`).
    pub async fn cancel_study(&self, id: i64, now: i64) -> Result<()> {
        self.set_study_status(id, StudyStatus::Cancelled, None, now).await
    }
}
