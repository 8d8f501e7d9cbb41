//! The queue a worker takes jobs from: the store for local runs (`flyby-study`), a server over
//! HTTP for `flyby worker` (`flyby-client`). The lifecycle ([`crate::run`]) asks it for jobs,
//! heartbeats, results, failures and rotor tables; it never sees SQL or HTTP.

use std::collections::BTreeMap;
use std::future::Future;
use std::time::Duration;

use flyby_codesign::CandidateResult;
use flyby_sim::TableKey;

/// One attempt at one job: what every heartbeat, completion and failure names. The queue's
/// fencing token is `attempt`: a call with an attempt that no longer holds the lease is
/// answered [`QueueError::LeaseLost`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Lease {
    pub job_id: i64,
    pub candidate_id: i64,
    pub attempt: u32,
    /// The queue's id of the worker the job was leased to (a remote worker's registration;
    /// 0 for a local run).
    pub holder: i64,
    /// The claim's secret, which a server wants back with every call of this attempt;
    /// `None` for the local store's claims.
    pub token: Option<LeaseToken>,
}

/// A server's per-claim lease token: 32 random bytes, 64 lowercase hex digits on the wire.
/// Its `Debug` does not print it (leases are logged).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct LeaseToken([u8; 32]);

impl LeaseToken {
    /// The token from its 64 hex digits; `None` if it is not that.
    pub fn from_hex(hex: &str) -> Option<LeaseToken> {
        if hex.len() != 64 || !hex.is_ascii() {
            return None;
        }
        let mut out = [0u8; 32];
        for (i, o) in out.iter_mut().enumerate() {
            *o = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).ok()?;
        }
        Some(LeaseToken(out))
    }

    /// The 64 lowercase hex digits.
    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }
}

impl std::fmt::Debug for LeaseToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LeaseToken(..)")
    }
}

/// A job a claim returned.
#[derive(Clone, Debug)]
pub struct ClaimedJob {
    pub lease: Lease,
    pub study_id: i64,
    pub generation: u32,
    pub max_attempts: u32,
    /// How often the lease must be renewed.
    pub heartbeat_every: Duration,
    /// The candidate's training job as JSON (`flyby_codesign::CandidateSpec`), read by the
    /// lifecycle: an unreadable one fails the job for good.
    pub spec_json: String,
    /// The candidate's genome as JSON, when the queue has it (for progress lines).
    pub genome_json: Option<String>,
}

/// What a queue answers when a call does not succeed. The lifecycle's rules follow from the
/// kind: it never needs to look at a transport or a database error itself.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum QueueError {
    /// The job's lease moved on (expired and claimed again, the study was cancelled, the job
    /// is gone): the work on it is abandoned, nothing is stored.
    #[error("lease lost: {0}")]
    LeaseLost(String),
    /// Worth retrying after a backoff (unreachable, busy, unavailable).
    #[error("{0}")]
    Transient(String),
    /// Refused for good for this request (a result that breaks a rule): the job is failed.
    #[error("{0}")]
    Refused(String),
    /// The worker cannot go on (wrong credentials, a broken database): it stops.
    #[error("{0}")]
    Fatal(String),
}

/// Why a job is reported as failed. Whose fault it is decides whether the job goes back to the
/// queue ([`FailKind::retry`]) and whether the attempt counts against the job's attempt limit
/// ([`FailKind::charged`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FailKind {
    /// The candidate's: it would fail anywhere (training is deterministic), or its result was
    /// refused. Counted; the candidate fails for good.
    Candidate,
    /// The worker's (a panic): another attempt may succeed. Counted; back to the queue while
    /// attempts remain.
    Worker,
    /// The device failed (a lost GPU): not counted, back to the queue.
    Device,
    /// Handed back unfinished at a stop: not counted, back to the queue.
    HandBack,
}

impl FailKind {
    /// Whether the job should go back to the queue (every kind but the candidate's).
    pub fn retry(self) -> bool {
        self != FailKind::Candidate
    }

    /// Whether the attempt counts against the job's attempt limit (the candidate's fault and
    /// the worker's; a hand-back or a device fault is nobody's).
    pub fn charged(self) -> bool {
        matches!(self, FailKind::Candidate | FailKind::Worker)
    }
}

/// The queue's answer to an accepted result: the study's objectives of the candidate.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Completed {
    pub objectives: BTreeMap<String, f64>,
}

/// Where jobs come from and results go. Implemented over the store (local runs) and over HTTP
/// (remote workers); the lifecycle is [`crate::run`].
pub trait JobQueue: Send + Sync + 'static {
    /// A result in the form this queue sends, prepared once and sent as often as delivery
    /// needs.
    type Prepared: Send + Sync + 'static;

    /// Claims up to `max` jobs (at least one unless it returns none). A queue may wait for a
    /// first job to arrive (a long poll) but returns early, empty, once the worker stops.
    fn claim(&self, max: usize) -> impl Future<Output = Result<Vec<ClaimedJob>, QueueError>> + Send;

    /// Renews `lease`; `steps` is the training progress of the current seed.
    fn heartbeat(
        &self,
        lease: &Lease,
        steps: Option<u64>,
    ) -> impl Future<Output = Result<(), QueueError>> + Send;

    /// Turns a trained result into what [`JobQueue::complete`] sends; an `Err` names why it
    /// cannot be sent (the job is then failed for good).
    fn prepare(&self, lease: &Lease, result: CandidateResult) -> Result<Self::Prepared, String>;

    /// Delivers a prepared result for `lease`. Sent again after a transient error, so a queue
    /// answers a result it already stored for the same attempt as accepted.
    fn complete(
        &self,
        lease: &Lease,
        result: &Self::Prepared,
    ) -> impl Future<Output = Result<Completed, QueueError>> + Send;

    /// Reports that `lease`'s job failed, and whose fault it is (`kind`). Returns whether the
    /// job went back to the queue.
    fn fail(
        &self,
        lease: &Lease,
        reason: &str,
        kind: FailKind,
    ) -> impl Future<Output = Result<bool, QueueError>> + Send;

    /// The policy file `lease`'s job starts from (the job's `inherit` names candidate
    /// `candidate` and the file's SHA-256, which the lifecycle checks).
    fn starting_policy(
        &self,
        lease: &Lease,
        candidate: i64,
    ) -> impl Future<Output = Result<Vec<u8>, QueueError>> + Send;

    /// The queue's copy of a rotor table (the bytes `flyby_sim::TableCache` writes), if any.
    fn rotor_table(&self, key: &TableKey)
    -> impl Future<Output = Result<Option<Vec<u8>>, QueueError>> + Send;

    /// Offers a rotor table built here, so that no other worker builds it again.
    fn put_rotor_table(
        &self,
        key: &TableKey,
        bytes: Vec<u8>,
    ) -> impl Future<Output = Result<(), QueueError>> + Send;
}
