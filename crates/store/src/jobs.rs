//! The job queue: claims, fenced heartbeats, completion and failure, lease expiry.

use crate::error::{Result, StoreError, invalid};
use crate::types::*;
use crate::{Store, sha256_hex, u64_from_db};
use sqlx::sqlite::SqliteConnection;

impl Store {
    /// Claims the oldest claimable job (of `study`, or of any running study)
    /// for `owner`: the lowest queued job id, else the lowest leased one whose
    /// lease expired before `now` with attempts left (each an index walk,
    /// whatever the number of finished jobs). Sets the lease to `now + lease_ms`, bumps the
    /// attempt and marks the candidate running, in one transaction around one
    /// `UPDATE ... RETURNING`. `None` when nothing is claimable.
    pub async fn claim_job(
        &self,
        owner: &str,
        study: Option<i64>,
        now: i64,
        lease_ms: i64,
    ) -> Result<Option<ClaimedJob>> {
        if lease_ms <= 0 {
            return Err(invalid(
                "claim",
                format!("lease_ms must be positive, got {lease_ms}"),
            ));
        }
        let mut tx = self.begin().await?;
        let row = sqlx::query(
            "UPDATE jobs SET state = 'leased', lease_owner = ?1, lease_expires_at = ?2 + ?3, \
             attempt = attempt + 1, updated_at = ?2 \
             WHERE id = COALESCE( \
               (SELECT j.id FROM jobs j INDEXED BY jobs_queued WHERE j.state = 'queued' \
                  AND (?4 IS NULL OR j.study_id = ?4) \
                  AND (SELECT s.status FROM studies s WHERE s.id = j.study_id) = 'running' \
                ORDER BY j.id LIMIT 1), \
               (SELECT j.id FROM jobs j INDEXED BY jobs_leased WHERE j.state = 'leased' \
                  AND j.lease_expires_at < ?2 AND j.attempt < j.max_attempts \
                  AND (?4 IS NULL OR j.study_id = ?4) \
                  AND (SELECT s.status FROM studies s WHERE s.id = j.study_id) = 'running' \
                ORDER BY j.id LIMIT 1)) \
             RETURNING id, candidate_id, study_id, attempt, max_attempts, lease_expires_at, payload_json",
        )
        .bind(owner)
        .bind(now)
        .bind(lease_ms)
        .bind(study)
        .fetch_optional(&mut *tx)
        .await
        .map_err(self.e())?;
        let Some(row) = row else {
            return Ok(None);
        };
        let candidate_id: i64 = self.get(&row, "candidate_id")?;
        let cand = sqlx::query(
            "UPDATE candidates SET status = 'running', updated_at = ?2 WHERE id = ?1 \
             RETURNING generation, evo_id",
        )
        .bind(candidate_id)
        .bind(now)
        .fetch_one(&mut *tx)
        .await
        .map_err(self.e())?;
        let job = ClaimedJob {
            job_id: self.get(&row, "id")?,
            candidate_id,
            study_id: self.get(&row, "study_id")?,
            generation: self.get_u32(&cand, "generation")?,
            evo_id: u64_from_db(self.get(&cand, "evo_id")?),
            attempt: self.get_u32(&row, "attempt")?,
            max_attempts: self.get_u32(&row, "max_attempts")?,
            lease_expires_at: self.get(&row, "lease_expires_at")?,
            payload_json: self.get(&row, "payload_json")?,
        };
        tx.commit().await.map_err(self.e())?;
        Ok(Some(job))
    }

    /// One job, with its candidate's vehicle summary; `NotFound` if there is none.
    pub async fn job(&self, id: i64) -> Result<JobRow> {
        let row = sqlx::query(
            "SELECT j.id, j.candidate_id, j.study_id, j.state, j.attempt, j.max_attempts, j.lease_owner, \
             j.lease_expires_at, j.payload_json, c.vehicle_json FROM jobs j \
             JOIN candidates c ON c.id = j.candidate_id WHERE j.id = ?1",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await
        .map_err(self.e())?
        .ok_or(StoreError::NotFound { what: "job", id })?;
        Ok(JobRow {
            id,
            candidate_id: self.get(&row, "candidate_id")?,
            study_id: self.get(&row, "study_id")?,
            state: self.parse("jobs.state", &self.get::<String>(&row, "state")?)?,
            attempt: self.get_u32(&row, "attempt")?,
            max_attempts: self.get_u32(&row, "max_attempts")?,
            lease_owner: self.get(&row, "lease_owner")?,
            lease_expires_at: self.get(&row, "lease_expires_at")?,
            payload_json: self.get(&row, "payload_json")?,
            vehicle_json: self.get(&row, "vehicle_json")?,
        })
    }

    /// Extends the lease of `job` to `now + lease_ms` if `attempt` (of `owner`,
    /// when given) still holds it (even past its expiry, as long as no one
    /// re-claimed it); `LeaseLost` otherwise, `NotFound` for an unknown job.
    /// Returns the new expiry.
    pub async fn heartbeat(
        &self,
        job: i64,
        attempt: u32,
        owner: Option<&str>,
        now: i64,
        lease_ms: i64,
    ) -> Result<i64> {
        if lease_ms <= 0 {
            return Err(invalid(
                "heartbeat",
                format!("lease_ms must be positive, got {lease_ms}"),
            ));
        }
        let done = sqlx::query(
            "UPDATE jobs SET lease_expires_at = ?3 + ?4, updated_at = ?3 \
             WHERE id = ?1 AND attempt = ?2 AND state = 'leased' AND (?5 IS NULL OR lease_owner = ?5)",
        )
        .bind(job)
        .bind(i64::from(attempt))
        .bind(now)
        .bind(lease_ms)
        .bind(owner)
        .execute(&self.writer)
        .await
        .map_err(self.e())?;
        if done.rows_affected() == 1 {
            return Ok(now + lease_ms);
        }
        let exists: Option<i64> = sqlx::query_scalar("SELECT id FROM jobs WHERE id = ?1")
            .bind(job)
            .fetch_optional(&self.pool)
            .await
            .map_err(self.e())?;
        match exists {
            Some(_) => Err(StoreError::LeaseLost { job, attempt }),
            None => Err(StoreError::NotFound { what: "job", id: job }),
        }
    }

    /// Inside a transaction: `job` must be leased by `attempt` (and by `owner`,
    /// when given). Returns (candidate id, max_attempts).
    async fn fence(
        &self,
        conn: &mut SqliteConnection,
        job: i64,
        attempt: u32,
        owner: Option<&str>,
    ) -> Result<(i64, u32)> {
        let row = sqlx::query(
            "SELECT candidate_id, state, attempt, max_attempts, lease_owner FROM jobs WHERE id = ?1",
        )
        .bind(job)
        .fetch_optional(&mut *conn)
        .await
        .map_err(self.e())?
        .ok_or(StoreError::NotFound { what: "job", id: job })?;
        let state: JobState = self.parse("jobs.state", &self.get::<String>(&row, "state")?)?;
        let current = self.get_u32(&row, "attempt")?;
        let holder: Option<String> = self.get(&row, "lease_owner")?;
        let owner_ok = owner.is_none_or(|o| holder.as_deref() == Some(o));
        if state != JobState::Leased || current != attempt || !owner_ok {
            return Err(StoreError::LeaseLost { job, attempt });
        }
        Ok((
            self.get(&row, "candidate_id")?,
            self.get_u32(&row, "max_attempts")?,
        ))
    }

    /// One transaction, fenced by `attempt`: job -> done; candidate ->
    /// evaluated with the objectives, metrics summary and policy (vehicle and
    /// margins replaced only when given); policy bytes stored with their
    /// sha256; the training metric lines replace any stored for the candidate.
    pub async fn complete_job(
        &self,
        job: i64,
        attempt: u32,
        owner: Option<&str>,
        r: &JobOutcome,
        now: i64,
    ) -> Result<()> {
        let mut tx = self.begin().await?;
        // The fence and the state change in one statement; only a refusal looks further.
        let candidate: Option<i64> = sqlx::query_scalar(
            "UPDATE jobs SET state = 'done', lease_owner = NULL, lease_expires_at = NULL, \
             updated_at = ?2 WHERE id = ?1 AND state = 'leased' AND attempt = ?3 \
             AND (?4 IS NULL OR lease_owner = ?4) RETURNING candidate_id",
        )
        .bind(job)
        .bind(now)
        .bind(i64::from(attempt))
        .bind(owner)
        .fetch_optional(&mut *tx)
        .await
        .map_err(self.e())?;
        let candidate = match candidate {
            Some(c) => c,
            None => {
                // Names the refusal (NotFound or LeaseLost); a fence that passes here would
                // contradict the statement above.
                self.fence(&mut tx, job, attempt, owner).await?;
                return Err(invalid(
                    "complete",
                    format!("job {job} changed during its completion"),
                ));
            }
        };
        let policy_id = match &r.policy {
            Some(bytes) => {
                let id: i64 = sqlx::query_scalar(
                    "INSERT INTO policies (candidate_id, sha256, bytes, created_at) \
                     VALUES (?1, ?2, ?3, ?4) RETURNING id",
                )
                .bind(candidate)
                .bind(sha256_hex(bytes))
                .bind(bytes.as_slice())
                .bind(now)
                .fetch_one(&mut *tx)
                .await
                .map_err(self.e())?;
                Some(id)
            }
            None => None,
        };
        sqlx::query(
            "UPDATE candidates SET status = 'evaluated', objectives_json = ?2, \
             vehicle_json = COALESCE(?3, vehicle_json), margins_json = COALESCE(?4, margins_json), \
             metrics_summary_json = ?5, policy_id = ?6, failure_reason = NULL, updated_at = ?7, \
             objective_stderr_json = ?8 WHERE id = ?1",
        )
        .bind(candidate)
        .bind(&r.objectives_json)
        .bind(&r.vehicle_json)
        .bind(&r.margins_json)
        .bind(&r.metrics_summary_json)
        .bind(policy_id)
        .bind(now)
        .bind(&r.objective_stderr_json)
        .execute(&mut *tx)
        .await
        .map_err(self.e())?;
        // No lines are stored for the candidate yet: they are written only here, and a job
        // reaches `done` once. Many lines per statement (a real training curve has hundreds).
        const ROWS: usize = 500;
        for (chunk_index, chunk) in r.metrics.chunks(ROWS).enumerate() {
            let mut sql = String::from("INSERT INTO training_metrics (candidate_id, seq, json) VALUES ");
            for i in 0..chunk.len() {
                if i > 0 {
                    sql.push(',');
                }
                sql.push_str("(?, ?, ?)");
            }
            let mut q = sqlx::query(&sql);
            for (i, line) in chunk.iter().enumerate() {
                q = q.bind(candidate).bind((chunk_index * ROWS + i) as i64).bind(line);
            }
            q.execute(&mut *tx).await.map_err(self.e())?;
        }
        tx.commit().await.map_err(self.e())
    }

    /// Fenced by `attempt`. With `retry` and attempts left, the job goes back
    /// to the queue (candidate queued, reason kept as the job's `last_error`);
    /// otherwise job failed and candidate failed with `reason`.
    /// Returns whether the job went back to the queue.
    pub async fn fail_job(
        &self,
        job: i64,
        attempt: u32,
        owner: Option<&str>,
        reason: &str,
        retry: bool,
        now: i64,
    ) -> Result<bool> {
        let mut tx = self.begin().await?;
        let (candidate, max_attempts) = self.fence(&mut tx, job, attempt, owner).await?;
        let requeued = retry && attempt < max_attempts;
        self.end_job(&mut tx, job, candidate, requeued, reason, now)
            .await?;
        tx.commit().await.map_err(self.e())?;
        Ok(requeued)
    }

    /// Ends a job's lease: back to the queue (`retry`: candidate queued again, `reason` kept
    /// as the job's `last_error`) or failed for good (candidate failed with `reason`).
    async fn end_job(
        &self,
        conn: &mut SqliteConnection,
        job: i64,
        candidate: i64,
        retry: bool,
        reason: &str,
        now: i64,
    ) -> Result<()> {
        let state = if retry { JobState::Queued } else { JobState::Failed };
        sqlx::query(
            "UPDATE jobs SET state = ?4, lease_owner = NULL, lease_expires_at = NULL, \
             last_error = ?2, updated_at = ?3 WHERE id = ?1",
        )
        .bind(job)
        .bind(reason)
        .bind(now)
        .bind(state.as_str())
        .execute(&mut *conn)
        .await
        .map_err(self.e())?;
        let (status, failure) = if retry {
            (CandidateStatus::Queued, None)
        } else {
            (CandidateStatus::Failed, Some(reason))
        };
        sqlx::query(
            "UPDATE candidates SET status = ?4, failure_reason = COALESCE(?2, failure_reason), \
             updated_at = ?3 WHERE id = ?1",
        )
        .bind(candidate)
        .bind(failure)
        .bind(now)
        .bind(status.as_str())
        .execute(&mut *conn)
        .await
        .map_err(self.e())?;
        Ok(())
    }

    /// One transaction: every leased job whose lease expired before `now` goes
    /// back to the queue if it has attempts left, else to failed with its
    /// candidate failed, reason "lease expired after N attempts".
    pub async fn expire_leases(&self, now: i64) -> Result<ExpiredReport> {
        self.end_leases(
            "SELECT id, candidate_id, attempt, max_attempts, lease_owner FROM jobs \
             WHERE state = 'leased' AND lease_expires_at < ?1 ORDER BY id",
            now,
            "expired",
            now,
        )
        .await
    }

    /// Ends every lease on `study`'s jobs now, expired or not, exactly as if each had expired
    /// (back to the queue, or failed when its attempts are used up). For a local runner that
    /// resumes a study after its own process died: nobody else holds those leases.
    pub async fn release_leases(&self, study: i64, now: i64) -> Result<ExpiredReport> {
        self.end_leases(
            "SELECT id, candidate_id, attempt, max_attempts, lease_owner FROM jobs \
             WHERE state = 'leased' AND study_id = ?1 ORDER BY id",
            study,
            "released",
            now,
        )
        .await
    }

    async fn end_leases(&self, select: &str, bind: i64, verb: &str, now: i64) -> Result<ExpiredReport> {
        let mut tx = self.begin().await?;
        let rows = sqlx::query(select)
            .bind(bind)
            .fetch_all(&mut *tx)
            .await
            .map_err(self.e())?;
        let mut report = ExpiredReport::default();
        for row in &rows {
            let job: i64 = self.get(row, "id")?;
            let candidate: i64 = self.get(row, "candidate_id")?;
            let attempt = self.get_u32(row, "attempt")?;
            let max_attempts = self.get_u32(row, "max_attempts")?;
            let owner: Option<String> = self.get(row, "lease_owner")?;
            if attempt < max_attempts {
                let reason = format!(
                    "lease of attempt {attempt} {verb} (owner {})",
                    owner.as_deref().unwrap_or("?")
                );
                self.end_job(&mut tx, job, candidate, true, &reason, now).await?;
                report.requeued.push(job);
            } else {
                let reason = format!("lease {verb} after {attempt} attempts");
                self.end_job(&mut tx, job, candidate, false, &reason, now).await?;
                report.failed.push(job);
            }
        }
        tx.commit().await.map_err(self.e())?;
        Ok(report)
    }
}
