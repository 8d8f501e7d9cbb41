//! Candidates, read with their job's state.

use crate::error::{Result, StoreError};
use crate::types::*;
use crate::{Store, u64_from_db};
use sqlx::sqlite::{SqliteConnection, SqliteRow};

const SELECT_CANDIDATE: &str = "SELECT c.id, c.study_id, c.generation, c.evo_id, c.genome_json, \
     c.vehicle_json, c.objectives_json, c.objective_stderr_json, c.margins_json, c.metrics_summary_json, c.rank, \
     c.crowding, c.status, c.failure_reason, c.policy_id, c.created_at, c.updated_at, \
     c.completed_by, c.worker_version, c.inherited_from, c.inherited_policy_sha256, c.env_steps, \
     c.rung, c.fidelity, j.rung AS job_rung, j.id AS job_id, j.state AS job_state, j.attempt, j.max_attempts, j.charged, j.lease_owner, \
     j.lease_expires_at, j.last_error \
     FROM candidates c LEFT JOIN jobs j ON j.candidate_id = c.id";

impl Store {
    fn candidate_row(&self, row: &SqliteRow) -> Result<CandidateRow> {
        let job_state: Option<String> = self.get(row, "job_state")?;
        Ok(CandidateRow {
            id: self.get(row, "id")?,
            study_id: self.get(row, "study_id")?,
            generation: self.get_u32(row, "generation")?,
            evo_id: u64_from_db(self.get(row, "evo_id")?),
            genome_json: self.get(row, "genome_json")?,
            vehicle_json: self.get(row, "vehicle_json")?,
            objectives_json: self.get(row, "objectives_json")?,
            objective_stderr_json: self.get(row, "objective_stderr_json")?,
            margins_json: self.get(row, "margins_json")?,
            metrics_summary_json: self.get(row, "metrics_summary_json")?,
            rank: self.get_opt_u32(row, "rank")?,
            crowding: self.get(row, "crowding")?,
            status: self.parse("candidates.status", &self.get::<String>(row, "status")?)?,
            failure_reason: self.get(row, "failure_reason")?,
            policy_id: self.get(row, "policy_id")?,
            created_at: self.get(row, "created_at")?,
            updated_at: self.get(row, "updated_at")?,
            job_id: self.get(row, "job_id")?,
            job_state: job_state.map(|s| self.parse("jobs.state", &s)).transpose()?,
            attempt: self.get_opt_u32(row, "attempt")?,
            max_attempts: self.get_opt_u32(row, "max_attempts")?,
            charged_attempts: self.get_opt_u32(row, "charged")?,
            lease_owner: self.get(row, "lease_owner")?,
            lease_expires_at: self.get(row, "lease_expires_at")?,
            last_error: self.get(row, "last_error")?,
            completed_by: self.get(row, "completed_by")?,
            worker_version: self.get(row, "worker_version")?,
            inherited_from: self.get(row, "inherited_from")?,
            inherited_policy_sha256: self.get(row, "inherited_policy_sha256")?,
            env_steps: self.get::<Option<i64>>(row, "env_steps")?.map(u64_from_db),
            rung: self.get_opt_u32(row, "rung")?,
            fidelity: self.get(row, "fidelity")?,
            job_rung: self.get_opt_u32(row, "job_rung")?,
        })
    }

    /// The study's candidates (of one generation, or all), by id; `NotFound`
    /// if the study does not exist.
    pub async fn candidates(&self, study: i64, generation: Option<u32>) -> Result<Vec<CandidateRow>> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        self.study_status(&mut conn, study).await?;
        let sql = format!(
            "{SELECT_CANDIDATE} WHERE c.study_id = ?1 AND (?2 IS NULL OR c.generation = ?2) ORDER BY c.id"
        );
        let rows = sqlx::query(&sql)
            .bind(study)
            .bind(generation.map(i64::from))
            .fetch_all(&mut *conn)
            .await
            .map_err(self.e())?;
        rows.iter().map(|row| self.candidate_row(row)).collect()
    }

    /// At most `limit` candidates of `study` (of `generation`, if given) with ids above
    /// `after`, by id: one page of a listing that reads no more than it returns.
    pub async fn candidates_page(
        &self,
        study: i64,
        generation: Option<u32>,
        after: Option<i64>,
        limit: u32,
    ) -> Result<Vec<CandidateRow>> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        self.study_status(&mut conn, study).await?;
        let sql = format!(
            "{SELECT_CANDIDATE} WHERE c.study_id = ?1 AND (?2 IS NULL OR c.generation = ?2) \
             AND c.id > ?3 ORDER BY c.id LIMIT ?4"
        );
        let rows = sqlx::query(&sql)
            .bind(study)
            .bind(generation.map(i64::from))
            .bind(after.unwrap_or(0))
            .bind(i64::from(limit))
            .fetch_all(&mut *conn)
            .await
            .map_err(self.e())?;
        rows.iter().map(|row| self.candidate_row(row)).collect()
    }

    /// The study's evaluated candidates, by id (what fronts and best values are made of; the
    /// others are counted by [`Store::candidate_summary`]); `NotFound` for an unknown study.
    pub async fn evaluated_candidates(&self, study: i64) -> Result<Vec<CandidateRow>> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        self.study_status(&mut conn, study).await?;
        let sql =
            format!("{SELECT_CANDIDATE} WHERE c.study_id = ?1 AND c.status = 'evaluated' ORDER BY c.id");
        let rows = sqlx::query(&sql)
            .bind(study)
            .fetch_all(&mut *conn)
            .await
            .map_err(self.e())?;
        rows.iter().map(|row| self.candidate_row(row)).collect()
    }

    /// The study's candidates counted by status, its `reasons` most common failure reasons
    /// with their counts (most common first, ties by text), and its stored results counted
    /// by who delivered them, the environment steps of every stored result and the number of
    /// candidates bred to inherit a policy: four aggregates, whatever the number of candidates.
    pub async fn candidate_summary(&self, study: i64, reasons: u32) -> Result<CandidateSummary> {
        let by_status: Vec<(String, i64)> = sqlx::query_as(
            "SELECT status, count(*) FROM candidates WHERE study_id = ?1 GROUP BY status ORDER BY status",
        )
        .bind(study)
        .fetch_all(&self.pool)
        .await
        .map_err(self.e())?;
        let failures: Vec<(String, i64)> = sqlx::query_as(
            "SELECT failure_reason, count(*) AS n FROM candidates WHERE study_id = ?1 \
             AND failure_reason IS NOT NULL GROUP BY failure_reason ORDER BY n DESC, failure_reason LIMIT ?2",
        )
        .bind(study)
        .bind(i64::from(reasons))
        .fetch_all(&self.pool)
        .await
        .map_err(self.e())?;
        let producers: Vec<(String, i64)> = sqlx::query_as(
            "SELECT completed_by, count(*) FROM candidates WHERE study_id = ?1 \
             AND completed_by IS NOT NULL GROUP BY completed_by ORDER BY completed_by",
        )
        .bind(study)
        .fetch_all(&self.pool)
        .await
        .map_err(self.e())?;
        let (env_steps, inherited): (i64, i64) = sqlx::query_as(
            "SELECT coalesce(sum(env_steps), 0), count(inherited_from) FROM candidates WHERE study_id = ?1",
        )
        .bind(study)
        .fetch_one(&self.pool)
        .await
        .map_err(self.e())?;
        let u = |v: Vec<(String, i64)>| v.into_iter().map(|(k, n)| (k, n.max(0) as u64)).collect();
        Ok(CandidateSummary {
            by_status: u(by_status),
            failure_reasons: u(failures),
            completed_by: u(producers),
            env_steps_total: env_steps.max(0) as u64,
            inherited: inherited.max(0) as u64,
        })
    }

    /// Candidates of `study`'s generation `generation` still queued or running.
    pub async fn unfinished_candidates(&self, study: i64, generation: u32) -> Result<i64> {
        sqlx::query_scalar(
            "SELECT count(*) FROM candidates WHERE study_id = ?1 AND generation = ?2 \
             AND status IN ('queued', 'running')",
        )
        .bind(study)
        .bind(i64::from(generation))
        .fetch_one(&self.pool)
        .await
        .map_err(self.e())
    }

    /// One candidate; `NotFound` if there is none.
    pub async fn candidate(&self, id: i64) -> Result<CandidateRow> {
        let sql = format!("{SELECT_CANDIDATE} WHERE c.id = ?1");
        let row = sqlx::query(&sql)
            .bind(id)
            .fetch_optional(&self.pool)
            .await
            .map_err(self.e())?
            .ok_or(StoreError::NotFound {
                what: "candidate",
                id,
            })?;
        self.candidate_row(&row)
    }

    pub(crate) async fn require_candidate(&self, conn: &mut SqliteConnection, id: i64) -> Result<()> {
        let found: Option<i64> = sqlx::query_scalar("SELECT id FROM candidates WHERE id = ?1")
            .bind(id)
            .fetch_optional(&mut *conn)
            .await
            .map_err(self.e())?;
        found.map(|_| ()).ok_or(StoreError::NotFound {
            what: "candidate",
            id,
        })
    }
}
