//! The reports the server sends and the CLI prints: study lists, a study's status, its
//! generations and candidates, and the exported Pareto front. `flyby-study` builds them from
//! the store; the client reads them.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// A study's status.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum StudyStatus {
    Running,
    Completed,
    Failed,
    Cancelled,
}

impl StudyStatus {
    /// The word on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            StudyStatus::Running => "running",
            StudyStatus::Completed => "completed",
            StudyStatus::Failed => "failed",
            StudyStatus::Cancelled => "cancelled",
        }
    }

    /// Whether the study has ended (anything but running).
    pub fn is_terminal(self) -> bool {
        self != StudyStatus::Running
    }
}

impl std::fmt::Display for StudyStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One line of `flyby study list --json`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct StudyLine {
    pub id: i64,
    pub name: String,
    /// Who submitted it (a user token's name; `local` for the CLI); null before schema 5.
    #[serde(default)]
    pub owner: Option<String>,
    pub status: StudyStatus,
}

/// `flyby study list --json`: `{"studies": [{"id", "name", "status"}]}`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct StudyList {
    pub studies: Vec<StudyLine>,
    /// More studies follow: ask again with `cursor` set to this (absent on the last page).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_cursor: Option<String>,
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
    /// Who submitted it (a user token's name; `local` for the CLI); null before schema 5.
    #[serde(default)]
    pub owner: Option<String>,
    /// running, completed, failed, cancelled.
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
    /// Why candidates failed or are infeasible: each distinct reason with how many candidates
    /// gave it, the most common first (at most 10).
    #[serde(default)]
    pub failure_reasons: Vec<FailureCount>,
    /// Stored results by who delivered them (a worker's registered name, or `local`).
    #[serde(default)]
    pub completed_by: BTreeMap<String, usize>,
    /// Environment steps the study's training used so far, over every stored result.
    #[serde(default)]
    pub env_steps_total: u64,
    /// The study's warm-start rule (`[training] inherit`: none, parent, nearest).
    #[serde(default)]
    pub inherit: String,
    /// Candidates whose training starts from a relative's policy.
    #[serde(default)]
    pub inherited: usize,
    /// The study's race within each generation (`[training] racing`): the budget shares of
    /// its rungs, the last (1) the full budget, and the share kept at each; null: no race.
    #[serde(default)]
    pub racing: Option<RacingInfo>,
    pub generation_log: Vec<GenerationInfo>,
    /// Best value of each objective over the feasible results so far.
    pub best: BTreeMap<String, f64>,
    pub created_at: i64,
    pub updated_at: i64,
}

/// `[training] racing` as reports give it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RacingInfo {
    /// Budget shares of the rungs, strictly increasing, the last 1.
    pub rungs: Vec<f64>,
    pub keep: f64,
}

/// One reason candidates failed, and how many gave it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct FailureCount {
    pub reason: String,
    pub candidates: usize,
}

/// `GET /v1/studies/{id}/generations`: `{"generations": [...]}`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct GenerationList {
    pub generations: Vec<GenerationInfo>,
    /// More generations follow: ask again with `cursor` set to this (absent on the last page).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_cursor: Option<String>,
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
    /// Each objective's standard error over the evaluation episodes (0 for the vehicle's own);
    /// null when not stored (evaluated before schema 3, or not yet evaluated).
    #[serde(default)]
    pub objective_stderr: Option<BTreeMap<String, f64>>,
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
    /// Claims of the candidate's job so far (the fencing token of the latest).
    pub attempt: Option<u32>,
    pub max_attempts: Option<u32>,
    /// Ended attempts that count against `max_attempts` (a hand-back at a stop, a device
    /// fault or a lease that expired after a server restart does not); null for an
    /// infeasible candidate, or from a server older than schema 4.
    #[serde(default)]
    pub charged_attempts: Option<u32>,
    pub lease_owner: Option<String>,
    pub lease_expires_at: Option<i64>,
    /// The last error a worker reported (kept when the job was retried).
    pub last_error: Option<String>,
    /// Who delivered the stored result: a worker's registered name (`local` for the CLI's
    /// own runner); null before schema 5 or before a result.
    #[serde(default)]
    pub completed_by: Option<String>,
    /// That worker's version.
    #[serde(default)]
    pub worker_version: Option<String>,
    /// The relative whose trained policy this candidate's training starts from (chosen when
    /// its generation was bred); null: trained from scratch.
    #[serde(default)]
    pub inherited_from: Option<InheritedFrom>,
    /// Environment steps its training used, over all its training seeds and rungs; null
    /// before a result.
    #[serde(default)]
    pub env_steps: Option<u64>,
    /// Share of its training budget the stored result was measured at: 1 for a whole
    /// budget, less for a candidate raced out at an earlier rung (`[training] racing`); null
    /// before a result.
    #[serde(default)]
    pub fidelity: Option<f64>,
    /// The race rung of the stored result (0 = first), or, while queued or training, of the
    /// job; null when the study does not race.
    #[serde(default)]
    pub rung: Option<u32>,
    /// The trained controller's success rate on the held-out episodes (mean over its training
    /// seeds); null when not trained.
    #[serde(default)]
    pub success_rate: Option<f64>,
    /// Evaluated, within every vehicle margin, and flying the mission (`success_rate` at least
    /// the study's `[evaluation] success_min`): what fronts and hypervolumes are made of.
    #[serde(default)]
    pub feasible: bool,
}

/// A candidate's warm start: the candidate whose policy it starts from, and that policy file's
/// SHA-256.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct InheritedFrom {
    pub candidate: i64,
    pub policy_sha256: String,
}

/// `GET /v1/studies/{id}/candidates`: `{"candidates": [...]}`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct CandidateList {
    pub candidates: Vec<CandidateInfo>,
    /// More candidates follow: ask again with `cursor` set to this (absent on the last page).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_cursor: Option<String>,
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
    /// Each objective's standard error over the evaluation episodes (0 for the vehicle's
    /// own); empty when not stored.
    #[serde(default)]
    pub objective_stderr: BTreeMap<String, f64>,
    #[schema(value_type = Object)]
    pub margins: serde_json::Value,
    /// NSGA-II rank in the population when last ranked (0 = first front); null once it left
    /// the population.
    pub rank: Option<u32>,
    pub policy_id: Option<i64>,
    /// Share of its training budget the member's objectives were measured at, in a study
    /// that races (`[training] racing`: less than 1 for a member raced out at an earlier
    /// rung); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fidelity: Option<f64>,
}

/// `flyby pareto export --format json`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct ParetoExport {
    pub study: i64,
    pub name: String,
    pub status: StudyStatus,
    pub objectives: Vec<ObjectiveInfo>,
    pub front: Vec<FrontMember>,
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
    /// The front as `flyby pareto export --format json` writes it (pretty, a final newline):
    /// the one home of those bytes, which the server's `/v1` route and the dashboard's export
    /// link serve too.
    pub fn to_json_text(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"));
        s.push('\n');
        s
    }

    /// The front as CSV: one row per member; columns `candidate`, `generation`, `genome.*`,
    /// `vehicle.*`, `objective.*`, `objective_stderr.*` (empty where not stored), `margin.*`,
    /// `rank`, `policy_id`.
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
                for o in &self.objectives {
                    let v = m
                        .objective_stderr
                        .get(&o.name)
                        .map_or(String::new(), |v| v.to_string());
                    cols.push((format!("objective_stderr.{}", o.name), v));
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
                h.extend(
                    self.objectives
                        .iter()
                        .map(|o| format!("objective_stderr.{}", o.name)),
                );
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
