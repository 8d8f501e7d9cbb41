//! The local runner: the whole study in one process. Its jobs go through `flyby-worker`'s
//! lifecycle exactly as a remote worker's do (leases, attempts, heartbeats, GPU cohorts), over
//! [`StoreQueue`], the queue this process's store is; the orchestrator finishes each generation
//! once every candidate has a result.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use flyby_codesign::{CandidateResult, Study};
use flyby_gpu::Backend;
use flyby_sim::{TableCache, TableKey};
use flyby_store::{Requeue, Store, StoreError, StudyRow};
use flyby_worker::{ClaimedJob, Completed, Events, FailKind, JobQueue, Lease, QueueError, RunError};

use crate::error::StudyError;
use crate::orchestrator::{
    Advance, GenerationDone, RaceStep, finish_generation, load_study, now_ms, running_generation,
    start_first_generation,
};
use crate::result::{Delivery, TrainedResult, accept_result};

/// How the local runner works.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Job slots: candidates trained at once on the CPU (each trainer also uses the rayon
    /// pool). On a GPU one slot claims the generation's queued jobs (up to
    /// [`flyby_worker::MAX_BATCH`]) and trains them as one cohort; `workers` is then 1.
    pub workers: usize,
    /// Lease length, ms; heartbeats renew it every third of it.
    pub lease_ms: i64,
    /// Lease owner name.
    pub owner: String,
    /// Where candidates train.
    pub backend: Backend,
}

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

/// Progress callbacks of a study run (a progress bar, a log): the lifecycle's job events plus
/// the study's generations. All default to nothing.
pub trait Progress: Events {
    /// A generation is being worked on: `finished` of `candidates` already have results.
    fn generation_started(&self, _generation: u32, _generations: u32, _candidates: usize, _finished: usize) {}
    /// A generation was finished and stored.
    fn generation_done(&self, _done: &GenerationDone) {}
    /// A generation's race moved on: its kept candidates are queued for the next rung.
    fn race_moved_on(&self, _step: &RaceStep) {}
}

/// Progress that reports nothing.
pub struct NoProgress;
impl Events for NoProgress {}
impl Progress for NoProgress {}

/// The store as a [`JobQueue`]: claims take the study's queued jobs (no waiting: an empty
/// answer means the generation is drained), results are checked and stored by
/// [`accept_result`] in the completion's transaction; a failure's [`FailKind`] becomes the
/// store's [`Requeue`] (a hand-back or a device fault is not counted against the job's
/// attempts). SQLite's busy and I/O errors are transient; any other store error ends the run,
/// and the first is kept for its caller.
pub struct StoreQueue {
    store: Store,
    study_id: i64,
    study: Study,
    owner: String,
    lease_ms: i64,
    fatal: Mutex<Option<StoreError>>,
}

impl StoreQueue {
    /// The queue of study `study_id` (its parsed `study`), leases owned by `owner`.
    pub fn new(store: Store, study_id: i64, study: Study, owner: String, lease_ms: i64) -> StoreQueue {
        StoreQueue {
            store,
            study_id,
            study,
            owner,
            lease_ms,
            fatal: Mutex::new(None),
        }
    }

    /// The first store error that ended the run, if one did.
    pub fn take_fatal(&self) -> Option<StoreError> {
        self.fatal.lock().unwrap_or_else(|e| e.into_inner()).take()
    }

    fn error(&self, e: StoreError) -> QueueError {
        match e {
            StoreError::LeaseLost { .. } => QueueError::LeaseLost(e.to_string()),
            e if e.is_transient() => QueueError::Transient(e.to_string()),
            e => {
                let msg = e.to_string();
                self.fatal
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .get_or_insert(e);
                QueueError::Fatal(msg)
            }
        }
    }

    fn study_error(&self, e: StudyError) -> QueueError {
        match e {
            StudyError::Store(e) => self.error(e),
            StudyError::InvalidResult { field, rule } => {
                QueueError::Refused(format!("result refused: `{field}`: {rule}"))
            }
            e => QueueError::Fatal(e.to_string()),
        }
    }
}

impl JobQueue for StoreQueue {
    type Prepared = TrainedResult;

    async fn claim(&self, max: usize) -> Result<Vec<ClaimedJob>, QueueError> {
        let mut jobs = Vec::new();
        while jobs.len() < max {
            let claimed = self
                .store
                .claim_job(&self.owner, None, Some(self.study_id), now_ms(), self.lease_ms)
                .await;
            let Some(job) = claimed.map_err(|e| self.error(e))? else {
                break;
            };
            let genome = self
                .store
                .candidate(job.candidate_id)
                .await
                .map_err(|e| self.error(e))?;
            jobs.push(ClaimedJob {
                lease: Lease {
                    job_id: job.job_id,
                    candidate_id: job.candidate_id,
                    attempt: job.attempt,
                    holder: 0,
                    token: None,
                },
                study_id: job.study_id,
                generation: job.generation,
                max_attempts: job.max_attempts,
                heartbeat_every: Duration::from_millis((self.lease_ms / 3).max(1) as u64),
                spec_json: job.payload_json,
                genome_json: Some(genome.genome_json),
            });
        }
        Ok(jobs)
    }

    async fn heartbeat(&self, lease: &Lease, _steps: Option<u64>) -> Result<(), QueueError> {
        self.store
            .heartbeat(lease.job_id, lease.attempt, None, None, now_ms(), self.lease_ms)
            .await
            .map(|_| ())
            .map_err(|e| self.error(e))
    }

    fn prepare(&self, _lease: &Lease, result: CandidateResult) -> Result<TrainedResult, String> {
        TrainedResult::from_candidate(result).map_err(|e| format!("result unreadable: {e}"))
    }

    async fn complete(&self, lease: &Lease, r: &TrainedResult) -> Result<Completed, QueueError> {
        let row = self.store.job(lease.job_id).await.map_err(|e| self.error(e))?;
        accept_result(
            &self.store,
            &self.study,
            &row,
            lease.attempt,
            &Delivery::LOCAL,
            r,
            now_ms(),
        )
        .await
        .map(|a| Completed {
            objectives: a.objectives,
        })
        .map_err(|e| self.study_error(e))
    }

    async fn fail(&self, lease: &Lease, reason: &str, kind: FailKind) -> Result<bool, QueueError> {
        let how = match kind {
            FailKind::Candidate => Requeue::No,
            FailKind::Worker => Requeue::Charged,
            FailKind::Device | FailKind::HandBack => Requeue::Free,
        };
        self.store
            .fail_job(lease.job_id, lease.attempt, None, None, reason, how, now_ms())
            .await
            .map_err(|e| self.error(e))
    }

    async fn starting_policy(&self, _lease: &Lease, candidate: i64) -> Result<Vec<u8>, QueueError> {
        self.store
            .policy_bytes(candidate)
            .await
            .map(|(_, _, bytes)| bytes)
            .map_err(|e| self.error(e))
    }

    async fn rotor_table(&self, key: &TableKey) -> Result<Option<Vec<u8>>, QueueError> {
        self.store
            .rotor_table(key.as_str())
            .await
            .map_err(|e| self.error(e))
    }

    async fn put_rotor_table(&self, key: &TableKey, bytes: Vec<u8>) -> Result<(), QueueError> {
        self.store
            .put_rotor_table(key.as_str(), &bytes, now_ms())
            .await
            .map(drop)
            .map_err(|e| self.error(e))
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
    // Leases held by a local run of this study that died are handed back at once and not
    // counted against the jobs' attempts (a local resume assumes nothing else works on this
    // study: it is to the local runner what a boot is to the server).
    store.release_leases(id, now_ms()).await?;
    let queue = Arc::new(StoreQueue::new(
        store.clone(),
        id,
        study.clone(),
        opts.owner.clone(),
        opts.lease_ms,
    ));
    let gpu = opts.backend.gpu().is_some();
    let lifecycle = flyby_worker::Options {
        slots: if gpu { 1 } else { opts.workers },
        batch: if gpu { flyby_worker::MAX_BATCH } else { 1 },
        ..flyby_worker::Options::drain(id as u64)
    };
    let generations = row.generations;
    while let Some(g) = running_generation(store, id).await? {
        let cands = store.candidates(id, Some(g)).await?;
        let finished = cands.iter().filter(|c| c.status.is_finished()).count();
        progress.generation_started(g, generations, cands.len(), finished);
        let ran = flyby_worker::run(
            queue.clone(),
            opts.backend.clone(),
            tables.clone(),
            lifecycle.clone(),
            progress.clone(),
            cancel.clone(),
        )
        .await;
        match ran {
            Ok(_) => {}
            Err(RunError::DeviceFault(e)) => {
                return Err(StudyError::NotAvailable(format!(
                    "the GPU failed ({e}); the study's jobs are back in the queue: resume it with \
                     `flyby study resume {id}`"
                )));
            }
            Err(e) => {
                return Err(match queue.take_fatal() {
                    Some(store_error) => store_error.into(),
                    None => StudyError::NotAvailable(e.to_string()),
                });
            }
        }
        if cancel.load(Ordering::Relaxed) {
            return Err(StudyError::Interrupted { study: id });
        }
        match finish_generation(store, id, &study, g, now_ms()).await? {
            Advance::Finished(done) => progress.generation_done(&done),
            Advance::Raced(step) => progress.race_moved_on(&step),
            Advance::Pending => {
                // Jobs still leased elsewhere or queued for a retry: wait, hand back expired
                // leases, try again.
                tokio::time::sleep(Duration::from_millis(200)).await;
                store.expire_leases(now_ms()).await?;
            }
        }
    }
    Ok(store.study(id).await?)
}
