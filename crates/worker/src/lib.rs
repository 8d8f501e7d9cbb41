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
//! - **Leases.** Each job's heartbeat runs from its claim until its end is delivered (through
//!   training and through the delivery of its result or failure, for every job of a cohort),
//!   so a lease does not lapse while a result waits for the queue. A heartbeat answered
//!   [`QueueError::LeaseLost`] cancels that job's training and abandons it (another attempt
//!   owns it); transient heartbeat errors are retried. A finished result is always delivered,
//!   even after a lost heartbeat: the queue accepts it while the attempt is still the job's
//!   latest and nobody claimed it again, else refuses it as lease lost.
//! - **Failures.** One place says whose fault a failure is ([`FailKind`]): training errors and
//!   refused results are the candidate's (final: training is deterministic, it would fail
//!   anywhere); a panic is the worker's (back to the queue, counted); a device fault and a
//!   hand-back at a stop are nobody's (back to the queue, not counted). A GPU device fault
//!   also stops the worker ([`RunError::DeviceFault`]) after its jobs are handed back.
//! - **Stopping.** Once the stop flag is set no slot claims again; running training has
//!   [`Options::grace`] to finish and deliver, then it is cancelled and handed back. Deliveries
//!   under way are still tried for [`DELIVERY_BUDGET`]; a result still undelivered then is
//!   dropped and its lease expires (counted).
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
pub use queue::{ClaimedJob, Completed, FailKind, JobQueue, Lease, LeaseToken, QueueError};
