//! Accepting a trained candidate's result: the one place that checks what a worker (local or
//! remote) reports and stores it, fenced by the job's lease (a retried completion of a result
//! already stored is answered with the stored objectives).

use std::collections::BTreeMap;
use std::path::Path;

use flyby_codesign::{CandidateResult, CandidateSpec, Study};
use flyby_rl::Policy;
use flyby_store::{Completion, CompletionCheck, JobOutcome, JobRow, Store, StoreError};

use crate::error::StudyError;

/// What training a candidate gave, as a worker reports it.
#[derive(Clone, Debug)]
pub struct TrainedResult {
    /// The training-based objectives the job asked for, by name.
    pub objectives: BTreeMap<String, f64>,
    /// Their standard errors over the evaluation episodes, same keys (empty from a worker
    /// that does not report them: nothing is stored then).
    pub objective_stderr: BTreeMap<String, f64>,
    /// One outcome object per training seed.
    pub seeds: Vec<serde_json::Value>,
    pub policy_seed: u64,
    pub wall_s: f64,
    /// The training curve, one JSON object text per line.
    pub metrics: Vec<String>,
    /// The policy file.
    pub policy: Vec<u8>,
}

impl TrainedResult {
    /// The report of a candidate trained in this process.
    pub fn from_candidate(r: CandidateResult) -> Result<TrainedResult, StudyError> {
        Ok(TrainedResult {
            objectives: r.objectives,
            objective_stderr: r.objective_stderr,
            seeds: r
                .seeds
                .iter()
                .map(serde_json::to_value)
                .collect::<Result<_, _>>()
                .map_err(|e| StudyError::Json(e.to_string()))?,
            policy_seed: r.policy_seed,
            wall_s: r.wall_s,
            metrics: r.metrics,
            policy: r.policy.to_bytes()?,
        })
    }
}

/// What [`accept_result`] answered.
#[derive(Clone, Debug, PartialEq)]
pub struct Accepted {
    /// The study's objectives of the candidate, as stored.
    pub objectives: BTreeMap<String, f64>,
    /// Stored by this call; `false`: this attempt's result was stored before (a retried
    /// completion), nothing changed.
    pub fresh: bool,
}

/// Who delivers a result, and how the delivery proves it holds the job's lease.
#[derive(Clone, Copy, Debug)]
pub struct Delivery<'a> {
    /// The lease owner; `None` (the local runner) matches any.
    pub owner: Option<&'a str>,
    /// SHA-256 (hex) of the lease token the claim handed out; `None` (the local runner, whose
    /// claims have none) matches any.
    pub token_sha256: Option<&'a str>,
    /// Stored as the result's `completed_by`: a worker's registered name, or `local`.
    pub by: &'a str,
    /// Stored as the result's `worker_version`.
    pub version: &'a str,
}

impl Delivery<'static> {
    /// The CLI's own runner: no lease proof beyond the attempt, recorded as `local` with this
    /// build's version.
    pub const LOCAL: Delivery<'static> = Delivery {
        owner: None,
        token_sha256: None,
        by: "local",
        version: env!("CARGO_PKG_VERSION"),
    };
}

fn invalid(field: impl Into<String>, rule: impl Into<String>) -> StudyError {
    StudyError::InvalidResult {
        field: field.into(),
        rule: rule.into(),
    }
}

/// Checks `r` against the spec of job `row` (as just read from the store) and stores it, if
/// `attempt` (proven by `who`'s owner and lease token, when given) may still complete the job (it holds the lease, or the
/// job was requeued after it and nobody claimed it again: [`JobRow::completion`]): the
/// objectives must be exactly the training objectives the job asked for, finite; the policy
/// must load as a flyby policy for the simulator's observation and action sizes; the policy
/// seed must be one of the job's seeds. The study's objectives (training ones plus the
/// vehicle's own) are computed here and returned. When this attempt's result is already
/// stored (a retried completion) nothing is checked or written: the stored objectives are
/// returned, `fresh: false`.
///
/// Errors: [`StudyError::InvalidResult`] naming the field (nothing stored),
/// `StoreError::LeaseLost` (the lease moved on; nothing stored), `StoreError::NotFound`.
pub async fn accept_result(
    store: &Store,
    study: &Study,
    row: &JobRow,
    attempt: u32,
    who: &Delivery<'_>,
    r: &TrainedResult,
    now: i64,
) -> Result<Accepted, StudyError> {
    let job = row.id;
    match row.completion(attempt, who.owner, who.token_sha256) {
        CompletionCheck::Lost => return Err(StoreError::LeaseLost { job, attempt }.into()),
        CompletionCheck::Stored => return stored(store, row).await,
        CompletionCheck::Open => {}
    }
    let spec: CandidateSpec = serde_json::from_str(&row.payload_json).map_err(|e| StudyError::Corrupt {
        study: row.study_id,
        detail: format!("job {job} payload: {e}"),
    })?;
    let asked: Vec<&str> = spec.objectives.iter().map(|k| k.name()).collect();
    for k in r.objectives.keys() {
        if !asked.contains(&k.as_str()) {
            return Err(invalid(
                format!("objectives.{k}"),
                format!(
                    "not an objective this job asked for (asked: {})",
                    asked.join(", ")
                ),
            ));
        }
    }
    for (k, v) in &r.objectives {
        // every key is one the job asked for (checked above), so it names a kind
        if let Some(kind) = flyby_codesign::ObjectiveKind::from_name(k) {
            spec.check_objective(kind, *v)
                .map_err(|rule| invalid(format!("objectives.{k}"), rule))?;
        }
    }
    if let Some(missing) = asked.iter().find(|k| !r.objectives.contains_key(**k)) {
        return Err(invalid(
            format!("objectives.{missing}"),
            "missing: the job asked for it",
        ));
    }
    for (k, v) in &r.objective_stderr {
        if !r.objectives.contains_key(k) {
            return Err(invalid(
                format!("objective_stderr.{k}"),
                "has no objective of that name in this result",
            ));
        }
        if !(v.is_finite() && *v >= 0.0) {
            return Err(invalid(
                format!("objective_stderr.{k}"),
                format!("must be finite and >= 0 (got {v})"),
            ));
        }
    }
    if !r.objective_stderr.is_empty()
        && let Some(missing) = asked.iter().find(|k| !r.objective_stderr.contains_key(**k))
    {
        return Err(invalid(
            format!("objective_stderr.{missing}"),
            "missing: every objective needs its standard error once any is given",
        ));
    }
    if !spec.seeds.contains(&r.policy_seed) {
        return Err(invalid(
            "policy_seed",
            format!("{} is not one of the job's seeds {:?}", r.policy_seed, spec.seeds),
        ));
    }
    if r.seeds.len() != spec.seeds.len() {
        return Err(invalid(
            "seeds",
            format!(
                "the job trains {} seeds; {} outcomes given",
                spec.seeds.len(),
                r.seeds.len()
            ),
        ));
    }
    if !(r.wall_s.is_finite() && r.wall_s >= 0.0) {
        return Err(invalid(
            "wall_s",
            format!("must be finite and >= 0 (got {})", r.wall_s),
        ));
    }
    let label = format!("policy of job {job}");
    let policy =
        Policy::from_bytes(&r.policy, Path::new(&label)).map_err(|e| invalid("policy", e.to_string()))?;
    policy
        .check_dims(flyby_sim::OBS_DIM, flyby_sim::ACT_DIM, Path::new(&label))
        .map_err(|e| invalid("policy", e.to_string()))?;
    // what the training cost: each seed's steps, within the budget it was given (its
    // inherit budget or the config's, rounded up to whole updates)
    let budget = spec.train.batch_size() as u64 * spec.train.updates_for(spec.steps_per_seed()) as u64;
    let mut env_steps = 0u64;
    for (i, o) in r.seeds.iter().enumerate() {
        let steps = o.get("steps").and_then(|v| v.as_u64());
        match steps {
            Some(s) if s <= budget => env_steps += s,
            _ => {
                return Err(invalid(
                    format!("seeds[{i}].steps"),
                    format!("must be an integer in 0..={budget} (the job's sample budget per seed)"),
                ));
            }
        }
    }
    // the mission constraint reads each outcome's held-out success rate
    for (i, o) in r.seeds.iter().enumerate() {
        let rate = o
            .get("eval")
            .and_then(|e| e.get("success_rate"))
            .and_then(|v| v.as_f64());
        if !rate.is_some_and(|v| (0.0..=1.0).contains(&v)) {
            return Err(invalid(
                format!("seeds[{i}].eval.success_rate"),
                "must be a number in [0, 1]",
            ));
        }
    }
    let mut metrics = Vec::with_capacity(r.metrics.len());
    for (i, line) in r.metrics.iter().enumerate() {
        match serde_json::from_str::<serde_json::Value>(line) {
            Ok(serde_json::Value::Object(mut o)) => match &spec.rung {
                // a raced job's lines say their rung, and a later rung's steps count on from
                // the samples trained before it, so the curve reads as one run
                Some(rung) => {
                    o.insert("rung".into(), rung.index.into());
                    if let Some(steps) = o.get("steps").and_then(|v| v.as_u64()) {
                        o.insert("steps".into(), (steps + rung.before).into());
                    }
                    metrics.push(serde_json::Value::Object(o).to_string());
                }
                None => metrics.push(line.clone()),
            },
            _ => return Err(invalid(format!("metrics[{i}]"), "must be a JSON object")),
        }
    }
    let vehicle: flyby_codesign::VehicleSummary = row
        .vehicle_json
        .as_deref()
        .and_then(|t| serde_json::from_str(t).ok())
        .ok_or_else(|| StudyError::Corrupt {
            study: row.study_id,
            detail: format!("candidate {} has no vehicle summary", row.candidate_id),
        })?;
    let objectives = study
        .objective_values(&r.objectives, &vehicle)
        .map_err(|rule| invalid("objectives", rule))?;
    let summary = serde_json::json!({
        "seeds": r.seeds,
        "policy_seed": r.policy_seed,
        "wall_s": r.wall_s,
    });
    // the vehicle's own objectives are computed, not sampled: standard error 0
    let stderr: Option<BTreeMap<&String, f64>> = (!r.objective_stderr.is_empty()).then(|| {
        objectives
            .keys()
            .map(|k| (k, r.objective_stderr.get(k).copied().unwrap_or(0.0)))
            .collect()
    });
    let outcome = JobOutcome {
        objectives_json: serde_json::to_string(&objectives).map_err(|e| StudyError::Json(e.to_string()))?,
        objective_stderr_json: stderr
            .map(|m| serde_json::to_string(&m).map_err(|e| StudyError::Json(e.to_string())))
            .transpose()?,
        vehicle_json: None,
        margins_json: None,
        metrics_summary_json: Some(summary.to_string()),
        policy: Some(r.policy.clone()),
        metrics,
        completed_by: Some(who.by.to_string()),
        worker_version: Some(who.version.to_string()),
        env_steps: Some(env_steps),
        fidelity: spec.rung.as_ref().map(|r| r.fidelity),
    };
    match store
        .complete_job(job, attempt, who.owner, who.token_sha256, &outcome, now)
        .await?
    {
        Completion::Stored => Ok(Accepted {
            objectives,
            fresh: true,
        }),
        // The same attempt's retry stored it between the read of `row` and now.
        Completion::AlreadyStored => stored(store, row).await,
    }
}

/// The answer to a completion whose result is already stored: the candidate's stored
/// objectives.
async fn stored(store: &Store, row: &JobRow) -> Result<Accepted, StudyError> {
    let cand = store.candidate(row.candidate_id).await?;
    let objectives = crate::orchestrator::stored_objectives(&cand).ok_or_else(|| StudyError::Corrupt {
        study: row.study_id,
        detail: format!(
            "candidate {} has a done job but no readable objectives",
            row.candidate_id
        ),
    })?;
    Ok(Accepted {
        objectives,
        fresh: false,
    })
}
