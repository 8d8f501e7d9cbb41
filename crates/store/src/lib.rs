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
//! Only then is the pool opened (WAL journal, `synchronous = NORMAL`,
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
//!   `vehicle_json`, `objectives_json` (required once evaluated),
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
//!   candidate running) -> done (candidate evaluated) | failed (candidate
//!   failed, reason kept) | queued again (retry or expired lease, attempts
//!   left) | cancelled (study cancelled or failed; candidate cancelled).
//!   A claim is one `UPDATE ... WHERE id = COALESCE(lowest queued, lowest expired)
//!   RETURNING` that bumps the attempt: the lowest queued job id of a running study, else
//!   the lowest leased job whose lease has expired (`lease_expires_at < now`) and that has
//!   attempts left. Each probe is a walk of a partial index, so a claim costs the same
//!   whatever the number of finished jobs. An expired or released lease requeues the job
//!   while attempts remain; then the candidate fails with the reason kept.
//! - **Fencing.** `heartbeat`, `complete_job` and `fail_job` carry the attempt
//!   number from the claim (and, when given, the lease owner's name) and act
//!   only while the job is leased by that attempt (of that owner); otherwise
//!   [`StoreError::LeaseLost`] and nothing changes.
//! - **Generations.** At most one generation per study is running;
//!   generation indices only grow; a generation completes only when none of
//!   its candidates is queued or running; the study completes in the same
//!   transaction as its last generation.
//! - **Policies** are stored with their sha256, which is checked on every read
//!   ([`StoreError::Corrupt`] on mismatch).
//! - **Terminal studies** (completed, failed, cancelled) accept no change;
//!   failing or cancelling a study cancels its queued and leased jobs.

mod error;
mod types;

pub use error::{Result, StoreError};
pub use types::*;

use error::invalid;
use sha2::{Digest, Sha256};
use sqlx::migrate::Migrator;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteConnection, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteRow,
    SqliteSynchronous,
};
use sqlx::{Connection, Row, Sqlite, Transaction};
use std::collections::BTreeSet;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

/// The migrations under `migrations/`, embedded at build time.
pub static MIGRATOR: Migrator = sqlx::migrate!("../../migrations");

/// How long a statement waits for another writer's lock.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(10);

/// Pool size for a file database (WAL: readers run in parallel, writers queue).
const MAX_CONNECTIONS: u32 = 8;

const SQLITE_HEADER: &[u8; 16] = b"SQLite format 3\0";

/// The newest schema version this build knows (the last embedded migration).
pub fn known_schema_version() -> i64 {
    MIGRATOR.iter().map(|m| m.version).max().unwrap_or(0)
}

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

const SELECT_CANDIDATE: &str = "SELECT c.id, c.study_id, c.generation, c.evo_id, c.genome_json, \
     c.vehicle_json, c.objectives_json, c.margins_json, c.metrics_summary_json, c.rank, \
     c.crowding, c.status, c.failure_reason, c.policy_id, c.created_at, c.updated_at, \
     j.id AS job_id, j.state AS job_state, j.attempt, j.max_attempts, j.lease_owner, \
     j.lease_expires_at, j.last_error \
     FROM candidates c LEFT JOIN jobs j ON j.candidate_id = c.id";

impl Store {
    /// Opens (creating if missing) the database at `path`: refuses a file
    /// that is not ours or has a newer schema before writing anything, then
    /// applies the embedded migrations.
    pub async fn open(path: &Path) -> Result<Store> {
        inspect(path).await?;
        let label = Arc::new(path.to_path_buf());
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .foreign_keys(true)
            .busy_timeout(BUSY_TIMEOUT);
        let connect = |n: u32| {
            SqlitePoolOptions::new()
                .max_connections(n)
                .acquire_timeout(BUSY_TIMEOUT * 3)
                .connect_with(options.clone())
        };
        let sqlx_err = |source| StoreError::Sqlx {
            path: path.to_path_buf(),
            source,
        };
        let writer = connect(1).await.map_err(sqlx_err)?;
        let pool = connect(MAX_CONNECTIONS).await.map_err(sqlx_err)?;
        let store = Store {
            pool,
            writer,
            path: Some(label.clone()),
            label,
        };
        store.migrate().await?;
        Ok(store)
    }

    /// A fresh in-memory database (one connection kept open for the pool's
    /// life, so the data lives as long as the handle and its clones).
    pub async fn open_memory() -> Result<Store> {
        let label = Arc::new(PathBuf::from(":memory:"));
        let options = SqliteConnectOptions::from_str("sqlite::memory:")
            .map_err(|source| StoreError::Sqlx {
                path: (*label).clone(),
                source,
            })?
            .foreign_keys(true)
            .busy_timeout(BUSY_TIMEOUT);
        let pool = SqlitePoolOptions::new()
            .max_connections(1)
            .min_connections(1)
            .idle_timeout(None)
            .max_lifetime(None)
            .connect_with(options)
            .await
            .map_err(|source| StoreError::Sqlx {
                path: (*label).clone(),
                source,
            })?;
        let store = Store {
            writer: pool.clone(),
            pool,
            path: None,
            label,
        };
        store.migrate().await?;
        Ok(store)
    }

    /// The database file; `None` for an in-memory store.
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref().map(PathBuf::as_path)
    }

    /// Closes every connection of the pool (all clones of this handle stop
    /// working). In WAL mode the last close checkpoints the log into the file.
    pub async fn close(&self) {
        self.pool.close().await;
        self.writer.close().await;
    }

    async fn migrate(&self) -> Result<()> {
        let first = MIGRATOR.run(&self.writer).await;
        if let Err(first) = first {
            // Two processes creating the same new file race on the first
            // migration; the loser finds it applied when it looks again.
            tracing::debug!(path = %self.label.display(), error = %first, "migration failed, retrying once");
            MIGRATOR
                .run(&self.writer)
                .await
                .map_err(|source| StoreError::Migrate {
                    path: (*self.label).clone(),
                    source,
                })?;
        }
        let row = sqlx::query("SELECT application, schema_version FROM app_meta WHERE id = 1")
            .fetch_optional(&self.pool)
            .await
            .map_err(self.e())?;
        let known = known_schema_version();
        match row {
            Some(row) => {
                let app: String = row.try_get("application").map_err(self.e())?;
                let version: i64 = row.try_get("schema_version").map_err(self.e())?;
                if app != "flyby" || version != known {
                    return Err(self.corrupt(
                        "app_meta",
                        format!(
                            "after migrating: application {app:?}, schema {version}, expected flyby schema {known}"
                        ),
                    ));
                }
                Ok(())
            }
            None => Err(self.corrupt("app_meta", "no row after migrating")),
        }
    }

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

    /// Connection settings and schema version as the database reports them.
    pub async fn info(&self) -> Result<StoreInfo> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        let journal_mode: String = sqlx::query_scalar("PRAGMA journal_mode")
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        let foreign_keys: i64 = sqlx::query_scalar("PRAGMA foreign_keys")
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        let synchronous: i64 = sqlx::query_scalar("PRAGMA synchronous")
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        let busy_timeout_ms: i64 = sqlx::query_scalar("PRAGMA busy_timeout")
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        let schema_version: i64 = sqlx::query_scalar("SELECT schema_version FROM app_meta WHERE id = 1")
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        let sqlite_version: String = sqlx::query_scalar("SELECT sqlite_version()")
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        Ok(StoreInfo {
            path: self.path().map(Path::to_path_buf),
            journal_mode,
            foreign_keys: foreign_keys != 0,
            synchronous,
            busy_timeout_ms,
            schema_version,
            sqlite_version,
        })
    }

    // ----- studies -----

    /// Inserts a running study; returns its id.
    pub async fn create_study(&self, s: &NewStudy) -> Result<i64> {
        if s.population == 0 {
            return Err(invalid("new study", "population must be at least 1"));
        }
        let reference = match &s.reference_point {
            Some(r) => {
                if let Some(x) = r.iter().find(|x| !x.is_finite()) {
                    return Err(invalid(
                        "new study",
                        format!("reference point has a non-finite value {x}"),
                    ));
                }
                Some(serde_json::to_string(r).map_err(|e| invalid("reference point", e.to_string()))?)
            }
            None => None,
        };
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO studies (name, config_toml, config_json, seed, population, generations, \
             status, reference_point_json, optimizer_state_json, created_at, updated_at) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, 'running', ?7, ?8, ?9, ?9) RETURNING id",
        )
        .bind(&s.name)
        .bind(&s.config_toml)
        .bind(&s.config_json)
        .bind(u64_to_db(s.seed))
        .bind(i64::from(s.population))
        .bind(i64::from(s.generations))
        .bind(reference)
        .bind(&s.optimizer_state_json)
        .bind(s.now)
        .fetch_one(&self.writer)
        .await
        .map_err(self.e())?;
        Ok(id)
    }

    /// Every study, oldest first.
    pub async fn list_studies(&self) -> Result<Vec<StudySummary>> {
        let rows = sqlx::query(
            "SELECT id, name, status, population, generations, created_at, updated_at \
             FROM studies ORDER BY id",
        )
        .fetch_all(&self.pool)
        .await
        .map_err(self.e())?;
        rows.iter()
            .map(|row| {
                Ok(StudySummary {
                    id: self.get(row, "id")?,
                    name: self.get(row, "name")?,
                    status: self.parse("studies.status", &self.get::<String>(row, "status")?)?,
                    population: self.get_u32(row, "population")?,
                    generations: self.get_u32(row, "generations")?,
                    created_at: self.get(row, "created_at")?,
                    updated_at: self.get(row, "updated_at")?,
                })
            })
            .collect()
    }

    /// One study with its progress counts; `NotFound` if there is none.
    pub async fn study(&self, id: i64) -> Result<StudyRow> {
        let row = sqlx::query(
            "SELECT s.*, \
             (SELECT count(*) FROM generations g WHERE g.study_id = s.id AND g.status = 'completed') \
               AS generations_completed, \
             (SELECT count(*) FROM candidates c WHERE c.study_id = s.id \
               AND c.status IN ('evaluated', 'infeasible', 'failed')) AS candidates_evaluated \
             FROM studies s WHERE s.id = ?1",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await
        .map_err(self.e())?
        .ok_or(StoreError::NotFound { what: "study", id })?;
        let reference: Option<String> = self.get(&row, "reference_point_json")?;
        let reference_point = reference
            .map(|r| {
                serde_json::from_str::<Vec<f64>>(&r)
                    .map_err(|e| self.corrupt("studies.reference_point_json", e.to_string()))
            })
            .transpose()?;
        let candidates_evaluated: i64 = self.get(&row, "candidates_evaluated")?;
        Ok(StudyRow {
            id: self.get(&row, "id")?,
            name: self.get(&row, "name")?,
            config_toml: self.get(&row, "config_toml")?,
            config_json: self.get(&row, "config_json")?,
            seed: u64_from_db(self.get(&row, "seed")?),
            population: self.get_u32(&row, "population")?,
            generations: self.get_u32(&row, "generations")?,
            status: self.parse("studies.status", &self.get::<String>(&row, "status")?)?,
            failure_reason: self.get(&row, "failure_reason")?,
            reference_point,
            optimizer_state_json: self.get(&row, "optimizer_state_json")?,
            created_at: self.get(&row, "created_at")?,
            updated_at: self.get(&row, "updated_at")?,
            generations_completed: self.get_u32(&row, "generations_completed")?,
            candidates_evaluated: candidates_evaluated as u64,
        })
    }

    async fn study_status(&self, conn: &mut SqliteConnection, id: i64) -> Result<StudyStatus> {
        let s: Option<String> = sqlx::query_scalar("SELECT status FROM studies WHERE id = ?1")
            .bind(id)
            .fetch_optional(&mut *conn)
            .await
            .map_err(self.e())?;
        let s = s.ok_or(StoreError::NotFound { what: "study", id })?;
        self.parse("studies.status", &s)
    }

    async fn require_running(&self, conn: &mut SqliteConnection, id: i64) -> Result<()> {
        let status = self.study_status(conn, id).await?;
        if status != StudyStatus::Running {
            return Err(invalid(
                format!("study {id}"),
                format!("is {status}, not running"),
            ));
        }
        Ok(())
    }

    /// Moves a running study to `status` (same status again: no change).
    /// A terminal study accepts no change. Completing requires that no job is
    /// queued or leased; failing or cancelling cancels those jobs (and their
    /// candidates) in the same transaction. `reason` is stored as
    /// `failure_reason`.
    pub async fn set_study_status(
        &self,
        id: i64,
        status: StudyStatus,
        reason: Option<&str>,
        now: i64,
    ) -> Result<()> {
        let mut tx = self.begin().await?;
        let current = self.study_status(&mut tx, id).await?;
        if current == status {
            return Ok(());
        }
        if current.is_terminal() {
            return Err(invalid(
                format!("study {id}"),
                format!("is {current}; cannot become {status}"),
            ));
        }
        match status {
            StudyStatus::Running => unreachable!("current is running and differs from status"),
            StudyStatus::Completed => {
                let open: i64 = sqlx::query_scalar(
                    "SELECT count(*) FROM jobs WHERE study_id = ?1 AND state IN ('queued', 'leased')",
                )
                .bind(id)
                .fetch_one(&mut *tx)
                .await
                .map_err(self.e())?;
                if open > 0 {
                    return Err(invalid(
                        format!("study {id}"),
                        format!("cannot complete: {open} jobs are still queued or leased"),
                    ));
                }
            }
            StudyStatus::Failed | StudyStatus::Cancelled => {
                sqlx::query(
                    "UPDATE candidates SET status = 'cancelled', updated_at = ?2 WHERE id IN \
                     (SELECT candidate_id FROM jobs WHERE study_id = ?1 AND state IN ('queued', 'leased'))",
                )
                .bind(id)
                .bind(now)
                .execute(&mut *tx)
                .await
                .map_err(self.e())?;
                sqlx::query(
                    "UPDATE jobs SET state = 'cancelled', lease_owner = NULL, lease_expires_at = NULL, \
                     updated_at = ?2 WHERE study_id = ?1 AND state IN ('queued', 'leased')",
                )
                .bind(id)
                .bind(now)
                .execute(&mut *tx)
                .await
                .map_err(self.e())?;
            }
        }
        sqlx::query("UPDATE studies SET status = ?2, failure_reason = ?3, updated_at = ?4 WHERE id = ?1")
            .bind(id)
            .bind(status.as_str())
            .bind(reason)
            .bind(now)
            .execute(&mut *tx)
            .await
            .map_err(self.e())?;
        tx.commit().await.map_err(self.e())
    }

    /// Cancels a running study and its queued/leased jobs in one transaction
    /// (already cancelled: no change; completed or failed: `InvalidState`).
    pub async fn cancel_study(&self, id: i64, now: i64) -> Result<()> {
        self.set_study_status(id, StudyStatus::Cancelled, None, now).await
    }

    // ----- generations -----

    /// One transaction: inserts generation `idx`, its candidates, a queued job
    /// for each queued candidate, and stores `optimizer_state_json` on the
    /// study. `InvalidState` if the study is not running, the generation
    /// exists, another generation is running or has a higher index, an
    /// `evo_id` is already used in the study, or a candidate's status is
    /// neither queued nor infeasible.
    #[allow(clippy::too_many_arguments)]
    pub async fn start_generation(
        &self,
        study: i64,
        idx: u32,
        optimizer_state_json: &str,
        candidates: &[NewCandidate],
        max_attempts: u32,
        now: i64,
    ) -> Result<Vec<CandidateRef>> {
        let mut tx = self.begin().await?;
        self.require_running(&mut tx, study).await?;
        let refs = self
            .insert_generation(&mut tx, study, idx, candidates, max_attempts, now)
            .await?;
        self.set_optimizer_state(&mut tx, study, optimizer_state_json, now)
            .await?;
        tx.commit().await.map_err(self.e())?;
        Ok(refs)
    }

    async fn set_optimizer_state(
        &self,
        conn: &mut SqliteConnection,
        study: i64,
        state: &str,
        now: i64,
    ) -> Result<()> {
        sqlx::query("UPDATE studies SET optimizer_state_json = ?2, updated_at = ?3 WHERE id = ?1")
            .bind(study)
            .bind(state)
            .bind(now)
            .execute(&mut *conn)
            .await
            .map_err(self.e())?;
        Ok(())
    }

    async fn insert_generation(
        &self,
        conn: &mut SqliteConnection,
        study: i64,
        idx: u32,
        candidates: &[NewCandidate],
        max_attempts: u32,
        now: i64,
    ) -> Result<Vec<CandidateRef>> {
        let what = || format!("generation {idx} of study {study}");
        if max_attempts == 0 {
            return Err(invalid(what(), "max_attempts must be at least 1"));
        }
        let existing = sqlx::query("SELECT idx, status FROM generations WHERE study_id = ?1 ORDER BY idx")
            .bind(study)
            .fetch_all(&mut *conn)
            .await
            .map_err(self.e())?;
        for row in &existing {
            let i = self.get_u32(row, "idx")?;
            let status: GenerationStatus =
                self.parse("generations.status", &self.get::<String>(row, "status")?)?;
            if i == idx {
                return Err(invalid(what(), "already exists"));
            }
            if i > idx {
                return Err(invalid(what(), format!("generation {i} already exists")));
            }
            if status == GenerationStatus::Running {
                return Err(invalid(what(), format!("generation {i} is still running")));
            }
        }
        sqlx::query(
            "INSERT INTO generations (study_id, idx, status, candidates, started_at) \
             VALUES (?1, ?2, 'running', ?3, ?4)",
        )
        .bind(study)
        .bind(i64::from(idx))
        .bind(candidates.len() as i64)
        .bind(now)
        .execute(&mut *conn)
        .await
        .map_err(self.e())?;
        let mut refs = Vec::with_capacity(candidates.len());
        for c in candidates {
            if !matches!(c.status, CandidateStatus::Queued | CandidateStatus::Infeasible) {
                return Err(invalid(
                    what(),
                    format!(
                        "candidate evo_id {} has status {}; a new candidate is queued or infeasible",
                        c.evo_id, c.status
                    ),
                ));
            }
            let candidate_id: i64 = sqlx::query_scalar(
                "INSERT INTO candidates (study_id, generation, evo_id, genome_json, vehicle_json, \
                 margins_json, status, failure_reason, created_at, updated_at) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?9) RETURNING id",
            )
            .bind(study)
            .bind(i64::from(idx))
            .bind(u64_to_db(c.evo_id))
            .bind(&c.genome_json)
            .bind(&c.vehicle_json)
            .bind(&c.margins_json)
            .bind(c.status.as_str())
            .bind(&c.failure_reason)
            .bind(now)
            .fetch_one(&mut *conn)
            .await
            .map_err(|e| {
                if is_unique_violation(&e) {
                    invalid(
                        what(),
                        format!("evo_id {} is already used in the study", c.evo_id),
                    )
                } else {
                    self.e()(e)
                }
            })?;
            let job_id = if c.status == CandidateStatus::Queued {
                let id: i64 = sqlx::query_scalar(
                    "INSERT INTO jobs (candidate_id, study_id, state, attempt, max_attempts, \
                     payload_json, created_at, updated_at) \
                     VALUES (?1, ?2, 'queued', 0, ?3, ?4, ?5, ?5) RETURNING id",
                )
                .bind(candidate_id)
                .bind(study)
                .bind(i64::from(max_attempts))
                .bind(&c.payload_json)
                .bind(now)
                .fetch_one(&mut *conn)
                .await
                .map_err(self.e())?;
                Some(id)
            } else {
                None
            };
            refs.push(CandidateRef {
                candidate_id,
                evo_id: c.evo_id,
                job_id,
            });
        }
        Ok(refs)
    }

    /// One transaction: generation `idx` -> completed with `hypervolume`;
    /// rank and crowding set for the given candidates (by candidate id, any
    /// generation of the study); the optimizer state stored; then either
    /// generation `idx + 1` started exactly as [`Store::start_generation`]
    /// (`next`), or the study completed (`None`). `InvalidState` if the
    /// generation is not running or still has queued/running candidates;
    /// `NotFound` for a candidate id not in the study. Any error leaves
    /// everything as it was.
    #[allow(clippy::too_many_arguments)]
    pub async fn finish_generation(
        &self,
        study: i64,
        idx: u32,
        hypervolume: Option<f64>,
        ranks: &[(i64, Option<u32>, Option<f64>)],
        optimizer_state_json: &str,
        next: Option<(&[NewCandidate], u32)>,
        now: i64,
    ) -> Result<Vec<CandidateRef>> {
        let what = || format!("generation {idx} of study {study}");
        if hypervolume.is_some_and(f64::is_nan) {
            return Err(invalid(what(), "hypervolume is NaN"));
        }
        let mut tx = self.begin().await?;
        self.require_running(&mut tx, study).await?;
        let status: Option<String> =
            sqlx::query_scalar("SELECT status FROM generations WHERE study_id = ?1 AND idx = ?2")
                .bind(study)
                .bind(i64::from(idx))
                .fetch_optional(&mut *tx)
                .await
                .map_err(self.e())?;
        let status: GenerationStatus = match status {
            Some(s) => self.parse("generations.status", &s)?,
            None => return Err(invalid(what(), "does not exist")),
        };
        if status != GenerationStatus::Running {
            return Err(invalid(what(), format!("is {status}, not running")));
        }
        let open: i64 = sqlx::query_scalar(
            "SELECT count(*) FROM candidates WHERE study_id = ?1 AND generation = ?2 \
             AND status IN ('queued', 'running')",
        )
        .bind(study)
        .bind(i64::from(idx))
        .fetch_one(&mut *tx)
        .await
        .map_err(self.e())?;
        if open > 0 {
            return Err(invalid(
                what(),
                format!("{open} candidates are still queued or running"),
            ));
        }
        sqlx::query(
            "UPDATE generations SET status = 'completed', hypervolume = ?3, completed_at = ?4 \
             WHERE study_id = ?1 AND idx = ?2",
        )
        .bind(study)
        .bind(i64::from(idx))
        .bind(hypervolume)
        .bind(now)
        .execute(&mut *tx)
        .await
        .map_err(self.e())?;
        for &(candidate, rank, crowding) in ranks {
            if crowding.is_some_and(f64::is_nan) {
                return Err(invalid(
                    format!("candidate {candidate}"),
                    "crowding distance is NaN",
                ));
            }
            let done = sqlx::query(
                "UPDATE candidates SET rank = ?3, crowding = ?4, updated_at = ?5 \
                 WHERE id = ?1 AND study_id = ?2",
            )
            .bind(candidate)
            .bind(study)
            .bind(rank.map(i64::from))
            .bind(crowding)
            .bind(now)
            .execute(&mut *tx)
            .await
            .map_err(self.e())?;
            if done.rows_affected() == 0 {
                return Err(StoreError::NotFound {
                    what: "candidate of this study",
                    id: candidate,
                });
            }
        }
        self.set_optimizer_state(&mut tx, study, optimizer_state_json, now)
            .await?;
        let refs = match next {
            Some((candidates, max_attempts)) => {
                let next_idx = idx
                    .checked_add(1)
                    .ok_or_else(|| invalid(what(), "no next generation index"))?;
                self.insert_generation(&mut tx, study, next_idx, candidates, max_attempts, now)
                    .await?
            }
            None => {
                sqlx::query("UPDATE studies SET status = 'completed', updated_at = ?2 WHERE id = ?1")
                    .bind(study)
                    .bind(now)
                    .execute(&mut *tx)
                    .await
                    .map_err(self.e())?;
                Vec::new()
            }
        };
        tx.commit().await.map_err(self.e())?;
        Ok(refs)
    }

    /// The study's generations by index; `NotFound` if the study does not exist.
    pub async fn generations(&self, study: i64) -> Result<Vec<GenerationRow>> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        self.study_status(&mut conn, study).await?;
        let rows = sqlx::query(
            "SELECT study_id, idx, status, hypervolume, candidates, started_at, completed_at \
             FROM generations WHERE study_id = ?1 ORDER BY idx",
        )
        .bind(study)
        .fetch_all(&mut *conn)
        .await
        .map_err(self.e())?;
        rows.iter()
            .map(|row| {
                Ok(GenerationRow {
                    study_id: self.get(row, "study_id")?,
                    idx: self.get_u32(row, "idx")?,
                    status: self.parse("generations.status", &self.get::<String>(row, "status")?)?,
                    hypervolume: self.get(row, "hypervolume")?,
                    candidates: self.get_u32(row, "candidates")?,
                    started_at: self.get(row, "started_at")?,
                    completed_at: self.get(row, "completed_at")?,
                })
            })
            .collect()
    }

    // ----- candidates -----

    fn candidate_row(&self, row: &SqliteRow) -> Result<CandidateRow> {
        let job_state: Option<String> = self.get(row, "job_state")?;
        Ok(CandidateRow {
            id: self.get(row, "id")?,
            study_id: self.get(row, "study_id")?,
            generation: self.get_u32(row, "generation")?,
            evo_id: u64_from_db(self.get(row, "evo_id")?),
            genome_json: self.get(row, "genome_json")?,
            vehicle_json: self.get(row, "vehicle_json")?,
            objectives_json: self.get(row, "objectives_json")?,
            margins_json: self.get(row, "margins_json")?,
            metrics_summary_json: self.get(row, "metrics_summary_json")?,
            rank: self.get_opt_u32(row, "rank")?,
            crowding: self.get(row, "crowding")?,
            status: self.parse("candidates.status", &self.get::<String>(row, "status")?)?,
            failure_reason: self.get(row, "failure_reason")?,
            policy_id: self.get(row, "policy_id")?,
            created_at: self.get(row, "created_at")?,
            updated_at: self.get(row, "updated_at")?,
            job_id: self.get(row, "job_id")?,
            job_state: job_state.map(|s| self.parse("jobs.state", &s)).transpose()?,
            attempt: self.get_opt_u32(row, "attempt")?,
            max_attempts: self.get_opt_u32(row, "max_attempts")?,
            lease_owner: self.get(row, "lease_owner")?,
            lease_expires_at: self.get(row, "lease_expires_at")?,
            last_error: self.get(row, "last_error")?,
        })
    }

    /// The study's candidates (of one generation, or all), by id; `NotFound`
    /// if the study does not exist.
    pub async fn candidates(&self, study: i64, generation: Option<u32>) -> Result<Vec<CandidateRow>> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        self.study_status(&mut conn, study).await?;
        let sql = format!(
            "{SELECT_CANDIDATE} WHERE c.study_id = ?1 AND (?2 IS NULL OR c.generation = ?2) ORDER BY c.id"
        );
        let rows = sqlx::query(&sql)
            .bind(study)
            .bind(generation.map(i64::from))
            .fetch_all(&mut *conn)
            .await
            .map_err(self.e())?;
        rows.iter().map(|row| self.candidate_row(row)).collect()
    }

    /// Candidates of `study`'s generation `generation` still queued or running.
    pub async fn unfinished_candidates(&self, study: i64, generation: u32) -> Result<i64> {
        sqlx::query_scalar(
            "SELECT count(*) FROM candidates WHERE study_id = ?1 AND generation = ?2 \
             AND status IN ('queued', 'running')",
        )
        .bind(study)
        .bind(i64::from(generation))
        .fetch_one(&self.pool)
        .await
        .map_err(self.e())
    }

    /// One candidate; `NotFound` if there is none.
    pub async fn candidate(&self, id: i64) -> Result<CandidateRow> {
        let sql = format!("{SELECT_CANDIDATE} WHERE c.id = ?1");
        let row = sqlx::query(&sql)
            .bind(id)
            .fetch_optional(&self.pool)
            .await
            .map_err(self.e())?
            .ok_or(StoreError::NotFound {
                what: "candidate",
                id,
            })?;
        self.candidate_row(&row)
    }

    async fn require_candidate(&self, conn: &mut SqliteConnection, id: i64) -> Result<()> {
        let found: Option<i64> = sqlx::query_scalar("SELECT id FROM candidates WHERE id = ?1")
            .bind(id)
            .fetch_optional(&mut *conn)
            .await
            .map_err(self.e())?;
        found.map(|_| ()).ok_or(StoreError::NotFound {
            what: "candidate",
            id,
        })
    }

    // ----- jobs -----

    /// Claims the oldest claimable job (of `study`, or of any running study)
    /// for `owner`: the lowest queued job id, else the lowest leased one whose
    /// lease expired before `now` with attempts left (each an index walk,
    /// whatever the number of finished jobs). Sets the lease to `now + lease_ms`, bumps the
    /// attempt and marks the candidate running, in one transaction around one
    /// `UPDATE ... RETURNING`. `None` when nothing is claimable.
    pub async fn claim_job(
        &self,
        owner: &str,
        study: Option<i64>,
        now: i64,
        lease_ms: i64,
    ) -> Result<Option<ClaimedJob>> {
        if lease_ms <= 0 {
            return Err(invalid(
                "claim",
                format!("lease_ms must be positive, got {lease_ms}"),
            ));
        }
        let mut tx = self.begin().await?;
        let row = sqlx::query(
            "UPDATE jobs SET state = 'leased', lease_owner = ?1, lease_expires_at = ?2 + ?3, \
             attempt = attempt + 1, updated_at = ?2 \
             WHERE id = COALESCE( \
               (SELECT j.id FROM jobs j INDEXED BY jobs_queued WHERE j.state = 'queued' \
                  AND (?4 IS NULL OR j.study_id = ?4) \
                  AND (SELECT s.status FROM studies s WHERE s.id = j.study_id) = 'running' \
                ORDER BY j.id LIMIT 1), \
               (SELECT j.id FROM jobs j INDEXED BY jobs_leased WHERE j.state = 'leased' \
                  AND j.lease_expires_at < ?2 AND j.attempt < j.max_attempts \
                  AND (?4 IS NULL OR j.study_id = ?4) \
                  AND (SELECT s.status FROM studies s WHERE s.id = j.study_id) = 'running' \
                ORDER BY j.id LIMIT 1)) \
             RETURNING id, candidate_id, study_id, attempt, max_attempts, lease_expires_at, payload_json",
        )
        .bind(owner)
        .bind(now)
        .bind(lease_ms)
        .bind(study)
        .fetch_optional(&mut *tx)
        .await
        .map_err(self.e())?;
        let Some(row) = row else {
            return Ok(None);
        };
        let candidate_id: i64 = self.get(&row, "candidate_id")?;
        let cand = sqlx::query(
            "UPDATE candidates SET status = 'running', updated_at = ?2 WHERE id = ?1 \
             RETURNING generation, evo_id",
        )
        .bind(candidate_id)
        .bind(now)
        .fetch_one(&mut *tx)
        .await
        .map_err(self.e())?;
        let job = ClaimedJob {
            job_id: self.get(&row, "id")?,
            candidate_id,
            study_id: self.get(&row, "study_id")?,
            generation: self.get_u32(&cand, "generation")?,
            evo_id: u64_from_db(self.get(&cand, "evo_id")?),
            attempt: self.get_u32(&row, "attempt")?,
            max_attempts: self.get_u32(&row, "max_attempts")?,
            lease_expires_at: self.get(&row, "lease_expires_at")?,
            payload_json: self.get(&row, "payload_json")?,
        };
        tx.commit().await.map_err(self.e())?;
        Ok(Some(job))
    }

    /// One job, with its candidate's vehicle summary; `NotFound` if there is none.
    pub async fn job(&self, id: i64) -> Result<JobRow> {
        let row = sqlx::query(
            "SELECT j.id, j.candidate_id, j.study_id, j.state, j.attempt, j.max_attempts, j.lease_owner, \
             j.lease_expires_at, j.payload_json, c.vehicle_json FROM jobs j \
             JOIN candidates c ON c.id = j.candidate_id WHERE j.id = ?1",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await
        .map_err(self.e())?
        .ok_or(StoreError::NotFound { what: "job", id })?;
        Ok(JobRow {
            id,
            candidate_id: self.get(&row, "candidate_id")?,
            study_id: self.get(&row, "study_id")?,
            state: self.parse("jobs.state", &self.get::<String>(&row, "state")?)?,
            attempt: self.get_u32(&row, "attempt")?,
            max_attempts: self.get_u32(&row, "max_attempts")?,
            lease_owner: self.get(&row, "lease_owner")?,
            lease_expires_at: self.get(&row, "lease_expires_at")?,
            payload_json: self.get(&row, "payload_json")?,
            vehicle_json: self.get(&row, "vehicle_json")?,
        })
    }

    /// Extends the lease of `job` to `now + lease_ms` if `attempt` (of `owner`,
    /// when given) still holds it (even past its expiry, as long as no one
    /// re-claimed it); `LeaseLost` otherwise, `NotFound` for an unknown job.
    /// Returns the new expiry.
    pub async fn heartbeat(
        &self,
        job: i64,
        attempt: u32,
        owner: Option<&str>,
        now: i64,
        lease_ms: i64,
    ) -> Result<i64> {
        if lease_ms <= 0 {
            return Err(invalid(
                "heartbeat",
                format!("lease_ms must be positive, got {lease_ms}"),
            ));
        }
        let done = sqlx::query(
            "UPDATE jobs SET lease_expires_at = ?3 + ?4, updated_at = ?3 \
             WHERE id = ?1 AND attempt = ?2 AND state = 'leased' AND (?5 IS NULL OR lease_owner = ?5)",
        )
        .bind(job)
        .bind(i64::from(attempt))
        .bind(now)
        .bind(lease_ms)
        .bind(owner)
        .execute(&self.writer)
        .await
        .map_err(self.e())?;
        if done.rows_affected() == 1 {
            return Ok(now + lease_ms);
        }
        let exists: Option<i64> = sqlx::query_scalar("SELECT id FROM jobs WHERE id = ?1")
            .bind(job)
            .fetch_optional(&self.pool)
            .await
            .map_err(self.e())?;
        match exists {
            Some(_) => Err(StoreError::LeaseLost { job, attempt }),
            None => Err(StoreError::NotFound { what: "job", id: job }),
        }
    }

    /// Inside a transaction: `job` must be leased by `attempt` (and by `owner`,
    /// when given). Returns (candidate id, max_attempts).
    async fn fence(
        &self,
        conn: &mut SqliteConnection,
        job: i64,
        attempt: u32,
        owner: Option<&str>,
    ) -> Result<(i64, u32)> {
        let row = sqlx::query(
            "SELECT candidate_id, state, attempt, max_attempts, lease_owner FROM jobs WHERE id = ?1",
        )
        .bind(job)
        .fetch_optional(&mut *conn)
        .await
        .map_err(self.e())?
        .ok_or(StoreError::NotFound { what: "job", id: job })?;
        let state: JobState = self.parse("jobs.state", &self.get::<String>(&row, "state")?)?;
        let current = self.get_u32(&row, "attempt")?;
        let holder: Option<String> = self.get(&row, "lease_owner")?;
        let owner_ok = owner.is_none_or(|o| holder.as_deref() == Some(o));
        if state != JobState::Leased || current != attempt || !owner_ok {
            return Err(StoreError::LeaseLost { job, attempt });
        }
        Ok((
            self.get(&row, "candidate_id")?,
            self.get_u32(&row, "max_attempts")?,
        ))
    }

    /// One transaction, fenced by `attempt`: job -> done; candidate ->
    /// evaluated with the objectives, metrics summary and policy (vehicle and
    /// margins replaced only when given); policy bytes stored with their
    /// sha256; the training metric lines replace any stored for the candidate.
    pub async fn complete_job(
        &self,
        job: i64,
        attempt: u32,
        owner: Option<&str>,
        r: &JobOutcome,
        now: i64,
    ) -> Result<()> {
        let mut tx = self.begin().await?;
        // The fence and the state change in one statement; only a refusal looks further.
        let candidate: Option<i64> = sqlx::query_scalar(
            "UPDATE jobs SET state = 'done', lease_owner = NULL, lease_expires_at = NULL, \
             updated_at = ?2 WHERE id = ?1 AND state = 'leased' AND attempt = ?3 \
             AND (?4 IS NULL OR lease_owner = ?4) RETURNING candidate_id",
        )
        .bind(job)
        .bind(now)
        .bind(i64::from(attempt))
        .bind(owner)
        .fetch_optional(&mut *tx)
        .await
        .map_err(self.e())?;
        let candidate = match candidate {
            Some(c) => c,
            None => {
                // Names the refusal (NotFound or LeaseLost); a fence that passes here would
                // contradict the statement above.
                self.fence(&mut tx, job, attempt, owner).await?;
                return Err(invalid(
                    "complete",
                    format!("job {job} changed during its completion"),
                ));
            }
        };
        let policy_id = match &r.policy {
            Some(bytes) => {
                let id: i64 = sqlx::query_scalar(
                    "INSERT INTO policies (candidate_id, sha256, bytes, created_at) \
                     VALUES (?1, ?2, ?3, ?4) RETURNING id",
                )
                .bind(candidate)
                .bind(sha256_hex(bytes))
                .bind(bytes.as_slice())
                .bind(now)
                .fetch_one(&mut *tx)
                .await
                .map_err(self.e())?;
                Some(id)
            }
            None => None,
        };
        sqlx::query(
            "UPDATE candidates SET status = 'evaluated', objectives_json = ?2, \
             vehicle_json = COALESCE(?3, vehicle_json), margins_json = COALESCE(?4, margins_json), \
             metrics_summary_json = ?5, policy_id = ?6, failure_reason = NULL, updated_at = ?7 \
             WHERE id = ?1",
        )
        .bind(candidate)
        .bind(&r.objectives_json)
        .bind(&r.vehicle_json)
        .bind(&r.margins_json)
        .bind(&r.metrics_summary_json)
        .bind(policy_id)
        .bind(now)
        .execute(&mut *tx)
        .await
        .map_err(self.e())?;
        // No lines are stored for the candidate yet: they are written only here, and a job
        // reaches `done` once. Many lines per statement (a real training curve has hundreds).
        const ROWS: usize = 500;
        for (chunk_index, chunk) in r.metrics.chunks(ROWS).enumerate() {
            let mut sql = String::from("INSERT INTO training_metrics (candidate_id, seq, json) VALUES ");
            for i in 0..chunk.len() {
                if i > 0 {
                    sql.push(',');
                }
                sql.push_str("(?, ?, ?)");
            }
            let mut q = sqlx::query(&sql);
            for (i, line) in chunk.iter().enumerate() {
                q = q.bind(candidate).bind((chunk_index * ROWS + i) as i64).bind(line);
            }
            q.execute(&mut *tx).await.map_err(self.e())?;
        }
        tx.commit().await.map_err(self.e())
    }

    /// Fenced by `attempt`. With `retry` and attempts left, the job goes back
    /// to the queue (candidate queued, reason kept as the job's `last_error`);
    /// otherwise job failed and candidate failed with `reason`.
    /// Returns whether the job went back to the queue.
    pub async fn fail_job(
        &self,
        job: i64,
        attempt: u32,
        owner: Option<&str>,
        reason: &str,
        retry: bool,
        now: i64,
    ) -> Result<bool> {
        let mut tx = self.begin().await?;
        let (candidate, max_attempts) = self.fence(&mut tx, job, attempt, owner).await?;
        let requeued = retry && attempt < max_attempts;
        self.end_job(&mut tx, job, candidate, requeued, reason, now)
            .await?;
        tx.commit().await.map_err(self.e())?;
        Ok(requeued)
    }

    /// Ends a job's lease: back to the queue (`retry`: candidate queued again, `reason` kept
    /// as the job's `last_error`) or failed for good (candidate failed with `reason`).
    async fn end_job(
        &self,
        conn: &mut SqliteConnection,
        job: i64,
        candidate: i64,
        retry: bool,
        reason: &str,
        now: i64,
    ) -> Result<()> {
        let state = if retry { JobState::Queued } else { JobState::Failed };
        sqlx::query(
            "UPDATE jobs SET state = ?4, lease_owner = NULL, lease_expires_at = NULL, \
             last_error = ?2, updated_at = ?3 WHERE id = ?1",
        )
        .bind(job)
        .bind(reason)
        .bind(now)
        .bind(state.as_str())
        .execute(&mut *conn)
        .await
        .map_err(self.e())?;
        let (status, failure) = if retry {
            (CandidateStatus::Queued, None)
        } else {
            (CandidateStatus::Failed, Some(reason))
        };
        sqlx::query(
            "UPDATE candidates SET status = ?4, failure_reason = COALESCE(?2, failure_reason), \
             updated_at = ?3 WHERE id = ?1",
        )
        .bind(candidate)
        .bind(failure)
        .bind(now)
        .bind(status.as_str())
        .execute(&mut *conn)
        .await
        .map_err(self.e())?;
        Ok(())
    }

    /// One transaction: every leased job whose lease expired before `now` goes
    /// back to the queue if it has attempts left, else to failed with its
    /// candidate failed, reason "lease expired after N attempts".
    pub async fn expire_leases(&self, now: i64) -> Result<ExpiredReport> {
        self.end_leases(
            "SELECT id, candidate_id, attempt, max_attempts, lease_owner FROM jobs \
             WHERE state = 'leased' AND lease_expires_at < ?1 ORDER BY id",
            now,
            "expired",
            now,
        )
        .await
    }

    /// Ends every lease on `study`'s jobs now, expired or not, exactly as if each had expired
    /// (back to the queue, or failed when its attempts are used up). For a local runner that
    /// resumes a study after its own process died: nobody else holds those leases.
    pub async fn release_leases(&self, study: i64, now: i64) -> Result<ExpiredReport> {
        self.end_leases(
            "SELECT id, candidate_id, attempt, max_attempts, lease_owner FROM jobs \
             WHERE state = 'leased' AND study_id = ?1 ORDER BY id",
            study,
            "released",
            now,
        )
        .await
    }

    async fn end_leases(&self, select: &str, bind: i64, verb: &str, now: i64) -> Result<ExpiredReport> {
        let mut tx = self.begin().await?;
        let rows = sqlx::query(select)
            .bind(bind)
            .fetch_all(&mut *tx)
            .await
            .map_err(self.e())?;
        let mut report = ExpiredReport::default();
        for row in &rows {
            let job: i64 = self.get(row, "id")?;
            let candidate: i64 = self.get(row, "candidate_id")?;
            let attempt = self.get_u32(row, "attempt")?;
            let max_attempts = self.get_u32(row, "max_attempts")?;
            let owner: Option<String> = self.get(row, "lease_owner")?;
            if attempt < max_attempts {
                let reason = format!(
                    "lease of attempt {attempt} {verb} (owner {})",
                    owner.as_deref().unwrap_or("?")
                );
                self.end_job(&mut tx, job, candidate, true, &reason, now).await?;
                report.requeued.push(job);
            } else {
                let reason = format!("lease {verb} after {attempt} attempts");
                self.end_job(&mut tx, job, candidate, false, &reason, now).await?;
                report.failed.push(job);
            }
        }
        tx.commit().await.map_err(self.e())?;
        Ok(report)
    }

    // ----- policies, metrics, rotor tables, workers -----

    /// The candidate's policy: (policy id, sha256 hex, bytes), the hash checked
    /// against the bytes (`Corrupt` on mismatch). `NotFound` if the candidate
    /// does not exist or has no policy.
    pub async fn policy_bytes(&self, candidate: i64) -> Result<(i64, String, Vec<u8>)> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        self.require_candidate(&mut conn, candidate).await?;
        let row = sqlx::query(
            "SELECT p.id, p.sha256, p.bytes FROM candidates c JOIN policies p ON p.id = c.policy_id \
             WHERE c.id = ?1",
        )
        .bind(candidate)
        .fetch_optional(&mut *conn)
        .await
        .map_err(self.e())?
        .ok_or(StoreError::NotFound {
            what: "policy of candidate",
            id: candidate,
        })?;
        let id: i64 = self.get(&row, "id")?;
        let sha: String = self.get(&row, "sha256")?;
        let bytes: Vec<u8> = self.get(&row, "bytes")?;
        let actual = sha256_hex(&bytes);
        if actual != sha {
            return Err(self.corrupt(
                format!("policy {id} of candidate {candidate}"),
                format!("stored sha256 {sha}, bytes hash to {actual}"),
            ));
        }
        Ok((id, sha, bytes))
    }

    /// The candidate's training metric lines in order; `NotFound` if the
    /// candidate does not exist.
    pub async fn training_metrics(&self, candidate: i64) -> Result<Vec<String>> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        self.require_candidate(&mut conn, candidate).await?;
        sqlx::query_scalar("SELECT json FROM training_metrics WHERE candidate_id = ?1 ORDER BY seq")
            .bind(candidate)
            .fetch_all(&mut *conn)
            .await
            .map_err(self.e())
    }

    /// Stores a rotor table under `hash`; an existing entry is kept as it is.
    pub async fn put_rotor_table(&self, hash: &str, bytes: &[u8], now: i64) -> Result<()> {
        sqlx::query("INSERT OR IGNORE INTO rotor_tables (hash, bytes, created_at) VALUES (?1, ?2, ?3)")
            .bind(hash)
            .bind(bytes)
            .bind(now)
            .execute(&self.writer)
            .await
            .map_err(self.e())?;
        Ok(())
    }

    /// The rotor table stored under `hash`, if any.
    pub async fn rotor_table(&self, hash: &str) -> Result<Option<Vec<u8>>> {
        sqlx::query_scalar("SELECT bytes FROM rotor_tables WHERE hash = ?1")
            .bind(hash)
            .fetch_optional(&self.pool)
            .await
            .map_err(self.e())
    }

    /// Registers a worker by name (a known name keeps its id and gets the new
    /// description and `last_seen`); returns its id.
    pub async fn register_worker(&self, w: &WorkerInfo, now: i64) -> Result<i64> {
        if w.cores == Some(0) {
            return Err(invalid("register worker", "cores must be >= 1"));
        }
        sqlx::query_scalar(
            "INSERT INTO workers (name, registered_at, last_seen, cores, gpu, backend, version) \
             VALUES (?1, ?2, ?2, ?3, ?4, ?5, ?6) \
             ON CONFLICT (name) DO UPDATE SET last_seen = excluded.last_seen, cores = excluded.cores, \
             gpu = excluded.gpu, backend = excluded.backend, version = excluded.version RETURNING id",
        )
        .bind(&w.name)
        .bind(now)
        .bind(w.cores.map(i64::from))
        .bind(&w.gpu)
        .bind(&w.backend)
        .bind(&w.version)
        .fetch_one(&self.writer)
        .await
        .map_err(self.e())
    }

    /// A registered worker by id, if any.
    pub async fn worker(&self, id: i64) -> Result<Option<WorkerRow>> {
        let row = sqlx::query(
            "SELECT id, name, registered_at, last_seen, cores, gpu, backend, version FROM workers WHERE id = ?1",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await
        .map_err(self.e())?;
        row.map(|r| {
            Ok(WorkerRow {
                id: self.get(&r, "id")?,
                info: WorkerInfo {
                    name: self.get(&r, "name")?,
                    cores: self.get::<Option<i64>>(&r, "cores")?.map(|c| c as u32),
                    gpu: self.get(&r, "gpu")?,
                    backend: self.get(&r, "backend")?,
                    version: self.get(&r, "version")?,
                },
                registered_at: self.get(&r, "registered_at")?,
                last_seen: self.get(&r, "last_seen")?,
            })
        })
        .transpose()
    }

    /// Jobs by state, over every study (every state listed, zeros included).
    pub async fn job_counts(&self) -> Result<Vec<(JobState, i64)>> {
        let rows: Vec<(String, i64)> = sqlx::query_as("SELECT state, count(*) FROM jobs GROUP BY state")
            .fetch_all(&self.pool)
            .await
            .map_err(self.e())?;
        let mut out: Vec<(JobState, i64)> = JobState::ALL.iter().map(|s| (*s, 0)).collect();
        for (state, n) in rows {
            let st: JobState = self.parse("jobs.state", &state)?;
            if let Some(e) = out.iter_mut().find(|(s, _)| *s == st) {
                e.1 = n;
            }
        }
        Ok(out)
    }
}

/// Checks an existing file before anything is written to it (see the crate doc).
async fn inspect(path: &Path) -> Result<()> {
    let io = |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    };
    let not_ours = |reason: &str| StoreError::NotOurs {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    };
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io(e)),
    };
    if !meta.is_file() {
        return Err(not_ours("it is not a regular file"));
    }
    if meta.len() == 0 {
        return Ok(());
    }
    let mut header = [0u8; 16];
    let mut file = std::fs::File::open(path).map_err(io)?;
    let mut read = 0;
    while read < header.len() {
        let n = file.read(&mut header[read..]).map_err(io)?;
        if n == 0 {
            break;
        }
        read += n;
    }
    drop(file);
    if read < header.len() || &header != SQLITE_HEADER {
        return Err(not_ours("it is not an SQLite file"));
    }

    let sqlx_err = |source| StoreError::Sqlx {
        path: path.to_path_buf(),
        source,
    };
    // No journal-mode change and `query_only`: no statement of the inspection
    // can write. Not `read_only`: a read-only connection to a WAL file leaves
    // behind the -wal / -shm files it had to create, while a read-write one
    // removes them again when it closes (after an empty checkpoint, which
    // writes nothing to the database file).
    let options = SqliteConnectOptions::new()
        .filename(path)
        .pragma("query_only", "ON")
        .busy_timeout(BUSY_TIMEOUT);
    let mut conn = SqliteConnection::connect_with(&options).await.map_err(sqlx_err)?;
    let result = inspect_tables(path, &mut conn).await;
    conn.close().await.map_err(sqlx_err)?;
    result
}

async fn inspect_tables(path: &Path, conn: &mut SqliteConnection) -> Result<()> {
    let sqlx_err = |source| StoreError::Sqlx {
        path: path.to_path_buf(),
        source,
    };
    let not_ours = |reason: String| StoreError::NotOurs {
        path: path.to_path_buf(),
        reason,
    };
    let tables: Vec<String> = sqlx::query_scalar(
        "SELECT name FROM sqlite_schema WHERE type = 'table' AND name NOT LIKE 'sqlite\\_%' ESCAPE '\\' ORDER BY name",
    )
    .fetch_all(&mut *conn)
    .await
    .map_err(sqlx_err)?;
    if tables.is_empty() {
        return Ok(());
    }
    let has = |t: &str| tables.iter().any(|n| n == t);
    let applied: Vec<(i64, bool)> = if has("_sqlx_migrations") {
        sqlx::query_as("SELECT version, success FROM _sqlx_migrations ORDER BY version")
            .fetch_all(&mut *conn)
            .await
            .map_err(|_| not_ours("its _sqlx_migrations table is not sqlx's".to_string()))?
    } else {
        Vec::new()
    };
    if !has("app_meta") {
        if tables.len() == 1 && has("_sqlx_migrations") && applied.is_empty() {
            // A first migration that never committed: nothing of ours or
            // anyone else's is in the file.
            return Ok(());
        }
        return Err(not_ours(format!(
            "it has tables ({}) but no FlyBy marker (app_meta)",
            tables.join(", ")
        )));
    }
    let meta: Option<(String, i64)> =
        sqlx::query_as("SELECT application, schema_version FROM app_meta WHERE id = 1")
            .fetch_optional(&mut *conn)
            .await
            .map_err(|_| not_ours("its app_meta table is not FlyBy's".to_string()))?;
    let Some((application, schema_version)) = meta else {
        return Err(not_ours("its app_meta table has no FlyBy row".to_string()));
    };
    if application != "flyby" {
        return Err(not_ours(format!("app_meta says it belongs to {application:?}")));
    }
    let known: BTreeSet<i64> = MIGRATOR.iter().map(|m| m.version).collect();
    let known_max = known_schema_version();
    let applied_max = applied.iter().map(|&(v, _)| v).max().unwrap_or(0);
    let unknown = applied.iter().any(|(v, _)| !known.contains(v));
    if unknown || schema_version > known_max {
        return Err(StoreError::NewerSchema {
            path: path.to_path_buf(),
            found: applied_max.max(schema_version),
            known: known_max,
        });
    }
    if let Some((v, _)) = applied.iter().find(|(_, ok)| !ok) {
        return Err(StoreError::Corrupt {
            path: path.to_path_buf(),
            what: "_sqlx_migrations".to_string(),
            detail: format!("migration {v} is marked as failed"),
        });
    }
    Ok(())
}
