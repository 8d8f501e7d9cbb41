//! What `flyby study list|show` and `flyby pareto export` print and the server serves: the
//! `flyby-api` report types, built from the store.

use std::collections::BTreeMap;

use flyby_api::{
    CandidateInfo, CandidateList, FailureCount, FrontMember, GenerationInfo, GenerationList, ObjectiveInfo,
    ParetoExport, StudyLine, StudyList, StudyShow, StudyStatus,
};
use flyby_store::{CandidateRow, Store};

use crate::error::StudyError;
use crate::orchestrator::{
    feasible_points, is_feasible, load_study, stored_margins, stored_objective_stderr, stored_objectives,
    stored_success_rate, stored_vehicle,
};

/// A stored study status as the wire says it.
pub fn status(s: flyby_store::StudyStatus) -> StudyStatus {
    use flyby_store::StudyStatus as S;
    match s {
        S::Running => StudyStatus::Running,
        S::Completed => StudyStatus::Completed,
        S::Failed => StudyStatus::Failed,
        S::Cancelled => StudyStatus::Cancelled,
    }
}

/// Every study, as `flyby study list` shows them.
pub async fn list(store: &Store) -> Result<StudyList, StudyError> {
    list_page(store, None, None, u32::MAX).await
}

/// At most `limit` studies after id `after` (of `owner` only, when given), with the cursor of
/// the next page if more follow.
pub async fn list_page(
    store: &Store,
    owner: Option<&str>,
    after: Option<i64>,
    limit: u32,
) -> Result<StudyList, StudyError> {
    // One more than asked: whether another page follows, without a count.
    let mut rows = store
        .list_studies_page(owner, after, limit.saturating_add(1))
        .await?;
    let more = rows.len() > limit as usize;
    rows.truncate(limit as usize);
    Ok(StudyList {
        next_cursor: more
            .then(|| rows.last().map(|s| flyby_api::Page::cursor_after(s.id)))
            .flatten(),
        studies: rows
            .into_iter()
            .map(|s| StudyLine {
                id: s.id,
                name: s.name,
                owner: s.owner,
                status: status(s.status),
            })
            .collect(),
    })
}

/// Distinct candidate failure reasons `flyby study show` reports, most common first.
pub const MAX_FAILURE_REASONS: usize = 10;

/// One study as `flyby study show` shows it.
pub async fn show(store: &Store, id: i64) -> Result<StudyShow, StudyError> {
    let (row, study) = load_study(store, id).await?;
    // Counted in SQL; only the evaluated candidates are read (for the best values).
    let summary = store.candidate_summary(id, MAX_FAILURE_REASONS as u32).await?;
    let cands = store.evaluated_candidates(id).await?;
    let generations = store.generations(id).await?;
    Ok(show_of(row, &study, summary, generations, &cands))
}

/// `show` from what it reads: the study, its counts, generations and evaluated candidates.
fn show_of(
    row: flyby_store::StudyRow,
    study: &flyby_codesign::Study,
    summary: flyby_store::CandidateSummary,
    generations: Vec<flyby_store::GenerationRow>,
    cands: &[CandidateRow],
) -> StudyShow {
    let id = row.id;
    let count = |v: Vec<(String, u64)>| -> BTreeMap<String, usize> {
        v.into_iter().map(|(k, n)| (k, n as usize)).collect()
    };
    let by_status = count(summary.by_status);
    let completed_by = count(summary.completed_by);
    let failure_reasons: Vec<FailureCount> = summary
        .failure_reasons
        .into_iter()
        .map(|(reason, n)| FailureCount {
            reason,
            candidates: n as usize,
        })
        .collect();
    let generation_log = generation_infos(generations);
    StudyShow {
        id,
        name: row.name,
        owner: row.owner,
        status: status(row.status),
        failure_reason: row.failure_reason,
        generations_completed: row.generations_completed,
        candidates_evaluated: row.candidates_evaluated,
        population: row.population,
        generations: row.generations,
        seed: row.seed,
        task: study.file.training.task.clone(),
        objectives: objectives_of(study),
        candidates: by_status,
        failure_reasons,
        completed_by,
        env_steps_total: summary.env_steps_total,
        inherit: study.inheritance().name().to_string(),
        inherited: summary.inherited as usize,
        racing: study.racing().map(|r| flyby_api::RacingInfo {
            rungs: r.rungs.iter().copied().chain([1.0]).collect(),
            keep: r.keep,
        }),
        generation_log,
        best: crate::orchestrator::best_values(study, cands),
        created_at: row.created_at,
        updated_at: row.updated_at,
    }
}

/// What a study's page shows, from one read of its candidates: `show`, `pareto` and every
/// candidate, exactly as those reports give them.
pub struct StudyPage {
    pub show: StudyShow,
    pub pareto: ParetoExport,
    pub candidates: Vec<CandidateInfo>,
}

/// [`StudyPage`] of study `id`.
pub async fn study_page(store: &Store, id: i64) -> Result<StudyPage, StudyError> {
    let (row, study) = load_study(store, id).await?;
    let summary = store.candidate_summary(id, MAX_FAILURE_REASONS as u32).await?;
    let generations = store.generations(id).await?;
    let rows = store.candidates(id, None).await?;
    // `evaluated_candidates` is this filter in SQL (both in id order)
    let evaluated: Vec<CandidateRow> = rows
        .iter()
        .filter(|c| c.status == flyby_store::CandidateStatus::Evaluated)
        .cloned()
        .collect();
    Ok(StudyPage {
        pareto: pareto_of(row.clone(), &study, &evaluated),
        show: show_of(row, &study, summary, generations, &evaluated),
        candidates: infos(&study, rows),
    })
}

fn generation_infos(rows: Vec<flyby_store::GenerationRow>) -> Vec<GenerationInfo> {
    rows.into_iter()
        .map(|g| GenerationInfo {
            generation: g.idx,
            status: g.status.to_string(),
            candidates: g.candidates,
            hypervolume: g.hypervolume,
        })
        .collect()
}

/// The study's generations (`NotFound` for an unknown study).
pub async fn generations(store: &Store, id: i64) -> Result<GenerationList, StudyError> {
    generations_page(store, id, None, u32::MAX).await
}

/// At most `limit` of the study's generations after generation `after`, with the cursor of the
/// next page if more follow (a study has at most `MAX_GENERATIONS`, so the rows read are
/// bounded whatever the page).
pub async fn generations_page(
    store: &Store,
    id: i64,
    after: Option<i64>,
    limit: u32,
) -> Result<GenerationList, StudyError> {
    let mut rows: Vec<_> = store
        .generations(id)
        .await?
        .into_iter()
        .filter(|g| after.is_none_or(|a| i64::from(g.idx) > a))
        .collect();
    let more = rows.len() > limit as usize;
    rows.truncate(limit as usize);
    Ok(GenerationList {
        next_cursor: more
            .then(|| {
                rows.last()
                    .map(|g| flyby_api::Page::cursor_after(i64::from(g.idx)))
            })
            .flatten(),
        generations: generation_infos(rows),
    })
}

fn json_or_null(s: &Option<String>) -> serde_json::Value {
    s.as_deref()
        .and_then(|t| serde_json::from_str(t).ok())
        .unwrap_or(serde_json::Value::Null)
}

/// The study's candidates, of one generation or all (`NotFound` for an unknown study).
pub async fn candidates(
    store: &Store,
    id: i64,
    generation: Option<u32>,
) -> Result<CandidateList, StudyError> {
    let rows = store.candidates(id, generation).await?;
    candidate_list(store, id, rows, None).await
}

/// At most `limit` candidates after id `after` (of `generation`, if given), with the cursor
/// of the next page if more follow.
pub async fn candidates_page(
    store: &Store,
    id: i64,
    generation: Option<u32>,
    after: Option<i64>,
    limit: u32,
) -> Result<CandidateList, StudyError> {
    let mut rows = store
        .candidates_page(id, generation, after, limit.saturating_add(1))
        .await?;
    let more = rows.len() > limit as usize;
    rows.truncate(limit as usize);
    let next = more
        .then(|| rows.last().map(|c| flyby_api::Page::cursor_after(c.id)))
        .flatten();
    candidate_list(store, id, rows, next).await
}

/// One candidate as listed (`NotFound` for an unknown candidate).
pub async fn candidate(store: &Store, candidate: i64) -> Result<CandidateInfo, StudyError> {
    let row = store.candidate(candidate).await?;
    let study = row.study_id;
    let mut list = candidate_list(store, study, vec![row], None).await?;
    list.candidates
        .pop()
        .ok_or(StudyError::NotAvailable(format!("candidate {candidate}")))
}

async fn candidate_list(
    store: &Store,
    id: i64,
    rows: Vec<flyby_store::CandidateRow>,
    next_cursor: Option<String>,
) -> Result<CandidateList, StudyError> {
    let (_, study) = load_study(store, id).await?;
    Ok(CandidateList {
        next_cursor,
        candidates: infos(&study, rows),
    })
}

fn infos(study: &flyby_codesign::Study, rows: Vec<CandidateRow>) -> Vec<CandidateInfo> {
    let racing = study.racing().is_some();
    rows.into_iter()
        .map(|c| CandidateInfo {
            success_rate: stored_success_rate(&c),
            feasible: is_feasible(study, &c),
            id: c.id,
            generation: c.generation,
            evo_id: c.evo_id,
            status: c.status.to_string(),
            genome: serde_json::from_str(&c.genome_json).unwrap_or(serde_json::Value::Null),
            vehicle: json_or_null(&c.vehicle_json),
            objectives: c
                .objectives_json
                .as_deref()
                .and_then(|t| serde_json::from_str(t).ok()),
            objective_stderr: stored_objective_stderr(&c),
            margins: json_or_null(&c.margins_json),
            rank: c.rank,
            crowding: c.crowding,
            failure_reason: c.failure_reason,
            policy_id: c.policy_id,
            job_id: c.job_id,
            job_state: c.job_state.map(|s| s.to_string()),
            attempt: c.attempt,
            max_attempts: c.max_attempts,
            charged_attempts: c.charged_attempts,
            lease_owner: c.lease_owner,
            lease_expires_at: c.lease_expires_at,
            last_error: c.last_error,
            completed_by: c.completed_by,
            worker_version: c.worker_version,
            inherited_from: c.inherited_from.zip(c.inherited_policy_sha256).map(
                |(candidate, policy_sha256)| flyby_api::InheritedFrom {
                    candidate,
                    policy_sha256,
                },
            ),
            env_steps: c.env_steps,
            fidelity: match c.status {
                flyby_store::CandidateStatus::Evaluated => Some(c.fidelity.unwrap_or(1.0)),
                _ => None,
            },
            rung: match c.status {
                _ if !racing => None,
                flyby_store::CandidateStatus::Queued | flyby_store::CandidateStatus::Running => c.job_rung,
                _ => c.rung,
            },
        })
        .collect()
}

/// The study's objectives and their goals, as reports name them.
pub fn objectives_of(study: &flyby_codesign::Study) -> Vec<ObjectiveInfo> {
    study
        .objectives
        .iter()
        .map(|(k, d)| ObjectiveInfo {
            name: k.name().to_string(),
            direction: d.name().to_string(),
        })
        .collect()
}

/// The non-dominated set of every feasible evaluated candidate of the study (the archive's
/// front, not only the last population's), sorted by the first objective then candidate id.
pub async fn pareto(store: &Store, id: i64) -> Result<ParetoExport, StudyError> {
    let (row, study) = load_study(store, id).await?;
    let cands = store.evaluated_candidates(id).await?;
    Ok(pareto_of(row, &study, &cands))
}

/// `pareto` over the study's evaluated candidates `cands`.
fn pareto_of(
    row: flyby_store::StudyRow,
    study: &flyby_codesign::Study,
    cands: &[CandidateRow],
) -> ParetoExport {
    let id = row.id;
    let points = feasible_points(study, cands);
    let vectors: Vec<&Vec<f64>> = points.iter().map(|p| &p.2).collect();
    let keep = flyby_evo::non_dominated(&vectors);
    let by_id: BTreeMap<i64, &CandidateRow> = cands.iter().map(|c| (c.id, c)).collect();
    let mut front: Vec<FrontMember> = keep
        .into_iter()
        .map(|i| {
            let c = by_id[&points[i].0];
            FrontMember {
                candidate: c.id,
                generation: c.generation,
                genome: serde_json::from_str(&c.genome_json).unwrap_or(serde_json::Value::Null),
                vehicle: stored_vehicle(c)
                    .map(|v| serde_json::to_value(v).unwrap_or_default())
                    .unwrap_or_default(),
                objectives: stored_objectives(c).unwrap_or_default(),
                objective_stderr: stored_objective_stderr(c).unwrap_or_default(),
                margins: stored_margins(c)
                    .map(|m| serde_json::to_value(m).unwrap_or_default())
                    .unwrap_or_default(),
                rank: c.rank,
                policy_id: c.policy_id,
                fidelity: study.racing().map(|_| c.fidelity.unwrap_or(1.0)),
            }
        })
        .collect();
    let first = study.objectives[0].0.name();
    front.sort_by(|a, b| {
        a.objectives[first]
            .total_cmp(&b.objectives[first])
            .then(a.candidate.cmp(&b.candidate))
    });
    ParetoExport {
        study: id,
        name: row.name,
        status: status(row.status),
        objectives: objectives_of(study),
        front,
    }
}

/// The stored policy file of a candidate.
pub async fn policy(store: &Store, candidate: i64) -> Result<Vec<u8>, StudyError> {
    let row = store.candidate(candidate).await?;
    if row.policy_id.is_none() {
        return Err(StudyError::NotAvailable(format!(
            "candidate {candidate} has no policy (status {}{})",
            row.status,
            row.failure_reason.map_or(String::new(), |r| format!(": {r}"))
        )));
    }
    let (_, _, bytes) = store.policy_bytes(candidate).await?;
    // Check it loads before handing it out.
    flyby_rl::Policy::from_bytes(&bytes, std::path::Path::new(&format!("candidate {candidate}")))?;
    Ok(bytes)
}

/// Hypervolume by generation (completed generations only).
pub async fn hypervolume_by_generation(store: &Store, id: i64) -> Result<Vec<(u32, f64)>, StudyError> {
    Ok(store
        .generations(id)
        .await?
        .into_iter()
        .filter_map(|g| g.hypervolume.map(|h| (g.idx, h)))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_stored_status_is_the_same_word_on_the_wire() {
        for &s in flyby_store::StudyStatus::ALL {
            let wire = serde_json::to_value(status(s)).unwrap();
            assert_eq!(wire, serde_json::json!(s.as_str()));
            assert_eq!(status(s).is_terminal(), s.is_terminal(), "{s}");
        }
    }
}
