//! FlyBy persistence: the only crate with SQL.
//!
//! One SQLite file (through sqlx) holds the studies, their generations and
//! candidates, the training job queue with fenced leases, the trained policies,
//! cached rotor tables and the training metrics. Every function takes the time
//! (`now`, unix milliseconds) from the caller, so tests control the clock.
//!
//! The store knows no FlyBy type and makes no optimisation decision: it keeps the
//! text and bytes its callers serialise (`flyby-study` decides what a generation,
//! a candidate or a result means), and no other crate writes SQL. Throughput of the
//! job cycle through the server is in BENCHMARKS.md ("Service").
//!
//! # Opening
//! [`Store::open`] creates a missing (or empty) file, and otherwise first
//! inspects it through a separate read-only connection, writing nothing:
//! - a file that does not start with the SQLite header is [`StoreError::NotOurs`];
//! - an SQLite file with tables but no `app_meta` row saying
//!   `application = 'flyby'` is [`StoreError::NotOurs`] (an SQLite file whose
//!   only table is an empty `_sqlx_migrations`, i.e. a first migration that was
//!   interrupted, counts as new);
//! - a file whose `_sqlx_migrations` lists a version this build does not embed,
//!   or whose `app_meta.schema_version` is above the newest embedded migration,
//!   is [`StoreError::NewerSchema`] ("schema N, this build knows up to M");
//! - a migration row marked unsuccessful is [`StoreError::Corrupt`].
//!
//! A FlyBy file at an older schema is then copied whole to `<file>.schema-<N>.bak` before it
//! is migrated (the rollback). [`Store::open_exclusive`] first takes the file's writer lock
//! (`<file>.lock`), so a second server or a local resume on a served file is refused with
//! [`StoreError::Locked`] naming the holder; [`Store::open_read_only`] migrates nothing and
//! writes nothing (reading commands, backups, checks).
//!
//! Only then is the pool opened (WAL journal, `synchronous = FULL` so an acknowledged commit
//! survives a power loss,
//! `foreign_keys = ON`, `busy_timeout` 10 s, all on `SqliteConnectOptions` so
//! every pooled connection gets them) and the migrations embedded from
//! `migrations/` applied. sqlx runs each migration and its `_sqlx_migrations`
//! row in one transaction, so a database is never half-migrated: a failing
//! migration leaves the file at the previous schema.
//!
//! # Schema (migrations/0001_initial.sql, schema 1)
//! - `app_meta` (one row, `id = 1`): `application = 'flyby'`, `schema_version`
//!   (= the version of the last migration; each migration sets it), `created_at`.
//! - `studies`: `id`, `name`, `config_toml` (as submitted), `config_json`
//!   (normalised), `seed` (u64 as the i64 with the same bits), `population`,
//!   `generations`, `status` (running | completed | failed | cancelled),
//!   `failure_reason`, `reference_point_json`, `optimizer_state_json`,
//!   `created_at`, `updated_at`.
//! - `generations` (PK `study_id, idx`): `status` (running | completed),
//!   `hypervolume` (NULL until given), `candidates` (count inserted),
//!   `started_at`, `completed_at` (set exactly when completed).
//! - `candidates`: `id`, `study_id`, `generation` (FK to generations),
//!   `evo_id` (the optimizer's id, u64 bits, UNIQUE per study), `genome_json`,
//!   `vehicle_json`, `objectives_json` (required once evaluated), `objective_stderr_json`
//!   (each objective's standard error, same keys; NULL before schema 3),
//!   `margins_json`, `metrics_summary_json`, `rank`, `crowding`, `status`
//!   (queued | running | evaluated | infeasible | failed | cancelled),
//!   `failure_reason`, `policy_id` (FK policies), `created_at`, `updated_at`.
//! - `jobs`: `id`, `candidate_id` (UNIQUE: one job per candidate), `study_id`,
//!   `state` (queued | leased | done | failed | cancelled), `attempt` (claims so
//!   far, the fencing token), `max_attempts`, `lease_owner` and
//!   `lease_expires_at` (non-NULL exactly while leased, CHECKed),
//!   `last_error`, `payload_json`, `created_at`, `updated_at`.
//! - `policies`: `id`, `candidate_id` (UNIQUE), `sha256` (hex of `bytes`),
//!   `bytes` (the safetensors file), `created_at`.
//! - `training_metrics` (PK `candidate_id, seq`): `json`, one row per training
//!   update or evaluation of the attempt that completed.
//! - `rotor_tables`: `hash` PK, `bytes`, `created_at`.
//! - `workers`: `id`, `name` UNIQUE, `registered_at`, `last_seen`; schema 2
//!   (migrations/0002_service.sql) adds `cores`, `gpu`, `backend`, `version`, and the
//!   claim's two partial indexes, `jobs_queued` (queued jobs by id) and `jobs_leased`
//!   (leased jobs by expiry).
//! - Schema 4 (migrations/0004_leases.sql) rebuilds `jobs` with `charged` (ended attempts
//!   that count against `max_attempts`; `attempt` may now exceed `max_attempts`),
//!   `last_owner` (the owner of attempt `attempt`, kept after its lease) and `boot_grace`
//!   (1 only on a live lease the server extended at boot); 0001's `jobs_open` index is gone.
//! - Schema 7 (migrations/0007_change_stamps.sql) indexes `candidates` and `jobs` by
//!   `(study_id, updated_at)`, so [`Store::change_stamp`] (polled by live pages) is lookups.
//! - Schema 8 (migrations/0008_racing.sql): racing within a generation. `jobs.rung` (the
//!   rung the job's payload trains; one job per candidate runs once per rung),
//!   `candidates.rung` and `fidelity` (of the stored result; NULL unless raced), and
//!   `rung_results` (PK `candidate_id, rung`: each rung's result, written once in the
//!   completion's transaction). A later rung's policy replaces the rung before's (its digest
//!   stays in that rung's row); training lines of later rungs follow the earlier ones.
//!
//! Every `*_json` column is CHECKed with `json_valid` and holds the text the
//! caller gave, byte for byte (SQL never re-encodes it), so floats survive
//! exactly as the caller's serde_json (with `float_roundtrip`) wrote them.
//!
//! # Invariants
//! - **Transactions.** Every write of more than one statement runs in one
//!   transaction opened with `BEGIN IMMEDIATE` (`Pool::begin_with`): the write
//!   lock is taken up front, so concurrent writers queue on `busy_timeout`
//!   instead of failing with `SQLITE_BUSY` when a deferred read transaction
//!   tries to upgrade. An error anywhere (or a dropped future) rolls the whole
//!   operation back; e.g. a `finish_generation` whose next generation is
//!   refused leaves the finished generation running and the ranks unchanged.
//! - **One writer.** Every write goes through one writer connection, so this
//!   process's writers queue on it in FIFO order instead of sleeping in SQLite's
//!   busy handler; readers have their own pool and run in parallel (WAL).
//! - **Job lifecycle.** queued -> leased (claim: `attempt += 1`, lease set,
//!   `last_owner` set, candidate running) -> done (candidate evaluated) | failed (candidate
//!   failed, reason kept) | queued again (retry, hand-back or expired lease) | cancelled
//!   (study cancelled or failed; candidate cancelled). A raced job past its first rung that
//!   fails for good or is cancelled leaves its candidate evaluated with the rung before's
//!   result.
//!   A claim is one `UPDATE ... WHERE id = COALESCE(lowest queued, lowest expired)
//!   RETURNING` that bumps the attempt: the lowest queued job id of a running study, else
//!   the lowest leased job whose lease has expired (`lease_expires_at < now`) and that has
//!   attempts left. Each probe is a walk of a partial index, so a claim costs the same
//!   whatever the number of finished jobs.
//! - **Two counters.** `attempt` numbers the claims and is the fencing token; `charged`
//!   counts the ended attempts that count against `max_attempts`, and an open job always has
//!   `charged < max_attempts`. A failure is charged or not by whose fault it is
//!   ([`Requeue`]): the candidate's (charged, final), the worker's (charged, requeued while
//!   attempts remain), or nobody's (a hand-back at a stop, a device fault: free, always
//!   requeued). An expired lease is charged (requeued while attempts remain, then the
//!   candidate fails with the reason kept), and so is one taken over by a claim; a released
//!   lease (a local resume) is free. Free requeues have no limit: each needs an outside event
//!   (a stop, a boot, a device fault), so none loops by itself; a candidate that always
//!   crashes the GPU costs a worker restart each time.
//! - **Boot grace.** A server grants every live lease one lease period at boot, before it
//!   serves ([`Store::grant_boot_grace`]): a worker that kept working while the server was
//!   down can still heartbeat or deliver, and a lease nobody heartbeats again expires free.
//!   The first heartbeat ends the grace.
//! - **Fencing.** `heartbeat`, `complete_job` and `fail_job` carry the attempt
//!   number from the claim (and, when given, the lease owner's name) and act
//!   only while the job is leased by that attempt (of that owner); otherwise
//!   [`StoreError::LeaseLost`] and nothing changes. A completion is also accepted from the
//!   latest attempt of a job requeued after it and not claimed again (a finished result is
//!   never dropped for a late delivery), and is idempotent per (job, attempt): the same
//!   attempt completing again answers [`Completion::AlreadyStored`] and changes nothing. A
//!   heartbeat is not revived that way: once the lease ended it is `LeaseLost`.
//! - **Races.** [`Store::advance_race`] moves a generation's kept candidates to the next
//!   rung in one transaction, only when none of its candidates is queued or running, and
//!   bumps each job's attempt so no delivery of the rung before completes the next one.
//!   A raced job that fails for good past its first rung leaves its candidate evaluated
//!   with the stored result, policy and fidelity of the rung before (the job is failed,
//!   its `last_error` the reason).
//! - **Generations.** At most one generation per study is running;
//!   generation indices only grow; a generation completes only when none of
//!   its candidates is queued or running; the study completes in the same
//!   transaction as its last generation.
//! - **Policies** are stored with their sha256, which is checked on every read
//!   ([`StoreError::Corrupt`] on mismatch).
//! - **Terminal studies** (completed, failed, cancelled) accept no change;
//!   failing or cancelling a study cancels its queued and leased jobs.

mod artifacts;
mod candidates;
mod error;
mod generations;
mod info;
mod jobs;
mod lock;
mod open;
mod ops;
mod races;
mod studies;
mod types;
mod workers;

pub use error::{Result, StoreError};
pub use lock::lock_path;
pub use open::{BUSY_TIMEOUT, MIGRATOR, known_schema_version};
pub use ops::{CheckReport, Checkpoint};
pub use types::*;

use sha2::{Digest, Sha256};
use sqlx::sqlite::{SqlitePool, SqliteRow};
use sqlx::{Row, Sqlite, Transaction};
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::Arc;

/// A handle on the database; cheap to clone (the pool is shared).
#[derive(Debug, Clone)]
pub struct Store {
    /// Readers (WAL: they run in parallel with the writer).
    pool: SqlitePool,
    /// The one connection every write goes through: writers of this process queue here, in
    /// FIFO order, instead of in SQLite's busy handler (which sleeps and retries).
    writer: SqlitePool,
    path: Option<Arc<PathBuf>>,
    /// The file name used in errors (`:memory:` for [`Store::open_memory`]).
    label: Arc<PathBuf>,
    /// The writer lock of [`Store::open_exclusive`], released with the last clone.
    lock: Option<Arc<lock::WriterLock>>,
}

fn u64_to_db(v: u64) -> i64 {
    v as i64
}

fn u64_from_db(v: i64) -> u64 {
    v as u64
}

fn sha256_hex(bytes: &[u8]) -> String {
    use std::fmt::Write;
    let digest = Sha256::digest(bytes);
    let mut s = String::with_capacity(64);
    for b in digest {
        let _ = write!(s, "{b:02x}");
    }
    s
}

fn is_unique_violation(e: &sqlx::Error) -> bool {
    e.as_database_error().is_some_and(|d| d.is_unique_violation())
}

impl Store {
    fn e(&self) -> impl Fn(sqlx::Error) -> StoreError + '_ {
        move |source| StoreError::Sqlx {
            path: (*self.label).clone(),
            source,
        }
    }

    fn corrupt(&self, what: impl Into<String>, detail: impl Into<String>) -> StoreError {
        StoreError::Corrupt {
            path: (*self.label).clone(),
            what: what.into(),
            detail: detail.into(),
        }
    }

    fn parse<T: FromStr<Err = ParseStatusError>>(&self, what: &str, s: &str) -> Result<T> {
        s.parse()
            .map_err(|e: ParseStatusError| self.corrupt(what, e.to_string()))
    }

    fn get<'r, T>(&self, row: &'r SqliteRow, col: &str) -> Result<T>
    where
        T: sqlx::Decode<'r, Sqlite> + sqlx::Type<Sqlite>,
    {
        row.try_get(col).map_err(self.e())
    }

    fn get_u32(&self, row: &SqliteRow, col: &str) -> Result<u32> {
        let v: i64 = self.get(row, col)?;
        u32::try_from(v).map_err(|_| self.corrupt(col, format!("{v} is not a u32")))
    }

    fn get_opt_u32(&self, row: &SqliteRow, col: &str) -> Result<Option<u32>> {
        let v: Option<i64> = self.get(row, col)?;
        v.map(|v| u32::try_from(v).map_err(|_| self.corrupt(col, format!("{v} is not a u32"))))
            .transpose()
    }

    /// Opens a `BEGIN IMMEDIATE` transaction (write lock taken up front).
    async fn begin(&self) -> Result<Transaction<'static, Sqlite>> {
        self.writer.begin_with("BEGIN IMMEDIATE").await.map_err(self.e())
    }
}
