//! Prometheus metrics (`GET /metrics`, text format), all read from memory at a scrape: jobs by
//! state (counted from the store by the orchestrator every 15 s), workers alive, connections
//! open and refused, claims, lease expiries, completions and failures, and request
//! latency by route, method and status.

use std::sync::atomic::AtomicU64;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct RequestLabels {
    /// The matched route (`/v1/jobs/{id}/complete`), `unmatched` for a 404.
    pub route: String,
    pub method: String,
    pub status: u16,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct StateLabels {
    pub state: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct ReasonLabels {
    /// The limit that turned the connection away (`max_connections`, `max_connections_per_ip`).
    pub reason: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct OutcomeLabels {
    /// requeued | failed
    pub outcome: String,
}

/// The server's metrics.
pub(crate) struct Metrics {
    registry: Registry,
    pub requests: Family<RequestLabels, Histogram>,
    pub jobs: Family<StateLabels, Gauge>,
    pub workers_alive: Gauge,
    pub claims: Counter<u64, AtomicU64>,
    pub empty_claims: Counter<u64, AtomicU64>,
    pub completions: Counter<u64, AtomicU64>,
    pub failures: Counter<u64, AtomicU64>,
    pub lease_expiries: Family<OutcomeLabels, Counter<u64, AtomicU64>>,
    pub generations_finished: Counter<u64, AtomicU64>,
    pub orchestrator_restarts: Counter<u64, AtomicU64>,
    pub connections_open: Gauge,
    pub connections_refused: Family<ReasonLabels, Counter<u64, AtomicU64>>,
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics::new()
    }
}

impl Metrics {
    pub(crate) fn new() -> Metrics {
        let mut registry = Registry::default();
        let requests = Family::<RequestLabels, Histogram>::new_with_constructor(|| {
            // 100 us .. 3.3 s
            Histogram::new(exponential_buckets(0.0001, 2.0, 16))
        });
        registry.register(
            "flyby_http_request_duration_seconds",
            "Request latency by route, method and status",
            requests.clone(),
        );
        let jobs = Family::<StateLabels, Gauge>::default();
        registry.register("flyby_jobs", "Jobs by state (all studies)", jobs.clone());
        let workers_alive = Gauge::default();
        registry.register(
            "flyby_workers_alive",
            "Workers that registered or claimed within the last three leases",
            workers_alive.clone(),
        );
        let claims = Counter::default();
        registry.register("flyby_claims", "Jobs handed to workers", claims.clone());
        let empty_claims = Counter::default();
        registry.register(
            "flyby_empty_claims",
            "Claims that found no job",
            empty_claims.clone(),
        );
        let completions = Counter::default();
        registry.register("flyby_completions", "Results accepted", completions.clone());
        let failures = Counter::default();
        registry.register("flyby_failures", "Failures reported by workers", failures.clone());
        let lease_expiries = Family::<OutcomeLabels, Counter<u64, AtomicU64>>::default();
        registry.register(
            "flyby_lease_expiries",
            "Leases that expired, by what became of the job",
            lease_expiries.clone(),
        );
        let generations_finished = Counter::default();
        registry.register(
            "flyby_generations_finished",
            "Generations finished by the orchestrator",
            generations_finished.clone(),
        );
        let orchestrator_restarts = Counter::default();
        registry.register(
            "flyby_orchestrator_restarts",
            "Times the orchestrator panicked and was started again",
            orchestrator_restarts.clone(),
        );
        let connections_open = Gauge::default();
        registry.register(
            "flyby_connections_open",
            "Client connections open now",
            connections_open.clone(),
        );
        let connections_refused = Family::<ReasonLabels, Counter<u64, AtomicU64>>::default();
        registry.register(
            "flyby_connections_refused",
            "Connections turned away at a limit, by the limit",
            connections_refused.clone(),
        );
        Metrics {
            registry,
            requests,
            jobs,
            workers_alive,
            claims,
            empty_claims,
            completions,
            failures,
            lease_expiries,
            generations_finished,
            orchestrator_restarts,
            connections_open,
            connections_refused,
        }
    }

    /// Jobs by state, as counted from the store (the orchestrator does, now and then).
    pub(crate) fn set_job_counts(&self, counts: impl IntoIterator<Item = (flyby_store::JobState, i64)>) {
        for (state, n) in counts {
            self.jobs
                .get_or_create(&StateLabels {
                    state: state.as_str().to_string(),
                })
                .set(n);
        }
    }

    /// The text exposition.
    pub(crate) fn encode(&self) -> String {
        let mut out = String::new();
        // Writing to a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}
