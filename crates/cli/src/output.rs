//! Output files: checked before work starts, written under a unique temporary name in the
//! target's folder and renamed into place, so an interrupted or failed command leaves every
//! existing file as it was and two commands writing into one folder never share a temporary.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};

/// Checks that `path` can be written: not a directory, its folder exists (or can be created)
/// and accepts a new file. Creates the folder.
pub fn check_writable(path: &Path, what: &str) -> anyhow::Result<()> {
    if path.as_os_str().is_empty() {
        bail!("{what}: empty path");
    }
    if path.is_dir() {
        bail!("{what} {}: is a directory; give a file name", path.display());
    }
    let dir = folder(path);
    std::fs::create_dir_all(&dir).with_context(|| format!("{what}: creating folder {}", dir.display()))?;
    tempfile::Builder::new()
        .prefix(".flyby-probe-")
        .tempfile_in(&dir)
        .with_context(|| {
            format!(
                "{what} {}: folder {} is not writable",
                path.display(),
                dir.display()
            )
        })?;
    Ok(())
}

/// An input of a command that no output may overwrite.
pub enum Input<'a> {
    /// A database: the file and its SQLite and FlyBy side files (`-wal`, `-shm`, `.lock`).
    Database(&'a Path),
    /// Any other file the command reads (a study file, a vehicle file).
    File(&'a Path),
}

/// Refuses an output path `what` (a flag such as `--out`) that names one of the command's
/// inputs, however it is spelt: paths are compared resolved (`./D`, `dir/../D`, a symbolic
/// link) and existing files by identity (device and inode, so a hard link is caught too).
pub fn not_an_input(out: &Path, what: &str, inputs: &[Input<'_>]) -> anyhow::Result<()> {
    let out_id = identity(out);
    let out_resolved = resolved(out);
    for input in inputs {
        let (path, names): (&Path, Vec<PathBuf>) = match input {
            Input::Database(db) => (
                db,
                ["", "-wal", "-shm", ".lock"]
                    .iter()
                    .map(|s| {
                        let mut n = db.as_os_str().to_os_string();
                        n.push(s);
                        PathBuf::from(n)
                    })
                    .collect(),
            ),
            Input::File(f) => (f, vec![f.to_path_buf()]),
        };
        for name in &names {
            let same_file = out_id.is_some() && out_id == identity(name);
            let same_name = out_resolved.is_some() && out_resolved == resolved(name);
            if same_file || same_name {
                let kind = match input {
                    Input::Database(_) => "the database",
                    Input::File(_) => "an input",
                };
                let side = if name.as_path() == path {
                    String::new()
                } else {
                    format!(" (its file {})", name.display())
                };
                bail!(
                    "{what} {}: is {kind} {}{side} of this command; writing it would destroy it, \
                     give another path",
                    out.display(),
                    path.display()
                );
            }
        }
    }
    Ok(())
}

/// Device and inode of an existing file.
fn identity(path: &Path) -> Option<(u64, u64)> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        std::fs::metadata(path).ok().map(|m| (m.dev(), m.ino()))
    }
    #[cfg(not(unix))]
    {
        let _ = path;
        None
    }
}

/// The path with its folder resolved (the file itself may not exist yet).
fn resolved(path: &Path) -> Option<PathBuf> {
    if let Ok(p) = std::fs::canonicalize(path) {
        return Some(p);
    }
    let name = path.file_name()?;
    let dir = std::fs::canonicalize(folder(path)).ok()?;
    Some(dir.join(name))
}

/// The folder `path` is written into (`.` for a bare file name).
pub fn folder(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// A file being written under a temporary name beside its target; [`Staged::commit`] renames
/// it into place, dropping it removes it.
pub struct Staged {
    file: tempfile::NamedTempFile,
    target: PathBuf,
}

impl Staged {
    /// Starts writing `target` (the temporary keeps the target's extension, so format-by-
    /// extension writers such as the plotting layer see the right one).
    pub fn new(target: &Path) -> anyhow::Result<Staged> {
        let dir = folder(target);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating folder {}", dir.display()))?;
        let suffix = target
            .extension()
            .map(|e| format!(".{}", e.to_string_lossy()))
            .unwrap_or_default();
        let stem = target
            .file_name()
            .map_or("out".into(), |n| n.to_string_lossy().into_owned());
        let prefix = format!(".{stem}.tmp-");
        let mut builder = tempfile::Builder::new();
        builder.prefix(&prefix).suffix(&suffix);
        // An ordinary file once renamed (tempfile's default is owner-only).
        #[cfg(unix)]
        builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o644));
        let file = builder.tempfile_in(&dir).with_context(|| {
            format!(
                "creating a temporary file for {} in {}",
                target.display(),
                dir.display()
            )
        })?;
        Ok(Staged {
            file,
            target: target.to_path_buf(),
        })
    }

    pub fn path(&self) -> &Path {
        self.file.path()
    }

    pub fn writer(&mut self) -> &mut std::fs::File {
        self.file.as_file_mut()
    }

    /// Flushes, syncs and renames into place.
    pub fn commit(mut self) -> anyhow::Result<()> {
        self.file
            .as_file_mut()
            .flush()
            .and_then(|_| self.file.as_file().sync_all())
            .with_context(|| format!("writing {}", self.target.display()))?;
        let target = self.target.clone();
        self.file
            .persist(&target)
            .map_err(|e| e.error)
            .with_context(|| format!("renaming into {}", target.display()))?;
        Ok(())
    }
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let mut s = Staged::new(path)?;
    s.writer()
        .write_all(bytes)
        .with_context(|| format!("writing {}", path.display()))?;
    s.commit()
}

/// An error that ends the command with a given exit status (documented by the command) instead
/// of the usual 1; `main` prints `message` as any other error.
#[derive(Debug)]
pub struct Failure {
    pub code: u8,
    pub message: String,
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Failure {}
