//! Status enums, inputs and rows.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A status string read from the database or a caller that is not one of
/// the enum's states.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {kind} {value:?}")]
pub struct ParseStatusError {
    pub kind: &'static str,
    pub value: String,
}

macro_rules! status_enum {
    ($(#[$m:meta])* $name:ident, $kind:literal, { $($(#[$vm:meta])* $var:ident => $s:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
        #[serde(rename_all = "lowercase")]
        pub enum $name { $($(#[$vm])* $var),+ }

        impl $name {
            /// Every state, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$var),+];
            /// The string stored in the database.
            pub fn as_str(self) -> &'static str {
                match self { $($name::$var => $s),+ }
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl FromStr for $name {
            type Err = ParseStatusError;
            fn from_str(s: &str) -> Result<Self, Self::Err> {
                match s {
                    $($s => Ok($name::$var),)+
                    _ => Err(ParseStatusError { kind: $kind, value: s.to_string() }),
                }
            }
        }
    };
}

status_enum!(
    /// `studies.status`.
    StudyStatus, "study status", {
        Running => "running",
        Completed => "completed",
        Failed => "failed",
        Cancelled => "cancelled",
    }
);

status_enum!(
    /// `generations.status`.
    GenerationStatus, "generation status", {
        Running => "running",
        Completed => "completed",
    }
);

status_enum!(
    /// `candidates.status`.
    CandidateStatus, "candidate status", {
        /// Waiting for a worker (its job is queued).
        Queued => "queued",
        /// A worker holds its job's lease.
        Running => "running",
        /// Trained and evaluated; objectives stored.
        Evaluated => "evaluated",
        /// Rejected before training (no job); the reason is kept.
        Infeasible => "infeasible",
        /// Its job failed for good; the reason is kept.
        Failed => "failed",
        /// Its study was cancelled (or failed) before it was evaluated.
        Cancelled => "cancelled",
    }
);

status_enum!(
    /// `jobs.state`.
    JobState, "job state", {
        Queued => "queued",
        Leased => "leased",
        Done => "done",
        Failed => "failed",
        Cancelled => "cancelled",
    }
);

impl StudyStatus {
    /// Completed, failed or cancelled: no further change.
    pub fn is_terminal(self) -> bool {
        !matches!(self, StudyStatus::Running)
    }
}

impl CandidateStatus {
    /// Evaluated, infeasible or failed: counted as done for the study's progress.
    pub fn is_finished(self) -> bool {
        matches!(
            self,
            CandidateStatus::Evaluated | CandidateStatus::Infeasible | CandidateStatus::Failed
        )
    }
}

/// A study to create.
#[derive(Debug, Clone, PartialEq)]
pub struct NewStudy {
    pub name: String,
    /// The study file as submitted.
    pub config_toml: String,
    /// The normalised configuration (JSON text).
    pub config_json: String,
    pub seed: u64,
    pub population: u32,
    pub generations: u32,
    pub reference_point: Option<Vec<f64>>,
    /// The optimizer's state before generation 0 (JSON text).
    pub optimizer_state_json: String,
    /// Who submitted it: the user token's name (`local` for the CLI).
    pub owner: Option<String>,
    /// Unix milliseconds.
    pub now: i64,
}

/// One line of [`crate::Store::list_studies`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StudySummary {
    pub id: i64,
    pub name: String,
    /// Who submitted it; `None` before schema 5.
    pub owner: Option<String>,
    pub status: StudyStatus,
    pub population: u32,
    pub generations: u32,
    pub created_at: i64,
    pub updated_at: i64,
}

/// Every column of a study, plus progress counts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StudyRow {
    pub id: i64,
    pub name: String,
    /// Who submitted it; `None` before schema 5.
    pub owner: Option<String>,
    pub config_toml: String,
    pub config_json: String,
    pub seed: u64,
    pub population: u32,
    pub generations: u32,
    pub status: StudyStatus,
    pub failure_reason: Option<String>,
    pub reference_point: Option<Vec<f64>>,
    pub optimizer_state_json: String,
    pub created_at: i64,
    pub updated_at: i64,
    /// Generations whose status is completed.
    pub generations_completed: u32,
    /// Candidates whose status is evaluated, infeasible or failed.
    pub candidates_evaluated: u64,
}

/// A candidate of a generation to insert.
#[derive(Debug, Clone, PartialEq)]
pub struct NewCandidate {
    /// The optimizer's candidate id (unique within the study).
    pub evo_id: u64,
    pub genome_json: String,
    /// The derived vehicle summary, if it could be built.
    pub vehicle_json: Option<String>,
    pub margins_json: Option<String>,
    /// `Queued` (gets a job) or `Infeasible` (no job); anything else is refused.
    pub status: CandidateStatus,
    /// Why it is infeasible.
    pub failure_reason: Option<String>,
    /// What a worker needs to train it (JSON text); ignored for infeasible ones.
    pub payload_json: String,
    /// The candidate whose policy its training starts from, and that policy's SHA-256.
    pub inherited_from: Option<(i64, String)>,
}

/// What was inserted for one [`NewCandidate`], in input order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct CandidateRef {
    pub candidate_id: i64,
    pub evo_id: u64,
    /// The queued job; `None` for infeasible candidates.
    pub job_id: Option<i64>,
}

/// A job handed to a worker by [`crate::Store::claim_job`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ClaimedJob {
    pub job_id: i64,
    pub candidate_id: i64,
    pub study_id: i64,
    pub generation: u32,
    pub evo_id: u64,
    /// The fencing token: pass it to heartbeat / complete / fail.
    pub attempt: u32,
    pub max_attempts: u32,
    pub lease_expires_at: i64,
    pub payload_json: String,
}

/// What [`crate::Store::expire_leases`] / [`crate::Store::release_leases`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct ExpiredReport {
    /// Jobs put back in the queue.
    pub requeued: Vec<i64>,
    /// Jobs whose attempts were exhausted: job and candidate now failed.
    pub failed: Vec<i64>,
}

/// How [`crate::Store::fail_job`] ends a failed attempt: whose fault the failure is decides
/// whether the job goes back to the queue and whether the attempt counts against its
/// `max_attempts`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Requeue {
    /// The candidate's fault (it would fail anywhere): counted, and the job fails for good.
    No,
    /// The worker's fault (a panic): counted; back to the queue while attempts remain.
    Charged,
    /// Not the job's doing (handed back at a stop, the device failed): not counted, always back
    /// to the queue.
    Free,
}

/// What [`crate::Store::complete_job`] did with a result.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Completion {
    /// Stored now: the job is done, its candidate evaluated.
    Stored,
    /// The same attempt's result was stored before (a retried completion); nothing changed.
    AlreadyStored,
}

/// Whether a completion by an attempt may be stored, as [`JobRow::completion`] sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CompletionCheck {
    /// The attempt is the job's latest and it is not done: leased by it, or requeued after it
    /// and not claimed again.
    Open,
    /// The attempt's result is already stored.
    Stored,
    /// Another attempt (or owner) has the job, or it ended otherwise (failed, cancelled).
    Lost,
}

/// The result of a training job.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JobOutcome {
    pub objectives_json: String,
    /// Each objective's standard error over the evaluation episodes (same keys).
    pub objective_stderr_json: Option<String>,
    pub vehicle_json: Option<String>,
    pub margins_json: Option<String>,
    pub metrics_summary_json: Option<String>,
    /// The policy's safetensors file.
    pub policy: Option<Vec<u8>>,
    /// One JSON text per training update or evaluation, in order.
    pub metrics: Vec<String>,
    /// Who delivered the result: a remote worker's registered name, or `local`.
    pub completed_by: Option<String>,
    /// That worker's version (`flyby --version` of the process that trained it).
    pub worker_version: Option<String>,
    /// Environment steps the training used, over all its seeds.
    pub env_steps: Option<u64>,
    /// A raced job's rung result: its share of the candidate's budget (the job's rung is the
    /// store's); stored in `rung_results` too, and the candidate's steps add up over rungs.
    /// `None`: the whole budget in one job.
    pub fidelity: Option<f64>,
}

/// [`crate::Store::candidate_summary`]: counts, each list sorted as documented there.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CandidateSummary {
    pub by_status: Vec<(String, u64)>,
    pub failure_reasons: Vec<(String, u64)>,
    pub completed_by: Vec<(String, u64)>,
    /// Environment steps of every stored result.
    pub env_steps_total: u64,
    /// Candidates whose training starts from a relative's policy.
    pub inherited: u64,
}

/// A generation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GenerationRow {
    pub study_id: i64,
    pub idx: u32,
    pub status: GenerationStatus,
    pub hypervolume: Option<f64>,
    pub candidates: u32,
    pub started_at: i64,
    pub completed_at: Option<i64>,
}

/// Every column of a candidate, with its job's state (if it has a job).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidateRow {
    pub id: i64,
    pub study_id: i64,
    pub generation: u32,
    pub evo_id: u64,
    pub genome_json: String,
    pub vehicle_json: Option<String>,
    pub objectives_json: Option<String>,
    /// `{name: stderr}` of the objectives (NULL before schema 3).
    pub objective_stderr_json: Option<String>,
    pub margins_json: Option<String>,
    pub metrics_summary_json: Option<String>,
    pub rank: Option<u32>,
    pub crowding: Option<f64>,
    pub status: CandidateStatus,
    pub failure_reason: Option<String>,
    pub policy_id: Option<i64>,
    pub created_at: i64,
    pub updated_at: i64,
    pub job_id: Option<i64>,
    pub job_state: Option<JobState>,
    /// Claims so far (the fencing token of the latest).
    pub attempt: Option<u32>,
    pub max_attempts: Option<u32>,
    /// Ended attempts that count against `max_attempts` (hand-backs, device faults and leases
    /// that expired after a server restart do not).
    pub charged_attempts: Option<u32>,
    pub lease_owner: Option<String>,
    pub lease_expires_at: Option<i64>,
    /// The last error a worker reported (kept when the job was retried).
    pub last_error: Option<String>,
    /// Who delivered the stored result (a worker's registered name, or `local`), and its
    /// version; `None` before schema 5 or before a result.
    pub completed_by: Option<String>,
    pub worker_version: Option<String>,
    /// The candidate whose policy its training started from (`None`: from scratch, or
    /// before schema 6), and that policy's SHA-256.
    pub inherited_from: Option<i64>,
    pub inherited_policy_sha256: Option<String>,
    /// Environment steps its training used, over all its seeds and rungs (`None` before a
    /// result).
    pub env_steps: Option<u64>,
    /// A raced candidate's stored result: its rung and that rung's share of the budget
    /// (`None`: the whole budget in one job, or no result yet; before schema 8).
    pub rung: Option<u32>,
    pub fidelity: Option<f64>,
    /// The rung its job trains (0 unless raced; `None` without a job).
    pub job_rung: Option<u32>,
}

/// One rung's result of a raced candidate ([`crate::Store::rung_results`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RungResultRow {
    pub candidate_id: i64,
    pub rung: u32,
    pub fidelity: f64,
    pub objectives_json: String,
    pub objective_stderr_json: Option<String>,
    pub metrics_summary_json: Option<String>,
    pub env_steps: Option<u64>,
    pub policy_sha256: Option<String>,
    pub completed_by: Option<String>,
    pub created_at: i64,
}

/// Connection settings and schema, as the database reports them.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct StoreInfo {
    pub path: Option<std::path::PathBuf>,
    pub journal_mode: String,
    pub foreign_keys: bool,
    /// 0 OFF, 1 NORMAL, 2 FULL, 3 EXTRA.
    pub synchronous: i64,
    pub busy_timeout_ms: i64,
    pub schema_version: i64,
    pub sqlite_version: String,
}

/// What a worker says of itself when it registers.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize)]
pub struct WorkerInfo {
    /// Unique; the lease owner of the jobs it claims.
    pub name: String,
    pub cores: Option<u32>,
    pub gpu: Option<String>,
    /// `cpu` or `gpu` (CHECKed).
    pub backend: Option<String>,
    pub version: Option<String>,
}

/// A registered worker.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct WorkerRow {
    pub id: i64,
    pub info: WorkerInfo,
    pub registered_at: i64,
    pub last_seen: i64,
}

/// A job row.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct JobRow {
    pub id: i64,
    pub candidate_id: i64,
    pub study_id: i64,
    pub state: JobState,
    /// Claims so far: the fencing token of the latest attempt.
    pub attempt: u32,
    pub max_attempts: u32,
    /// Ended attempts that count against `max_attempts`.
    pub charged: u32,
    pub lease_owner: Option<String>,
    pub lease_expires_at: Option<i64>,
    /// The owner of attempt `attempt`, kept after its lease ended.
    pub last_owner: Option<String>,
    /// SHA-256 (hex) of the lease token of attempt `attempt` (a server's claims only), kept
    /// after its lease ended.
    #[serde(skip)]
    pub lease_token_sha256: Option<String>,
    pub payload_json: String,
    /// The candidate's vehicle summary (`candidates.vehicle_json`).
    pub vehicle_json: Option<String>,
}

impl JobRow {
    /// Whether `attempt` (of `owner` and with the lease token digest `token_sha256`, when
    /// given; `None`, the local runner, matches any owner and token) may complete the job now: [`CompletionCheck::Open`] while it is the latest attempt and
    /// the job is leased by it or requeued after it (not claimed again),
    /// [`CompletionCheck::Stored`] once its result is stored, else [`CompletionCheck::Lost`].
    /// [`crate::Store::complete_job`] checks this again inside its transaction; this is for
    /// refusing early.
    pub fn completion(
        &self,
        attempt: u32,
        owner: Option<&str>,
        token_sha256: Option<&str>,
    ) -> CompletionCheck {
        let by = |holder: &Option<String>| owner.is_none_or(|o| holder.as_deref() == Some(o));
        let token_ok = token_sha256.is_none_or(|t| self.lease_token_sha256.as_deref() == Some(t));
        if self.attempt != attempt || !token_ok {
            return CompletionCheck::Lost;
        }
        match self.state {
            JobState::Leased if by(&self.lease_owner) => CompletionCheck::Open,
            JobState::Queued if by(&self.last_owner) => CompletionCheck::Open,
            JobState::Done if by(&self.last_owner) => CompletionCheck::Stored,
            _ => CompletionCheck::Lost,
        }
    }
}

/// A registered worker with what it did and holds (`Store::workers_overview`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct WorkerOverview {
    pub worker: WorkerRow,
    /// Stored results it delivered.
    pub jobs_done: u64,
    /// Jobs it holds a live lease on now.
    pub leases: Vec<LeaseInfo>,
}

/// A live lease: the job, its candidate and study, and when it expires (unix ms).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct LeaseInfo {
    pub job: i64,
    pub candidate: i64,
    pub study: i64,
    pub expires_at: i64,
}
