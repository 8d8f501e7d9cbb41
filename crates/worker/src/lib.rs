//! flyby-worker: the one life of a candidate's job, for local runs and remote workers alike.
//!
//! A job is claimed from a [`JobQueue`]; its `CandidateSpec` is read; its rotor table comes
//! from this process's `TableCache`, else the queue, else it is built here (before training)
//! and offered to the queue; its lease is renewed by its own heartbeat task while it trains on
//! tokio's blocking pool; its result is prepared once and delivered until the queue accepts or
//! refuses it. [`run`] drives job slots through that life:
//!
//! - **Batching.** A claim takes up to [`Options::batch`] jobs. On a GPU everything one claim
//!   returned trains as one cohort of agents (`flyby_codesign::train_candidates`), each job
//!   keeping its own lease, heartbeat and result; on the CPU a slot trains its jobs in turn.
//! - **Leases.** A heartbeat answered [`QueueError::LeaseLost`] cancels that job's training
//!   and abandons it (another attempt owns it); transient heartbeat errors are retried.
//! - **Failures.** Training errors are final (training is deterministic: it would fail
//!   anywhere); panics and device faults go back to the queue for another attempt; a GPU device
//!   fault also stops the worker ([`RunError::DeviceFault`]) after its jobs are handed back.
//! - **Stopping.** Once the stop flag is set no slot claims again; running training has
//!   [`Options::grace`] to finish and deliver, then it is cancelled and handed back. Deliveries
//!   under way are still tried for [`DELIVERY_BUDGET`].
//! - **Draining.** With [`Options::drain`] a slot returns when a claim finds nothing (a local
//!   run's generation is then finished by the orchestrator).
//!
//! The queue is the front end's: `flyby-study` implements it over the store (`flyby study
//! run`), `flyby-client` over HTTP (`flyby worker`). This crate does not know SQL, HTTP, a
//! study's generations or its objectives' meaning, and it never depends on flyby-store, sqlx,
//! reqwest or axum. [`Backoff`] is the retry schedule both front ends use.

mod backoff;
mod lifecycle;
mod queue;

pub use backoff::{BACKOFF_BASE, BACKOFF_CAP, Backoff, seed_from_name, sleep_unless};
pub use lifecycle::{
    DELIVERY_BUDGET, Events, JobEnd, MAX_BATCH, MAX_SLOTS, NoEvents, Options, RunError, RunReport,
    TABLE_BUDGET, run,
};
pub use queue::{ClaimedJob, Completed, JobQueue, Lease, QueueError};
