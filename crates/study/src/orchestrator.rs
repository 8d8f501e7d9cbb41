//! The orchestrator: NSGA-II generations as rows and queued jobs in the store. Every state
//! change of a generation is one store transaction (`start_generation`, `finish_generation`),
//! and the optimizer's state is stored with it, so a process killed at any moment resumes with
//! no candidate lost or evaluated twice:
//!
//! - the stored optimizer state is always the state just after the generation's batch was bred
//!   and before any of it was handed out; the batch's candidates are rows keyed by the
//!   optimizer's candidate id (`evo_id`);
//! - finishing a generation re-derives the batch from that state (`ask` is deterministic),
//!   reads each candidate's stored result, tells them all (NSGA-II's `tell` does not depend on
//!   the order), and stores the next state and generation in one transaction;
//! - under `[training] racing`, a generation whose rung is drained and is not the race's last
//!   moves on instead: the rung's candidates are ranked by `Nsga2::race` (a pure function of
//!   the stored state and results) and the kept ones requeued with their next rung in one
//!   transaction (`Store::advance_race`), so a resumed race makes the same choice and
//!   retrains no finished rung. A candidate raced out keeps its rung's result and fidelity;
//!   NSGA-II is told every candidate at the fidelity it reached (`EvalResult::fidelity`: at
//!   equal fidelity Pareto dominance decides, a feasible candidate of higher fidelity ranks
//!   before every feasible one of lower fidelity).

use std::collections::{BTreeMap, HashMap};

use flyby_codesign::{Inheritance, Margins, Relative, Study, VehicleSummary};
use flyby_evo::{EvalResult, Nsga2, Sense};
use flyby_store::{CandidateRow, CandidateStatus, NewCandidate, NewStudy, Store, StudyRow};

use crate::error::StudyError;

/// Attempts a job gets before its candidate fails for good.
pub const MAX_ATTEMPTS: u32 = 3;

/// Unix time in milliseconds.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

fn json<T: serde::Serialize>(v: &T) -> Result<String, StudyError> {
    serde_json::to_string(v).map_err(|e| StudyError::Json(e.to_string()))
}

/// Creates a study from its file text, owned by `owner` (a user token's name, or `local`),
/// and queues its first generation. The file is validated completely before anything is
/// written.
pub async fn create_study(
    store: &Store,
    text: &str,
    origin: &str,
    owner: &str,
    now: i64,
) -> Result<(i64, Study), StudyError> {
    let study = Study::from_toml_str(text, origin)?;
    let opt = study.new_optimizer()?;
    let s = &study.file.search;
    let reference: Option<Vec<f64>> = study.file.objectives.iter().map(|o| o.reference).collect();
    let id = store
        .create_study(&NewStudy {
            name: study.file.name.clone(),
            config_toml: text.to_string(),
            config_json: json(&study.file)?,
            seed: s.seed,
            population: s.population as u32,
            generations: s.generations as u32,
            reference_point: reference,
            optimizer_state_json: json(&opt)?,
            owner: Some(owner.to_string()),
            now,
        })
        .await?;
    start_first_generation(store, id, &study, now).await?;
    Ok((id, study))
}

/// Loads a stored study and its validated file.
pub async fn load_study(store: &Store, id: i64) -> Result<(StudyRow, Study), StudyError> {
    let row = store.study(id).await?;
    let study = Study::from_toml_str(&row.config_toml, &format!("study {id}"))?;
    Ok((row, study))
}

/// The candidates of the optimizer's current batch, mapped and checked; a child to be trained
/// starts from the relative the study's inherit rule picks among `relatives`
/// ([`Study::choose_relative`]).
fn batch_candidates(
    study: &Study,
    opt: &Nsga2,
    relatives: &[Relative],
) -> Result<Vec<NewCandidate>, StudyError> {
    use rayon::prelude::*;
    let mut opt = opt.clone();
    // Preparing a genome solves the rotor and motor operating points (milliseconds each): in
    // parallel, in batch order.
    let batch = opt.ask(usize::MAX);
    let mut prepared: Vec<flyby_codesign::Prepared> = batch.par_iter().map(|c| study.prepare(&c.x)).collect();
    let mut inherited = Vec::with_capacity(batch.len());
    for (c, p) in batch.iter().zip(&mut prepared) {
        let from = match &mut p.job {
            Some(job) => {
                let from = study.choose_relative(&c.x, &c.parents, relatives).map(|r| {
                    study.inherit_into(job, r);
                    (r.candidate, r.policy_sha256.clone())
                });
                // the race is over the candidate's own budget, warm start or not
                study.start_race(job);
                from
            }
            None => None,
        };
        inherited.push(from);
    }
    batch
        .into_iter()
        .zip(prepared)
        .zip(inherited)
        .map(|((c, p), inherited_from)| {
            Ok(NewCandidate {
                inherited_from,
                evo_id: c.id,
                genome_json: json(&p.genome)?,
                vehicle_json: p.vehicle.as_ref().map(json).transpose()?,
                margins_json: p.margins.as_ref().map(json).transpose()?,
                status: if p.job.is_some() {
                    CandidateStatus::Queued
                } else {
                    CandidateStatus::Infeasible
                },
                failure_reason: p.reason.clone(),
                payload_json: match &p.job {
                    Some(j) => json(j)?,
                    None => String::new(),
                },
            })
        })
        .collect()
}

/// Queues generation 0 if the study has no generation yet (a process killed between creating
/// the study and queuing it resumes here).
pub async fn start_first_generation(
    store: &Store,
    id: i64,
    study: &Study,
    now: i64,
) -> Result<(), StudyError> {
    if !store.generations(id).await?.is_empty() {
        return Ok(());
    }
    let row = store.study(id).await?;
    let opt: Nsga2 = serde_json::from_str(&row.optimizer_state_json).map_err(|e| StudyError::Corrupt {
        study: id,
        detail: format!("optimizer state: {e}"),
    })?;
    let candidates = batch_candidates(study, &opt, &[])?;
    match store
        .start_generation(id, 0, &row.optimizer_state_json, &candidates, MAX_ATTEMPTS, now)
        .await
    {
        Ok(_) => Ok(()),
        // Another caller (the server's orchestrator and the request that created the study)
        // queued it first: the same generation, from the same state.
        Err(_) if !store.generations(id).await?.is_empty() => Ok(()),
        Err(e) => Err(e.into()),
    }
}

/// A stored candidate's objectives by name.
pub fn stored_objectives(row: &CandidateRow) -> Option<BTreeMap<String, f64>> {
    row.objectives_json
        .as_deref()
        .and_then(|s| serde_json::from_str(s).ok())
}

/// A stored candidate's objective standard errors (`None` when not stored).
pub(crate) fn stored_objective_stderr(row: &CandidateRow) -> Option<BTreeMap<String, f64>> {
    row.objective_stderr_json
        .as_deref()
        .and_then(|s| serde_json::from_str(s).ok())
}

/// A stored candidate's margins.
pub fn stored_margins(row: &CandidateRow) -> Option<Margins> {
    row.margins_json
        .as_deref()
        .and_then(|s| serde_json::from_str(s).ok())
}

/// A stored candidate's vehicle summary.
pub fn stored_vehicle(row: &CandidateRow) -> Option<VehicleSummary> {
    row.vehicle_json
        .as_deref()
        .and_then(|s| serde_json::from_str(s).ok())
}

/// A stored trained candidate's held-out success rate (the mission constraint's input).
pub fn stored_success_rate(row: &CandidateRow) -> Option<f64> {
    let summary: serde_json::Value = serde_json::from_str(row.metrics_summary_json.as_deref()?).ok()?;
    flyby_codesign::mission_success_rate(&summary)
}

/// What NSGA-II is told about a stored candidate.
fn stored_result(study: &Study, row: &CandidateRow) -> EvalResult {
    let margins = stored_margins(row);
    match row.status {
        CandidateStatus::Evaluated => {
            let objectives = stored_objectives(row);
            match objectives {
                Some(o) => study
                    .eval_result(
                        row.evo_id,
                        Some(&o),
                        stored_success_rate(row),
                        margins.as_ref(),
                        None,
                    )
                    .with_fidelity(row.fidelity.unwrap_or(1.0)),
                None => EvalResult::failed(row.evo_id, "stored objectives unreadable"),
            }
        }
        CandidateStatus::Infeasible => study.eval_result(
            row.evo_id,
            None,
            None,
            margins.as_ref(),
            margins
                .is_none()
                .then_some(row.failure_reason.as_deref().unwrap_or("infeasible")),
        ),
        _ => EvalResult::failed(
            row.evo_id,
            row.failure_reason
                .clone()
                .unwrap_or_else(|| row.status.to_string()),
        ),
    }
}

/// Objective vectors in minimisation form (maximised ones negated), by the study's order.
pub fn minimization_vector(study: &Study, objectives: &BTreeMap<String, f64>) -> Option<Vec<f64>> {
    study
        .objectives
        .iter()
        .map(|(k, d)| {
            objectives.get(k.name()).map(|v| match d.sense() {
                Sense::Minimize => *v,
                Sense::Maximize => -*v,
            })
        })
        .collect()
}

/// Whether a stored candidate counts for fronts, hypervolumes and best values: evaluated, the
/// vehicle within its margins, the controller flying the mission ([`Study::mission_margin`]).
pub fn is_feasible(study: &Study, row: &CandidateRow) -> bool {
    row.status == CandidateStatus::Evaluated
        && stored_margins(row).is_some_and(|m| m.feasible())
        && stored_success_rate(row).is_some_and(|s| study.flies_mission(s))
}

/// Feasible evaluated candidates ([`is_feasible`]) with their minimisation vectors.
pub fn feasible_points(study: &Study, rows: &[CandidateRow]) -> Vec<(i64, u32, Vec<f64>)> {
    rows.iter()
        .filter(|r| is_feasible(study, r))
        .filter_map(|r| {
            let o = stored_objectives(r)?;
            Some((r.id, r.generation, minimization_vector(study, &o)?))
        })
        .collect()
}

/// The hypervolume reference point (minimisation form): each objective's `reference` from the
/// study file where given; otherwise from the earliest generation with feasible results, its
/// worst value plus 10 % of that generation's range (or of the value's magnitude, at least 1e-6,
/// if the range is 0). A pure function of the stored results, so it never changes once set.
pub fn reference_point(study: &Study, rows: &[CandidateRow]) -> Option<Vec<f64>> {
    let points = feasible_points(study, rows);
    let first_gen = points.iter().map(|p| p.1).min();
    let first: Vec<&Vec<f64>> = points
        .iter()
        .filter(|p| Some(p.1) == first_gen)
        .map(|p| &p.2)
        .collect();
    study
        .file
        .objectives
        .iter()
        .enumerate()
        .map(|(j, o)| {
            if let Some(r) = o.reference {
                let sense = study.objectives[j].1.sense();
                return Some(if sense == Sense::Maximize { -r } else { r });
            }
            if first.is_empty() {
                return None;
            }
            let hi = first.iter().map(|p| p[j]).fold(f64::NEG_INFINITY, f64::max);
            let lo = first.iter().map(|p| p[j]).fold(f64::INFINITY, f64::min);
            let range = hi - lo;
            let pad = if range > 0.0 {
                0.1 * range
            } else {
                (0.1 * hi.abs()).max(1e-6)
            };
            Some(hi + pad)
        })
        .collect()
}

/// The candidates a bred child may start from: feasible and flying the mission
/// ([`is_feasible`]), with a stored policy (`digests`: candidate id -> its SHA-256).
pub(crate) fn relatives(study: &Study, rows: &[CandidateRow], digests: &[(i64, String)]) -> Vec<Relative> {
    let digest: HashMap<i64, &String> = digests.iter().map(|(c, d)| (*c, d)).collect();
    rows.iter()
        .filter(|r| is_feasible(study, r))
        .filter_map(|r| {
            let genome: serde_json::Map<String, serde_json::Value> =
                serde_json::from_str(&r.genome_json).ok()?;
            Some(Relative {
                candidate: r.id,
                evo_id: r.evo_id,
                genome: study.genome_vector(&genome)?,
                policy_sha256: digest.get(&r.id)?.to_string(),
            })
        })
        .collect()
}

/// The generation a study is working on (the running one), if any.
pub async fn running_generation(store: &Store, id: i64) -> Result<Option<u32>, StudyError> {
    Ok(store
        .generations(id)
        .await?
        .into_iter()
        .find(|g| g.status == flyby_store::GenerationStatus::Running)
        .map(|g| g.idx))
}

/// Summary of a finished generation.
#[derive(Clone, Debug, serde::Serialize)]
pub struct GenerationDone {
    pub generation: u32,
    pub hypervolume: Option<f64>,
    /// Feasible candidates on the current front.
    pub front_size: usize,
    /// Best value of each objective over the study's feasible results so far.
    pub best: BTreeMap<String, f64>,
    /// Whether this was the study's last generation.
    pub study_completed: bool,
}

/// A race moving on ([`finish_generation`] under `[training] racing`).
#[derive(Clone, Debug, serde::Serialize)]
pub struct RaceStep {
    pub generation: u32,
    /// The rung now being trained (1 or later).
    pub rung: u32,
    /// Rungs in the race.
    pub rungs: u32,
    /// Candidates that train on, of those that finished the rung before.
    pub kept: usize,
    pub of: usize,
}

/// What [`finish_generation`] did.
#[derive(Clone, Debug)]
pub enum Advance {
    /// Some candidate of the generation is still queued or running: nothing.
    Pending,
    /// The generation's race moved on to its next rung (its kept candidates are queued).
    Raced(RaceStep),
    /// The generation was finished and stored (and the next one queued, or the study
    /// completed).
    Finished(GenerationDone),
}

/// Finishes generation `idx` once every candidate of it has a result: tells NSGA-II, stores
/// ranks, crowding, hypervolume and the next state, and queues the next generation (or
/// completes the study), in one transaction. Under `[training] racing` a drained rung that is
/// not the race's last moves the race on instead ([`Advance::Raced`]). [`Advance::Pending`]
/// when some candidate is still queued or running.
pub async fn finish_generation(
    store: &Store,
    id: i64,
    study: &Study,
    idx: u32,
    now: i64,
) -> Result<Advance, StudyError> {
    // The cheap check first: the orchestrator asks after every result.
    if store.unfinished_candidates(id, idx).await? > 0 {
        return Ok(Advance::Pending);
    }
    let row = store.study(id).await?;
    let all = store.candidates(id, None).await?;
    let this: Vec<&CandidateRow> = all.iter().filter(|c| c.generation == idx).collect();
    if this.iter().any(|c| !c.status.is_finished()) {
        return Ok(Advance::Pending);
    }
    let mut opt: Nsga2 =
        serde_json::from_str(&row.optimizer_state_json).map_err(|e| StudyError::Corrupt {
            study: id,
            detail: format!("optimizer state: {e}"),
        })?;
    let by_evo: HashMap<u64, &CandidateRow> = all.iter().map(|c| (c.evo_id, c)).collect();
    let batch = opt.ask(usize::MAX);
    if batch.len() != this.len() {
        return Err(StudyError::Corrupt {
            study: id,
            detail: format!(
                "generation {idx} has {} stored candidates but the optimizer's batch has {}",
                this.len(),
                batch.len()
            ),
        });
    }
    if let Some(step) = race_step(store, id, study, idx, &opt, &this, now).await? {
        return Ok(Advance::Raced(step));
    }
    let mut results = Vec::with_capacity(batch.len());
    for c in &batch {
        let r = by_evo.get(&c.id).ok_or_else(|| StudyError::Corrupt {
            study: id,
            detail: format!("candidate with optimizer id {} is not stored", c.id),
        })?;
        results.push(stored_result(study, r));
    }
    opt.tell(results)?;
    // Ranks and crowding of the surviving population; this generation's candidates that did
    // not survive lose theirs.
    let mut ranks: BTreeMap<i64, (Option<u32>, Option<f64>)> =
        this.iter().map(|c| (c.id, (None, None))).collect();
    for ind in opt.population() {
        if let Some(r) = by_evo.get(&ind.id) {
            ranks.insert(r.id, (Some(ind.rank as u32), Some(ind.crowding)));
        }
    }
    let ranks: Vec<(i64, Option<u32>, Option<f64>)> =
        ranks.into_iter().map(|(k, (a, b))| (k, a, b)).collect();
    // Hypervolume of the current front against the study's reference point.
    let mut with_this = all.clone();
    with_this.retain(|c| c.generation <= idx);
    let reference = reference_point(study, &with_this);
    let front: Vec<Vec<f64>> = opt
        .front()
        .iter()
        .filter_map(|i| {
            let values = i.objectives.as_ref()?;
            Some(
                values
                    .iter()
                    .zip(&study.objectives)
                    .map(|(v, (_, d))| if d.sense() == Sense::Maximize { -v } else { *v })
                    .collect(),
            )
        })
        .collect();
    let hypervolume = match &reference {
        Some(r) if !front.is_empty() => Some(flyby_evo::hypervolume(&front, r)?),
        _ => None,
    };
    let state = json(&opt)?;
    let completed = opt.generation() >= study.file.search.generations;
    let next = if completed {
        None
    } else {
        let relatives = match study.inheritance() {
            Inheritance::None => Vec::new(),
            _ => relatives(study, &with_this, &store.policy_digests(id).await?),
        };
        Some(batch_candidates(study, &opt, &relatives)?)
    };
    store
        .finish_generation(
            id,
            idx,
            hypervolume,
            &ranks,
            &state,
            next.as_ref().map(|n| (&n[..], MAX_ATTEMPTS)),
            now,
        )
        .await?;
    let best = best_values(study, &with_this);
    Ok(Advance::Finished(GenerationDone {
        generation: idx,
        hypervolume,
        front_size: front.len(),
        best,
        study_completed: completed,
    }))
}

/// The race step of a drained generation (`opt` has handed out the batch): `None` when the
/// study does not race, the race is at its last rung, or no candidate finished the rung
/// (then the generation finishes).
async fn race_step(
    store: &Store,
    id: i64,
    study: &Study,
    idx: u32,
    opt: &Nsga2,
    this: &[&CandidateRow],
    now: i64,
) -> Result<Option<RaceStep>, StudyError> {
    let Some(race) = study.racing() else {
        return Ok(None);
    };
    // the rung the generation races at: its jobs' highest (the rule `Store::advance_race` checks)
    let rung = this.iter().filter_map(|c| c.job_rung).max().unwrap_or(0);
    if rung as usize + 1 >= race.len() {
        return Ok(None);
    }
    let pool: Vec<&CandidateRow> = this
        .iter()
        .copied()
        .filter(|c| c.status == CandidateStatus::Evaluated && c.rung == Some(rung))
        .collect();
    if pool.is_empty() {
        return Ok(None);
    }
    let results: Vec<EvalResult> = pool.iter().map(|r| stored_result(study, r)).collect();
    let keep = race.kept(pool.len());
    let kept = opt.race(&results, keep, u64::from(rung))?;
    let by_evo: HashMap<u64, &CandidateRow> = pool.iter().map(|c| (c.evo_id, *c)).collect();
    let digests: HashMap<i64, String> = store.policy_digests(id).await?.into_iter().collect();
    let mut moved = Vec::with_capacity(kept.len());
    for evo in kept {
        let row = by_evo[&evo];
        let corrupt = |detail: String| StudyError::Corrupt { study: id, detail };
        let job_id = row
            .job_id
            .ok_or_else(|| corrupt(format!("raced candidate {} has no job", row.id)))?;
        let job = store.job(job_id).await?;
        let spec: flyby_codesign::CandidateSpec = serde_json::from_str(&job.payload_json)
            .map_err(|e| corrupt(format!("job {job_id} payload: {e}")))?;
        let sha = digests
            .get(&row.id)
            .ok_or_else(|| corrupt(format!("raced candidate {} has no stored policy", row.id)))?;
        let next = study.next_rung(&spec, row.id, sha)?;
        moved.push((row.id, json(&next)?));
    }
    let step = RaceStep {
        generation: idx,
        rung: rung + 1,
        rungs: race.len() as u32,
        kept: moved.len(),
        of: pool.len(),
    };
    if store.advance_race(id, idx, rung + 1, &moved, now).await? {
        tracing::info!(
            study = id,
            generation = idx,
            rung = rung + 1,
            kept = step.kept,
            of = step.of,
            "race: the better candidates train on"
        );
    }
    Ok(Some(step))
}

/// Best value of each objective (in its own sense) over the feasible evaluated candidates.
pub fn best_values(study: &Study, rows: &[CandidateRow]) -> BTreeMap<String, f64> {
    let mut best = BTreeMap::new();
    for (_, _, v) in feasible_points(study, rows) {
        for (j, (k, d)) in study.objectives.iter().enumerate() {
            let raw = if d.sense() == Sense::Maximize { -v[j] } else { v[j] };
            let e = best.entry(k.name().to_string()).or_insert(raw);
            let better = if d.sense() == Sense::Maximize {
                raw > *e
            } else {
                raw < *e
            };
            if better {
                *e = raw;
            }
        }
    }
    best
}
