//! The state every request shares.

use std::collections::HashMap;
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::{Arc, Mutex};

use flyby_codesign::Study;
use flyby_store::Store;
use tokio::sync::{Notify, watch};

use crate::config::Config;
use crate::error::AppError;
use crate::metrics::Metrics;

/// The orchestrator may take this long over one pass (a generation's NSGA-II step and its
/// rotor solves) before readiness fails, ms; four ticks come on top.
const ORCHESTRATOR_STALL_MS: i64 = 60_000;

pub(crate) struct AppState {
    pub store: Store,
    pub config: Config,
    pub metrics: Metrics,
    /// Validated study files by id (a study's file never changes once stored).
    studies: Mutex<HashMap<i64, Arc<Study>>>,
    /// The rotor tables the jobs queued so far need: key -> a vehicle with that rotor, and the
    /// last job id read into it.
    table_needs: tokio::sync::Mutex<(HashMap<flyby_sim::TableKey, Arc<flyby_sim::VehicleSpec>>, i64)>,
    /// Registered workers: id -> who it is, and its last request (unix ms).
    workers: Mutex<HashMap<i64, (KnownWorker, i64)>>,
    /// Woken when jobs are queued (new study, next generation, requeue): waiting claims retry.
    pub jobs_ready: Notify,
    /// Woken when a result or failure arrives: the orchestrator looks for finished generations.
    pub results_arrived: Notify,
    /// Studies with results since the orchestrator last looked.
    touched: Mutex<std::collections::HashSet<i64>>,
    /// `true` once the server is shutting down.
    pub shutdown: watch::Receiver<bool>,
    /// Unix ms when the orchestrator last came round its loop.
    pub orchestrator_seen: AtomicI64,
    /// The last write the orchestrator made failed, with this error (`None`: it succeeded).
    pub write_failure: Mutex<Option<String>>,
    /// Times the orchestrator panicked and was started again.
    pub orchestrator_restarts: std::sync::atomic::AtomicU64,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl AppState {
    pub(crate) fn new(store: Store, config: Config, shutdown: watch::Receiver<bool>) -> AppState {
        AppState {
            store,
            config,
            metrics: Metrics::new(),
            studies: Mutex::new(HashMap::new()),
            workers: Mutex::new(HashMap::new()),
            table_needs: tokio::sync::Mutex::new((HashMap::new(), 0)),
            jobs_ready: Notify::new(),
            results_arrived: Notify::new(),
            touched: Mutex::new(std::collections::HashSet::new()),
            shutdown,
            orchestrator_seen: AtomicI64::new(flyby_study::now_ms()),
            write_failure: Mutex::new(None),
            orchestrator_restarts: std::sync::atomic::AtomicU64::new(0),
        }
    }

    /// The study's validated file, loaded once.
    pub(crate) async fn study(&self, id: i64) -> Result<Arc<Study>, flyby_study::StudyError> {
        if let Some(s) = lock(&self.studies).get(&id) {
            return Ok(s.clone());
        }
        let (_, study) = flyby_study::load_study(&self.store, id).await?;
        let study = Arc::new(study);
        lock(&self.studies).insert(id, study.clone());
        Ok(study)
    }

    pub(crate) fn remember_study(&self, id: i64, study: Study) {
        lock(&self.studies).insert(id, Arc::new(study));
    }

    pub(crate) fn remember_worker(&self, id: i64, name: &str, version: &str, now: i64) {
        let known = KnownWorker {
            name: Arc::from(name),
            version: Arc::from(version),
        };
        lock(&self.workers).insert(id, (known, now));
    }

    /// Registered worker `id` (its name is the lease owner), noting that it was seen `now`;
    /// `unknown_worker` if it never registered.
    pub(crate) async fn worker(&self, id: i64, now: i64) -> Result<KnownWorker, AppError> {
        if let Some(e) = lock(&self.workers).get_mut(&id) {
            e.1 = now;
            return Ok(e.0.clone());
        }
        match self.store.worker(id).await? {
            Some(w) => {
                let known = KnownWorker {
                    name: Arc::from(w.info.name.as_str()),
                    version: Arc::from(w.info.version.as_deref().unwrap_or("unknown")),
                };
                lock(&self.workers).insert(id, (known.clone(), now));
                Ok(known)
            }
            None => Err(AppError::new(
                flyby_api::ErrorCode::UnknownWorker,
                format!("worker {id} is not registered (POST /v1/workers/register first)"),
            )),
        }
    }

    /// A vehicle of a job this server queued whose rotor table is `key` (`None`: no job needs
    /// it). Reads the jobs queued since the last call.
    pub(crate) async fn table_need(
        &self,
        key: &flyby_sim::TableKey,
    ) -> Result<Option<Arc<flyby_sim::VehicleSpec>>, AppError> {
        let mut g = self.table_needs.lock().await;
        if let Some(v) = g.0.get(key) {
            return Ok(Some(v.clone()));
        }
        loop {
            let page = self.store.job_payloads_after(g.1, 1_000).await?;
            let Some(&(last, _)) = page.last() else {
                break;
            };
            for (_, payload) in &page {
                // a payload is a CandidateSpec (the orchestrator wrote it); one that does not
                // read needs no table anyone could upload
                let Ok(spec) = serde_json::from_str::<flyby_codesign::CandidateSpec>(payload) else {
                    continue;
                };
                if let Ok(k) = spec.vehicle.rotor_table_key() {
                    g.0.entry(k).or_insert_with(|| Arc::new(spec.vehicle));
                }
            }
            g.1 = last;
        }
        Ok(g.0.get(key).cloned())
    }

    /// The name of registered worker `id` (the lease owner); see [`AppState::worker`].
    pub(crate) async fn worker_name(&self, id: i64, now: i64) -> Result<Arc<str>, AppError> {
        Ok(self.worker(id, now).await?.name)
    }

    /// When each worker this process knows made its last request (unix ms), by id.
    pub(crate) fn workers_last_seen(&self) -> HashMap<i64, i64> {
        lock(&self.workers).iter().map(|(id, (_, t))| (*id, *t)).collect()
    }

    /// Workers that made a request at or after `since` (unix ms).
    pub(crate) fn workers_seen_since(&self, since: i64) -> usize {
        lock(&self.workers).values().filter(|(_, t)| *t >= since).count()
    }

    /// A result or failure of study `id` arrived (or the study is new): wake the orchestrator.
    pub(crate) fn touch_study(&self, id: i64) {
        lock(&self.touched).insert(id);
        self.results_arrived.notify_one();
    }

    /// The studies touched since the last call.
    pub(crate) fn take_touched(&self) -> std::collections::HashSet<i64> {
        std::mem::take(&mut *lock(&self.touched))
    }

    /// The orchestrator came round its loop (its write was `wrote`).
    pub(crate) fn orchestrator_beat(&self, wrote: Result<(), String>) {
        self.orchestrator_seen
            .store(flyby_study::now_ms(), Ordering::Relaxed);
        *lock(&self.write_failure) = wrote.err();
    }

    /// Why the server is not ready to take work (`None`: it is), and since when the
    /// orchestrator last came round, ms.
    pub(crate) fn not_ready(&self) -> (Option<String>, i64) {
        let ago = flyby_study::now_ms() - self.orchestrator_seen.load(Ordering::Relaxed);
        if self.shutting_down() {
            return (Some("shutting down".into()), ago);
        }
        if let Some(e) = lock(&self.write_failure).as_ref() {
            return (Some(format!("the database refused the last write: {e}")), ago);
        }
        let stalled = ORCHESTRATOR_STALL_MS + 4 * self.config.tick_ms as i64;
        if ago > stalled {
            return (
                Some(format!(
                    "the orchestrator has not come round for {} s (more than {} s)",
                    ago / 1000,
                    stalled / 1000
                )),
                ago,
            );
        }
        (None, ago)
    }

    pub(crate) fn shutting_down(&self) -> bool {
        *self.shutdown.borrow()
    }
}

/// Runs `f` on the blocking pool (with the runtime's handle, so it may still await the store):
/// for work that computes for a long time between awaits (a generation's NSGA-II step and the
/// next batch's rotor and motor solves), which must not stall the threads serving requests.
pub(crate) async fn off_runtime<F, T>(f: F) -> Result<T, AppError>
where
    F: std::future::Future<Output = T> + Send + 'static,
    T: Send + 'static,
{
    let handle = tokio::runtime::Handle::current();
    tokio::task::spawn_blocking(move || handle.block_on(f))
        .await
        .map_err(|e| AppError::new(flyby_api::ErrorCode::Internal, format!("background task: {e}")))
}

/// A registered worker as the server remembers it.
#[derive(Clone, Debug)]
pub(crate) struct KnownWorker {
    /// Its registered name: the owner of its leases, and `completed_by` of its results.
    pub name: Arc<str>,
    /// The version it registered with.
    pub version: Arc<str>,
}
