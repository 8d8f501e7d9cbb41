//! The orchestrator: one task that turns results into generations. After every result (at
//! most every few ms) and on every tick it finishes each running study's generation once all
//! its candidates have results (NSGA-II's `tell`, then the next generation's `ask` as queued
//! jobs, or the study completed at its budget); on every tick it also expires leases. All its
//! state is in the store, so a restarted server carries on where it stopped.

use std::collections::HashSet;
use std::sync::Arc;
use std::time::Duration;

use flyby_store::StudyStatus;
use flyby_study::{StudyError, finish_generation, now_ms, running_generation, start_first_generation};

use crate::routes::count_expiries;
use crate::state::AppState;

/// Results arriving faster than this are handled together.
const COALESCE: Duration = Duration::from_millis(20);

pub async fn run(st: Arc<AppState>) {
    let mut shutdown = st.shutdown.clone();
    let tick = Duration::from_millis(st.config.tick_ms);
    let mut started: HashSet<i64> = HashSet::new();
    let mut next_expiry = tokio::time::Instant::now();
    loop {
        let now_i = tokio::time::Instant::now();
        if now_i >= next_expiry {
            next_expiry = now_i + tick;
            match st.store.expire_leases(now_ms()).await {
                Ok(r) => {
                    if !r.requeued.is_empty() || !r.failed.is_empty() {
                        tracing::warn!(requeued = ?r.requeued, failed = ?r.failed, "leases expired");
                        count_expiries(&st, r.requeued.len(), r.failed.len());
                        st.jobs_ready.notify_waiters();
                    }
                }
                Err(e) => tracing::error!("expiring leases: {e}"),
            }
        }
        if let Err(e) = pass(&st, &mut started).await {
            tracing::error!("orchestrator: {e}");
        }
        tokio::select! {
            _ = st.results_arrived.notified() => tokio::time::sleep(COALESCE).await,
            _ = tokio::time::sleep_until(next_expiry) => {}
            _ = shutdown.changed() => {}
        }
        if st.shutting_down() {
            return;
        }
    }
}

/// One look at every running study.
async fn pass(st: &AppState, started: &mut HashSet<i64>) -> Result<(), StudyError> {
    for s in st.store.list_studies().await? {
        if s.status != StudyStatus::Running {
            continue;
        }
        if let Err(e) = advance(st, s.id, started).await {
            // One study's trouble does not hold up the others.
            tracing::error!(study = s.id, "{e}");
        }
    }
    Ok(())
}

async fn advance(st: &AppState, id: i64, started: &mut HashSet<i64>) -> Result<(), StudyError> {
    let study = st.study(id).await?;
    if started.insert(id) {
        // A server killed between storing a study and queuing its first generation.
        start_first_generation(&st.store, id, &study, now_ms()).await?;
    }
    let Some(g) = running_generation(&st.store, id).await? else {
        return Ok(());
    };
    if let Some(done) = finish_generation(&st.store, id, &study, g, now_ms()).await? {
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
