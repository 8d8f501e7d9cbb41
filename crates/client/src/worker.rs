//! The worker daemon (`flyby worker`): registers with a server, claims jobs over HTTP, trains
//! them through `flyby-codesign` on the blocking pool, heartbeats while training and uploads
//! each result until the server accepts or refuses it.
//!
//! - Registration is retried while the server is unreachable; an `unknown_worker` answer to a
//!   claim registers again (the server forgot us, e.g. its database was replaced).
//! - `concurrency` slots each claim with a long poll, train one job, deliver its result.
//! - Rotor tables: from this process's [`TableCache`], else from the server, else built (before
//!   training starts) and uploaded so that no other worker builds it again.
//! - A heartbeat task renews the lease every `heartbeat_ms`; `lease_lost` (409) sets a flag the
//!   training hooks poll, so the job is abandoned. Transient heartbeat errors are retried.
//! - A finished result is retried until accepted, refused (409: another attempt owns the job,
//!   dropped; any other final error: reported as a failure), or the shutdown grace is over.
//! - Training errors are final (`fail` with `retry = false`: training is deterministic, it would
//!   fail anywhere); a panic is the worker's (`retry = true`).
//! - Stop (SIGTERM): no more claims; a running job has `grace` to finish and deliver; past it
//!   training is cancelled and the job handed back (`fail`, `retry = true`, "worker shutting
//!   down").

use std::collections::BTreeMap;
use std::future::Future;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use base64::Engine as _;
use flyby_api::{
    Backend, ClaimRequest, CompleteRequest, ErrorCode, FailRequest, HeartbeatRequest, Job, RegisterRequest,
    RegisterResponse, Validate,
};
use flyby_codesign::{
    CandidateHooks, CandidateResult, CandidateSpec, CodesignError, train_candidate, train_candidates,
};
use flyby_sim::TableCache;
use serde::Serialize;
use serde_json::value::RawValue;

use crate::client::Client;
use crate::error::{ClientError, TransportError, TransportKind};
use crate::retry::{Backoff, Retry, seed_from_name};

/// Most job slots of one worker.
pub const MAX_CONCURRENCY: usize = 256;
/// How long a claim waits for a job (capped by the server's `max_claim_wait_ms`).
pub const CLAIM_WAIT_MS: u64 = 10_000;
/// How long handing a job back at shutdown is retried once the grace is over.
pub const HAND_BACK_BUDGET: Duration = Duration::from_secs(10);
/// How long fetching or uploading a rotor table is retried before building / skipping it.
const TABLE_BUDGET: Duration = Duration::from_secs(30);
/// The training backend asked for (`cpu`, `gpu`, `auto`; the rule is `flyby_gpu::Backend::open`).
pub use flyby_gpu::BackendChoice;

/// How a worker runs.
#[derive(Clone, Debug)]
pub struct WorkerOptions {
    /// The server's URL.
    pub server: String,
    /// The worker role's bearer token.
    pub token: String,
    pub backend: BackendChoice,
    /// The GPU adapter by name (`lavapipe` for Mesa's software Vulkan), `hardware` or `any`;
    /// `None`: a hardware GPU.
    pub gpu_adapter: Option<String>,
    /// Job slots (1..=[`MAX_CONCURRENCY`]); each trains one candidate at a time.
    pub concurrency: usize,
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
    /// The backend asked for cannot be had (no GPU, a missing limit, a driver error).
    #[error("--backend: {0}")]
    Backend(String),
    /// A final answer from the server (wrong token, wrong role, ...), or an unusable URL.
    #[error("{what}: {source}")]
    Server {
        what: String,
        #[source]
        source: ClientError,
    },
    /// A trained result that cannot be sent.
    #[error("the result cannot be sent: {0}")]
    Result(String),
}

/// The request that reports `result` for job attempt `attempt`: objectives, each seed's
/// outcome as a JSON object, the policy seed, wall time, the training curve lines as raw JSON
/// and the policy file in base64 (standard alphabet, padded). Checked against the request's
/// rules before it is returned.
pub fn complete_request(
    worker_id: i64,
    attempt: u32,
    result: CandidateResult,
) -> Result<CompleteRequest, WorkerError> {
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
        worker_id,
        attempt,
        objectives: result.objectives,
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

struct Counts {
    completed: AtomicU64,
    failed: AtomicU64,
    lease_lost: AtomicU64,
    handed_back: AtomicU64,
    dropped: AtomicU64,
}

struct Shared {
    client: Client,
    request: RegisterRequest,
    seed: u64,
    worker_id: AtomicI64,
    registration: Mutex<RegisterResponse>,
    register_lock: tokio::sync::Mutex<()>,
    tables: TableCache,
    engine: flyby_gpu::Backend,
    stop: Arc<AtomicBool>,
    stopped_at: OnceLock<Instant>,
    grace: Duration,
    fatal: AtomicBool,
    fatal_at: OnceLock<Instant>,
    /// Why the GPU failed, when it did (the worker then stops and exits with an error).
    gpu_fault: OnceLock<String>,
    counts: Counts,
}

impl Shared {
    fn worker_id(&self) -> i64 {
        self.worker_id.load(Ordering::Relaxed)
    }

    /// No more claims: a stop was asked for, or a slot met a final error.
    fn halting(&self) -> bool {
        self.stop.load(Ordering::Relaxed) || self.fatal.load(Ordering::Relaxed)
    }

    fn set_fatal(&self) {
        self.fatal_at.get_or_init(Instant::now);
        self.fatal.store(true, Ordering::Relaxed);
    }

    /// When running work must end: the stop's time plus the grace (at once after a fatal
    /// error); `None` while the worker runs normally.
    fn shutdown_deadline(&self) -> Option<Instant> {
        if self.fatal.load(Ordering::Relaxed) {
            return self.fatal_at.get().copied();
        }
        if self.stop.load(Ordering::Relaxed) {
            return Some(*self.stopped_at.get_or_init(Instant::now) + self.grace);
        }
        None
    }

    fn past_deadline(&self) -> bool {
        self.shutdown_deadline().is_some_and(|d| Instant::now() >= d)
    }

    /// Sleeps `d` unless the worker starts halting; `false` if it did.
    async fn nap(&self, d: Duration) -> bool {
        let end = Instant::now() + d;
        loop {
            if self.halting() {
                return false;
            }
            let now = Instant::now();
            if now >= end {
                return true;
            }
            tokio::time::sleep((end - now).min(Duration::from_millis(100))).await;
        }
    }

    async fn until_halting(&self) {
        while !self.halting() {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Registers (again, when `stale` is still the id in use). `Ok(false)`: stopped first.
    async fn register(&self, stale: Option<i64>) -> Result<bool, WorkerError> {
        let _g = self.register_lock.lock().await;
        if let Some(s) = stale
            && self.worker_id() != s
        {
            return Ok(true);
        }
        let what = "registering".to_string();
        let mut retry = Retry::new(Backoff::new(self.seed)).stop_on(self.stop.clone());
        match retry.run(&what, || self.client.register(&self.request)).await {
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
}

/// Runs a worker until `stop` is set (by SIGTERM / SIGINT in `flyby worker`), then finishes or
/// hands back its running jobs within the grace and returns what it did. Errors: options out
/// of range, a backend that cannot be had (`--backend gpu` without a GPU), an unusable server URL or token, and final
/// answers from the server (401 / 403).
pub async fn run_worker(opts: WorkerOptions, stop: Arc<AtomicBool>) -> Result<WorkerReport, WorkerError> {
    if !(1..=MAX_CONCURRENCY).contains(&opts.concurrency) {
        return Err(WorkerError::Options(format!(
            "concurrency must lie in 1..={MAX_CONCURRENCY} (got {})",
            opts.concurrency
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
    let gpu_name = engine.gpu().map(|g| g.info().name.clone());
    let client = Client::new(&opts.server, Some(&opts.token)).map_err(|source| WorkerError::Server {
        what: "the server".into(),
        source,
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
        "worker `{name}`: backend {engine} on {cores} CPU cores, {} job slot(s), server {}",
        opts.concurrency,
        client.base_url()
    );
    let seed = seed_from_name(&name);
    let shared = Arc::new(Shared {
        client,
        request,
        seed,
        worker_id: AtomicI64::new(0),
        registration: Mutex::new(RegisterResponse {
            worker_id: 0,
            name: name.clone(),
            lease_ms: 60_000,
            heartbeat_ms: 20_000,
            max_claim_wait_ms: CLAIM_WAIT_MS,
        }),
        register_lock: tokio::sync::Mutex::new(()),
        tables: TableCache::default(),
        engine,
        stop,
        stopped_at: OnceLock::new(),
        grace: opts.grace,
        fatal: AtomicBool::new(false),
        fatal_at: OnceLock::new(),
        gpu_fault: OnceLock::new(),
        counts: Counts {
            completed: AtomicU64::new(0),
            failed: AtomicU64::new(0),
            lease_lost: AtomicU64::new(0),
            handed_back: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
        },
    });
    let report = |sh: &Shared, registered: bool| WorkerReport {
        worker_id: registered.then(|| sh.worker_id()),
        name: name.clone(),
        backend,
        completed: sh.counts.completed.load(Ordering::Relaxed),
        failed: sh.counts.failed.load(Ordering::Relaxed),
        lease_lost: sh.counts.lease_lost.load(Ordering::Relaxed),
        handed_back: sh.counts.handed_back.load(Ordering::Relaxed),
        dropped: sh.counts.dropped.load(Ordering::Relaxed),
    };
    if !shared.register(None).await? {
        tracing::info!("stopped before registering");
        return Ok(report(&shared, false));
    }
    let slots: Vec<_> = (0..opts.concurrency)
        .map(|k| tokio::spawn(slot(shared.clone(), k)))
        .collect();
    let mut first_err = None;
    for h in slots {
        match h.await {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                first_err.get_or_insert(e);
            }
            Err(join) => {
                shared.set_fatal();
                first_err.get_or_insert(WorkerError::Options(format!(
                    "a job slot ended unexpectedly: {join}"
                )));
            }
        }
    }
    let r = report(&shared, true);
    tracing::info!(
        completed = r.completed,
        failed = r.failed,
        lease_lost = r.lease_lost,
        handed_back = r.handed_back,
        dropped = r.dropped,
        "worker stopped"
    );
    match (first_err, shared.gpu_fault.get()) {
        (Some(e), _) => Err(e),
        // A supervisor restarts a worker that failed (systemd `Restart=on-failure`).
        (None, Some(reason)) => Err(WorkerError::Backend(format!(
            "the GPU failed ({reason}); the worker stopped after handing its jobs back"
        ))),
        (None, None) => Ok(r),
    }
}

/// One job slot: claim, train, deliver, until the worker halts.
async fn slot(sh: Arc<Shared>, k: usize) -> Result<(), WorkerError> {
    let mut backoff = Backoff::new(sh.seed ^ (k as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    loop {
        if sh.halting() {
            return Ok(());
        }
        let worker_id = sh.worker_id();
        let wait_ms = CLAIM_WAIT_MS.min(sh.max_claim_wait_ms());
        let req = ClaimRequest { worker_id, wait_ms };
        let started = Instant::now();
        let res = tokio::select! {
            r = sh.client.claim(&req) => r,
            // Stop claiming at once: a job leased to us by this very claim goes back to the
            // queue when its lease expires.
            () = sh.until_halting() => return Ok(()),
        };
        match res {
            Ok(Some(job)) => {
                backoff.reset();
                run_job(&sh, k, worker_id, job).await;
            }
            Ok(None) => {
                backoff.reset();
                // A server that answers at once instead of waiting is not polled in a loop.
                if started.elapsed() < Duration::from_millis(wait_ms / 2) {
                    sh.nap(Duration::from_secs(1)).await;
                }
            }
            Err(e) if e.code() == Some(ErrorCode::UnknownWorker) => {
                tracing::warn!("the server does not know worker {worker_id}: registering again");
                if !sh.register(Some(worker_id)).await? {
                    return Ok(());
                }
            }
            Err(e) if e.is_transient() => {
                let d = backoff.next_delay();
                tracing::warn!("claiming a job: {e}; retrying in {:.1} s", d.as_secs_f64());
                sh.nap(d).await;
            }
            Err(source) => {
                sh.set_fatal();
                return Err(WorkerError::Server {
                    what: "claiming a job".into(),
                    source,
                });
            }
        }
    }
}

/// Training progress and cancellation, shared with the heartbeat task.
struct Hooks {
    lost: Arc<AtomicBool>,
    abort: Arc<AtomicBool>,
    steps: Arc<AtomicU64>,
}

impl CandidateHooks for Hooks {
    fn update(&mut self, _seed_index: usize, m: &flyby_rl::UpdateMetrics) {
        self.steps.store(m.steps, Ordering::Relaxed);
    }
    fn cancelled(&mut self) -> bool {
        self.lost.load(Ordering::Relaxed) || self.abort.load(Ordering::Relaxed)
    }
}

/// The job being worked on.
#[derive(Clone, Copy)]
struct JobRef {
    job_id: i64,
    candidate: i64,
    attempt: u32,
    worker_id: i64,
}

enum Trained {
    Done(Box<CandidateResult>),
    /// Would fail anywhere (training is deterministic).
    Failed(String),
    /// The worker's fault; another worker may succeed.
    Panicked(String),
    /// Cancelled by lease loss or shutdown.
    Cancelled,
}

fn fmt_objectives(o: &BTreeMap<String, f64>) -> String {
    o.iter()
        .map(|(k, v)| format!("{k} {v:.4}"))
        .collect::<Vec<_>>()
        .join(", ")
}

async fn run_job(sh: &Arc<Shared>, k: usize, worker_id: i64, job: Job) {
    let j = JobRef {
        job_id: job.job_id,
        candidate: job.candidate_id,
        attempt: job.attempt,
        worker_id,
    };
    let started = Instant::now();
    tracing::info!(
        slot = k,
        job = j.job_id,
        candidate = j.candidate,
        study = job.study_id,
        generation = job.generation,
        attempt = j.attempt,
        "job started: candidate {} of study {} (generation {}, attempt {}/{})",
        j.candidate,
        job.study_id,
        job.generation,
        j.attempt,
        job.max_attempts
    );
    let lost = Arc::new(AtomicBool::new(false));
    let abort = Arc::new(AtomicBool::new(false));
    let steps = Arc::new(AtomicU64::new(0));
    let heartbeat = tokio::spawn(heartbeat_loop(
        sh.clone(),
        j,
        job.heartbeat_ms,
        lost.clone(),
        steps.clone(),
    ));
    let trained = match serde_json::from_str::<CandidateSpec>(job.spec.get()) {
        Ok(spec) => {
            train(
                sh,
                spec,
                Hooks {
                    lost: lost.clone(),
                    abort: abort.clone(),
                    steps,
                },
            )
            .await
        }
        Err(e) => Trained::Failed(format!("job spec unreadable: {e}")),
    };
    heartbeat.abort();
    let lost = lost.load(Ordering::Relaxed);
    match trained {
        Trained::Done(_) | Trained::Cancelled if lost => {
            tracing::warn!(
                job = j.job_id,
                candidate = j.candidate,
                "lease lost (expired and re-claimed, or the study was cancelled): job abandoned"
            );
            sh.counts.lease_lost.fetch_add(1, Ordering::Relaxed);
        }
        Trained::Done(result) => {
            let wall_s = result.wall_s;
            match complete_request(j.worker_id, j.attempt, *result) {
                Ok(req) => deliver_result(sh, j, &req, wall_s).await,
                Err(e) => report_failure(sh, j, &e.to_string(), false, false).await,
            }
        }
        Trained::Cancelled => {
            tracing::warn!(
                job = j.job_id,
                candidate = j.candidate,
                "grace over: training cancelled, handing the job back"
            );
            report_failure(sh, j, "worker shutting down", true, true).await;
        }
        Trained::Failed(reason) => report_failure(sh, j, &reason, false, false).await,
        Trained::Panicked(reason) => report_failure(sh, j, &reason, true, false).await,
    }
    tracing::debug!(
        job = j.job_id,
        "job took {:.1} s",
        started.elapsed().as_secs_f64()
    );
}

/// The rotor table (cache, server, or built and uploaded), then training on the blocking pool;
/// past the shutdown deadline the training is cancelled.
async fn train(sh: &Arc<Shared>, spec: CandidateSpec, hooks: Hooks) -> Trained {
    let key = match spec.vehicle.table_key() {
        Ok(k) => k,
        Err(e) => return Trained::Failed(format!("vehicle: {e}")),
    };
    let spec = Arc::new(spec);
    if !(sh.tables.contains_key(&key) || fetch_table(sh, &key).await) {
        // Built before training, so the server has it while this candidate trains.
        let (s, t) = (spec.clone(), sh.tables.clone());
        match tokio::task::spawn_blocking(move || s.vehicle(&t).map(|_| ())).await {
            Ok(Ok(())) => {
                if let Some(bytes) = sh.tables.bytes_for_key(&key) {
                    tokio::spawn(upload_table(sh.clone(), key, bytes));
                }
            }
            Ok(Err(e)) => return Trained::Failed(e.to_string()),
            Err(join) => return Trained::Panicked(format!("building the vehicle panicked: {join}")),
        }
    }
    let abort = hooks.abort.clone();
    let tables = sh.tables.clone();
    let engine = sh.engine.clone();
    let mut hooks = hooks;
    let mut training = tokio::task::spawn_blocking(move || match &engine {
        flyby_gpu::Backend::Cpu => train_candidate(&spec, &tables, &mut hooks),
        // The candidate's seeds as one GPU population.
        flyby_gpu::Backend::Gpu(_) => {
            train_candidates(&engine, std::slice::from_ref(&*spec), &tables, &mut [&mut hooks])
                .and_then(|mut v| v.pop().expect("one candidate in, one out"))
        }
    });
    let res = loop {
        tokio::select! {
            r = &mut training => break r,
            () = tokio::time::sleep(Duration::from_millis(100)) => {
                if sh.past_deadline() && !abort.swap(true, Ordering::Relaxed) {
                    tracing::info!("shutdown grace over: cancelling training");
                }
            }
        }
    };
    match res {
        Ok(Ok(r)) => Trained::Done(Box::new(r)),
        Ok(Err(CodesignError::Cancelled)) => Trained::Cancelled,
        // A device fault (lost device, driver error) is this worker's, not the candidate's:
        // the job goes back for another worker, and this worker stops taking jobs. A job
        // too large for this GPU (a buffer or dispatch past a limit) fails like any other
        // training error.
        Ok(Err(e)) if e.is_device_fault() => {
            tracing::error!("GPU failed: {e}; this worker stops claiming jobs");
            let _ = sh.gpu_fault.set(e.to_string());
            sh.set_fatal();
            Trained::Panicked(e.to_string())
        }
        Ok(Err(e)) => Trained::Failed(e.to_string()),
        Err(join) => Trained::Panicked(format!("training panicked: {join}")),
    }
}

/// The server's copy of a rotor table, added to the cache; `false` if it has none (or it could
/// not be had: then it is built here).
async fn fetch_table(sh: &Shared, key: &str) -> bool {
    let mut retry = Retry::new(Backoff::new(sh.seed ^ 0x7AB1E))
        .within(TABLE_BUDGET)
        .stop_on(sh.stop.clone());
    match retry
        .run("fetching a rotor table", || sh.client.rotor_table(key))
        .await
    {
        Ok(Some(bytes)) => match sh.tables.insert_bytes(&bytes) {
            Ok(_) => {
                tracing::info!("rotor table from the server ({} bytes)", bytes.len());
                true
            }
            Err(e) => {
                tracing::warn!("the server's rotor table was refused, building it here: {e}");
                false
            }
        },
        Ok(None) => false,
        Err(e) => {
            tracing::warn!("fetching a rotor table: {e}; building it here");
            false
        }
    }
}

async fn upload_table(sh: Arc<Shared>, key: String, bytes: Vec<u8>) {
    let mut retry = Retry::new(Backoff::new(sh.seed ^ 0x0B1E)).within(TABLE_BUDGET);
    match retry
        .run("uploading a rotor table", || {
            sh.client.put_rotor_table(&key, &bytes)
        })
        .await
    {
        Ok(s) => tracing::info!(stored = s.stored, "rotor table uploaded ({} bytes)", bytes.len()),
        Err(e) => tracing::warn!("uploading a rotor table: {e} (other workers will build it again)"),
    }
}

/// Renews the lease every `every_ms` while the job runs; on `lease_lost` sets `lost`.
async fn heartbeat_loop(
    sh: Arc<Shared>,
    j: JobRef,
    every_ms: u64,
    lost: Arc<AtomicBool>,
    steps: Arc<AtomicU64>,
) {
    let every = Duration::from_millis(every_ms.max(100));
    let mut backoff = Backoff::new(sh.seed ^ j.job_id as u64);
    let mut wait = every;
    loop {
        tokio::time::sleep(wait).await;
        let req = HeartbeatRequest {
            worker_id: j.worker_id,
            attempt: j.attempt,
            steps: Some(steps.load(Ordering::Relaxed)),
        };
        match sh.client.heartbeat(j.job_id, &req).await {
            Ok(_) => {
                backoff.reset();
                wait = every;
            }
            Err(e)
                if matches!(
                    e.code(),
                    Some(ErrorCode::LeaseLost | ErrorCode::NotFound | ErrorCode::UnknownWorker)
                ) =>
            {
                tracing::warn!(
                    job = j.job_id,
                    candidate = j.candidate,
                    "heartbeat: {e}: abandoning the job"
                );
                lost.store(true, Ordering::Relaxed);
                return;
            }
            Err(e) if e.is_transient() => {
                wait = backoff.next_delay().min(every);
                tracing::warn!(
                    job = j.job_id,
                    "heartbeat: {e}; retrying in {:.1} s",
                    wait.as_secs_f64()
                );
            }
            Err(e) => {
                tracing::warn!(job = j.job_id, "heartbeat refused: {e}");
                wait = every;
            }
        }
    }
}

/// Sends `f` until it succeeds or fails for good. Transient failures are retried with backoff
/// for as long as the worker runs, and after a stop until the shutdown deadline
/// (`hand_back`: for [`HAND_BACK_BUDGET`] from now, as the deadline has passed already).
async fn deliver<T, F, Fut>(
    sh: &Shared,
    what: &str,
    seed: u64,
    hand_back: bool,
    mut f: F,
) -> Result<T, ClientError>
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Result<T, ClientError>>,
{
    // A hand-back, or anything still to send after a fatal error (whose deadline is "now"),
    // gets a fixed budget instead of the shutdown deadline.
    let fixed = (hand_back || sh.fatal.load(Ordering::Relaxed)).then(|| Instant::now() + HAND_BACK_BUDGET);
    let limit = || fixed.or_else(|| sh.shutdown_deadline());
    let until_limit = || async {
        loop {
            match limit() {
                Some(d) => return tokio::time::sleep_until(d.into()).await,
                None => tokio::time::sleep(Duration::from_millis(100)).await,
            }
        }
    };
    let gave_up = |last: Option<ClientError>| {
        last.unwrap_or_else(|| {
            ClientError::Transport(TransportError {
                method: "POST".into(),
                url: sh.client.base_url(),
                kind: TransportKind::Timeout,
                message: format!("{what}: no answer before the shutdown deadline"),
            })
        })
    };
    let mut backoff = Backoff::new(seed);
    let mut last = None;
    loop {
        let res = tokio::select! {
            r = f() => r,
            () = until_limit() => return Err(gave_up(last)),
        };
        let e = match res {
            Ok(v) => return Ok(v),
            Err(e) if !e.is_transient() => return Err(e),
            Err(e) => e,
        };
        let delay = backoff.next_delay();
        if limit().is_some_and(|d| Instant::now() + delay > d) {
            return Err(e);
        }
        tracing::warn!("{what}: {e}; retrying in {:.1} s", delay.as_secs_f64());
        last = Some(e);
        tokio::select! {
            () = tokio::time::sleep(delay) => {}
            () = until_limit() => return Err(gave_up(last)),
        }
    }
}

async fn deliver_result(sh: &Shared, j: JobRef, req: &CompleteRequest, wall_s: f64) {
    let what = format!("sending the result of candidate {}", j.candidate);
    match deliver(sh, &what, sh.seed ^ j.job_id as u64, false, || {
        sh.client.complete(j.job_id, req)
    })
    .await
    {
        Ok(r) => {
            tracing::info!(
                job = j.job_id,
                candidate = j.candidate,
                wall_s,
                "job done: candidate {} in {wall_s:.1} s: {}",
                j.candidate,
                fmt_objectives(&r.objectives)
            );
            sh.counts.completed.fetch_add(1, Ordering::Relaxed);
        }
        Err(e) if e.status() == Some(409) => {
            tracing::warn!(
                job = j.job_id,
                candidate = j.candidate,
                "result dropped: {e} (another attempt owns the job)"
            );
            sh.counts.lease_lost.fetch_add(1, Ordering::Relaxed);
        }
        Err(e) if e.is_transient() => {
            tracing::error!(
                job = j.job_id,
                candidate = j.candidate,
                "result dropped at shutdown, the server stayed unreachable: {e}"
            );
            sh.counts.dropped.fetch_add(1, Ordering::Relaxed);
        }
        Err(e) => {
            tracing::error!(
                job = j.job_id,
                candidate = j.candidate,
                "the server refused the result: {e}"
            );
            let reason = match &e {
                ClientError::Api { error, .. } => format!("the server refused the result: {error}"),
                other => format!("the server refused the result: {other}"),
            };
            report_failure(sh, j, &reason, false, false).await;
        }
    }
}

/// Reports a failure (`retry`: the worker's fault, the job may go to another worker).
async fn report_failure(sh: &Shared, j: JobRef, reason: &str, retry: bool, hand_back: bool) {
    let reason: String = reason.chars().take(flyby_api::MAX_REASON_CHARS).collect();
    if hand_back {
        tracing::info!(
            job = j.job_id,
            candidate = j.candidate,
            "handing the job back: {reason}"
        );
    } else {
        tracing::warn!(
            job = j.job_id,
            candidate = j.candidate,
            retry,
            "job failed: {reason}"
        );
    }
    let req = FailRequest {
        worker_id: j.worker_id,
        attempt: j.attempt,
        reason,
        retry,
    };
    let what = format!("reporting the failure of candidate {}", j.candidate);
    match deliver(sh, &what, sh.seed ^ j.job_id as u64 ^ 1, hand_back, || {
        sh.client.fail(j.job_id, &req)
    })
    .await
    {
        Ok(r) => {
            tracing::info!(job = j.job_id, requeued = r.requeued, "failure recorded");
            if hand_back {
                sh.counts.handed_back.fetch_add(1, Ordering::Relaxed);
            } else {
                sh.counts.failed.fetch_add(1, Ordering::Relaxed);
            }
        }
        Err(e) if e.status() == Some(409) => {
            tracing::warn!(job = j.job_id, "failure not recorded: {e} (the lease moved on)");
            sh.counts.lease_lost.fetch_add(1, Ordering::Relaxed);
        }
        Err(e) => {
            tracing::error!(
                job = j.job_id,
                "failure not recorded: {e} (the lease will expire)"
            );
            sh.counts.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flyby_api::decode;
    use flyby_rl::{EvalReport, PointMass, Policy, TrainConfig, Trainer};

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
        };
        CandidateResult {
            objectives: BTreeMap::from([
                ("success_rate".to_string(), 0.5),
                ("mean_return".to_string(), -12.345678901234567),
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
        let req = complete_request(7, 2, r).unwrap();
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
        let e = complete_request(7, 2, r).unwrap_err();
        assert!(e.to_string().contains("objectives.success_rate"), "{e}");
        let mut r = result();
        r.metrics.push("not json".into());
        let e = complete_request(7, 2, r).unwrap_err();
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
            backend: BackendChoice::Cpu,
            gpu_adapter: None,
            concurrency: 1,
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
