//! The worker daemon (`flyby worker`): registers with a server and runs `flyby-worker`'s job
//! lifecycle over [`HttpQueue`], the server's job queue over HTTP.
//!
//! - Registration is retried while the server is unreachable; an `unknown_worker` answer to a
//!   claim registers again (the server forgot us, e.g. its database was replaced).
//! - A claim long-polls for a first job, then takes more at once up to the batch: on a GPU the
//!   batch (default [`flyby_worker::MAX_BATCH`]) trains as one cohort, on the CPU each of
//!   `concurrency` slots takes one job at a time.
//! - Rotor tables: from this process's [`TableCache`], else from the server, else built (before
//!   training) and uploaded so that no other worker builds it again.
//! - Answers map onto the lifecycle's rules in one place, `classify`: no answer, an answer
//!   that cannot be read, any 5xx, 408 and 429 are transient (sent again: a completion is
//!   idempotent, so a result whose first try was stored is answered again, not stored twice);
//!   401 / 403 end the worker; `lease_lost`, `not_found`, `unknown_worker` or any 409 on a
//!   job's call mean the lease moved on; only a result refused as invalid (422
//!   `invalid_value`, 413) fails the candidate; anything else (a 400, an unknown field, a bad
//!   URL) is a worker / server mismatch and ends the worker without failing candidates.
//! - Stop (SIGTERM): no more claims; a running job has `grace` to finish and deliver; past it
//!   training is cancelled and the job handed back.

use std::sync::atomic::{AtomicBool, AtomicI64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use base64::Engine as _;
use flyby_api::{
    Backend, ClaimRequest, CompleteRequest, ErrorCode, FailRequest, HeartbeatRequest, RegisterRequest,
    RegisterResponse, Validate,
};
use flyby_codesign::CandidateResult;
use flyby_sim::{TableCache, TableKey};
use flyby_worker::{
    Backoff, ClaimedJob, Completed, FailKind, JobQueue, Lease, LeaseToken, NoEvents, QueueError, RunError,
    seed_from_name,
};
use serde::Serialize;
use serde_json::value::RawValue;

use crate::client::Client;
use crate::error::{ClientError, TransportKind};
use crate::retry::Retry;

/// Most job slots of one worker.
pub const MAX_CONCURRENCY: usize = flyby_worker::MAX_SLOTS;
/// How long a claim waits for a job (capped by the server's `max_claim_wait_ms`).
pub const CLAIM_WAIT_MS: u64 = 10_000;
/// The training backend asked for (`cpu`, `gpu`, `auto`; the rule is `flyby_gpu::Backend::open`).
pub use flyby_gpu::BackendChoice;

/// How a worker runs.
#[derive(Clone, Debug)]
pub struct WorkerOptions {
    /// The server's URL.
    pub server: String,
    /// The worker role's bearer token.
    pub token: String,
    /// CA certificates (PEM) to trust for an `https://` server, beside the system's roots.
    pub ca_file: Option<std::path::PathBuf>,
    pub backend: BackendChoice,
    /// The GPU adapter by name (`lavapipe` for Mesa's software Vulkan), `hardware` or `any`;
    /// `None`: a hardware GPU.
    pub gpu_adapter: Option<String>,
    /// Job slots (1..=[`MAX_CONCURRENCY`]), each claiming and training on its own.
    pub concurrency: usize,
    /// Jobs one slot claims at once (1..=[`flyby_worker::MAX_BATCH`]); `None`: 1 on the CPU,
    /// [`flyby_worker::MAX_BATCH`] on a GPU (a generation's worth, trained as one cohort).
    pub batch: Option<usize>,
    /// The name to register under (unique per worker process); default `HOSTNAME-PID`.
    pub name: Option<String>,
    /// After a stop request, how long a running job may take to finish and deliver.
    pub grace: Duration,
}

/// What a worker did, returned when it stops.
#[derive(Clone, Debug, Serialize)]
pub struct WorkerReport {
    /// `None` when it was stopped before it could register.
    pub worker_id: Option<i64>,
    pub name: String,
    pub backend: Backend,
    /// Results the server accepted.
    pub completed: u64,
    /// Jobs reported as failed (training error, panic, result refused).
    pub failed: u64,
    /// Jobs abandoned because their lease moved on (results dropped, training cancelled).
    pub lease_lost: u64,
    /// Jobs handed back at shutdown.
    pub handed_back: u64,
    /// Finished results given up on (the server stayed unreachable until the grace ran out).
    pub dropped: u64,
}

/// Why a worker could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// An option out of its range.
    #[error("{0}")]
    Options(String),
    /// The backend asked for cannot be had (no GPU, a missing limit, a driver error), or the
    /// GPU failed while training.
    #[error("--backend: {0}")]
    Backend(String),
    /// A final answer from the server (wrong token, wrong role, ...), or an unusable URL.
    #[error("{what}: {source}")]
    Server {
        what: String,
        #[source]
        source: ClientError,
    },
    /// The server answered a claim or a delivery in a way that ends the worker.
    #[error("{0}")]
    Queue(String),
    /// A trained result that cannot be sent.
    #[error("the result cannot be sent: {0}")]
    Result(String),
}

/// The lease token a call of `lease`'s attempt sends back (empty if the claim had none: the
/// server then refuses the call, naming `lease_token`).
fn token_of(lease: &Lease) -> String {
    lease.token.map(|t| t.to_hex()).unwrap_or_default()
}

/// The request that reports `result` for `lease`'s attempt: objectives, each seed's
/// outcome as a JSON object, the policy seed, wall time, the training curve lines as raw JSON
/// and the policy file in base64 (standard alphabet, padded). Checked against the request's
/// rules before it is returned.
pub fn complete_request(lease: &Lease, result: CandidateResult) -> Result<CompleteRequest, WorkerError> {
    let seeds = result
        .seeds
        .iter()
        .map(serde_json::to_value)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| WorkerError::Result(format!("seed outcome: {e}")))?;
    let policy = result
        .policy
        .to_bytes()
        .map_err(|e| WorkerError::Result(format!("policy: {e}")))?;
    let metrics = result
        .metrics
        .into_iter()
        .enumerate()
        .map(|(i, line)| {
            RawValue::from_string(line).map_err(|e| WorkerError::Result(format!("metrics line {i}: {e}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let req = CompleteRequest {
        worker_id: lease.holder,
        attempt: lease.attempt,
        lease_token: token_of(lease),
        objectives: result.objectives,
        objective_stderr: result.objective_stderr,
        seeds,
        policy_seed: result.policy_seed,
        wall_s: result.wall_s,
        metrics,
        policy: base64::engine::general_purpose::STANDARD.encode(policy),
    };
    req.validate().map_err(|e| WorkerError::Result(e.to_string()))?;
    Ok(req)
}

/// This host's name, as a worker name may hold it.
fn hostname() -> String {
    let raw = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_default();
    let clean: String = raw
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_') {
                c
            } else {
                '-'
            }
        })
        .take(100)
        .collect();
    if clean.is_empty() { "worker".into() } else { clean }
}

/// `HOSTNAME-PID`.
pub fn default_worker_name() -> String {
    format!("{}-{}", hostname(), std::process::id())
}

/// A FlyBy server's job queue over HTTP, for one registered worker.
pub struct HttpQueue {
    client: Client,
    request: RegisterRequest,
    seed: u64,
    worker_id: AtomicI64,
    registration: Mutex<RegisterResponse>,
    register_lock: tokio::sync::Mutex<()>,
    stop: Arc<AtomicBool>,
}

impl HttpQueue {
    /// A queue that registers as `request` with `client`'s server; `stop` ends waits early.
    pub fn new(client: Client, request: RegisterRequest, stop: Arc<AtomicBool>) -> HttpQueue {
        let seed = seed_from_name(&request.name);
        HttpQueue {
            registration: Mutex::new(RegisterResponse {
                worker_id: 0,
                name: request.name.clone(),
                lease_ms: 60_000,
                heartbeat_ms: 20_000,
                max_claim_wait_ms: CLAIM_WAIT_MS,
            }),
            client,
            request,
            seed,
            worker_id: AtomicI64::new(0),
            register_lock: tokio::sync::Mutex::new(()),
            stop,
        }
    }

    /// The id the server gave this worker (0 before it registered).
    pub fn worker_id(&self) -> i64 {
        self.worker_id.load(Ordering::Relaxed)
    }

    /// Registers (again, when `stale` is still the id in use). `Ok(false)`: stopped first.
    pub async fn register(&self, stale: Option<i64>) -> Result<bool, WorkerError> {
        let _g = self.register_lock.lock().await;
        if let Some(s) = stale
            && self.worker_id() != s
        {
            return Ok(true);
        }
        let what = "registering".to_string();
        let mut retry = Retry::new(Backoff::new(self.seed)).stop_on(self.stop.clone());
        let transient = |e: &ClientError| matches!(classify(e, Call::Register), QueueError::Transient(_));
        match retry
            .run_if(&what, transient, || self.client.register(&self.request))
            .await
        {
            Ok(r) => {
                tracing::info!(
                    worker_id = r.worker_id,
                    lease_ms = r.lease_ms,
                    heartbeat_ms = r.heartbeat_ms,
                    "registered with {} as worker {} `{}`",
                    self.client.base_url(),
                    r.worker_id,
                    r.name
                );
                self.worker_id.store(r.worker_id, Ordering::Relaxed);
                *self.registration.lock().unwrap_or_else(|e| e.into_inner()) = r;
                Ok(true)
            }
            Err(_) if self.stop.load(Ordering::Relaxed) => Ok(false),
            Err(source) => Err(WorkerError::Server { what, source }),
        }
    }

    fn max_claim_wait_ms(&self) -> u64 {
        self.registration
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .max_claim_wait_ms
    }

    /// Sleeps `d` unless the worker stops first.
    async fn nap(&self, d: Duration) {
        flyby_worker::sleep_unless(d, Some(&self.stop)).await;
    }
}

/// The worker's calls to the server, as [`classify`] tells their answers apart.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Call {
    Register,
    Claim,
    Heartbeat,
    Complete,
    Fail,
    /// Getting or putting a rotor table.
    Table,
}

impl Call {
    /// What the call sent, for messages.
    fn what(self) -> &'static str {
        match self {
            Call::Register => "the registration",
            Call::Claim => "the claim",
            Call::Heartbeat => "the heartbeat",
            Call::Complete => "the result",
            Call::Fail => "the failure report",
            Call::Table => "the rotor table",
        }
    }
}

/// The one rule for what an error of `call` means to the worker (transient or final is decided
/// here and nowhere else; `ClientError::is_transient` is the CLI's rule, which calls a 500
/// final). In order:
/// - no answer (unless the request could not even be built) or an answer that cannot be
///   read: transient (sending again is safe: heartbeats and failures are fenced, a completion is
///   idempotent);
/// - any 5xx, 408, 429: transient (the server may recover; it logs its own errors). A
///   server that fails every completion with a 500 is retried while the worker runs (at most
///   every `flyby_worker::BACKOFF_CAP`), not given up on: a result is never dropped for it;
/// - 401 / 403: fatal (wrong token or role);
/// - a job's call (heartbeat, result, failure) answered `lease_lost`, `not_found`,
///   `unknown_worker` or any 409: the lease moved on;
/// - a result answered 422 `invalid_value` or 413: refused, the candidate fails (the only
///   answer that says the candidate is bad);
/// - a rotor table: refused (the table is built here instead; it never fails a candidate);
/// - anything else (400, 405, 415, `unknown_field`, a bad URL or token): fatal, a worker and
///   server that do not fit together stop the worker rather than fail candidates.
pub(crate) fn classify(e: &ClientError, call: Call) -> QueueError {
    let msg = e.to_string();
    let job_call = matches!(call, Call::Heartbeat | Call::Complete | Call::Fail);
    match e {
        ClientError::Transport(t) if t.kind != TransportKind::Request => QueueError::Transient(msg),
        ClientError::Decode { .. } => QueueError::Transient(msg),
        ClientError::Api { status, error, .. } => match (*status, error.code) {
            (500..=599 | 408 | 429, _) => QueueError::Transient(msg),
            (401 | 403, _) => QueueError::Fatal(msg),
            (409, _) | (_, ErrorCode::LeaseLost | ErrorCode::NotFound | ErrorCode::UnknownWorker)
                if job_call =>
            {
                QueueError::LeaseLost(msg)
            }
            (413, _) | (422, ErrorCode::InvalidValue) if call == Call::Complete => {
                QueueError::Refused(format!("the server refused {}: {error}", call.what()))
            }
            _ if call == Call::Table => QueueError::Refused(msg),
            _ => QueueError::Fatal(format!("the server refused {}: {msg}", call.what())),
        },
        _ if call == Call::Table => QueueError::Refused(msg),
        _ => QueueError::Fatal(msg),
    }
}

impl JobQueue for HttpQueue {
    type Prepared = CompleteRequest;

    async fn claim(&self, max: usize) -> Result<Vec<ClaimedJob>, QueueError> {
        let worker_id = self.worker_id();
        let wait_ms = CLAIM_WAIT_MS.min(self.max_claim_wait_ms());
        let started = Instant::now();
        let mut jobs = Vec::new();
        while jobs.len() < max {
            // The first claim waits for a job; the rest take what is queued now.
            let req = ClaimRequest {
                worker_id,
                wait_ms: if jobs.is_empty() { wait_ms } else { 0 },
            };
            let job = match self.client.claim(&req).await {
                Ok(Some(job)) => job,
                Ok(None) => break,
                // Jobs claimed already are trained; the error shows again on the next claim.
                Err(_) if !jobs.is_empty() => break,
                Err(e) if e.code() == Some(ErrorCode::UnknownWorker) => {
                    tracing::warn!("the server does not know worker {worker_id}: registering again");
                    return match self.register(Some(worker_id)).await {
                        Ok(_) => Ok(Vec::new()),
                        Err(e) => Err(QueueError::Fatal(e.to_string())),
                    };
                }
                Err(e) => return Err(classify(&e, Call::Claim)),
            };
            jobs.push(ClaimedJob {
                lease: Lease {
                    job_id: job.job_id,
                    candidate_id: job.candidate_id,
                    attempt: job.attempt,
                    holder: worker_id,
                    token: LeaseToken::from_hex(&job.lease_token),
                },
                study_id: job.study_id,
                generation: job.generation,
                max_attempts: job.max_attempts,
                heartbeat_every: Duration::from_millis(job.heartbeat_ms),
                spec_json: job.spec.get().to_string(),
                genome_json: None,
            });
        }
        // A server that answers at once instead of waiting is not polled in a loop.
        if jobs.is_empty() && started.elapsed() < Duration::from_millis(wait_ms / 2) {
            self.nap(Duration::from_secs(1)).await;
        }
        Ok(jobs)
    }

    async fn heartbeat(&self, lease: &Lease, steps: Option<u64>) -> Result<(), QueueError> {
        let req = HeartbeatRequest {
            worker_id: lease.holder,
            attempt: lease.attempt,
            lease_token: token_of(lease),
            steps,
        };
        self.client
            .heartbeat(lease.job_id, &req)
            .await
            .map(|_| ())
            .map_err(|e| classify(&e, Call::Heartbeat))
    }

    fn prepare(&self, lease: &Lease, result: CandidateResult) -> Result<CompleteRequest, String> {
        complete_request(lease, result).map_err(|e| e.to_string())
    }

    async fn complete(&self, lease: &Lease, req: &CompleteRequest) -> Result<Completed, QueueError> {
        self.client
            .complete(lease.job_id, req)
            .await
            .map(|r| Completed {
                objectives: r.objectives,
            })
            .map_err(|e| classify(&e, Call::Complete))
    }

    async fn fail(&self, lease: &Lease, reason: &str, kind: FailKind) -> Result<bool, QueueError> {
        let req = FailRequest {
            worker_id: lease.holder,
            attempt: lease.attempt,
            lease_token: token_of(lease),
            reason: reason.chars().take(flyby_api::MAX_REASON_CHARS).collect(),
            retry: kind.retry(),
            hand_back: kind.retry() && !kind.charged(),
        };
        self.client
            .fail(lease.job_id, &req)
            .await
            .map(|r| r.requeued)
            .map_err(|e| classify(&e, Call::Fail))
    }

    async fn starting_policy(&self, lease: &Lease, _candidate: i64) -> Result<Vec<u8>, QueueError> {
        self.client
            .starting_policy(lease.job_id)
            .await
            .map_err(|e| classify(&e, Call::Table))
    }

    async fn rotor_table(&self, key: &TableKey) -> Result<Option<Vec<u8>>, QueueError> {
        self.client
            .rotor_table(key.as_str())
            .await
            .map_err(|e| classify(&e, Call::Table))
    }

    async fn put_rotor_table(&self, key: &TableKey, bytes: Vec<u8>) -> Result<(), QueueError> {
        let stored = self
            .client
            .put_rotor_table(key.as_str(), &bytes)
            .await
            .map_err(|e| classify(&e, Call::Table))?;
        tracing::info!(
            stored = stored.stored,
            "rotor table uploaded ({} bytes)",
            bytes.len()
        );
        Ok(())
    }
}

/// Runs a worker until `stop` is set (by SIGTERM / SIGINT in `flyby worker`), then finishes or
/// hands back its running jobs within the grace and returns what it did. Errors: options out
/// of range, a backend that cannot be had (`--backend gpu` without a GPU), an unusable server
/// URL or token, final answers from the server (401 / 403), and a GPU that failed while
/// training (its jobs are handed back first; a supervisor restarts the worker).
pub async fn run_worker(opts: WorkerOptions, stop: Arc<AtomicBool>) -> Result<WorkerReport, WorkerError> {
    if !(1..=MAX_CONCURRENCY).contains(&opts.concurrency) {
        return Err(WorkerError::Options(format!(
            "concurrency must lie in 1..={MAX_CONCURRENCY} (got {})",
            opts.concurrency
        )));
    }
    if let Some(b) = opts.batch
        && !(1..=flyby_worker::MAX_BATCH).contains(&b)
    {
        return Err(WorkerError::Options(format!(
            "batch must lie in 1..={} (got {b})",
            flyby_worker::MAX_BATCH
        )));
    }
    let engine = {
        let (choice, adapter) = (opts.backend, opts.gpu_adapter.clone());
        tokio::task::spawn_blocking(move || flyby_gpu::Backend::open(choice, adapter.as_deref()))
            .await
            .map_err(|e| WorkerError::Backend(format!("opening the backend panicked: {e}")))?
            .map_err(|e| WorkerError::Backend(e.to_string()))?
    };
    let backend = match engine {
        flyby_gpu::Backend::Cpu => Backend::Cpu,
        flyby_gpu::Backend::Gpu(_) => Backend::Gpu,
    };
    let batch = opts.batch.unwrap_or(match backend {
        Backend::Cpu => 1,
        Backend::Gpu => flyby_worker::MAX_BATCH,
    });
    let gpu_name = engine.gpu().map(|g| g.info().name.clone());
    let client =
        Client::with_ca_file(&opts.server, Some(&opts.token), opts.ca_file.as_deref()).map_err(|source| {
            WorkerError::Server {
                what: "the server".into(),
                source,
            }
        })?;
    let name = opts.name.clone().unwrap_or_else(default_worker_name);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as u32;
    let request = RegisterRequest {
        name: name.clone(),
        cores,
        gpu: gpu_name,
        backend,
        version: env!("CARGO_PKG_VERSION").to_string(),
    };
    request
        .validate()
        .map_err(|e| WorkerError::Options(format!("worker name `{name}`: {}", e.message)))?;
    tracing::info!(
        backend = backend.as_str(),
        cores,
        slots = opts.concurrency,
        batch,
        "worker `{name}`: backend {engine} on {cores} CPU cores, {} job slot(s) of up to {batch} job(s), server {}",
        opts.concurrency,
        client.base_url()
    );
    let client_url = client.base_url();
    let queue = Arc::new(HttpQueue::new(client, request, stop.clone()));
    let report = |q: &HttpQueue, registered: bool, r: flyby_worker::RunReport| WorkerReport {
        worker_id: registered.then(|| q.worker_id()),
        name: name.clone(),
        backend,
        completed: r.completed,
        failed: r.failed,
        lease_lost: r.lease_lost,
        handed_back: r.handed_back,
        dropped: r.dropped,
    };
    if !queue.register(None).await? {
        tracing::info!("stopped before registering");
        return Ok(report(&queue, false, flyby_worker::RunReport::default()));
    }
    let lifecycle = flyby_worker::Options {
        slots: opts.concurrency,
        batch,
        grace: opts.grace,
        drain: false,
        seed: seed_from_name(&name),
        table_budget: flyby_worker::TABLE_BUDGET,
    };
    let ran = flyby_worker::run(
        queue.clone(),
        engine,
        TableCache::default(),
        lifecycle,
        Arc::new(NoEvents),
        stop,
    )
    .await;
    match ran {
        Ok(r) => {
            let r = report(&queue, true, r);
            tracing::info!(
                completed = r.completed,
                failed = r.failed,
                lease_lost = r.lease_lost,
                handed_back = r.handed_back,
                dropped = r.dropped,
                "worker stopped"
            );
            Ok(r)
        }
        // A supervisor restarts a worker that failed (systemd `Restart=on-failure`).
        Err(RunError::DeviceFault(reason)) => Err(WorkerError::Backend(format!(
            "the GPU failed ({reason}); the worker stopped after handing its jobs back"
        ))),
        Err(RunError::Options(e)) => Err(WorkerError::Options(e)),
        Err(RunError::Queue(e)) => Err(WorkerError::Queue(format!("{client_url}: {e}"))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flyby_api::decode;
    use flyby_rl::{EvalReport, PointMass, Policy, TrainConfig, Trainer};
    use std::collections::BTreeMap;

    fn test_lease() -> Lease {
        Lease {
            job_id: 3,
            candidate_id: 4,
            attempt: 2,
            holder: 7,
            token: LeaseToken::from_hex(&"c0".repeat(32)),
        }
    }

    fn tiny_policy() -> Policy {
        let cfg = TrainConfig {
            num_envs: 8,
            rollout_steps: 16,
            total_steps: 8 * 16 * 2,
            hidden: 16,
            layers: 1,
            ..TrainConfig::default()
        };
        let mut t = Trainer::new(PointMass::new(8, 3), cfg, 3).unwrap();
        t.run(|_| {}).unwrap();
        Policy::from_trainer(&t, "point-mass (test)", "reach-origin")
    }

    fn result() -> CandidateResult {
        let eval = EvalReport {
            success_rate: 0.5,
            mean_return: -12.25,
            mean_length: 100.0,
            mean_success_length: Some(80.5),
            episodes: 4,
            success_rate_stderr: 0.25,
            mean_return_stderr: 1.5,
            flight: None,
        };
        CandidateResult {
            objectives: BTreeMap::from([
                ("success_rate".to_string(), 0.5),
                ("mean_return".to_string(), -12.345678901234567),
            ]),
            objective_stderr: BTreeMap::from([
                ("success_rate".to_string(), 0.25),
                ("mean_return".to_string(), 1.5),
            ]),
            seeds: vec![flyby_codesign::SeedOutcome {
                seed: u64::MAX - 3,
                steps: 256,
                updates: 2,
                wall_s: 0.25,
                stop: flyby_codesign::StopReason::Budget,
                level: 0,
                eval,
            }],
            policy: tiny_policy(),
            policy_seed: u64::MAX - 3,
            metrics: vec![
                r#"{"update":1,"steps":128,"loss":0.1,"seed":18446744073709551612}"#.to_string(),
                r#"{"update":2,"steps":256,"loss":0.05,"seed":18446744073709551612}"#.to_string(),
            ],
            wall_s: 0.5,
        }
    }

    #[test]
    fn a_result_round_trips_through_the_servers_decoder() {
        let r = result();
        let policy_bytes = r.policy.to_bytes().unwrap();
        let req = complete_request(&test_lease(), r).unwrap();
        let bytes = serde_json::to_vec(&req).unwrap();
        let back: CompleteRequest = decode(&bytes).unwrap();
        assert_eq!((back.worker_id, back.attempt), (7, 2));
        assert_eq!(
            back.objectives["mean_return"].to_bits(),
            (-12.345678901234567f64).to_bits()
        );
        assert_eq!(back.objectives.len(), 2);
        assert_eq!(back.policy_seed, u64::MAX - 3);
        assert_eq!(back.seeds.len(), 1);
        assert_eq!(back.seeds[0]["seed"], serde_json::json!(u64::MAX - 3));
        assert_eq!(
            back.seeds[0]["eval"]["mean_success_length"],
            serde_json::json!(80.5)
        );
        assert_eq!(back.metrics.len(), 2);
        assert_eq!(
            back.metrics[1].get(),
            r#"{"update":2,"steps":256,"loss":0.05,"seed":18446744073709551612}"#
        );
        let policy = base64::engine::general_purpose::STANDARD
            .decode(&back.policy)
            .unwrap();
        assert_eq!(policy, policy_bytes);
        Policy::from_bytes(&policy, std::path::Path::new("uploaded")).unwrap();
    }

    #[test]
    fn a_result_that_breaks_the_rules_is_not_sent() {
        let mut r = result();
        r.objectives.insert("success_rate".into(), f64::NAN);
        let e = complete_request(&test_lease(), r).unwrap_err();
        assert!(e.to_string().contains("objectives.success_rate"), "{e}");
        let mut r = result();
        r.metrics.push("not json".into());
        let e = complete_request(&test_lease(), r).unwrap_err();
        assert!(e.to_string().contains("metrics line 2"), "{e}");
    }

    #[test]
    fn default_names_are_valid_worker_names() {
        let name = default_worker_name();
        assert!(name.ends_with(&format!("-{}", std::process::id())), "{name}");
        let req = RegisterRequest {
            name,
            cores: 2,
            gpu: None,
            backend: Backend::Cpu,
            version: "0.1.0".into(),
        };
        req.validate().unwrap();
    }

    fn opts(server: &str) -> WorkerOptions {
        WorkerOptions {
            server: server.into(),
            token: "t".into(),
            ca_file: None,
            backend: BackendChoice::Cpu,
            gpu_adapter: None,
            concurrency: 1,
            batch: None,
            name: Some("test-worker".into()),
            grace: Duration::from_secs(1),
        }
    }

    #[tokio::test]
    async fn a_missing_gpu_and_bad_options_are_refused_before_any_request() {
        let stop = Arc::new(AtomicBool::new(false));
        let o = WorkerOptions {
            backend: BackendChoice::Gpu,
            gpu_adapter: Some("no-such-adapter-xyz".into()),
            ..opts("http://127.0.0.1:9")
        };
        let e = run_worker(o, stop.clone()).await.unwrap_err().to_string();
        assert!(
            e.starts_with("--backend: no GPU adapter") && e.contains("no-such-adapter-xyz"),
            "{e}"
        );
        let o = WorkerOptions {
            concurrency: 0,
            ..opts("http://127.0.0.1:9")
        };
        assert!(
            run_worker(o, stop.clone())
                .await
                .unwrap_err()
                .to_string()
                .contains("1..=256")
        );
        let o = WorkerOptions {
            name: Some("bad name".into()),
            ..opts("http://127.0.0.1:9")
        };
        assert!(
            run_worker(o, stop.clone())
                .await
                .unwrap_err()
                .to_string()
                .contains("worker name")
        );
        let e = run_worker(opts("ftp://h"), stop).await.unwrap_err();
        assert!(e.to_string().contains("ftp://h"), "{e}");
        assert_eq!("auto".parse::<BackendChoice>(), Ok(BackendChoice::Auto));
        assert!("tpu".parse::<BackendChoice>().is_err());
    }

    fn api(status: u16, code: ErrorCode) -> ClientError {
        ClientError::Api {
            status,
            error: flyby_api::ApiError::new(code, "x"),
            url: "http://h/v1/jobs/1/complete".into(),
        }
    }

    fn transport(kind: TransportKind) -> ClientError {
        ClientError::Transport(crate::error::TransportError {
            method: "POST".into(),
            url: "http://h/v1/jobs/1/complete".into(),
            kind,
            message: "x".into(),
        })
    }

    /// What each answer means to each call: the worker's one rule.
    #[test]
    fn classify_decides_transient_and_final_in_one_place() {
        use QueueError as Q;
        let kind = |q: &QueueError| match q {
            Q::LeaseLost(_) => "lease_lost",
            Q::Transient(_) => "transient",
            Q::Refused(_) => "refused",
            Q::Fatal(_) => "fatal",
        };
        let all = [
            Call::Register,
            Call::Claim,
            Call::Heartbeat,
            Call::Complete,
            Call::Fail,
            Call::Table,
        ];
        // A retry may fix these, whatever the call (a 500 on a result is sent again, never
        // turned into a failed candidate).
        let transient = [
            api(500, ErrorCode::Internal),
            api(502, ErrorCode::Unavailable),
            api(503, ErrorCode::Unavailable),
            api(504, ErrorCode::Unavailable),
            api(408, ErrorCode::Timeout),
            api(429, ErrorCode::Internal),
            transport(TransportKind::Connect),
            transport(TransportKind::Timeout),
            transport(TransportKind::Broken),
            ClientError::Decode {
                url: "u".into(),
                message: "not JSON".into(),
            },
        ];
        for e in &transient {
            for call in all {
                assert_eq!(kind(&classify(e, call)), "transient", "{call:?} {e}");
            }
        }
        for call in [Call::Heartbeat, Call::Complete, Call::Fail] {
            for e in [
                api(409, ErrorCode::LeaseLost),
                api(409, ErrorCode::Conflict),
                api(404, ErrorCode::NotFound),
                api(404, ErrorCode::UnknownWorker),
            ] {
                assert_eq!(kind(&classify(&e, call)), "lease_lost", "{call:?} {e}");
            }
        }
        // Only a result refused as invalid fails the candidate.
        let invalid = api(422, ErrorCode::InvalidValue);
        assert_eq!(kind(&classify(&invalid, Call::Complete)), "refused");
        assert!(
            classify(&invalid, Call::Complete)
                .to_string()
                .contains("the result")
        );
        assert_eq!(
            kind(&classify(&api(413, ErrorCode::PayloadTooLarge), Call::Complete)),
            "refused"
        );
        assert_eq!(kind(&classify(&invalid, Call::Fail)), "fatal");
        assert_eq!(kind(&classify(&invalid, Call::Heartbeat)), "fatal");
        assert_eq!(kind(&classify(&invalid, Call::Table)), "refused");
        // A mismatch between worker and server stops the worker; it fails no candidate.
        for e in [
            api(400, ErrorCode::MalformedBody),
            api(422, ErrorCode::UnknownField),
            api(405, ErrorCode::MethodNotAllowed),
            api(415, ErrorCode::UnsupportedMediaType),
            transport(TransportKind::Request),
            ClientError::BadUrl {
                url: "ftp://h".into(),
                rule: "http only".into(),
            },
        ] {
            for call in [
                Call::Register,
                Call::Claim,
                Call::Heartbeat,
                Call::Complete,
                Call::Fail,
            ] {
                assert_eq!(kind(&classify(&e, call)), "fatal", "{call:?} {e}");
            }
            assert_eq!(kind(&classify(&e, Call::Table)), "refused", "{e}");
        }
        for e in [api(401, ErrorCode::Unauthorized), api(403, ErrorCode::Forbidden)] {
            for call in all {
                assert_eq!(kind(&classify(&e, call)), "fatal", "{call:?} {e}");
            }
        }
        // A claim's or a registration's 404 / 409 is not about a lease.
        assert_eq!(
            kind(&classify(&api(409, ErrorCode::Conflict), Call::Claim)),
            "fatal"
        );
        assert_eq!(
            kind(&classify(&api(404, ErrorCode::NotFound), Call::Register)),
            "fatal"
        );
    }

    #[tokio::test]
    async fn a_stop_while_the_server_is_unreachable_ends_registration_cleanly() {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        tokio::spawn(async move {
            tokio::time::sleep(Duration::from_millis(700)).await;
            s.store(true, Ordering::Relaxed);
        });
        let started = Instant::now();
        let r = run_worker(opts(&format!("http://127.0.0.1:{port}")), stop)
            .await
            .unwrap();
        assert!(r.worker_id.is_none() && r.completed == 0);
        assert!(
            started.elapsed() < Duration::from_secs(3),
            "{:?}",
            started.elapsed()
        );
    }
}
