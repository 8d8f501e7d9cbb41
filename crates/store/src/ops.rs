//! Data operations: a consistent copy of a live database, an integrity check, WAL checkpoints.

use crate::error::{Result, StoreError};
use crate::{Store, sha256_hex};
use serde::Serialize;
use sqlx::sqlite::SqliteConnection;
use std::path::Path;

/// `VACUUM INTO` the file at `out`: one read snapshot, so the copy is consistent even while
/// another connection writes. SQLite refuses an `out` that exists and is not empty.
pub(crate) async fn vacuum_into(conn: &mut SqliteConnection, out: &Path) -> sqlx::Result<()> {
    sqlx::query("VACUUM INTO ?")
        .bind(out.to_string_lossy().into_owned())
        .execute(conn)
        .await
        .map(|_| ())
}

/// What [`Store::check`] found.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CheckReport {
    /// No problem found.
    pub ok: bool,
    pub schema_version: i64,
    /// Each problem in words: SQLite's `integrity_check` lines, foreign keys that point
    /// nowhere, policies whose bytes do not hash to their stored sha256.
    pub problems: Vec<String>,
    /// Rows checked per table (what the check covered).
    pub policies_checked: i64,
}

/// The WAL checkpoint's answer (SQLite's three numbers).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Checkpoint {
    /// The checkpoint could not finish because a reader or writer held the log.
    pub busy: bool,
    /// Frames in the log before it was truncated.
    pub log_frames: i64,
    /// Frames written back into the database file.
    pub checkpointed_frames: i64,
}

impl Store {
    /// Writes a consistent copy of the database to `out` (which must not exist), while other
    /// connections and processes go on reading and writing. The copy is a complete database
    /// file with no WAL beside it, which [`Store::open`] opens like the original.
    pub async fn backup_to(&self, out: &Path) -> Result<()> {
        if out.exists() {
            return Err(StoreError::Io {
                path: out.to_path_buf(),
                source: std::io::Error::new(
                    std::io::ErrorKind::AlreadyExists,
                    "the backup file exists; give a new path",
                ),
            });
        }
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        // A reading handle is `query_only`, which also refuses VACUUM INTO: lift it for this
        // one statement on this connection (the copy writes only `out`), then put it back.
        let query_only: i64 = sqlx::query_scalar("PRAGMA query_only")
            .fetch_one(&mut *conn)
            .await
            .map_err(self.e())?;
        sqlx::query("PRAGMA query_only = OFF")
            .execute(&mut *conn)
            .await
            .map_err(self.e())?;
        let done = vacuum_into(&mut conn, out).await;
        sqlx::query(if query_only != 0 {
            "PRAGMA query_only = ON"
        } else {
            "PRAGMA query_only = OFF"
        })
        .execute(&mut *conn)
        .await
        .map_err(self.e())?;
        done.map_err(|source| StoreError::Sqlx {
            path: out.to_path_buf(),
            source,
        })
    }

    /// Checks the whole database: SQLite's `integrity_check` (pages, indexes, CHECK and NOT
    /// NULL constraints), `foreign_key_check`, the FlyBy marker and schema, and every stored
    /// policy's hash. Reads only.
    pub async fn check(&self) -> Result<CheckReport> {
        let mut conn = self.pool.acquire().await.map_err(self.e())?;
        let mut problems = Vec::new();
        let lines: Vec<String> = sqlx::query_scalar("PRAGMA integrity_check")
            .fetch_all(&mut *conn)
            .await
            .map_err(self.e())?;
        problems.extend(lines.into_iter().filter(|l| l != "ok"));
        let fk: Vec<(String, Option<i64>, String)> =
            sqlx::query_as("SELECT \"table\", rowid, parent FROM pragma_foreign_key_check")
                .fetch_all(&mut *conn)
                .await
                .map_err(self.e())?;
        for (table, rowid, parent) in fk {
            let row = rowid.map(|r| format!(" row {r}")).unwrap_or_default();
            problems.push(format!("{table}{row} refers to a missing {parent} row"));
        }
        let meta: Option<(String, i64)> =
            sqlx::query_as("SELECT application, schema_version FROM app_meta WHERE id = 1")
                .fetch_optional(&mut *conn)
                .await
                .map_err(self.e())?;
        let schema_version = match meta {
            Some((app, v)) => {
                if app != "flyby" {
                    problems.push(format!("app_meta names application {app:?}, not flyby"));
                }
                if v != crate::known_schema_version() {
                    problems.push(format!(
                        "schema {v}, this build's is {}",
                        crate::known_schema_version()
                    ));
                }
                v
            }
            None => {
                problems.push("app_meta has no row".to_string());
                0
            }
        };
        let ids: Vec<i64> = sqlx::query_scalar("SELECT id FROM policies ORDER BY id")
            .fetch_all(&mut *conn)
            .await
            .map_err(self.e())?;
        for &id in &ids {
            // One policy at a time: memory stays one policy's size whatever the study's.
            let (sha, bytes): (String, Vec<u8>) =
                sqlx::query_as("SELECT sha256, bytes FROM policies WHERE id = ?")
                    .bind(id)
                    .fetch_one(&mut *conn)
                    .await
                    .map_err(self.e())?;
            if sha256_hex(&bytes) != sha {
                problems.push(format!("policy {id}: its bytes do not hash to its sha256"));
            }
        }
        Ok(CheckReport {
            ok: problems.is_empty(),
            schema_version,
            problems,
            policies_checked: ids.len() as i64,
        })
    }

    /// Writes the WAL back into the database file and truncates it to zero bytes, so the log
    /// does not grow without bound under a long-running writer. Readers in flight can make it
    /// stop early (`busy`); the next call finishes the work.
    pub async fn checkpoint(&self) -> Result<Checkpoint> {
        let (busy, log, done): (i64, i64, i64) = sqlx::query_as("PRAGMA wal_checkpoint(TRUNCATE)")
            .fetch_one(&self.writer)
            .await
            .map_err(self.e())?;
        Ok(Checkpoint {
            busy: busy != 0,
            log_frames: log,
            checkpointed_frames: done,
        })
    }
}
