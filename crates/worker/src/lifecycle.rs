//! The job lifecycle: slots that claim, train and deliver until the worker stops (or, for a
//! local run, until the queue is drained).

use std::collections::{BTreeMap, HashMap};
use std::future::Future;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use flyby_codesign::{CandidateHooks, CandidateResult, CandidateSpec, CodesignError, train_candidates};
use flyby_gpu::Backend;
use flyby_rl::Policy;
use flyby_sim::TableCache;

use crate::backoff::Backoff;
use crate::queue::{ClaimedJob, FailKind, JobQueue, Lease, QueueError};

/// Most jobs one claim may take (the largest cohort a GPU trains at once).
pub const MAX_BATCH: usize = 256;
/// Most job slots of one worker.
pub const MAX_SLOTS: usize = 256;
/// How long a delivery (a result, a failure, a hand-back) is still tried once the worker is
/// stopping, counted from when the delivery starts (or the stop's deadline, if later).
pub const DELIVERY_BUDGET: Duration = Duration::from_secs(10);
/// How long fetching or offering a rotor table is retried before it is built here / skipped.
pub const TABLE_BUDGET: Duration = Duration::from_secs(30);

/// How the lifecycle runs.
#[derive(Clone, Debug)]
pub struct Options {
    /// Job slots (1..=[`MAX_SLOTS`]), each claiming and training on its own.
    pub slots: usize,
    /// Jobs one claim takes (1..=[`MAX_BATCH`]). On a GPU everything a claim returned trains
    /// as one cohort; on the CPU the jobs train one after another.
    pub batch: usize,
    /// After a stop, how long running training may go on before it is cancelled and handed back.
    pub grace: Duration,
    /// Return once a claim finds no job (a local run drains its generation); otherwise slots
    /// claim again until the worker stops.
    pub drain: bool,
    /// Seeds the jitter of every backoff (a worker's name hashed: [`crate::seed_from_name`]).
    pub seed: u64,
    /// How long fetching / offering a rotor table is retried ([`TABLE_BUDGET`]).
    pub table_budget: Duration,
}

impl Options {
    /// One slot, one job a claim, no grace, draining: a local run's defaults.
    pub fn drain(seed: u64) -> Options {
        Options {
            slots: 1,
            batch: 1,
            grace: Duration::ZERO,
            drain: true,
            seed,
            table_budget: TABLE_BUDGET,
        }
    }

    fn check(&self) -> Result<(), RunError> {
        if !(1..=MAX_SLOTS).contains(&self.slots) {
            return Err(RunError::Options(format!(
                "slots must lie in 1..={MAX_SLOTS} (got {})",
                self.slots
            )));
        }
        if !(1..=MAX_BATCH).contains(&self.batch) {
            return Err(RunError::Options(format!(
                "batch must lie in 1..={MAX_BATCH} (got {})",
                self.batch
            )));
        }
        Ok(())
    }
}

/// How one claimed job ended.
#[derive(Clone, Debug, PartialEq)]
pub enum JobEnd {
    /// The queue accepted the result; the study's objectives of the candidate.
    Completed(BTreeMap<String, f64>),
    /// Reported as failed; `retry`: the job went back to the queue.
    Failed { reason: String, retry: bool },
    /// Abandoned: the lease moved on (nothing stored).
    LeaseLost,
    /// Handed back at a stop, unfinished.
    HandedBack,
    /// Could not be delivered (the queue stayed unreachable past the budget); the lease will
    /// expire and the job be claimed again.
    Dropped(String),
}

/// What the lifecycle tells its front end (progress bars, log lines). All default to nothing.
pub trait Events: Send + Sync {
    /// Slot `slot` took `job`.
    fn job_started(&self, _slot: usize, _job: &ClaimedJob) {}
    /// Training progress of a job: `steps` of `budget` samples of seed `seed_index`.
    fn job_steps(&self, _slot: usize, _lease: &Lease, _seed_index: usize, _steps: u64, _budget: u64) {}
    /// A job ended.
    fn job_ended(&self, _slot: usize, _job: &ClaimedJob, _end: &JobEnd) {}
}

/// Events that report nothing.
pub struct NoEvents;
impl Events for NoEvents {}

/// What the lifecycle did, when it returns.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RunReport {
    /// Results the queue accepted.
    pub completed: u64,
    /// Jobs reported as failed (training error, panic, result refused, device fault).
    pub failed: u64,
    /// Jobs abandoned because their lease moved on.
    pub lease_lost: u64,
    /// Jobs handed back at a stop.
    pub handed_back: u64,
    /// Results or failures that could not be delivered.
    pub dropped: u64,
}

/// Why the lifecycle stopped before it was asked to.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum RunError {
    /// An option out of its range.
    #[error("{0}")]
    Options(String),
    /// The queue answered with an error that ends the worker ([`QueueError::Fatal`], or a
    /// claim refused for good). Running jobs were handed back.
    #[error("{0}")]
    Queue(String),
    /// The GPU failed (lost device, driver error): the device, not the candidates, is at
    /// fault. Every running job was handed back for another attempt.
    #[error("the GPU failed: {0}")]
    DeviceFault(String),
}

#[derive(Default)]
struct Counts {
    completed: AtomicU64,
    failed: AtomicU64,
    lease_lost: AtomicU64,
    handed_back: AtomicU64,
    dropped: AtomicU64,
}

struct Shared<Q> {
    queue: Arc<Q>,
    backend: Backend,
    tables: TableCache,
    opts: Options,
    events: Arc<dyn Events>,
    stop: Arc<AtomicBool>,
    stopped_at: OnceLock<Instant>,
    fatal: AtomicBool,
    fatal_at: OnceLock<Instant>,
    /// The first error that ended the worker.
    fatal_error: OnceLock<RunError>,
    counts: Counts,
    /// Starting policies fetched so far, by their file's SHA-256 (siblings share a parent).
    policies: std::sync::Mutex<HashMap<String, Arc<Policy>>>,
}

/// Most starting policies kept in a worker's memory (a few hundred kB each).
const POLICY_CACHE: usize = 64;

impl<Q: JobQueue> Shared<Q> {
    /// No more claims: a stop was asked for, or something ended the worker.
    fn halting(&self) -> bool {
        self.stop.load(Ordering::Relaxed) || self.fatal.load(Ordering::Relaxed)
    }

    fn set_fatal(&self, e: RunError) {
        let _ = self.fatal_error.set(e);
        self.fatal_at.get_or_init(Instant::now);
        self.fatal.store(true, Ordering::Relaxed);
    }

    /// When running training must end: the stop's time plus the grace (at once after a fatal
    /// error); `None` while the worker runs normally.
    fn shutdown_deadline(&self) -> Option<Instant> {
        if self.fatal.load(Ordering::Relaxed) {
            return self.fatal_at.get().copied();
        }
        if self.stop.load(Ordering::Relaxed) {
            return Some(*self.stopped_at.get_or_init(Instant::now) + self.opts.grace);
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
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

/// Runs job slots over `queue` until `stop` is set (then running training has `grace` to
/// finish and deliver, after which it is cancelled and handed back), or, with
/// [`Options::drain`], until no slot finds a job. Each claimed job keeps its own lease,
/// heartbeat and result. Training runs on tokio's blocking pool on `backend`; rotor tables come
/// from `tables`, else the queue, else are built and offered to the queue.
///
/// Errors: options out of range; a fatal queue error; a GPU device fault (every running job is
/// handed back first).
pub async fn run<Q: JobQueue>(
    queue: Arc<Q>,
    backend: Backend,
    tables: TableCache,
    opts: Options,
    events: Arc<dyn Events>,
    stop: Arc<AtomicBool>,
) -> Result<RunReport, RunError> {
    opts.check()?;
    let slots = opts.slots;
    let sh = Arc::new(Shared {
        queue,
        backend,
        tables,
        opts,
        events,
        stop,
        stopped_at: OnceLock::new(),
        fatal: AtomicBool::new(false),
        fatal_at: OnceLock::new(),
        fatal_error: OnceLock::new(),
        counts: Counts::default(),
        policies: std::sync::Mutex::new(HashMap::new()),
    });
    let handles: Vec<_> = (0..slots).map(|k| tokio::spawn(slot(sh.clone(), k))).collect();
    for h in handles {
        if let Err(join) = h.await {
            sh.set_fatal(RunError::Queue(format!("a job slot ended unexpectedly: {join}")));
        }
    }
    let c = &sh.counts;
    let report = RunReport {
        completed: c.completed.load(Ordering::Relaxed),
        failed: c.failed.load(Ordering::Relaxed),
        lease_lost: c.lease_lost.load(Ordering::Relaxed),
        handed_back: c.handed_back.load(Ordering::Relaxed),
        dropped: c.dropped.load(Ordering::Relaxed),
    };
    match sh.fatal_error.get() {
        Some(e) => Err(e.clone()),
        None => Ok(report),
    }
}

/// One slot: claim, train, deliver, until the worker halts (or the queue is drained).
async fn slot<Q: JobQueue>(sh: Arc<Shared<Q>>, k: usize) {
    let mut backoff = Backoff::new(sh.opts.seed ^ (k as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    loop {
        if sh.halting() {
            return;
        }
        let res = tokio::select! {
            r = sh.queue.claim(sh.opts.batch) => r,
            // Stop claiming at once: a job leased to us by this very claim goes back to the
            // queue when its lease expires.
            () = sh.until_halting() => return,
        };
        match res {
            Ok(jobs) if jobs.is_empty() => {
                backoff.reset();
                if sh.opts.drain {
                    return;
                }
            }
            Ok(jobs) => {
                backoff.reset();
                run_jobs(&sh, k, jobs).await;
            }
            Err(QueueError::Transient(e)) => {
                let d = backoff.next_delay();
                tracing::warn!("claiming a job: {e}; retrying in {:.1} s", d.as_secs_f64());
                sh.nap(d).await;
            }
            Err(e) => {
                sh.set_fatal(RunError::Queue(format!("claiming a job: {e}")));
                return;
            }
        }
    }
}

/// Training progress and cancellation of one job, shared with its heartbeat.
struct Hooks {
    slot: usize,
    lease: Lease,
    budget: u64,
    events: Arc<dyn Events>,
    lost: Arc<AtomicBool>,
    abort: Arc<AtomicBool>,
    steps: Arc<AtomicU64>,
}

impl CandidateHooks for Hooks {
    fn update(&mut self, seed_index: usize, m: &flyby_rl::UpdateMetrics) {
        self.steps.store(m.steps, Ordering::Relaxed);
        self.events
            .job_steps(self.slot, &self.lease, seed_index, m.steps, self.budget);
    }
    fn cancelled(&mut self) -> bool {
        self.lost.load(Ordering::Relaxed) || self.abort.load(Ordering::Relaxed)
    }
}

/// How a job's training ended.
enum Trained {
    Done(Box<CandidateResult>),
    /// Would fail anywhere (training is deterministic).
    Failed(String),
    /// The worker's fault (a panic); another attempt may succeed.
    Panicked(String),
    /// The GPU failed; the job goes back for another attempt.
    DeviceFault(String),
    /// Cancelled by lease loss or a stop.
    Cancelled,
    /// Something the job needs could not be had from the queue in time (nobody's fault):
    /// handed back uncounted.
    Unavailable(String),
}

impl Trained {
    /// The result, or the failure to report: its reason and whose fault it is. The one place
    /// that decides the kind of a failure.
    fn outcome(self) -> Result<Box<CandidateResult>, (String, FailKind)> {
        match self {
            Trained::Done(r) => Ok(r),
            Trained::Failed(reason) => Err((reason, FailKind::Candidate)),
            Trained::Panicked(reason) => Err((reason, FailKind::Worker)),
            Trained::DeviceFault(reason) => Err((reason, FailKind::Device)),
            Trained::Cancelled => Err(("interrupted: the worker is stopping".into(), FailKind::HandBack)),
            Trained::Unavailable(reason) => Err((reason, FailKind::HandBack)),
        }
    }
}

/// A claimed job with a readable spec and a running heartbeat (aborted once the job's end is
/// delivered).
struct Begun {
    job: ClaimedJob,
    spec: CandidateSpec,
    /// The policy the job starts from (its `inherit`), once fetched.
    start: Option<Arc<Policy>>,
    lost: Arc<AtomicBool>,
    steps: Arc<AtomicU64>,
    heartbeat: tokio::task::JoinHandle<()>,
}

/// Starts every claimed job's heartbeat, reads its spec, finds its rotor table, trains them
/// (one cohort on a GPU) and ends each.
async fn run_jobs<Q: JobQueue>(sh: &Arc<Shared<Q>>, k: usize, jobs: Vec<ClaimedJob>) {
    let mut begun = Vec::new();
    for job in jobs {
        sh.events.job_started(k, &job);
        tracing::info!(
            slot = k,
            job = job.lease.job_id,
            candidate = job.lease.candidate_id,
            study = job.study_id,
            generation = job.generation,
            attempt = job.lease.attempt,
            "job started: candidate {} of study {} (generation {}, attempt {}/{})",
            job.lease.candidate_id,
            job.study_id,
            job.generation,
            job.lease.attempt,
            job.max_attempts
        );
        let lost = Arc::new(AtomicBool::new(false));
        let steps = Arc::new(AtomicU64::new(0));
        let heartbeat = tokio::spawn(heartbeat_loop(
            sh.clone(),
            job.clone(),
            lost.clone(),
            steps.clone(),
        ));
        match serde_json::from_str::<CandidateSpec>(&job.spec_json) {
            Ok(spec) => begun.push(Begun {
                job,
                spec,
                start: None,
                lost,
                steps,
                heartbeat,
            }),
            Err(e) => {
                let t = Trained::Failed(format!("job spec unreadable: {e}"));
                end_job(sh, k, &job, t, false).await;
                heartbeat.abort();
            }
        }
    }
    let mut ready = Vec::new();
    for mut b in begun {
        let found = match ensure_table(sh, &b.spec).await {
            Ok(()) => starting_policy(sh, &b.job.lease, &b.spec).await,
            Err(t) => Err(t),
        };
        match found {
            Ok(start) => {
                b.start = start;
                ready.push(b);
            }
            Err(t) => {
                let lost = b.lost.load(Ordering::Relaxed);
                end_job(sh, k, &b.job, t, lost).await;
                b.heartbeat.abort();
            }
        }
    }
    if ready.is_empty() {
        return;
    }
    let trained = train(sh, k, &ready).await;
    // Each job's heartbeat runs until its own end is delivered: the leases of a cohort's later
    // jobs stay renewed while the earlier ones deliver.
    for (b, t) in ready.into_iter().zip(trained) {
        let lost = b.lost.load(Ordering::Relaxed);
        end_job(sh, k, &b.job, t, lost).await;
        b.heartbeat.abort();
    }
}

/// Trains `ready` on the blocking pool (one cohort on a GPU); past the shutdown deadline the
/// training is cancelled. One outcome per job, in order.
async fn train<Q: JobQueue>(sh: &Arc<Shared<Q>>, k: usize, ready: &[Begun]) -> Vec<Trained> {
    let abort = Arc::new(AtomicBool::new(false));
    let hooks: Vec<Hooks> = ready
        .iter()
        .map(|b| Hooks {
            slot: k,
            lease: b.job.lease,
            budget: b.spec.steps_per_seed(),
            events: sh.events.clone(),
            lost: b.lost.clone(),
            abort: abort.clone(),
            steps: b.steps.clone(),
        })
        .collect();
    let specs: Vec<CandidateSpec> = ready.iter().map(|b| b.spec.clone()).collect();
    let starts: Vec<Option<Arc<Policy>>> = ready.iter().map(|b| b.start.clone()).collect();
    if sh.backend.gpu().is_some() {
        tracing::info!(
            slot = k,
            jobs = specs.len(),
            "training {} job(s) as one cohort on the GPU",
            specs.len()
        );
    }
    let (backend, tables) = (sh.backend.clone(), sh.tables.clone());
    let mut training = tokio::task::spawn_blocking(move || {
        let mut hooks = hooks;
        let mut dyn_hooks: Vec<&mut dyn CandidateHooks> =
            hooks.iter_mut().map(|h| h as &mut dyn CandidateHooks).collect();
        let starts: Vec<Option<&Policy>> = starts.iter().map(|s| s.as_deref()).collect();
        train_candidates(&backend, &specs, &starts, &tables, &mut dyn_hooks)
    });
    let res = loop {
        tokio::select! {
            r = &mut training => break r,
            () = tokio::time::sleep(Duration::from_millis(100)) => {
                if sh.past_deadline() && !abort.swap(true, Ordering::Relaxed) {
                    tracing::info!("stopping: cancelling training");
                }
            }
        }
    };
    let n = ready.len();
    let device_fault = |e: &CodesignError| {
        tracing::error!("GPU failed: {e}; this worker stops taking jobs");
        sh.set_fatal(RunError::DeviceFault(e.to_string()));
        Trained::DeviceFault(format!("GPU failed: {e}"))
    };
    match res {
        Ok(Ok(results)) => results
            .into_iter()
            .map(|r| match r {
                Ok(r) => Trained::Done(Box::new(r)),
                Err(CodesignError::Cancelled) => Trained::Cancelled,
                Err(e) if e.is_device_fault() => device_fault(&e),
                Err(e) => Trained::Failed(e.to_string()),
            })
            .collect(),
        // The device is unusable; the candidates are not at fault.
        Ok(Err(e)) if e.is_device_fault() => {
            let first = device_fault(&e);
            std::iter::once(first)
                .chain((1..n).map(|_| Trained::DeviceFault(format!("GPU failed: {e}"))))
                .collect()
        }
        // Anything else that concerns the whole cohort (its sizes past a device limit): each
        // candidate fails with it (training is deterministic, it would fail again).
        Ok(Err(e)) => {
            let reason = CodesignError::Cohort(e.to_string()).to_string();
            (0..n).map(|_| Trained::Failed(reason.clone())).collect()
        }
        Err(join) => (0..n)
            .map(|_| Trained::Panicked(format!("training panicked: {join}")))
            .collect(),
    }
}

/// The job's rotor table in `sh.tables`: already there, else the queue's copy, else built here
/// (before training) and offered to the queue. `Err`: how the job ends instead.
async fn ensure_table<Q: JobQueue>(sh: &Arc<Shared<Q>>, spec: &CandidateSpec) -> Result<(), Trained> {
    let key = spec
        .vehicle
        .rotor_table_key()
        .map_err(|e| Trained::Failed(format!("vehicle: {e}")))?;
    if sh.tables.contains(&key) {
        return Ok(());
    }
    let limit = Instant::now() + sh.opts.table_budget;
    let fetched = retry_transient(sh, "fetching a rotor table", limit, || sh.queue.rotor_table(&key)).await;
    match fetched {
        Ok(Some(bytes)) => match sh.tables.insert_bytes(&bytes) {
            Ok(_) => {
                tracing::debug!("rotor table from the queue ({} bytes)", bytes.len());
                return Ok(());
            }
            Err(e) => tracing::warn!("the queue's rotor table {key} was refused, building it here: {e}"),
        },
        Ok(None) => {}
        Err(e) => tracing::warn!("fetching a rotor table: {e}; building it here"),
    }
    let (s, t) = (spec.clone(), sh.tables.clone());
    match tokio::task::spawn_blocking(move || s.vehicle(&t).map(|_| ())).await {
        Ok(Ok(())) => {}
        Ok(Err(e)) => return Err(Trained::Failed(e.to_string())),
        Err(join) => {
            return Err(Trained::Panicked(format!(
                "building the vehicle panicked: {join}"
            )));
        }
    }
    if let Some(bytes) = sh.tables.bytes_of(&key) {
        let limit = Instant::now() + sh.opts.table_budget;
        let n = bytes.len();
        match retry_transient(sh, "offering a rotor table", limit, || {
            sh.queue.put_rotor_table(&key, bytes.clone())
        })
        .await
        {
            Ok(()) => tracing::debug!("rotor table offered to the queue ({n} bytes)"),
            Err(e) => tracing::warn!("offering a rotor table: {e} (other workers will build it again)"),
        }
    }
    Ok(())
}

/// The policy the job starts from, when its spec inherits one: this process's copy, else the
/// queue's, checked against the spec's SHA-256 (`CandidateSpec::starting_policy`). `Err`: how
/// the job ends instead (the queue unreachable past the table budget: back to the queue; a
/// policy that is not the one named: the candidate fails).
async fn starting_policy<Q: JobQueue>(
    sh: &Arc<Shared<Q>>,
    lease: &Lease,
    spec: &CandidateSpec,
) -> Result<Option<Arc<Policy>>, Trained> {
    let Some(inherit) = &spec.inherit else {
        return Ok(None);
    };
    let cached = sh
        .policies
        .lock()
        .expect("policy cache")
        .get(&inherit.policy_sha256)
        .cloned();
    if let Some(p) = cached {
        return Ok(Some(p));
    }
    let limit = Instant::now() + sh.opts.table_budget;
    let bytes = retry_transient(sh, "fetching the starting policy", limit, || {
        sh.queue.starting_policy(lease, inherit.candidate)
    })
    .await
    .map_err(|e| match e {
        QueueError::Transient(e) | QueueError::Fatal(e) | QueueError::LeaseLost(e) => {
            Trained::Unavailable(format!("fetching the starting policy: {e}"))
        }
        QueueError::Refused(e) => Trained::Failed(format!("the starting policy: {e}")),
    })?;
    let policy = spec
        .starting_policy(Some(&bytes))
        .map_err(|e| Trained::Failed(e.to_string()))?
        .map(Arc::new);
    if let Some(p) = &policy {
        let mut cache = sh.policies.lock().expect("policy cache");
        if cache.len() >= POLICY_CACHE {
            cache.clear();
        }
        cache.insert(inherit.policy_sha256.clone(), p.clone());
    }
    Ok(policy)
}

/// `f` again while it fails transiently, until `limit` or the worker halts.
async fn retry_transient<Q, T, F, Fut>(
    sh: &Shared<Q>,
    what: &str,
    limit: Instant,
    mut f: F,
) -> Result<T, QueueError>
where
    Q: JobQueue,
    F: FnMut() -> Fut,
    Fut: Future<Output = Result<T, QueueError>>,
{
    let mut backoff = Backoff::new(sh.opts.seed ^ 0x7AB1E);
    loop {
        match f().await {
            Err(QueueError::Transient(e)) => {
                let d = backoff.next_delay();
                if Instant::now() + d > limit || sh.halting() {
                    return Err(QueueError::Transient(e));
                }
                tracing::warn!("{what}: {e}; retrying in {:.1} s", d.as_secs_f64());
                if !sh.nap(d).await {
                    return Err(QueueError::Transient(e));
                }
            }
            other => return other,
        }
    }
}

/// Renews the job's lease every `heartbeat_every` while it trains and while its end is
/// delivered; on a lost lease sets `lost` (the training hooks poll it and the job is abandoned)
/// and stops.
async fn heartbeat_loop<Q: JobQueue>(
    sh: Arc<Shared<Q>>,
    job: ClaimedJob,
    lost: Arc<AtomicBool>,
    steps: Arc<AtomicU64>,
) {
    let every = job.heartbeat_every.max(Duration::from_millis(100));
    let mut backoff = Backoff::new(sh.opts.seed ^ job.lease.job_id as u64);
    let mut wait = every;
    let lease = job.lease;
    loop {
        tokio::time::sleep(wait).await;
        match sh
            .queue
            .heartbeat(&lease, Some(steps.load(Ordering::Relaxed)))
            .await
        {
            Ok(()) => {
                backoff.reset();
                wait = every;
            }
            Err(QueueError::LeaseLost(e)) => {
                tracing::warn!(
                    job = lease.job_id,
                    candidate = lease.candidate_id,
                    "heartbeat: {e}: abandoning the job"
                );
                lost.store(true, Ordering::Relaxed);
                return;
            }
            Err(QueueError::Transient(e)) => {
                wait = backoff.next_delay().min(every);
                tracing::warn!(
                    job = lease.job_id,
                    "heartbeat: {e}; retrying in {:.1} s",
                    wait.as_secs_f64()
                );
            }
            Err(e) => {
                tracing::warn!(job = lease.job_id, "heartbeat refused: {e}");
                wait = every;
            }
        }
    }
}

/// Delivers how the job ended (its result, its failure or a hand-back) and reports it. A
/// finished result is delivered even when the heartbeat lost the lease (`lost`): the queue
/// still takes it if no other attempt claimed the job, and refuses it otherwise. Only
/// training cancelled by the lost lease is abandoned without a word.
async fn end_job<Q: JobQueue>(sh: &Arc<Shared<Q>>, k: usize, job: &ClaimedJob, trained: Trained, lost: bool) {
    let lease = job.lease;
    let end = match trained.outcome() {
        Err((_, FailKind::HandBack)) if lost => {
            tracing::warn!(
                job = lease.job_id,
                candidate = lease.candidate_id,
                "lease lost (expired and claimed again, or the study was cancelled): job abandoned"
            );
            JobEnd::LeaseLost
        }
        Ok(result) => {
            let wall_s = result.wall_s;
            match sh.queue.prepare(&lease, *result) {
                Ok(p) => deliver_result(sh, lease, &p, wall_s).await,
                Err(reason) => report_failure(sh, lease, &reason, FailKind::Candidate).await,
            }
        }
        Err((reason, kind)) => report_failure(sh, lease, &reason, kind).await,
    };
    let c = &sh.counts;
    match &end {
        JobEnd::Completed(_) => &c.completed,
        JobEnd::Failed { .. } => &c.failed,
        JobEnd::LeaseLost => &c.lease_lost,
        JobEnd::HandedBack => &c.handed_back,
        JobEnd::Dropped(_) => &c.dropped,
    }
    .fetch_add(1, Ordering::Relaxed);
    sh.events.job_ended(k, job, &end);
}

/// Sends `f` until it succeeds or fails for good. Transient failures are retried with backoff
/// for as long as the worker runs; once it is stopping, until [`DELIVERY_BUDGET`] from now or
/// the shutdown deadline, whichever is later.
async fn deliver<Q, T, F, Fut>(sh: &Shared<Q>, what: &str, seed: u64, mut f: F) -> Result<T, QueueError>
where
    Q: JobQueue,
    F: FnMut() -> Fut,
    Fut: Future<Output = Result<T, QueueError>>,
{
    let budget_end = Instant::now() + DELIVERY_BUDGET;
    let limit = || {
        sh.halting()
            .then(|| sh.shutdown_deadline().map_or(budget_end, |d| d.max(budget_end)))
    };
    let until_limit = || async {
        loop {
            match limit() {
                Some(d) => return tokio::time::sleep_until(d.into()).await,
                None => tokio::time::sleep(Duration::from_millis(100)).await,
            }
        }
    };
    let gave_up = |last: Option<String>| {
        QueueError::Transient(
            last.unwrap_or_else(|| format!("{what}: no answer before the shutdown deadline")),
        )
    };
    let mut backoff = Backoff::new(seed);
    let mut last = None;
    loop {
        let res = tokio::select! {
            r = f() => r,
            () = until_limit() => return Err(gave_up(last)),
        };
        let e = match res {
            Err(QueueError::Transient(e)) => e,
            other => return other,
        };
        let delay = backoff.next_delay();
        if limit().is_some_and(|d| Instant::now() + delay > d) {
            return Err(QueueError::Transient(e));
        }
        tracing::warn!("{what}: {e}; retrying in {:.1} s", delay.as_secs_f64());
        last = Some(e);
        tokio::select! {
            () = tokio::time::sleep(delay) => {}
            () = until_limit() => return Err(gave_up(last)),
        }
    }
}

fn fmt_objectives(o: &BTreeMap<String, f64>) -> String {
    o.iter()
        .map(|(k, v)| format!("{k} {v:.4}"))
        .collect::<Vec<_>>()
        .join(", ")
}

async fn deliver_result<Q: JobQueue>(sh: &Shared<Q>, lease: Lease, p: &Q::Prepared, wall_s: f64) -> JobEnd {
    let what = format!("sending the result of candidate {}", lease.candidate_id);
    match deliver(sh, &what, sh.opts.seed ^ lease.job_id as u64, || {
        sh.queue.complete(&lease, p)
    })
    .await
    {
        Ok(done) => {
            tracing::info!(
                job = lease.job_id,
                candidate = lease.candidate_id,
                wall_s,
                "job done: candidate {} in {wall_s:.1} s: {}",
                lease.candidate_id,
                fmt_objectives(&done.objectives)
            );
            JobEnd::Completed(done.objectives)
        }
        Err(QueueError::LeaseLost(e)) => {
            tracing::warn!(
                job = lease.job_id,
                candidate = lease.candidate_id,
                "result dropped: {e} (another attempt owns the job)"
            );
            JobEnd::LeaseLost
        }
        Err(QueueError::Transient(e)) => {
            tracing::error!(
                job = lease.job_id,
                candidate = lease.candidate_id,
                "result dropped at shutdown, the queue stayed unreachable: {e}"
            );
            JobEnd::Dropped(e)
        }
        Err(QueueError::Refused(reason)) => {
            tracing::error!(job = lease.job_id, candidate = lease.candidate_id, "{reason}");
            report_failure(sh, lease, &reason, FailKind::Candidate).await
        }
        Err(QueueError::Fatal(e)) => {
            tracing::error!(
                job = lease.job_id,
                candidate = lease.candidate_id,
                "result not stored: {e}"
            );
            sh.set_fatal(RunError::Queue(format!("{what}: {e}")));
            JobEnd::Dropped(e)
        }
    }
}

/// Reports a failure of the kind `kind` ([`FailKind::HandBack`]: given back unfinished at a
/// stop).
async fn report_failure<Q: JobQueue>(sh: &Shared<Q>, lease: Lease, reason: &str, kind: FailKind) -> JobEnd {
    let reason = reason.to_string();
    let hand_back = kind == FailKind::HandBack;
    if hand_back {
        tracing::info!(
            job = lease.job_id,
            candidate = lease.candidate_id,
            "handing the job back: {reason}"
        );
    } else {
        tracing::warn!(
            job = lease.job_id,
            candidate = lease.candidate_id,
            ?kind,
            "job failed: {reason}"
        );
    }
    let what = format!("reporting the failure of candidate {}", lease.candidate_id);
    match deliver(sh, &what, sh.opts.seed ^ lease.job_id as u64 ^ 1, || {
        sh.queue.fail(&lease, &reason, kind)
    })
    .await
    {
        Ok(requeued) => {
            tracing::info!(job = lease.job_id, requeued, "failure recorded");
            if hand_back {
                JobEnd::HandedBack
            } else {
                JobEnd::Failed {
                    reason,
                    retry: requeued,
                }
            }
        }
        Err(QueueError::LeaseLost(e)) => {
            tracing::warn!(
                job = lease.job_id,
                "failure not recorded: {e} (the lease moved on)"
            );
            JobEnd::LeaseLost
        }
        Err(e) => {
            tracing::error!(
                job = lease.job_id,
                "failure not recorded: {e} (the lease will expire)"
            );
            if let QueueError::Fatal(f) = &e {
                sh.set_fatal(RunError::Queue(format!("{what}: {f}")));
            }
            JobEnd::Dropped(e.to_string())
        }
    }
}
