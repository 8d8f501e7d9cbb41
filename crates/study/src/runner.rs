//! The local runner: the whole study in one process. K local workers claim the study's jobs
//! from the store exactly as remote workers would (leases, attempts, heartbeats), train them
//! through `flyby-codesign` on the blocking pool, and store each result in one transaction; the
//! orchestrator finishes each generation once every candidate has a result.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use flyby_codesign::{
    CandidateHooks, CandidateResult, CandidateSpec, CodesignError, Study, train_candidate, train_candidates,
};
use flyby_gpu::Backend;
use flyby_sim::TableCache;
use flyby_store::{ClaimedJob, Store, StoreError, StudyRow};

use crate::error::StudyError;
use crate::orchestrator::{
    GenerationDone, finish_generation, load_study, now_ms, running_generation, start_first_generation,
};
use crate::result::{TrainedResult, accept_result};

/// How the local runner works.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Candidates trained at once (each trainer also uses the rayon pool).
    pub workers: usize,
    /// Lease length, ms; heartbeats renew it every third of it.
    pub lease_ms: i64,
    /// Lease owner name prefix (a worker number is appended).
    pub owner: String,
    /// Where candidates train. On a GPU one worker claims every queued job of the generation
    /// (up to [`MAX_POPULATION_JOBS`]) and trains them as one population; `workers` is then 1.
    pub backend: Backend,
}

/// Most jobs one GPU population trains at once.
pub const MAX_POPULATION_JOBS: usize = 256;

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            workers: 1,
            lease_ms: 60_000,
            owner: format!("local-{}", std::process::id()),
            backend: Backend::Cpu,
        }
    }
}

/// Most local workers.
pub const MAX_LOCAL_WORKERS: usize = 64;

/// What a candidate's job ended with.
#[derive(Clone, Debug)]
pub enum CandidateEnd {
    /// Trained and stored; the objectives by name.
    Evaluated(std::collections::BTreeMap<String, f64>),
    /// Failed for good (or will be retried, `retry`), with the reason.
    Failed { reason: String, retry: bool },
    /// Given back because the run was interrupted.
    Interrupted,
}

/// Progress callbacks of a study run (a progress bar, a log). All default to nothing.
pub trait Progress: Send + Sync {
    /// A generation is being worked on: `finished` of `candidates` already have results.
    fn generation_started(&self, _generation: u32, _generations: u32, _candidates: usize, _finished: usize) {}
    /// A worker took a candidate.
    fn candidate_started(&self, _worker: usize, _candidate: i64, _genome: &str) {}
    /// Training progress of a worker's candidate (samples of the current seed).
    fn candidate_steps(
        &self,
        _worker: usize,
        _candidate: i64,
        _seed_index: usize,
        _steps: u64,
        _budget: u64,
    ) {
    }
    /// A worker's candidate ended.
    fn candidate_finished(&self, _worker: usize, _candidate: i64, _end: &CandidateEnd) {}
    /// A generation was finished and stored.
    fn generation_done(&self, _done: &GenerationDone) {}
}

/// Progress that reports nothing.
pub struct NoProgress;
impl Progress for NoProgress {}

struct Ctx {
    store: Store,
    id: i64,
    study: Study,
    opts: RunOptions,
    tables: TableCache,
    progress: Arc<dyn Progress>,
    cancel: Arc<AtomicBool>,
}

struct Hooks {
    worker: usize,
    candidate: i64,
    budget: u64,
    progress: Arc<dyn Progress>,
    cancel: Arc<AtomicBool>,
    lost: Arc<AtomicBool>,
}

impl CandidateHooks for Hooks {
    fn update(&mut self, seed_index: usize, m: &flyby_rl::UpdateMetrics) {
        self.progress
            .candidate_steps(self.worker, self.candidate, seed_index, m.steps, self.budget);
    }
    fn cancelled(&mut self) -> bool {
        self.cancel.load(Ordering::Relaxed) || self.lost.load(Ordering::Relaxed)
    }
}

/// Runs (or resumes) a study to its end. `cancel` set from another thread (a signal handler)
/// stops claiming, abandons the running candidates (their jobs go back to the queue) and
/// returns [`StudyError::Interrupted`]; nothing stored is lost.
pub async fn run_study(
    store: &Store,
    id: i64,
    opts: &RunOptions,
    tables: TableCache,
    progress: Arc<dyn Progress>,
    cancel: Arc<AtomicBool>,
) -> Result<StudyRow, StudyError> {
    if opts.workers == 0 || opts.workers > MAX_LOCAL_WORKERS {
        return Err(StudyError::NotAvailable(format!(
            "--workers must lie in 1..={MAX_LOCAL_WORKERS} (got {})",
            opts.workers
        )));
    }
    let (row, study) = load_study(store, id).await?;
    if row.status.is_terminal() {
        return Ok(row);
    }
    start_first_generation(store, id, &study, now_ms()).await?;
    // Leases held by a local run of this study that died are handed back at once (a local
    // resume assumes nothing else works on this study).
    store.release_leases(id, now_ms()).await?;
    let ctx = Arc::new(Ctx {
        store: store.clone(),
        id,
        study,
        opts: opts.clone(),
        tables,
        progress,
        cancel,
    });
    let generations = row.generations;
    while let Some(g) = running_generation(store, id).await? {
        let cands = store.candidates(id, Some(g)).await?;
        let finished = cands.iter().filter(|c| c.status.is_finished()).count();
        ctx.progress
            .generation_started(g, generations, cands.len(), finished);
        let loops = if ctx.opts.backend.gpu().is_some() {
            1
        } else {
            ctx.opts.workers
        };
        let handles: Vec<_> = (0..loops)
            .map(|k| tokio::spawn(worker_loop(ctx.clone(), k)))
            .collect();
        let mut first_err = None;
        for h in handles {
            match h.await {
                Ok(Ok(())) => {}
                Ok(Err(e)) => {
                    first_err.get_or_insert(e);
                }
                Err(e) => {
                    first_err.get_or_insert(StudyError::Join(e.to_string()));
                }
            }
        }
        if let Some(e) = first_err {
            return Err(e);
        }
        if ctx.cancel.load(Ordering::Relaxed) {
            return Err(StudyError::Interrupted { study: id });
        }
        match finish_generation(store, id, &ctx.study, g, now_ms()).await? {
            Some(done) => ctx.progress.generation_done(&done),
            None => {
                // Jobs still leased elsewhere or queued for a retry: wait, hand back expired
                // leases, try again.
                tokio::time::sleep(Duration::from_millis(200)).await;
                store.expire_leases(now_ms()).await?;
            }
        }
    }
    Ok(store.study(id).await?)
}

async fn worker_loop(ctx: Arc<Ctx>, k: usize) -> Result<(), StudyError> {
    let owner = format!("{}/{k}", ctx.opts.owner);
    loop {
        if ctx.cancel.load(Ordering::Relaxed) {
            return Ok(());
        }
        let Some(job) = ctx
            .store
            .claim_job(&owner, Some(ctx.id), now_ms(), ctx.opts.lease_ms)
            .await?
        else {
            return Ok(());
        };
        if ctx.opts.backend.gpu().is_some() {
            let mut jobs = vec![job];
            while jobs.len() < MAX_POPULATION_JOBS
                && let Some(more) = ctx
                    .store
                    .claim_job(&owner, Some(ctx.id), now_ms(), ctx.opts.lease_ms)
                    .await?
            {
                jobs.push(more);
            }
            run_population(&ctx, k, jobs).await?;
        } else {
            run_job(&ctx, k, job).await?;
        }
    }
}

/// A claimed job whose training is about to start: its spec, rotor table, heartbeat.
struct Begun {
    job: ClaimedJob,
    spec: CandidateSpec,
    table_key: String,
    stored_table: bool,
    lost: Arc<AtomicBool>,
    heartbeat: tokio::task::JoinHandle<()>,
}

/// How a training ended: the candidate's result, or a panic's message.
type Trained = Result<Result<CandidateResult, CodesignError>, String>;

/// Reads a claimed job's spec, finds its rotor table (this process's cache, else the store;
/// else it is built in training and stored afterwards) and starts its heartbeat. `None` when
/// the job failed already (an unreadable payload or vehicle: recorded as failed).
async fn begin_job(ctx: &Arc<Ctx>, k: usize, job: ClaimedJob) -> Result<Option<Begun>, StudyError> {
    let store = &ctx.store;
    let spec: CandidateSpec = match serde_json::from_str(&job.payload_json) {
        Ok(s) => s,
        Err(e) => {
            let reason = format!("job payload unreadable: {e}");
            store
                .fail_job(job.job_id, job.attempt, None, &reason, false, now_ms())
                .await?;
            return Ok(None);
        }
    };
    let row = store.candidate(job.candidate_id).await?;
    ctx.progress
        .candidate_started(k, job.candidate_id, &row.genome_json);
    let table_key = match spec.vehicle.table_key() {
        Ok(key) => key,
        Err(e) => {
            let reason = format!("vehicle: {e}");
            fail(store, &job, &reason, false, now_ms()).await?;
            let end = CandidateEnd::Failed { reason, retry: false };
            ctx.progress.candidate_finished(k, job.candidate_id, &end);
            return Ok(None);
        }
    };
    let stored_table = ctx.tables.contains_key(&table_key) || {
        match store.rotor_table(&table_key).await? {
            Some(bytes) => match ctx.tables.insert_bytes(&bytes) {
                Ok(_) => true,
                Err(e) => {
                    tracing::warn!("stored rotor table {table_key} refused, rebuilding: {e}");
                    false
                }
            },
            None => false,
        }
    };
    let lost = Arc::new(AtomicBool::new(false));
    let heartbeat = {
        let (store, lost) = (store.clone(), lost.clone());
        let (job_id, attempt, lease_ms) = (job.job_id, job.attempt, ctx.opts.lease_ms);
        tokio::spawn(async move {
            let every = Duration::from_millis((lease_ms / 3).max(1) as u64);
            loop {
                tokio::time::sleep(every).await;
                match store.heartbeat(job_id, attempt, None, now_ms(), lease_ms).await {
                    Ok(_) => {}
                    Err(StoreError::LeaseLost { .. }) => {
                        lost.store(true, Ordering::Relaxed);
                        return;
                    }
                    Err(e) => tracing::warn!(job = job_id, "heartbeat failed: {e}"),
                }
            }
        })
    };
    Ok(Some(Begun {
        job,
        spec,
        table_key,
        stored_table,
        lost,
        heartbeat,
    }))
}

fn hooks_for(ctx: &Arc<Ctx>, k: usize, b: &Begun) -> Hooks {
    Hooks {
        worker: k,
        candidate: b.job.candidate_id,
        budget: b.spec.train.total_steps,
        progress: ctx.progress.clone(),
        cancel: ctx.cancel.clone(),
        lost: b.lost.clone(),
    }
}

/// Trains one claimed job and stores its result (or its failure).
async fn run_job(ctx: &Arc<Ctx>, k: usize, job: ClaimedJob) -> Result<(), StudyError> {
    let Some(b) = begin_job(ctx, k, job).await? else {
        return Ok(());
    };
    let mut hooks = hooks_for(ctx, k, &b);
    let (tables, spec) = (ctx.tables.clone(), b.spec.clone());
    let trained = tokio::task::spawn_blocking(move || train_candidate(&spec, &tables, &mut hooks))
        .await
        .map_err(|join| join.to_string());
    end_job(ctx, k, b, trained).await
}

/// Trains claimed jobs together as one GPU population and stores each result.
async fn run_population(ctx: &Arc<Ctx>, k: usize, jobs: Vec<ClaimedJob>) -> Result<(), StudyError> {
    let mut begun = Vec::new();
    for job in jobs {
        if let Some(b) = begin_job(ctx, k, job).await? {
            begun.push(b);
        }
    }
    if begun.is_empty() {
        return Ok(());
    }
    let hooks: Vec<Hooks> = begun.iter().map(|b| hooks_for(ctx, k, b)).collect();
    let specs: Vec<CandidateSpec> = begun.iter().map(|b| b.spec.clone()).collect();
    let (tables, backend) = (ctx.tables.clone(), ctx.opts.backend.clone());
    let trained = tokio::task::spawn_blocking(move || {
        let mut hooks = hooks;
        let mut dyn_hooks: Vec<&mut dyn CandidateHooks> =
            hooks.iter_mut().map(|h| h as &mut dyn CandidateHooks).collect();
        train_candidates(&backend, &specs, &tables, &mut dyn_hooks)
    })
    .await;
    let n = begun.len();
    let outcomes: Vec<Trained> = match trained {
        Ok(Ok(results)) => results.into_iter().map(Ok).collect(),
        // A device fault (lost device, driver error): the device is unusable, the candidates
        // are not at fault. Every job goes back to the queue and the run stops; a resume
        // opens the device afresh.
        Ok(Err(e)) if e.is_device_fault() => {
            for b in begun {
                b.heartbeat.abort();
                fail(&ctx.store, &b.job, &format!("GPU failed: {e}"), true, now_ms()).await?;
                ctx.progress
                    .candidate_finished(k, b.job.candidate_id, &CandidateEnd::Interrupted);
            }
            return Err(StudyError::NotAvailable(format!(
                "the GPU failed ({e}); the study's jobs are back in the queue: resume it with \
                 `flyby study resume {}`",
                ctx.id
            )));
        }
        // Anything else that concerns the whole population (its sizes past a device limit):
        // each candidate fails with it (training is deterministic, it would fail again).
        Ok(Err(e)) => {
            let msg = e.to_string();
            (0..n)
                .map(|_| Ok(Err(CodesignError::Population(msg.clone()))))
                .collect()
        }
        Err(join) => (0..n).map(|_| Err(join.to_string())).collect(),
    };
    for (b, t) in begun.into_iter().zip(outcomes) {
        end_job(ctx, k, b, t).await?;
    }
    Ok(())
}

/// Stores a finished training's result (or its failure) and reports the candidate's end.
async fn end_job(ctx: &Arc<Ctx>, k: usize, b: Begun, trained: Trained) -> Result<(), StudyError> {
    let store = &ctx.store;
    let Begun {
        job,
        table_key,
        stored_table,
        lost,
        heartbeat,
        ..
    } = b;
    heartbeat.abort();
    if !stored_table && let Some(bytes) = ctx.tables.bytes_for_key(&table_key) {
        store.put_rotor_table(&table_key, &bytes, now_ms()).await?;
    }
    let now = now_ms();
    let end = match trained {
        Ok(Ok(result)) => {
            let accepted = match TrainedResult::from_candidate(result) {
                Ok(r) => match store.job(job.job_id).await {
                    Ok(row) => accept_result(store, &ctx.study, &row, job.attempt, None, &r, now).await,
                    Err(e) => Err(e.into()),
                },
                Err(e) => Err(e),
            };
            match accepted {
                Ok(objectives) => CandidateEnd::Evaluated(objectives),
                // Another attempt owns the job now: this result is dropped, theirs counts.
                Err(StudyError::Store(StoreError::LeaseLost { .. })) => CandidateEnd::Interrupted,
                Err(StudyError::InvalidResult { field, rule }) => {
                    let reason = format!("result refused: `{field}`: {rule}");
                    fail(store, &job, &reason, false, now).await?;
                    CandidateEnd::Failed { reason, retry: false }
                }
                Err(e) => return Err(e),
            }
        }
        Ok(Err(CodesignError::Cancelled)) => {
            if !lost.load(Ordering::Relaxed) {
                // Hand the job back without using up an attempt's worth of work elsewhere.
                fail(store, &job, "interrupted", true, now).await?;
            }
            CandidateEnd::Interrupted
        }
        Ok(Err(e)) => {
            // Training is deterministic: a failure would repeat, so it is final.
            let reason = e.to_string();
            fail(store, &job, &reason, false, now).await?;
            CandidateEnd::Failed { reason, retry: false }
        }
        Err(join) => {
            let reason = format!("training panicked: {join}");
            fail(store, &job, &reason, true, now).await?;
            CandidateEnd::Failed { reason, retry: true }
        }
    };
    ctx.progress.candidate_finished(k, job.candidate_id, &end);
    Ok(())
}

async fn fail(
    store: &Store,
    job: &ClaimedJob,
    reason: &str,
    retry: bool,
    now: i64,
) -> Result<(), StudyError> {
    match store
        .fail_job(job.job_id, job.attempt, None, reason, retry, now)
        .await
    {
        Ok(_) | Err(StoreError::LeaseLost { .. }) => Ok(()),
        Err(e) => Err(e.into()),
    }
}
