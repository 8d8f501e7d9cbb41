//! Generations: starting one with its candidates and jobs, finishing one (ranks, the next
//! generation or the study's completion) in one transaction.

use crate::error::{Result, StoreError, invalid};
use crate::types::*;
use crate::{Store, is_unique_violation, u64_to_db};
use sqlx::sqlite::SqliteConnection;

impl Store {
    /// One transaction: inserts generation `idx`, its candidates, a queued job
    /// for each queued candidate, and stores `optimizer_state_json` on the
    /// study. `InvalidState` if the study is not running, the generation
    /// exists, another generation is running or has a higher index, an
    /// `evo_id` is already used in the study, or a candidate's status is
    /// neither queued nor infeasible.
    #[allow(clippy::too_many_arguments)]
    pub async fn start_generation(
        &self,
        study: i64,
        idx: u32,
        optimizer_state_json: &str,
        candidates: &[NewCandidate],
        max_attempts: u32,
        now: i64,
    ) -> Result<Vec<CandidateRef>> {
        let mut tx = self.begin().await?;
        self.require_running(&mut tx, study).await?;
        let refs = self
            .insert_generation(&mut tx, study, idx, candidates, max_attempts, now)
            .await?;
        self.set_optimizer_state(&mut tx, study, optimizer_state_json, now)
            .await?;
        tx.commit().await.map_err(self.e())?;
        Ok(refs)
    }

    async fn set_optimizer_state(
        &self,
        conn: &mut SqliteConnection,
        study: i64,
        state: &str,
        now: i64,
    ) -> Result<()> {
        sqlx::query("UPDATE studies SET optimizer_state_json = ?2, updated_at = ?3 WHERE id = ?1")
            .bind(study)
            .bind(state)
            .bind(now)
            .execute(&mut *conn)
            .await
            .map_err(self.e())?;
        Ok(())
    }

    async fn insert_generation(
        &self,
        conn: &mut SqliteConnection,
        study: i64,
        idx: u32,
        candidates: &[NewCandidate],
        max_attempts: u32,
        now: i64,
    ) -> Result<Vec<CandidateRef>> {
        let what = || format!("generation {idx} of study {study}");
        if max_attempts == 0 {
            return Err(invalid(what(), "max_attempts must be at least 1"));
        }
        let existing = sqlx::query("SELECT idx, status FROM generations WHERE study_id = ?1 ORDER BY idx")
            .bind(study)
            .fetch_all(&mut *conn)
            .await
            .map_err(self.e())?;
        for row in &existing {
            let i = self.get_u32(row, "idx")?;
            let status: GenerationStatus =
                self.parse("generations.status", &self.get::<String>(row, "status")?)?;
            if i == idx {
                return Err(invalid(what(), "already exists"));
            }
            if i > idx {
                return Err(invalid(what(), format!("generation {i} already exists")));
            }
            if status == GenerationStatus::Running {
                return Err(invalid(what(), format!("generation {i} is still running")));
            }
        }
        sqlx::query(
            "INSERT INTO generations (study_id, idx, status, candidates, started_at) \
             VALUES (?1, ?2, 'running', ?3, ?4)",
        )
        .bind(study)
        .bind(i64::from(idx))
        .bind(candidates.len() as i64)
        .bind(now)
        .execute(&mut *conn)
        .await
        .map_err(self.e())?;
        let mut refs = Vec::with_capacity(candidates.len());
        for c in candidates {
            if !matches!(c.status, CandidateStatus::Queued | CandidateStatus::Infeasible) {
                return Err(invalid(
                    what(),
                    format!(
                        "candidate evo_id {} has status {}; a new candidate is queued or infeasible",
                        c.evo_id, c.status
                    ),
                ));
            }
            let candidate_id: i64 = sqlx::query_scalar(
                "INSERT INTO candidates (study_id, generation, evo_id, genome_json, vehicle_json, \
                 margins_json, status, failure_reason, created_at, updated_at, inherited_from, \
                 inherited_policy_sha256) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?9, ?10, ?11) RETURNING id",
            )
            .bind(study)
            .bind(i64::from(idx))
            .bind(u64_to_db(c.evo_id))
            .bind(&c.genome_json)
            .bind(&c.vehicle_json)
            .bind(&c.margins_json)
            .bind(c.status.as_str())
            .bind(&c.failure_reason)
            .bind(now)
            .bind(c.inherited_from.as_ref().map(|r| r.0))
            .bind(c.inherited_from.as_ref().map(|r| r.1.as_str()))
            .fetch_one(&mut *conn)
            .await
            .map_err(|e| {
                if is_unique_violation(&e) {
                    invalid(
                        what(),
                        format!("evo_id {} is already used in the study", c.evo_id),
                    )
                } else {
                    self.e()(e)
                }
            })?;
            let job_id = if c.status == CandidateStatus::Queued {
                let id: i64 = sqlx::query_scalar(
                    "INSERT INTO jobs (candidate_id, study_id, state, attempt, max_attempts, \
                     payload_json, created_at, updated_at) \
                     VALUES (?1, ?2, 'queued', 0, ?3, ?4, ?5, ?5) RETURNING id",
                )
                .bind(candidate_id)
                .bind(study)
                .bind(i64::from(max_attempts))
                .bind(&c.payload_json)
                .bind(now)
                .fetch_one(&mut *conn)
                .await
                .map_err(self.e())?;
                Some(id)
            } else {
                None
            };
            refs.push(CandidateRef {
                candidate_id,
                evo_id: c.evo_id,
                job_id,
            });
        }
        Ok(refs)
    }

    /// One transaction: generation `idx` -> completed with `hypervolume`;
    /// rank and crowding set for the given candidates (by candidate id, any
    /// generation of the study); the optimizer state stored; then either
    /// generation `idx + 1` started exactly as [`Store::start_generation`]
    /// (`next`), or the study completed (`None`). `InvalidState` if the
    /// generation is not running or still has queued/running candidates;
    /// `NotFound` for a candidate id not in the study. Any error leaves
    /// everything as it was.
    #[allow(clippy::too_many_arguments)]
    pub async fn finish_generation(
        &self,
        study: i64,
        idx: u32,
        hypervolume: Option<f64>,
        ranks: &[(i64, Option<u32>, Option<f64>)],
        optimizer_state_json: &str,
        next: Option<(&[NewCandidate], u32)>,
        now: i64,
    ) -> Result<Vec<CandidateRef>> {
        let what = || format!("generation {idx} of study {study}");
        if hypervolume.is_some_and(f64::is_nan) {
            return Err(invalid(what(), "hypervolume is NaN"));
        }
        let mut tx = self.begin().await?;
        self.require_running(&mut tx, study).await?;
        let status: Option<String> =
            sqlx::query_scalar("SELECT status FROM generations WHERE study_id = ?1 AND idx = ?2")
                .bind(study)
                .bind(i64::from(idx))
                .fetch_optional(&mut *tx)
                .await
                .map_err(self.e())?;
        let status: GenerationStatus = match status {
            Some(s) => self.parse("generations.status", &s)?,
            None => return Err(invalid(what(), "does not exist")),
        };
        if status != GenerationStatus::Running {
            return Err(invalid(what(), format!("is {status}, not running")));
        }
        let open: i64 = sqlx::query_scalar(
            "SELECT count(*) FROM candidates WHERE study_id = ?1 AND generation = ?2 \
             AND status IN ('queued', 'running')",
        )
        .bind(study)
        .bind(i64::from(idx))
        .fetch_one(&mut *tx)
        .await
        .map_err(self.e())?;
        if open > 0 {
            return Err(invalid(
                what(),
                format!("{open} candidates are still queued or running"),
            ));
        }
        sqlx::query(
            "UPDATE generations SET status = 'completed', hypervolume = ?3, completed_at = ?4 \
             WHERE study_id = ?1 AND idx = ?2",
        )
        .bind(study)
        .bind(i64::from(idx))
        .bind(hypervolume)
        .bind(now)
        .execute(&mut *tx)
        .await
        .map_err(self.e())?;
        for &(candidate, rank, crowding) in ranks {
            if crowding.is_some_and(f64::is_nan) {
                return Err(invalid(
                    format!("candidate {candidate}"),
                    "crowding distance is NaN",
                ));
            }
            let done = sqlx::query(
                "UPDATE candidates SET rank = ?3, crowding = ?4, updated_at = ?5 \
                 WHERE id = ?1 AND study_id = ?2",
            )
            .bind(candidate)
            .bind(study)
            .bind(rank.map(i64::from))
            .bind(crowding)
            .bind(now)
            .execute(&mut *tx)
            .await
            .map_err(self.e())?;
            if done.rows_affected() == 0 {
                return Err(StoreError::NotFound {
                    what: "candidate of this study",
                    id: candidate,
                });
            }
        }
        self.set_optimizer_state(&mut tx, study, optimizer_state_json, now)
            .await?;
        let refs = match next {
            Some((candidates, max_attempts)) => {
                let next_idx = idx
                    .checked_add(1)
                    .ok_or_else(|| invalid(what(), "no next generation index"))?;
                self.insert_generation(&mut tx, study, next_idx, candidates, max_attempts, now)
                    .await?
            }
            None => {
                sqlx::query("UPDATE studies SET status = 'completed', updated_at = ?2 WHERE id = ?1")
                    .bind(study)
                    .bind(now)
                    .execute(&mut *tx)
                    .await
                    .map_err(self.e())?;
                Vec::new()
            }
        };
        tx.commit().await.map_err(self.e())?;
        Ok(refs)
    }

    /// The study's generations by index; `NotFound` if the study does not exist.
    pub async fn generations(&self, study: i64) -> Result<Vec<GenerationRow>> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        self.study_status(&mut conn, study).await?;
        let rows = sqlx::query(
            "SELECT study_id, idx, status, hypervolume, candidates, started_at, completed_at \
             FROM generations WHERE study_id = ?1 ORDER BY idx",
        )
        .bind(study)
        .fetch_all(&mut *conn)
        .await
        .map_err(self.e())?;
        rows.iter()
            .map(|row| {
                Ok(GenerationRow {
                    study_id: self.get(row, "study_id")?,
                    idx: self.get_u32(row, "idx")?,
                    status: self.parse("generations.status", &self.get::<String>(row, "status")?)?,
                    hypervolume: self.get(row, "hypervolume")?,
                    candidates: self.get_u32(row, "candidates")?,
                    started_at: self.get(row, "started_at")?,
                    completed_at: self.get(row, "completed_at")?,
                })
            })
            .collect()
    }
}
