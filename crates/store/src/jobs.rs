//! The job queue: claims, fenced heartbeats, completion and failure, lease expiry and the
//! boot grace.

use crate::error::{Result, StoreError, invalid};
use crate::types::*;
use crate::{Store, sha256_hex, u64_from_db};
use sqlx::sqlite::SqliteConnection;

impl Store {
    /// Claims the oldest claimable job (of `study`, or of any running study)
    /// for `owner`: the lowest queued job id, else the lowest leased one whose
    /// lease expired before `now` with attempts left (each an index walk,
    /// whatever the number of finished jobs). Sets the lease to `now + lease_ms`, bumps the
    /// attempt, records `owner` as its `last_owner` and marks the candidate running, in one
    /// transaction around one `UPDATE ... RETURNING`. An expired lease taken over this way is
    /// charged as its expiry would be (not when it had the boot grace). `token_sha256` (the
    /// digest of the server's per-claim lease token; `None` for a local runner) replaces the
    /// previous attempt's. `None` when nothing is claimable.
    pub async fn claim_job(
        &self,
        owner: &str,
        token_sha256: Option<&str>,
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
            // SET's right-hand sides see the row before the update: `state = 'leased'` is the
            // expired lease being taken over.
            "UPDATE jobs SET state = 'leased', lease_owner = ?1, last_owner = ?1, \
             lease_expires_at = ?2 + ?3, attempt = attempt + 1, lease_token_sha256 = ?5, \
             charged = charged + CASE WHEN state = 'leased' AND boot_grace = 0 THEN 1 ELSE 0 END, \
             boot_grace = 0, updated_at = ?2 \
             WHERE id = COALESCE( \
               (SELECT j.id FROM jobs j INDEXED BY jobs_queued WHERE j.state = 'queued' \
                  AND (?4 IS NULL OR j.study_id = ?4) \
                  AND (SELECT s.status FROM studies s WHERE s.id = j.study_id) = 'running' \
                ORDER BY j.id LIMIT 1), \
               (SELECT j.id FROM jobs j INDEXED BY jobs_leased WHERE j.state = 'leased' \
                  AND j.lease_expires_at < ?2 AND j.charged + 1 - j.boot_grace < j.max_attempts \
                  AND (?4 IS NULL OR j.study_id = ?4) \
                  AND (SELECT s.status FROM studies s WHERE s.id = j.study_id) = 'running' \
                ORDER BY j.id LIMIT 1)) \
             RETURNING id, candidate_id, study_id, attempt, max_attempts, lease_expires_at, payload_json",
        )
        .bind(owner)
        .bind(now)
        .bind(lease_ms)
        .bind(study)
        .bind(token_sha256)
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

    /// At most `limit` jobs with ids above `after`, by id: (job id, payload JSON). For
    /// indexing what jobs need (the server's rotor-table keys) without re-reading old ones.
    pub async fn job_payloads_after(&self, after: i64, limit: u32) -> Result<Vec<(i64, String)>> {
        sqlx::query_as("SELECT id, payload_json FROM jobs WHERE id > ?1 ORDER BY id LIMIT ?2")
            .bind(after)
            .bind(i64::from(limit))
            .fetch_all(&self.pool)
            .await
            .map_err(self.e())
    }

    /// One job, with its candidate's vehicle summary; `NotFound` if there is none.
    pub async fn job(&self, id: i64) -> Result<JobRow> {
        let row = sqlx::query(
            "SELECT j.id, j.candidate_id, j.study_id, j.state, j.attempt, j.max_attempts, j.charged, \
             j.lease_owner, j.lease_expires_at, j.last_owner, j.lease_token_sha256, j.payload_json, c.vehicle_json FROM jobs j \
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
            charged: self.get_u32(&row, "charged")?,
            lease_owner: self.get(&row, "lease_owner")?,
            lease_expires_at: self.get(&row, "lease_expires_at")?,
            last_owner: self.get(&row, "last_owner")?,
            lease_token_sha256: self.get(&row, "lease_token_sha256")?,
            payload_json: self.get(&row, "payload_json")?,
            vehicle_json: self.get(&row, "vehicle_json")?,
        })
    }

    /// Extends the lease of `job` to `now + lease_ms` if `attempt` (of `owner` and with the
    /// claim's token digest, when given) still holds it (even past its expiry, as long as no one
    /// re-claimed it); `LeaseLost` otherwise, `NotFound` for an unknown job.
    /// Ends the lease's boot grace (its holder is alive: a later expiry is charged).
    /// Returns the new expiry.
    pub async fn heartbeat(
        &self,
        job: i64,
        attempt: u32,
        owner: Option<&str>,
        token_sha256: Option<&str>,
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
            "UPDATE jobs SET lease_expires_at = ?3 + ?4, boot_grace = 0, updated_at = ?3 \
             WHERE id = ?1 AND attempt = ?2 AND state = 'leased' AND (?5 IS NULL OR lease_owner = ?5) \
             AND (?6 IS NULL OR lease_token_sha256 = ?6)",
        )
        .bind(job)
        .bind(i64::from(attempt))
        .bind(now)
        .bind(lease_ms)
        .bind(owner)
        .bind(token_sha256)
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

    /// At boot, before anything is served: every live lease (expired or not) is extended to at
    /// least `now + lease_ms` and marked with the boot grace, so a worker that kept working
    /// while the server was down has one lease period to heartbeat or deliver, and a lease
    /// whose holder never comes back expires without being charged. Returns how many leases
    /// were granted.
    pub async fn grant_boot_grace(&self, now: i64, lease_ms: i64) -> Result<u64> {
        if lease_ms <= 0 {
            return Err(invalid(
                "boot grace",
                format!("lease_ms must be positive, got {lease_ms}"),
            ));
        }
        let done = sqlx::query(
            "UPDATE jobs SET lease_expires_at = MAX(lease_expires_at, ?1 + ?2), boot_grace = 1, \
             updated_at = ?1 WHERE state = 'leased'",
        )
        .bind(now)
        .bind(lease_ms)
        .execute(&self.writer)
        .await
        .map_err(self.e())?;
        Ok(done.rows_affected())
    }

    /// Inside a transaction: `job` must be leased by `attempt` (and by `owner`, with the
    /// claim's token digest, when given). Returns (candidate id, max_attempts, charged attempts).
    async fn fence(
        &self,
        conn: &mut SqliteConnection,
        job: i64,
        attempt: u32,
        owner: Option<&str>,
        token_sha256: Option<&str>,
    ) -> Result<(i64, u32, u32)> {
        let row = sqlx::query(
            "SELECT candidate_id, state, attempt, max_attempts, charged, lease_owner, lease_token_sha256 \
             FROM jobs WHERE id = ?1",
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
        let token: Option<String> = self.get(&row, "lease_token_sha256")?;
        let token_ok = token_sha256.is_none_or(|t| token.as_deref() == Some(t));
        if state != JobState::Leased || current != attempt || !owner_ok || !token_ok {
            return Err(StoreError::LeaseLost { job, attempt });
        }
        Ok((
            self.get(&row, "candidate_id")?,
            self.get_u32(&row, "max_attempts")?,
            self.get_u32(&row, "charged")?,
        ))
    }

    /// One transaction, fenced by `attempt`: job -> done; candidate ->
    /// evaluated with the objectives, metrics summary and policy (vehicle and
    /// margins replaced only when given); policy bytes stored with their
    /// sha256; the training metric lines replace any stored for the candidate.
    ///
    /// The attempt must be the job's latest (of `owner`, when given) and the job leased by it,
    /// or requeued after it and not claimed again (a result that arrives after its lease
    /// expired is still the newest there is). Idempotent per (job, attempt): once that
    /// attempt's result is stored, completing again changes nothing and answers
    /// [`Completion::AlreadyStored`]. Otherwise `LeaseLost` (or `NotFound`) and nothing changes.
    pub async fn complete_job(
        &self,
        job: i64,
        attempt: u32,
        owner: Option<&str>,
        token_sha256: Option<&str>,
        r: &JobOutcome,
        now: i64,
    ) -> Result<Completion> {
        let mut tx = self.begin().await?;
        // The fence and the state change in one statement; only a refusal looks further.
        let done: Option<(i64, i64)> = sqlx::query_as(
            "UPDATE jobs SET state = 'done', lease_owner = NULL, lease_expires_at = NULL, \
             boot_grace = 0, updated_at = ?2 WHERE id = ?1 AND attempt = ?3 \
             AND (?5 IS NULL OR lease_token_sha256 = ?5) \
             AND ((state = 'leased' AND (?4 IS NULL OR lease_owner = ?4)) \
               OR (state = 'queued' AND (?4 IS NULL OR last_owner = ?4))) \
             RETURNING candidate_id, rung",
        )
        .bind(job)
        .bind(now)
        .bind(i64::from(attempt))
        .bind(owner)
        .bind(token_sha256)
        .fetch_optional(&mut *tx)
        .await
        .map_err(self.e())?;
        let (candidate, rung) = match done {
            Some(c) => c,
            None => {
                // This attempt's result stored before: answered again, nothing written (the
                // transaction rolls back when dropped).
                let stored: Option<i64> = sqlx::query_scalar(
                    "SELECT id FROM jobs WHERE id = ?1 AND state = 'done' AND attempt = ?2 \
                     AND (?3 IS NULL OR last_owner = ?3) AND (?4 IS NULL OR lease_token_sha256 = ?4)",
                )
                .bind(job)
                .bind(i64::from(attempt))
                .bind(owner)
                .bind(token_sha256)
                .fetch_optional(&mut *tx)
                .await
                .map_err(self.e())?;
                if stored.is_some() {
                    return Ok(Completion::AlreadyStored);
                }
                // Names the refusal (NotFound or LeaseLost); a fence that passes here would
                // contradict the statement above.
                self.fence(&mut tx, job, attempt, owner, token_sha256).await?;
                return Err(invalid(
                    "complete",
                    format!("job {job} changed during its completion"),
                ));
            }
        };
        let policy_id = match &r.policy {
            Some(bytes) => {
                // a raced candidate's later rung replaces the policy of the rung before (its
                // digest stays in that rung's result)
                let id: i64 = sqlx::query_scalar(
                    "INSERT INTO policies (candidate_id, sha256, bytes, created_at) \
                     VALUES (?1, ?2, ?3, ?4) ON CONFLICT (candidate_id) DO UPDATE SET \
                     sha256 = excluded.sha256, bytes = excluded.bytes, created_at = excluded.created_at \
                     RETURNING id",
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
             objective_stderr_json = ?8, completed_by = ?9, worker_version = ?10, \
             env_steps = CASE WHEN ?12 > 0 THEN COALESCE(env_steps, 0) + ?11 ELSE ?11 END, \
             rung = CASE WHEN ?13 IS NULL THEN NULL ELSE ?12 END, fidelity = ?13 \
             WHERE id = ?1",
        )
        .bind(candidate)
        .bind(&r.objectives_json)
        .bind(&r.vehicle_json)
        .bind(&r.margins_json)
        .bind(&r.metrics_summary_json)
        .bind(policy_id)
        .bind(now)
        .bind(&r.objective_stderr_json)
        .bind(&r.completed_by)
        .bind(&r.worker_version)
        .bind(r.env_steps.map(crate::u64_to_db))
        .bind(rung)
        .bind(r.fidelity)
        .execute(&mut *tx)
        .await
        .map_err(self.e())?;
        if let Some(fidelity) = r.fidelity {
            // once per rung: a second result of the same rung breaks the primary key and the
            // whole completion rolls back
            sqlx::query(
                "INSERT INTO rung_results (candidate_id, rung, fidelity, objectives_json, \
                 objective_stderr_json, metrics_summary_json, env_steps, policy_sha256, completed_by, created_at) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
            )
            .bind(candidate)
            .bind(rung)
            .bind(fidelity)
            .bind(&r.objectives_json)
            .bind(&r.objective_stderr_json)
            .bind(&r.metrics_summary_json)
            .bind(r.env_steps.map(crate::u64_to_db))
            .bind(r.policy.as_ref().map(|b| sha256_hex(b)))
            .bind(&r.completed_by)
            .bind(now)
            .execute(&mut *tx)
            .await
            .map_err(self.e())?;
        }
        // A job reaches `done` once per rung: the lines of a later rung follow the earlier
        // ones. Many lines per statement (a real training curve has hundreds).
        let first_seq: i64 = sqlx::query_scalar(
            "SELECT COALESCE(MAX(seq) + 1, 0) FROM training_metrics WHERE candidate_id = ?1",
        )
        .bind(candidate)
        .fetch_one(&mut *tx)
        .await
        .map_err(self.e())?;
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
                q = q
                    .bind(candidate)
                    .bind(first_seq + (chunk_index * ROWS + i) as i64)
                    .bind(line);
            }
            q.execute(&mut *tx).await.map_err(self.e())?;
        }
        tx.commit().await.map_err(self.e())?;
        Ok(Completion::Stored)
    }

    /// Fenced by `attempt`. `how` says whose fault the failure is: [`Requeue::No`] fails the
    /// job and its candidate with `reason`; [`Requeue::Charged`] counts the attempt and puts
    /// the job back in the queue while attempts remain (candidate queued, reason kept as the
    /// job's `last_error`), else fails it; [`Requeue::Free`] puts it back without counting the
    /// attempt. Returns whether the job went back to the queue.
    #[allow(clippy::too_many_arguments)]
    pub async fn fail_job(
        &self,
        job: i64,
        attempt: u32,
        owner: Option<&str>,
        token_sha256: Option<&str>,
        reason: &str,
        how: Requeue,
        now: i64,
    ) -> Result<bool> {
        let mut tx = self.begin().await?;
        let (candidate, max_attempts, charged) =
            self.fence(&mut tx, job, attempt, owner, token_sha256).await?;
        let (requeued, charge) = match how {
            Requeue::No => (false, true),
            Requeue::Charged => (charged + 1 < max_attempts, true),
            Requeue::Free => (true, false),
        };
        self.end_job(&mut tx, job, candidate, requeued, charge, reason, now)
            .await?;
        tx.commit().await.map_err(self.e())?;
        Ok(requeued)
    }

    /// Ends a job's lease: back to the queue (`retry`: candidate queued again, `reason` kept
    /// as the job's `last_error`) or failed for good (candidate failed with `reason`, except
    /// a raced job past its first rung: its candidate keeps the stored result of the rung
    /// before, evaluated, and the job keeps `reason`);
    /// `charge`: the ended attempt counts against `max_attempts`.
    #[allow(clippy::too_many_arguments)]
    async fn end_job(
        &self,
        conn: &mut SqliteConnection,
        job: i64,
        candidate: i64,
        retry: bool,
        charge: bool,
        reason: &str,
        now: i64,
    ) -> Result<()> {
        let state = if retry { JobState::Queued } else { JobState::Failed };
        sqlx::query(
            "UPDATE jobs SET state = ?4, lease_owner = NULL, lease_expires_at = NULL, \
             boot_grace = 0, charged = charged + ?5, last_error = ?2, updated_at = ?3 WHERE id = ?1",
        )
        .bind(job)
        .bind(reason)
        .bind(now)
        .bind(state.as_str())
        .bind(i64::from(charge))
        .execute(&mut *conn)
        .await
        .map_err(self.e())?;
        // A raced job that fails for good at a later rung leaves its candidate with the result
        // of the rung before (stored, with its policy and fidelity): nothing it earned is lost.
        let rung: i64 = sqlx::query_scalar("SELECT rung FROM jobs WHERE id = ?1")
            .bind(job)
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        let (status, failure) = if retry {
            (CandidateStatus::Queued, None)
        } else if rung > 0 {
            (CandidateStatus::Evaluated, None)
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

    /// One transaction: every leased job whose lease expired before `now` ends. A lease the
    /// server granted at boot and nobody heartbeated since ([`Store::grant_boot_grace`]) goes
    /// back to the queue without being counted; any other expiry counts the attempt: back to
    /// the queue while attempts remain, else the job and its candidate fail, reason "lease
    /// expired after N attempts".
    pub async fn expire_leases(&self, now: i64) -> Result<ExpiredReport> {
        self.end_leases(
            "SELECT id, candidate_id, attempt, max_attempts, charged, boot_grace, lease_owner FROM jobs \
             WHERE state = 'leased' AND lease_expires_at < ?1 ORDER BY id",
            now,
            LeaseEnd::Expired,
            now,
        )
        .await
    }

    /// Ends every lease on `study`'s jobs now, expired or not, and puts each job back in the
    /// queue without counting the attempt (as the server's boot grace does for a remote
    /// worker). For a local runner that resumes a study after its own process died: nobody
    /// else holds those leases.
    pub async fn release_leases(&self, study: i64, now: i64) -> Result<ExpiredReport> {
        self.end_leases(
            "SELECT id, candidate_id, attempt, max_attempts, charged, boot_grace, lease_owner FROM jobs \
             WHERE state = 'leased' AND study_id = ?1 ORDER BY id",
            study,
            LeaseEnd::Released,
            now,
        )
        .await
    }

    async fn end_leases(&self, select: &str, bind: i64, how: LeaseEnd, now: i64) -> Result<ExpiredReport> {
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
            let charged = self.get_u32(row, "charged")?;
            let boot_grace: i64 = self.get(row, "boot_grace")?;
            let owner: Option<String> = self.get(row, "lease_owner")?;
            let owner = owner.as_deref().unwrap_or("?");
            let free = match how {
                LeaseEnd::Expired => (boot_grace != 0).then_some("expired after a server restart"),
                LeaseEnd::Released => Some("released"),
            };
            if let Some(what) = free {
                let reason = format!("lease of attempt {attempt} {what} (owner {owner}); not counted");
                self.end_job(&mut tx, job, candidate, true, false, &reason, now)
                    .await?;
                report.requeued.push(job);
            } else if charged + 1 < max_attempts {
                let reason = format!("lease of attempt {attempt} expired (owner {owner})");
                self.end_job(&mut tx, job, candidate, true, true, &reason, now)
                    .await?;
                report.requeued.push(job);
            } else {
                let reason = format!("lease expired after {} attempts", charged + 1);
                self.end_job(&mut tx, job, candidate, false, true, &reason, now)
                    .await?;
                report.failed.push(job);
            }
        }
        tx.commit().await.map_err(self.e())?;
        Ok(report)
    }
}

/// How [`Store::end_leases`] ends the leases it selected.
#[derive(Clone, Copy)]
enum LeaseEnd {
    /// Their time ran out: counted, unless the lease still has the boot grace.
    Expired,
    /// A local runner resumed: never counted.
    Released,
}
