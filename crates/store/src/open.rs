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
