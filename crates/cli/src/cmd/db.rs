//! `flyby db`: operations on a database file (a consistent backup, an integrity check).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use flyby_store::Store;
use serde::Serialize;

use crate::cmd::remote::DEFAULT_DB;
use crate::cmd::study::open_reading;
use crate::output::{Failure, Input};

#[derive(clap::Subcommand)]
pub enum DbCommand {
    /// Write a consistent copy of a database, also while a server or a study writes it; the
    /// copy is checked before it is put in place
    Backup(BackupArgs),
    /// Check a database: SQLite's integrity check, foreign keys, the schema, every policy's
    /// hash. Exit status 0 when no problem is found, 1 otherwise
    Check(CheckArgs),
}

#[derive(clap::Args)]
pub struct BackupArgs {
    /// The database to copy (read only: it is never written, locked or migrated)
    #[arg(long, default_value = DEFAULT_DB)]
    pub db: PathBuf,
    /// The copy: a new file (an existing one is refused, never overwritten)
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct CheckArgs {
    /// The database to check (read only)
    #[arg(long, default_value = DEFAULT_DB)]
    pub db: PathBuf,
    #[arg(long)]
    pub json: bool,
}

/// What `db backup --json` prints.
#[derive(Serialize)]
struct BackupReport<'a> {
    db: &'a Path,
    out: &'a Path,
    bytes: u64,
    schema_version: i64,
    policies_checked: i64,
}

pub fn run(cmd: DbCommand) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        match cmd {
            DbCommand::Backup(a) => backup(a).await,
            DbCommand::Check(a) => check(a).await,
        }
    })
}

async fn backup(a: BackupArgs) -> anyhow::Result<()> {
    crate::output::not_an_input(&a.out, "--out", &[Input::Database(&a.db)])?;
    if a.out.exists() {
        bail!(
            "--out {}: exists; a backup never overwrites a file, give a new path",
            a.out.display()
        );
    }
    crate::output::check_writable(&a.out, "--out")?;
    let store = open_reading(&a.db).await?;
    // The copy is written and checked in a private folder beside the target, then linked into
    // place (a link, unlike a rename, refuses a target that appeared meanwhile): an
    // interrupted backup leaves no partial file under the target's name.
    let folder = crate::output::folder(&a.out);
    let staging = tempfile::Builder::new()
        .prefix(".flyby-backup-")
        .tempdir_in(&folder)
        .with_context(|| format!("--out: creating a temporary folder in {}", folder.display()))?;
    let tmp = staging.path().join("copy.db");
    store.backup_to(&tmp).await?;
    store.close().await;
    let copy = Store::open_read_only(&tmp)
        .await
        .context("opening the fresh copy to check it")?;
    let report = copy.check().await?;
    copy.close().await;
    if !report.ok {
        bail!(
            "the copy of {} fails its check, so it was not kept: {}",
            a.db.display(),
            report.problems.join("; ")
        );
    }
    std::fs::File::open(&tmp)
        .and_then(|f| f.sync_all())
        .with_context(|| format!("syncing {}", tmp.display()))?;
    std::fs::hard_link(&tmp, &a.out)
        .with_context(|| format!("--out {}: putting the copy in place", a.out.display()))?;
    if let Ok(dir) = std::fs::File::open(&folder) {
        let _ = dir.sync_all();
    }
    let bytes = std::fs::metadata(&a.out).map(|m| m.len()).unwrap_or(0);
    if a.json {
        let r = BackupReport {
            db: &a.db,
            out: &a.out,
            bytes,
            schema_version: report.schema_version,
            policies_checked: report.policies_checked,
        };
        println!("{}", serde_json::to_string(&r)?);
    } else {
        eprintln!(
            "backed up {} to {} ({bytes} bytes, schema {}, checked)",
            a.db.display(),
            a.out.display(),
            report.schema_version
        );
    }
    Ok(())
}

async fn check(a: CheckArgs) -> anyhow::Result<()> {
    let store = open_reading(&a.db).await?;
    let report = store.check().await?;
    store.close().await;
    if a.json {
        println!("{}", serde_json::to_string(&report)?);
    } else if report.ok {
        println!(
            "{}: ok (schema {}, {} policies hash-checked)",
            a.db.display(),
            report.schema_version,
            report.policies_checked
        );
    } else {
        for p in &report.problems {
            println!("{}: {p}", a.db.display());
        }
    }
    if report.ok {
        Ok(())
    } else {
        Err(Failure {
            code: 1,
            message: format!("{}: {} problem(s) found", a.db.display(), report.problems.len()),
        }
        .into())
    }
}
