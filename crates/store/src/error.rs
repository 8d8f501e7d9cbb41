//! The store's error type.

use std::path::PathBuf;

/// Every error of the store. Errors about the database file name it.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The file could not be read or inspected.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The database's folder does not exist (a database file is created in an existing
    /// folder only). Nothing was created.
    #[error("{}: the folder {} does not exist (create it first)", path.display(), folder.display())]
    NoFolder { path: PathBuf, folder: PathBuf },
    /// SQLite (through sqlx) failed.
    #[error("{}: database error: {source}", path.display())]
    Sqlx {
        path: PathBuf,
        #[source]
        source: sqlx::Error,
    },
    /// Applying the embedded migrations failed; the failing migration was
    /// rolled back (each migration runs in its own transaction).
    #[error("{}: migration failed: {source}", path.display())]
    Migrate {
        path: PathBuf,
        #[source]
        source: sqlx::migrate::MigrateError,
    },
    /// The file is not a FlyBy database (not SQLite, or SQLite with other
    /// tables and no FlyBy marker). Nothing was written to it.
    #[error("{} is not a FlyBy database: {reason}; refusing to touch it", path.display())]
    NotOurs { path: PathBuf, reason: String },
    /// The database was written by a newer FlyBy. Nothing was written to it.
    #[error(
        "{} was written by a newer flyby: schema {found}, this build knows up to {known}",
        path.display()
    )]
    NewerSchema { path: PathBuf, found: i64, known: i64 },
    /// The file is empty: no FlyBy database yet (a reading command does not create one).
    #[error("{} holds no FlyBy database yet (it is empty); nothing was written", path.display())]
    Empty { path: PathBuf },
    /// A reading command found an older schema, which only a writing command migrates.
    #[error(
        "{} has schema {found}, older than this build's {known}; a writing command (`flyby study \
         resume`, `flyby serve`) migrates it, keeping a copy of the file first",
        path.display()
    )]
    OlderSchema { path: PathBuf, found: i64, known: i64 },
    /// Another process holds the database's writer lock. Nothing was opened.
    #[error("{} is in use by {holder}; stop it first, or reach it through its server (--server)", path.display())]
    Locked { path: PathBuf, holder: String },
    /// No row with that id.
    #[error("{what} {id} not found")]
    NotFound { what: &'static str, id: i64 },
    /// Fencing conflict: attempt `attempt` of `job` no longer owns the job
    /// (a later attempt claimed it, or it is no longer leased). Nothing was
    /// changed.
    #[error("job {job}: attempt {attempt} no longer holds the lease")]
    LeaseLost { job: i64, attempt: u32 },
    /// The operation does not fit the current state (e.g. a generation that
    /// already exists, a study that is not running). Nothing was changed.
    #[error("{what}: {detail}")]
    InvalidState { what: String, detail: String },
    /// Stored data failed a check on read (hash mismatch, unknown status).
    #[error("{}: corrupt data in {what}: {detail}", path.display())]
    Corrupt {
        path: PathBuf,
        what: String,
        detail: String,
    },
}

/// The store's result type.
pub type Result<T, E = StoreError> = std::result::Result<T, E>;

pub(crate) fn invalid(what: impl Into<String>, detail: impl Into<String>) -> StoreError {
    StoreError::InvalidState {
        what: what.into(),
        detail: detail.into(),
    }
}

impl StoreError {
    /// Whether the error may pass if the same operation is tried again later: the database
    /// busy or locked past the busy timeout, no pooled connection free in time, an I/O error
    /// or a full disk. Callers answering a client should ask it to retry rather than give up
    /// on what it sent.
    pub fn is_transient(&self) -> bool {
        match self {
            StoreError::Io { .. } => true,
            StoreError::Sqlx { source, .. } => match source {
                sqlx::Error::PoolTimedOut | sqlx::Error::PoolClosed | sqlx::Error::Io(_) => true,
                sqlx::Error::Database(d) => {
                    // SQLite's primary result codes (the low byte of an extended code):
                    // SQLITE_BUSY 5, SQLITE_LOCKED 6, SQLITE_IOERR 10, SQLITE_FULL 13.
                    let code = d.code().and_then(|c| c.parse::<i64>().ok()).unwrap_or(0) & 0xff;
                    matches!(code, 5 | 6 | 10 | 13)
                }
                _ => false,
            },
            _ => false,
        }
    }
}
