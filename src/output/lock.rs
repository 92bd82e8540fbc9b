//! One run per output directory at a time: an advisory lock on `OUT/.thermoflow.lock`.
//!
//! The lock is the operating system's (`flock`), held by the open file for as long as the run
//! lives: a run that ends, crashes or is killed releases it, so a lock file left behind by a
//! dead process is simply taken over. The file holds the holder's pid, host and start time, for
//! the message a second run prints. A cluster run takes it on process 0 only (every process of
//! one run writes into the same directory). Advisory: it keeps thermoflow runs apart, not other
//! programs, and network file systems may not honour it.
use crate::Error;
use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

/// The lock file's name inside the output directory.
pub const LOCK_FILE: &str = ".thermoflow.lock";

/// A held output lock; released when dropped (or when the process ends).
#[derive(Debug)]
pub struct OutputLock {
    _file: File,
}

/// How to wait for the lock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wait {
    /// Refuse at once when another run holds it.
    No,
    /// Block until the other run ends.
    Yes,
}

impl OutputLock {
    /// Takes the lock of output directory `out` (created if missing). [`Error::Busy`]: another
    /// run holds it (only with [`Wait::No`]); [`Error::Output`]: the directory or file cannot
    /// be made.
    pub fn acquire(out: &Path, wait: Wait) -> crate::Result<Self> {
        let path = out.join(LOCK_FILE);
        std::fs::create_dir_all(out).map_err(|e| Error::output(out, e))?;
        let mut file =
            OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(|e| Error::output(&path, e))?;
        match wait {
            Wait::Yes => file.lock().map_err(|e| Error::output(&path, e))?,
            Wait::No => match file.try_lock() {
                Ok(()) => {}
                Err(TryLockError::WouldBlock) => {
                    let mut text = String::new();
                    let _ = file.read_to_string(&mut text);
                    let holder = text.lines().next().map(str::trim).filter(|l| !l.is_empty()).unwrap_or("holder unknown").to_string();
                    return Err(Error::Busy { path, holder });
                }
                Err(TryLockError::Error(e)) => return Err(Error::output(&path, e)),
            },
        }
        // Ours now (any earlier holder is gone): say who holds it.
        let since = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let line = format!("pid {} on {}, since unix time {since}\n", std::process::id(), host());
        let written = file.set_len(0).and_then(|_| file.seek(SeekFrom::Start(0))).and_then(|_| file.write_all(line.as_bytes()));
        written.map_err(|e| Error::output(&path, e))?;
        Ok(OutputLock { _file: file })
    }
}

/// This machine's name (`/proc/sys/kernel/hostname`, `HOSTNAME`), or "unknown host".
fn host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "unknown host".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_holder_is_refused_and_the_lock_freed_on_drop() {
        let dir = tempfile::tempdir().unwrap();
        let first = OutputLock::acquire(dir.path(), Wait::No).unwrap();
        // flock locks are per open file: a second open in this process conflicts as another
        // process's would.
        let busy = OutputLock::acquire(dir.path(), Wait::No).unwrap_err();
        let Error::Busy { holder, .. } = &busy else { panic!("{busy}") };
        assert!(holder.starts_with(&format!("pid {} on ", std::process::id())), "{holder}");
        assert!(busy.to_string().contains("in use by another thermoflow run"), "{busy}");
        drop(first);
        let _again = OutputLock::acquire(dir.path(), Wait::No).unwrap();
    }

    #[test]
    fn a_lock_file_left_behind_is_taken_over() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(LOCK_FILE), "pid 999999 on elsewhere, since unix time 1\n").unwrap();
        let _lock = OutputLock::acquire(dir.path(), Wait::No).unwrap();
        let text = std::fs::read_to_string(dir.path().join(LOCK_FILE)).unwrap();
        assert!(text.starts_with(&format!("pid {} on ", std::process::id())), "{text}");
    }
}
