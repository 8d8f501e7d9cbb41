//! Racing within a generation: moving a generation's kept candidates on to the next rung in
//! one transaction (a generation races at its jobs' highest rung), and each rung's stored
//! results.

use crate::error::{Result, invalid};
use crate::types::*;
use crate::{Store, u64_from_db};

impl Store {
    /// One transaction: generation `generation` of `study` moves on to rung `to`: each of
    /// `kept` (candidate id, the job's payload for rung `to`) goes back to the queue with that
    /// payload, its rung set, its attempt counter bumped (so no delivery of the rung before
    /// can complete the new one) and its charged attempts reset (each rung has the job's
    /// attempts); the candidate is queued again (its stored result, of rung `to - 1`, stays
    /// until the new one replaces it).
    ///
    /// `Ok(false)` and nothing written when the generation already moved past rung `to - 1`
    /// (another orchestrator did it first). `InvalidState` when the study is not running,
    /// `to` is 0, `kept` is empty, one of the generation's candidates is still queued or
    /// running, or a kept candidate is not of this generation or has no done job at rung
    /// `to - 1`.
    pub async fn advance_race(
        &self,
        study: i64,
        generation: u32,
        to: u32,
        kept: &[(i64, String)],
        now: i64,
    ) -> Result<bool> {
        let what = || format!("race of study {study} generation {generation}");
        if to == 0 || kept.is_empty() {
            return Err(invalid(
                what(),
                format!(
                    "a race moves on to rung 1 or later with at least one candidate (rung {to}, {} kept)",
                    kept.len()
                ),
            ));
        }
        let mut tx = self.begin().await?;
        self.require_running(&mut tx, study).await?;
        let (rung, open): (i64, i64) = sqlx::query_as(
            "SELECT COALESCE(MAX(j.rung), 0), \
             COALESCE(SUM(c.status IN ('queued', 'running')), 0) \
             FROM candidates c LEFT JOIN jobs j ON j.candidate_id = c.id \
             WHERE c.study_id = ?1 AND c.generation = ?2",
        )
        .bind(study)
        .bind(i64::from(generation))
        .fetch_one(&mut *tx)
        .await
        .map_err(self.e())?;
        if rung >= i64::from(to) {
            return Ok(false);
        }
        if rung + 1 != i64::from(to) || open > 0 {
            return Err(invalid(
                what(),
                format!(
                    "cannot move on to rung {to}: it is at rung {rung} with {open} candidate(s) unfinished"
                ),
            ));
        }
        for (candidate, payload) in kept {
            let moved = sqlx::query(
                "UPDATE jobs SET state = 'queued', rung = ?2, payload_json = ?3, attempt = attempt + 1, \
                 charged = 0, lease_owner = NULL, lease_expires_at = NULL, last_owner = NULL, \
                 lease_token_sha256 = NULL, boot_grace = 0, updated_at = ?4 \
                 WHERE candidate_id = ?1 AND state = 'done' AND rung = ?2 - 1 AND candidate_id IN \
                 (SELECT id FROM candidates WHERE study_id = ?5 AND generation = ?6 AND status = 'evaluated')",
            )
            .bind(candidate)
            .bind(i64::from(to))
            .bind(payload)
            .bind(now)
            .bind(study)
            .bind(i64::from(generation))
            .execute(&mut *tx)
            .await
            .map_err(self.e())?;
            if moved.rows_affected() != 1 {
                return Err(invalid(
                    what(),
                    format!(
                        "candidate {candidate} has no finished result at rung {} in it",
                        to - 1
                    ),
                ));
            }
            sqlx::query("UPDATE candidates SET status = 'queued', updated_at = ?2 WHERE id = ?1")
                .bind(candidate)
                .bind(now)
                .execute(&mut *tx)
                .await
                .map_err(self.e())?;
        }
        tx.commit().await.map_err(self.e())?;
        Ok(true)
    }

    /// Every stored rung result of `candidate`, by rung (empty for a candidate not raced).
    pub async fn rung_results(&self, candidate: i64) -> Result<Vec<RungResultRow>> {
        let rows = sqlx::query(
            "SELECT candidate_id, rung, fidelity, objectives_json, objective_stderr_json, \
             metrics_summary_json, env_steps, policy_sha256, completed_by, created_at \
             FROM rung_results WHERE candidate_id = ?1 ORDER BY rung",
        )
        .bind(candidate)
        .fetch_all(&self.pool)
        .await
        .map_err(self.e())?;
        rows.iter()
            .map(|row| {
                Ok(RungResultRow {
                    candidate_id: self.get(row, "candidate_id")?,
                    rung: self.get_u32(row, "rung")?,
                    fidelity: self.get(row, "fidelity")?,
                    objectives_json: self.get(row, "objectives_json")?,
                    objective_stderr_json: self.get(row, "objective_stderr_json")?,
                    metrics_summary_json: self.get(row, "metrics_summary_json")?,
                    env_steps: self.get::<Option<i64>>(row, "env_steps")?.map(u64_from_db),
                    policy_sha256: self.get(row, "policy_sha256")?,
                    completed_by: self.get(row, "completed_by")?,
                    created_at: self.get(row, "created_at")?,
                })
            })
            .collect()
    }
}
