//! The writer lock: one process at a time writes a database file it opened with
//! [`Store::open_exclusive`](crate::Store::open_exclusive).

use crate::error::{Result, StoreError};
use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// An exclusive advisory lock (`flock`) on `<db>.lock`, held while this value lives. The file
/// stays behind when the lock is released; only the lock says whether someone holds it, the
/// text in it only who held it last.
#[derive(Debug)]
pub(crate) struct WriterLock {
    _file: File,
}

/// `<db>.lock` beside the database file.
pub fn lock_path(db: &Path) -> PathBuf {
    let mut name = db.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".lock");
    db.with_file_name(name)
}

impl WriterLock {
    pub(crate) fn take(db: &Path, holder: &str) -> Result<WriterLock> {
        let path = lock_path(db);
        let io = |source| StoreError::Io {
            path: path.clone(),
            source,
        };
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut text = String::new();
                // The holder wrote its line before anyone could see the lock taken; a reader
                // that finds it empty or unreadable still says the file is held.
                let _ = file.read_to_string(&mut text);
                let holder = text.trim();
                return Err(StoreError::Locked {
                    path: db.to_path_buf(),
                    holder: if holder.is_empty() {
                        "another process".to_string()
                    } else {
                        holder.to_string()
                    },
                });
            }
            Err(TryLockError::Error(e)) => return Err(io(e)),
        }
        let since = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let line = format!("{holder} (pid {}, since unix time {since})\n", std::process::id());
        file.set_len(0).map_err(io)?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        file.write_all(line.as_bytes()).map_err(io)?;
        file.flush().map_err(io)?;
        Ok(WriterLock { _file: file })
    }
}
