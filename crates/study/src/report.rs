//! What `flyby study list|show` and `flyby pareto export` print (and the server will serve):
//! plain serialisable reports built from the store.

use std::collections::BTreeMap;

use flyby_store::{CandidateRow, Store, StudyStatus};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::error::StudyError;
use crate::orchestrator::{feasible_points, load_study, stored_margins, stored_objectives, stored_vehicle};

/// One line of `flyby study list --json`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct StudyLine {
    pub id: i64,
    pub name: String,
    #[schema(value_type = String)]
    pub status: StudyStatus,
}

/// `flyby study list --json`: `{"studies": [{"id", "name", "status"}]}`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct StudyList {
    pub studies: Vec<StudyLine>,
}

pub async fn list(store: &Store) -> Result<StudyList, StudyError> {
    Ok(StudyList {
        studies: store
            .list_studies()
            .await?
            .into_iter()
            .map(|s| StudyLine {
                id: s.id,
                name: s.name,
                status: s.status,
            })
            .collect(),
    })
}

/// An objective as exported.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct ObjectiveInfo {
    pub name: String,
    pub direction: String,
}

/// One generation in `flyby study show`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct GenerationInfo {
    pub generation: u32,
    pub status: String,
    pub candidates: u32,
    pub hypervolume: Option<f64>,
}

/// `flyby study show --json`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct StudyShow {
    pub id: i64,
    pub name: String,
    /// running, completed, failed, cancelled.
    #[schema(value_type = String)]
    pub status: StudyStatus,
    pub failure_reason: Option<String>,
    pub generations_completed: u32,
    pub candidates_evaluated: u64,
    pub population: u32,
    pub generations: u32,
    pub seed: u64,
    pub task: String,
    pub objectives: Vec<ObjectiveInfo>,
    /// Candidates by status.
    pub candidates: BTreeMap<String, usize>,
    pub generation_log: Vec<GenerationInfo>,
    /// Best value of each objective over the feasible results so far.
    pub best: BTreeMap<String, f64>,
    pub created_at: i64,
    pub updated_at: i64,
}

pub async fn show(store: &Store, id: i64) -> Result<StudyShow, StudyError> {
    let (row, study) = load_study(store, id).await?;
    let cands = store.candidates(id, None).await?;
    let mut by_status = BTreeMap::new();
    for c in &cands {
        *by_status.entry(c.status.to_string()).or_insert(0) += 1;
    }
    let generation_log = generation_infos(store.generations(id).await?);
    Ok(StudyShow {
        id,
        name: row.name,
        status: row.status,
        failure_reason: row.failure_reason,
        generations_completed: row.generations_completed,
        candidates_evaluated: row.candidates_evaluated,
        population: row.population,
        generations: row.generations,
        seed: row.seed,
        task: study.file.training.task.clone(),
        objectives: objectives_of(&study),
        candidates: by_status,
        generation_log,
        best: crate::orchestrator::best_values(&study, &cands),
        created_at: row.created_at,
        updated_at: row.updated_at,
    })
}

/// `GET /v1/studies/{id}/generations`: `{"generations": [...]}`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct GenerationList {
    pub generations: Vec<GenerationInfo>,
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
    store.study(id).await?;
    Ok(GenerationList {
        generations: generation_infos(store.generations(id).await?),
    })
}

/// One candidate as listed: what was bred, what it became, and where its job stands.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct CandidateInfo {
    pub id: i64,
    pub generation: u32,
    pub evo_id: u64,
    /// queued, running, evaluated, infeasible, failed, cancelled.
    pub status: String,
    #[schema(value_type = Object)]
    pub genome: serde_json::Value,
    #[schema(value_type = Object)]
    pub vehicle: serde_json::Value,
    pub objectives: Option<BTreeMap<String, f64>>,
    #[schema(value_type = Object)]
    pub margins: serde_json::Value,
    pub rank: Option<u32>,
    pub crowding: Option<f64>,
    pub failure_reason: Option<String>,
    pub policy_id: Option<i64>,
    /// The candidate's training job; null for an infeasible candidate (not trained).
    pub job_id: Option<i64>,
    /// queued, leased, done, failed, cancelled; null for an infeasible candidate.
    pub job_state: Option<String>,
    pub attempt: Option<u32>,
    pub max_attempts: Option<u32>,
    pub lease_owner: Option<String>,
    pub lease_expires_at: Option<i64>,
    /// The last error a worker reported (kept when the job was retried).
    pub last_error: Option<String>,
}

/// `GET /v1/studies/{id}/candidates`: `{"candidates": [...]}`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct CandidateList {
    pub candidates: Vec<CandidateInfo>,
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
    store.study(id).await?;
    let rows = store.candidates(id, generation).await?;
    Ok(CandidateList {
        candidates: rows
            .into_iter()
            .map(|c| CandidateInfo {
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
                margins: json_or_null(&c.margins_json),
                rank: c.rank,
                crowding: c.crowding,
                failure_reason: c.failure_reason,
                policy_id: c.policy_id,
                job_id: c.job_id,
                job_state: c.job_state.map(|s| s.to_string()),
                attempt: c.attempt,
                max_attempts: c.max_attempts,
                lease_owner: c.lease_owner,
                lease_expires_at: c.lease_expires_at,
                last_error: c.last_error,
            })
            .collect(),
    })
}

fn objectives_of(study: &flyby_codesign::Study) -> Vec<ObjectiveInfo> {
    study
        .objectives
        .iter()
        .map(|(k, d)| ObjectiveInfo {
            name: k.name().to_string(),
            direction: d.name().to_string(),
        })
        .collect()
}

/// One member of the exported front.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct FrontMember {
    pub candidate: i64,
    pub generation: u32,
    #[schema(value_type = Object)]
    pub genome: serde_json::Value,
    #[schema(value_type = Object)]
    pub vehicle: serde_json::Value,
    pub objectives: BTreeMap<String, f64>,
    #[schema(value_type = Object)]
    pub margins: serde_json::Value,
    /// NSGA-II rank in the population when last ranked (0 = first front); null once it left
    /// the population.
    pub rank: Option<u32>,
    pub policy_id: Option<i64>,
}

/// `flyby pareto export --format json`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct ParetoExport {
    pub study: i64,
    pub name: String,
    #[schema(value_type = String)]
    pub status: StudyStatus,
    pub objectives: Vec<ObjectiveInfo>,
    pub front: Vec<FrontMember>,
}

/// The non-dominated set of every feasible evaluated candidate of the study (the archive's
/// front, not only the last population's), sorted by the first objective then candidate id.
pub async fn pareto(store: &Store, id: i64) -> Result<ParetoExport, StudyError> {
    let (row, study) = load_study(store, id).await?;
    let cands = store.candidates(id, None).await?;
    let points = feasible_points(&study, &cands);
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
                margins: stored_margins(c)
                    .map(|m| serde_json::to_value(m).unwrap_or_default())
                    .unwrap_or_default(),
                rank: c.rank,
                policy_id: c.policy_id,
            }
        })
        .collect();
    let first = study.objectives[0].0.name();
    front.sort_by(|a, b| {
        a.objectives[first]
            .total_cmp(&b.objectives[first])
            .then(a.candidate.cmp(&b.candidate))
    });
    Ok(ParetoExport {
        study: id,
        name: row.name,
        status: row.status,
        objectives: objectives_of(&study),
        front,
    })
}

fn flatten(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, String)>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                flatten(&format!("{prefix}{k}"), x, out);
            }
        }
        serde_json::Value::Null => out.push((prefix.to_string(), String::new())),
        serde_json::Value::String(s) => out.push((prefix.to_string(), csv_field(s))),
        other => out.push((prefix.to_string(), other.to_string())),
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

impl ParetoExport {
    /// The front as CSV: one row per member; columns `candidate`, `generation`, `genome.*`,
    /// `vehicle.*`, `objective.*`, `margin.*`, `rank`, `policy_id`.
    pub fn to_csv(&self) -> String {
        let rows: Vec<Vec<(String, String)>> = self
            .front
            .iter()
            .map(|m| {
                let mut cols = vec![
                    ("candidate".to_string(), m.candidate.to_string()),
                    ("generation".to_string(), m.generation.to_string()),
                ];
                flatten("genome.", &m.genome, &mut cols);
                flatten("vehicle.", &m.vehicle, &mut cols);
                for o in &self.objectives {
                    let v = m.objectives.get(&o.name).map_or(String::new(), |v| v.to_string());
                    cols.push((format!("objective.{}", o.name), v));
                }
                flatten("margin.", &m.margins, &mut cols);
                cols.push(("rank".into(), m.rank.map_or(String::new(), |r| r.to_string())));
                cols.push((
                    "policy_id".into(),
                    m.policy_id.map_or(String::new(), |r| r.to_string()),
                ));
                cols
            })
            .collect();
        let header: Vec<String> = match rows.first() {
            Some(r) => r.iter().map(|(k, _)| k.clone()).collect(),
            None => {
                let mut h = vec!["candidate".to_string(), "generation".to_string()];
                h.extend(self.objectives.iter().map(|o| format!("objective.{}", o.name)));
                h
            }
        };
        let mut out = header.join(",");
        out.push('\n');
        for r in rows {
            out.push_str(&r.into_iter().map(|(_, v)| v).collect::<Vec<_>>().join(","));
            out.push('\n');
        }
        out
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
