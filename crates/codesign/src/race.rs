//! Racing within a generation: every trained candidate of a generation first trains to a
//! share of its budget (the first rung); the generation's candidates are ranked there by
//! NSGA-II's own selection (`flyby_evo::Nsga2::race`: feasible first, non-dominated rank,
//! crowding) and the better `keep` share trains on to the next rung, continuing from the
//! policy it reached (weights, action noise, value head, observation statistics and
//! curriculum level carry over; the optimiser and the learning-rate schedule start again over
//! the rung's samples). The others keep the objectives of the rung they reached, marked with
//! its fidelity. The last rung is the full budget.
//!
//! A rung is one job: the orchestrator requeues a kept candidate's job with its next rung
//! ([`Study::next_rung`]), so a killed study resumes mid-race without retraining a finished
//! rung, and the store keeps each rung's result. Budgets are shares of the candidate's own
//! budget (`steps`, or `inherit_steps` for a child that inherits a relative's policy).

use serde::{Deserialize, Serialize};

use crate::candidate::{CandidateSpec, Inherit};
use crate::error::CodesignError;
use crate::study::Study;

/// `[training] racing = { rungs = [...], keep = ... }`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RacingSection {
    /// Shares of a candidate's budget at which the generation is ranked, strictly increasing,
    /// each in (0, 1); the full budget is the last rung.
    pub rungs: Vec<f64>,
    /// Share of a rung's candidates that train on to the next one, in (0, 1) (at least one).
    pub keep: f64,
}

/// Most rungs a race may have (the full budget included).
pub const MAX_RUNGS: usize = 8;

impl RacingSection {
    /// Checks the rules, naming the key: `(key, rule)`.
    pub(crate) fn check(&self) -> Result<(), (String, String)> {
        let bad = |k: &str, r: String| Err((format!("training.racing.{k}"), r));
        if self.rungs.is_empty() {
            return bad(
                "rungs",
                "must name at least one share of the budget, e.g. [0.25]".into(),
            );
        }
        if self.rungs.len() + 1 > MAX_RUNGS {
            return bad(
                "rungs",
                format!("at most {} shares (got {})", MAX_RUNGS - 1, self.rungs.len()),
            );
        }
        for (i, r) in self.rungs.iter().enumerate() {
            if !(r.is_finite() && *r > 0.0 && *r < 1.0) {
                return bad(
                    &format!("rungs[{i}]"),
                    format!(
                        "must lie in (0, 1), a share of the budget; the full budget is the last rung (got {r})"
                    ),
                );
            }
            if i > 0 && *r <= self.rungs[i - 1] {
                return bad(
                    &format!("rungs[{i}]"),
                    format!(
                        "rungs must be strictly increasing ({} then {r})",
                        self.rungs[i - 1]
                    ),
                );
            }
        }
        if !(self.keep.is_finite() && self.keep > 0.0 && self.keep < 1.0) {
            return bad("keep", format!("must lie in (0, 1) (got {})", self.keep));
        }
        // A race of one candidate cannot be asked for: `search.population` is at least
        // `MIN_SEARCH_POPULATION` (4). A generation left with one trained candidate (the rest
        // infeasible) keeps it: `kept(1)` is 1.
        Ok(())
    }

    /// Rungs in the race, the full budget included.
    pub fn len(&self) -> usize {
        self.rungs.len() + 1
    }

    /// Never: a race has at least its full-budget rung.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Candidates that train on from a rung of `n`: `ceil(keep * n)`, at least 1, at most `n`.
    pub fn kept(&self, n: usize) -> usize {
        ((self.keep * n as f64).ceil() as usize).clamp(1.min(n), n)
    }
}

/// A job's place in its generation's race.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rung {
    /// This rung, from 0; the last (`of - 1`) is the full budget.
    pub index: u32,
    /// Rungs in the race.
    pub of: u32,
    /// The candidate's whole budget per training seed (`steps`, or its inherit budget).
    pub budget: u64,
    /// Samples per seed trained before this rung (0 at the first).
    pub before: u64,
    /// Samples per seed this rung trains.
    pub steps: u64,
    /// Share of the budget reached at the end of this rung: the fidelity of its result.
    pub fidelity: f64,
}

impl Study {
    /// The study's race, if it races.
    pub fn racing(&self) -> Option<&RacingSection> {
        self.file.training.racing.as_ref()
    }

    /// Rung `index` of a race over a budget of `budget` samples per seed: cumulative budgets
    /// `ceil(share * budget)` (each at least one more than the last), the full budget last.
    pub fn rung(&self, budget: u64, index: u32) -> Option<Rung> {
        let race = self.racing()?;
        let of = race.len() as u32;
        if index >= of {
            return None;
        }
        let mut cumulative = Vec::with_capacity(race.len());
        for share in &race.rungs {
            let prev = cumulative.last().copied().unwrap_or(0);
            let b = ((share * budget as f64).ceil() as u64).max(prev + 1).min(budget);
            cumulative.push(b);
        }
        cumulative.push(budget);
        let i = index as usize;
        let before = if i == 0 { 0 } else { cumulative[i - 1] };
        Some(Rung {
            index,
            of,
            budget,
            before,
            steps: cumulative[i].saturating_sub(before).max(1),
            fidelity: race.rungs.get(i).copied().unwrap_or(1.0),
        })
    }

    /// Enters `job` in the race at its first rung, over its own budget (set any warm start
    /// first). Nothing when the study does not race.
    pub fn start_race(&self, job: &mut CandidateSpec) {
        job.rung = self.rung(job.steps_per_seed(), 0);
        if let (Some(r), Some(i)) = (&job.rung, job.inherit.as_mut()) {
            i.steps = r.steps;
        }
    }

    /// The job of `job`'s next rung: it continues from the policy its candidate (store id
    /// `candidate`) reached, whose file hashes to `policy_sha256`, for the next rung's
    /// samples.
    pub fn next_rung(
        &self,
        job: &CandidateSpec,
        candidate: i64,
        policy_sha256: &str,
    ) -> Result<CandidateSpec, CodesignError> {
        let at = job
            .rung
            .as_ref()
            .ok_or_else(|| CodesignError::invalid("candidate", "rung", "the job is not in a race"))?;
        let next = self.rung(at.budget, at.index + 1).ok_or_else(|| {
            CodesignError::invalid(
                "candidate",
                "rung",
                format!("rung {} is the race's last", at.index),
            )
        })?;
        let mut out = job.clone();
        out.inherit = Some(Inherit {
            candidate,
            policy_sha256: policy_sha256.to_string(),
            steps: next.steps,
        });
        out.rung = Some(next);
        Ok(out)
    }
}
