//! The orchestrator: one task that turns results into generations. After every result (at
//! most every few ms) and on every tick it finishes each running study's generation once all
//! its candidates have results (NSGA-II's `tell`, then the next generation's `ask` as queued
//! jobs, or the study completed at its budget); on every tick it also expires leases. All its
//! state is in the store, so a restarted server carries on where it stopped: [`boot`] first
//! grants every live lease of the previous run one lease period.

use std::collections::HashSet;
use std::sync::Arc;
use std::time::Duration;

use flyby_store::{StoreError, StudyStatus};
use flyby_study::{StudyError, finish_generation, now_ms, running_generation, start_first_generation};

use crate::routes::count_expiries;
use crate::state::{AppState, off_runtime};

/// Results arriving faster than this are handled together.
const COALESCE: Duration = Duration::from_millis(20);

/// How often the WAL is written back into the database file and truncated, so it does not
/// grow for as long as the server runs (SQLite's automatic checkpoints never shrink it).
const CHECKPOINT_EVERY: Duration = Duration::from_secs(300);

/// How often the jobs-by-state gauges of `/metrics` are counted from the store (a scrape reads
/// only memory, so scrapes cost the database nothing however often they come).
const JOB_COUNTS_EVERY: Duration = Duration::from_secs(15);

/// At boot, before the first request and the first tick: every live lease gets at least one
/// lease period from now, with the boot grace (its expiry is not counted against the job's
/// attempts until its holder heartbeats). The workers of the previous run kept training and
/// retrying while the server was down; they now have a lease period to heartbeat or deliver,
/// instead of losing their leases (and their finished results) to expiries of the down time.
pub(crate) async fn boot(st: &AppState) -> Result<(), StoreError> {
    let n = st
        .store
        .grant_boot_grace(now_ms(), st.config.lease_ms as i64)
        .await?;
    tracing::info!(leases = n, "boot: live leases granted one lease period");
    Ok(())
}

/// Runs the orchestrator, and runs it again after a panic (logged, counted in `/metrics` and
/// `/readyz`), a second apart, until it returns (the server is shutting down). All its state
/// is in the store, so a restarted orchestrator carries on where it stopped.
pub(crate) async fn supervised(st: Arc<AppState>) {
    let counted = st.clone();
    supervise(
        move || run(st.clone()),
        move |panic| {
            counted.metrics.orchestrator_restarts.inc();
            counted
                .orchestrator_restarts
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            tracing::error!("the orchestrator panicked ({panic}); restarting it in 1 s");
        },
        Duration::from_secs(1),
    )
    .await
}

/// `task()` on its own tokio task until it returns; after each panic `on_panic(message)`, a
/// pause, and `task()` again.
async fn supervise<F, Fut>(task: F, on_panic: impl Fn(String), pause: Duration)
where
    F: Fn() -> Fut,
    Fut: std::future::Future<Output = ()> + Send + 'static,
{
    loop {
        match tokio::spawn(task()).await {
            Ok(()) => return,
            Err(e) if e.is_panic() => {
                let p = e.into_panic();
                let msg = p
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| p.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "a panic without a message".into());
                on_panic(msg);
                tokio::time::sleep(pause).await;
            }
            // Cancelled: the runtime is going away.
            Err(_) => return,
        }
    }
}

pub(crate) async fn run(st: Arc<AppState>) {
    let mut shutdown = st.shutdown.clone();
    let tick = Duration::from_millis(st.config.tick_ms);
    let mut started: HashSet<i64> = HashSet::new();
    let mut next_tick = tokio::time::Instant::now();
    let mut next_checkpoint = next_tick + CHECKPOINT_EVERY;
    let mut next_count = next_tick;
    loop {
        let now_i = tokio::time::Instant::now();
        // On a tick: expire leases and look at every running study; between ticks only at
        // the studies that had results.
        let all = now_i >= next_tick;
        if all {
            next_tick = now_i + tick;
            // The tick's write (a transaction even when nothing expires) tells readiness
            // whether the database takes writes.
            let wrote = match st.store.expire_leases(now_ms()).await {
                Ok(r) => {
                    if !r.requeued.is_empty() || !r.failed.is_empty() {
                        tracing::warn!(requeued = ?r.requeued, failed = ?r.failed, "leases expired");
                        count_expiries(&st, r.requeued.len(), r.failed.len());
                        st.jobs_ready.notify_waiters();
                    }
                    Ok(())
                }
                Err(e) => {
                    tracing::error!("expiring leases: {e}");
                    Err(e.to_string())
                }
            };
            st.orchestrator_beat(wrote);
            if now_i >= next_count {
                next_count = now_i + JOB_COUNTS_EVERY;
                match st.store.job_counts().await {
                    Ok(counts) => st.metrics.set_job_counts(counts),
                    Err(e) => tracing::warn!("counting jobs for /metrics: {e}"),
                }
            }
            if now_i >= next_checkpoint {
                next_checkpoint = now_i + CHECKPOINT_EVERY;
                match st.store.checkpoint().await {
                    Ok(c) => tracing::debug!(busy = c.busy, frames = c.log_frames, "WAL checkpoint"),
                    Err(e) => tracing::warn!("WAL checkpoint: {e}"),
                }
            }
        }
        let touched = st.take_touched();
        if let Err(e) = pass(&st, &mut started, if all { None } else { Some(&touched) }).await {
            tracing::error!("orchestrator: {e}");
        }
        tokio::select! {
            _ = st.results_arrived.notified() => tokio::time::sleep(COALESCE).await,
            _ = tokio::time::sleep_until(next_tick) => {}
            r = shutdown.changed() => {
                if r.is_err() {
                    return;
                }
            }
        }
        if st.shutting_down() {
            return;
        }
    }
}

/// One look at every running study (`only`: at these).
async fn pass(
    st: &AppState,
    started: &mut HashSet<i64>,
    only: Option<&HashSet<i64>>,
) -> Result<(), StudyError> {
    let ids: Vec<i64> = match only {
        Some(set) => set.iter().copied().collect(),
        None => st
            .store
            .list_studies()
            .await?
            .into_iter()
            .filter(|s| s.status == StudyStatus::Running)
            .map(|s| s.id)
            .collect(),
    };
    for id in ids {
        if let Err(e) = advance(st, id, started).await {
            // One study's trouble does not hold up the others.
            tracing::error!(study = id, "{e}");
        }
    }
    Ok(())
}

async fn advance(st: &AppState, id: i64, started: &mut HashSet<i64>) -> Result<(), StudyError> {
    let study = st.study(id).await?;
    if st.store.study(id).await?.status != StudyStatus::Running {
        return Ok(());
    }
    if !started.contains(&id) {
        // A server killed between storing a study and queuing its first generation.
        start_first_generation(&st.store, id, &study, now_ms()).await?;
        started.insert(id);
    }
    let Some(g) = running_generation(&st.store, id).await? else {
        return Ok(());
    };
    let store = st.store.clone();
    let finished = match off_runtime(async move { finish_generation(&store, id, &study, g, now_ms()).await })
        .await
        .map_err(|e| StudyError::Join(e.0.message))
        .and_then(|r| r)
    {
        Ok(f) => f,
        // The store's errors may pass (busy, I/O): the next look retries. Anything else
        // (inconsistent stored data, the optimizer refusing the results, a panic) would repeat
        // on every look, so the study fails with the reason instead of spinning.
        Err(StudyError::Store(e)) => return Err(StudyError::Store(e)),
        Err(e) => {
            let reason = format!("generation {g} could not be finished: {e}");
            tracing::error!(study = id, "{reason}");
            st.store
                .set_study_status(id, StudyStatus::Failed, Some(&reason), now_ms())
                .await?;
            return Ok(());
        }
    };
    if let flyby_study::Advance::Raced(step) = &finished {
        tracing::info!(
            study = id,
            generation = step.generation,
            rung = step.rung,
            kept = step.kept,
            of = step.of,
            "race moved on"
        );
        st.jobs_ready.notify_waiters();
    }
    if let flyby_study::Advance::Finished(done) = finished {
        st.metrics.generations_finished.inc();
        tracing::info!(
            study = id,
            generation = done.generation,
            hypervolume = ?done.hypervolume,
            front = done.front_size,
            completed = done.study_completed,
            "generation finished"
        );
        st.jobs_ready.notify_waiters();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicU32, Ordering};

    #[tokio::test]
    async fn a_panicking_task_is_restarted_until_it_returns() {
        let runs = Arc::new(AtomicU32::new(0));
        let panics = Arc::new(Mutex::new(Vec::new()));
        let r = runs.clone();
        let p = panics.clone();
        supervise(
            move || {
                let r = r.clone();
                async move {
                    let n = r.fetch_add(1, Ordering::SeqCst);
                    if n < 2 {
                        panic!("pass {n} broke");
                    }
                }
            },
            move |m| p.lock().unwrap().push(m),
            Duration::from_millis(1),
        )
        .await;
        assert_eq!(runs.load(Ordering::SeqCst), 3);
        assert_eq!(*panics.lock().unwrap(), ["pass 0 broke", "pass 1 broke"]);
    }
}
