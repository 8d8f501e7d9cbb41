//! flyby-client: FlyBy's HTTP client. It talks to a FlyBy server over HTTP only (no store, no
//! SQL); the wire types are `flyby-api`'s, the study reports `flyby-study`'s.
//!
//! - [`Client`]: one typed async method per endpoint (`/v1` user and worker routes,
//!   `/healthz`, `/metrics`, `/openapi.json`), bearer-token auth, timeouts on every request
//!   (connect [`CONNECT_TIMEOUT`], request [`REQUEST_TIMEOUT`], a claim its wait plus
//!   [`CLAIM_SLACK`]); errors are [`ClientError`]s that say whether a retry may help
//!   ([`ClientError::is_transient`]).
//! - [`Retry`]: a request again while it fails transiently, with `flyby_worker::Backoff`
//!   between tries, bounded by a deadline or a stop flag; used by the worker and the CLI.
//! - [`run_worker`]: the worker daemon behind `flyby worker` ([`WorkerOptions`],
//!   [`WorkerReport`]): `flyby-worker`'s job lifecycle over [`HttpQueue`].
//! - [`service_level`]: `flyby bench service`, a load generator of simulated workers against a
//!   real server process.

mod bench;
mod client;
mod error;
mod retry;
mod worker;

pub use bench::{BenchError, EndpointLatency, ServiceBenchLevel, ServiceBenchOptions, service_level};
pub use client::{CLAIM_SLACK, CONNECT_TIMEOUT, Client, ParetoFormat, REQUEST_TIMEOUT, validate_server_url};
pub use error::{ClientError, TransportError, TransportKind};
pub use retry::Retry;
pub use worker::{
    BackendChoice, CLAIM_WAIT_MS, HttpQueue, MAX_CONCURRENCY, WorkerError, WorkerOptions, WorkerReport,
    complete_request, default_worker_name, run_worker,
};
