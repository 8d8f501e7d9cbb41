//! Opening a database: the pre-open inspection of an existing file, the pool and its
//! pragmas, the embedded migrations.

use crate::Store;
use crate::error::{Result, StoreError};
use sqlx::migrate::Migrator;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteConnection, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::{Connection, Row};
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

impl Store {
    /// Opens (creating if missing) the database at `path`: refuses a file
    /// that is not ours or has a newer schema before writing anything, then
    /// applies the embedded migrations.
    ///
    /// A file at an older schema is first copied, consistently and whole, to
    /// `<file>.schema-<N>.bak` (the next free name), so a migration can be rolled back by
    /// putting the copy back.
    ///
    /// Nothing keeps a second process from opening the same file; a process that must be the
    /// file's only writer opens it with [`Store::open_exclusive`].
    pub async fn open(path: &Path) -> Result<Store> {
        Store::open_capped(path, None).await
    }

    /// [`Store::open`] with the file capped at about `max_bytes` (SQLite's `max_page_count`
    /// on every writing connection; `None`: no cap). A write that would grow the file past
    /// the cap fails as a full disk does (`SQLITE_FULL`, [`StoreError::is_transient`]) and
    /// changes nothing; reads, and writes that reuse pages (a heartbeat), go on. A cap below
    /// the file's size holds it at its size.
    pub async fn open_capped(path: &Path, max_bytes: Option<u64>) -> Result<Store> {
        check_folder(path)?;
        if let Found::Schema(version) = inspect(path).await?
            && version < known_schema_version()
        {
            let copy = copy_before_migrating(path, version).await?;
            tracing::warn!(
                path = %path.display(),
                copy = %copy.display(),
                from = version,
                to = known_schema_version(),
                "migrating the database; the file as it was is kept as a copy"
            );
        }
        let label = Arc::new(path.to_path_buf());
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            // FULL: a commit is on disk when it returns, so an acknowledged completion
            // survives a power loss (NORMAL could lose the last commits of the WAL).
            .synchronous(SqliteSynchronous::Full)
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
        let writer = SqlitePoolOptions::new()
            .max_connections(1)
            .acquire_timeout(BUSY_TIMEOUT * 3)
            .after_connect(move |conn, _| {
                Box::pin(async move {
                    if let Some(max) = max_bytes {
                        let page: i64 = sqlx::query_scalar("PRAGMA page_size")
                            .fetch_one(&mut *conn)
                            .await?;
                        let pages = (max / page.max(1) as u64).clamp(1, i64::MAX as u64);
                        sqlx::query(&format!("PRAGMA max_page_count = {pages}"))
                            .execute(&mut *conn)
                            .await?;
                    }
                    Ok(())
                })
            })
            .connect_with(options.clone())
            .await
            .map_err(sqlx_err)?;
        let pool = connect(MAX_CONNECTIONS).await.map_err(sqlx_err)?;
        let store = Store {
            pool,
            writer,
            path: Some(label.clone()),
            label,
            lock: None,
        };
        store.migrate().await?;
        Ok(store)
    }

    /// [`Store::open`] for the file's one writer: first takes an exclusive lock on
    /// `<file>.lock` (an advisory `flock`, released when the last clone of the handle is
    /// dropped or the process ends), and refuses with [`StoreError::Locked`], naming the
    /// holder, when another process holds it. `holder` says who this is (e.g.
    /// `flyby serve`); it is written into the lock file for the next one's message.
    pub async fn open_exclusive(path: &Path, holder: &str) -> Result<Store> {
        Store::open_exclusive_capped(path, holder, None).await
    }

    /// [`Store::open_exclusive`] with [`Store::open_capped`]'s size cap.
    pub async fn open_exclusive_capped(path: &Path, holder: &str, max_bytes: Option<u64>) -> Result<Store> {
        check_folder(path)?;
        let lock = crate::lock::WriterLock::take(path, holder)?;
        let mut store = Store::open_capped(path, max_bytes).await?;
        store.lock = Some(Arc::new(lock));
        Ok(store)
    }

    /// Opens an existing FlyBy database for reading only: no statement of this handle can
    /// write (`query_only`), nothing is created and nothing migrated, and it works on a file
    /// the process may not write. A missing file is [`StoreError::Io`], an empty one
    /// [`StoreError::Empty`], one at an older schema [`StoreError::OlderSchema`]; the other
    /// refusals are [`Store::open`]'s. It takes no lock: it reads beside a running writer.
    pub async fn open_read_only(path: &Path) -> Result<Store> {
        if let Err(source) = std::fs::metadata(path) {
            return Err(StoreError::Io {
                path: path.to_path_buf(),
                source,
            });
        }
        match inspect(path).await? {
            Found::New => {
                return Err(StoreError::Empty {
                    path: path.to_path_buf(),
                });
            }
            Found::Schema(v) if v < known_schema_version() => {
                return Err(StoreError::OlderSchema {
                    path: path.to_path_buf(),
                    found: v,
                    known: known_schema_version(),
                });
            }
            Found::Schema(_) => {}
        }
        let label = Arc::new(path.to_path_buf());
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(false)
            .pragma("query_only", "ON")
            .foreign_keys(true)
            .busy_timeout(BUSY_TIMEOUT);
        let pool = SqlitePoolOptions::new()
            .max_connections(MAX_CONNECTIONS)
            .acquire_timeout(BUSY_TIMEOUT * 3)
            .connect_with(options)
            .await
            .map_err(|source| StoreError::Sqlx {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Store {
            writer: pool.clone(),
            pool,
            path: Some(label.clone()),
            label,
            lock: None,
        })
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
            lock: None,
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
}

/// What [`inspect`] found.
enum Found {
    /// No file, an empty file, or one with no table yet: a new database.
    New,
    /// A FlyBy database at this schema version (at most the newest known).
    Schema(i64),
}

/// Copies the file (consistently: `VACUUM INTO` reads one snapshot) to the first free name
/// of `<file>.schema-<version>.bak`, `<file>.schema-<version>.1.bak`, ...
async fn copy_before_migrating(path: &Path, version: i64) -> Result<PathBuf> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let copy = (0..)
        .map(|i| {
            let suffix = if i == 0 { String::new() } else { format!(".{i}") };
            path.with_file_name(format!("{name}.schema-{version}{suffix}.bak"))
        })
        .find(|p| !p.exists())
        .expect("an unbounded sequence of names has a free one");
    let options = SqliteConnectOptions::new()
        .filename(path)
        .busy_timeout(BUSY_TIMEOUT);
    let sqlx_err = |source| StoreError::Sqlx {
        path: path.to_path_buf(),
        source,
    };
    let mut conn = SqliteConnection::connect_with(&options).await.map_err(sqlx_err)?;
    let done = crate::ops::vacuum_into(&mut conn, &copy).await.map_err(sqlx_err);
    conn.close().await.map_err(sqlx_err)?;
    done?;
    Ok(copy)
}

/// Checks an existing file before anything is written to it (see the crate doc).
async fn inspect(path: &Path) -> Result<Found> {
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
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Found::New),
        Err(e) => return Err(io(e)),
    };
    if !meta.is_file() {
        return Err(not_ours("it is not a regular file"));
    }
    if meta.len() == 0 {
        return Ok(Found::New);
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

async fn inspect_tables(path: &Path, conn: &mut SqliteConnection) -> Result<Found> {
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
        return Ok(Found::New);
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
            return Ok(Found::New);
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
    Ok(Found::Schema(schema_version))
}

/// [`StoreError::NoFolder`] when `path`'s folder is missing (SQLite would only say that it is
/// "unable to open database file").
fn check_folder(path: &Path) -> Result<()> {
    let folder = match path.parent() {
        Some(f) if !f.as_os_str().is_empty() => f,
        _ => return Ok(()),
    };
    if folder.is_dir() {
        return Ok(());
    }
    Err(StoreError::NoFolder {
        path: path.to_path_buf(),
        folder: folder.to_path_buf(),
    })
}
