//! `OUT/.lock`: one writer per output folder.
//!
//! [`OutLock::acquire`] creates `OUT/.lock` holding the process id, atomically (the id is
//! written to a temporary file which is then hard-linked to `.lock`, which fails when the
//! lock exists), and the lock is removed when the [`OutLock`] is dropped. A lock whose process
//! is alive refuses the second writer ([`LockError::Held`], naming the file and the id); a
//! lock whose process is gone (a killed run) is stale and is taken over with a warning. Two
//! runs taking over the same stale lock at the same instant are not told apart.

use std::io::ErrorKind;
use std::path::{Path, PathBuf};

use thiserror::Error;

/// The lock file's name in OUT.
pub const LOCK_FILE: &str = ".lock";

/// Why OUT could not be locked.
#[derive(Debug, Error)]
pub enum LockError {
    /// Another live process holds the lock.
    #[error(
        "{}: held by process {pid}, which is writing into this output folder; wait for it to \
         finish (or, if process {pid} is not umbra, remove the file)",
        path.display()
    )]
    Held {
        /// The lock file.
        path: PathBuf,
        /// The id of the process holding it.
        pid: u32,
    },
    /// The lock file could not be made, read or removed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
}

/// A held lock on an output folder; dropping it removes `OUT/.lock`.
#[derive(Debug)]
pub struct OutLock {
    path: PathBuf,
}

impl OutLock {
    /// Locks `out` (which must exist) for this process. Returns the lock and, when a stale
    /// lock was taken over, the warning that says so.
    pub fn acquire(out: &Path) -> Result<(OutLock, Option<String>), LockError> {
        let path = out.join(LOCK_FILE);
        let io = |p: &Path| {
            let p = p.to_path_buf();
            move |source| LockError::Io { path: p, source }
        };
        let pid = std::process::id();
        let tmp = out.join(format!(".lock.{pid}.tmp"));
        std::fs::write(&tmp, format!("{pid}\n")).map_err(io(&tmp))?;
        let mut warning = None;
        // Twice at most: once, and once more after removing a stale lock.
        let result = (|| {
            for _ in 0..2 {
                match std::fs::hard_link(&tmp, &path) {
                    Ok(()) => return Ok(()),
                    Err(e) if e.kind() == ErrorKind::AlreadyExists => {}
                    Err(e) => return Err(io(&path)(e)),
                }
                let text = match std::fs::read_to_string(&path) {
                    Ok(t) => t,
                    // Released between the two calls: try again.
                    Err(e) if e.kind() == ErrorKind::NotFound => continue,
                    Err(e) => return Err(io(&path)(e)),
                };
                match text.trim().parse::<u32>() {
                    Ok(holder) if holder == pid || process_alive(holder) => {
                        return Err(LockError::Held { path: path.clone(), pid: holder })
                    }
                    held => {
                        let who = held
                            .map_or_else(|_| "an unreadable process id".into(), |p| format!("process {p}"));
                        let msg = format!(
                            "{}: stale lock of {who}, which is no longer running; taken over",
                            path.display()
                        );
                        tracing::warn!("{msg}");
                        warning = Some(msg);
                        match std::fs::remove_file(&path) {
                            Err(e) if e.kind() != ErrorKind::NotFound => return Err(io(&path)(e)),
                            _ => {}
                        }
                    }
                }
            }
            Err(LockError::Io {
                path: path.clone(),
                source: std::io::Error::other("the lock changed hands while it was being taken"),
            })
        })();
        let _ = std::fs::remove_file(&tmp);
        result.map(|()| (OutLock { path }, warning))
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for OutLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// True when a process with id `pid` exists (signal 0 checks without sending anything; a
/// process of another user answers EPERM, which is alive too).
fn process_alive(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else { return false };
    if pid <= 0 {
        return false;
    }
    // SAFETY: kill with signal 0 sends nothing; it only checks that the process exists.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn second_lock_is_refused_and_released_on_drop() {
        let dir = tempfile::tempdir().unwrap();
        let (lock, warning) = OutLock::acquire(dir.path()).unwrap();
        assert!(warning.is_none());
        match OutLock::acquire(dir.path()) {
            Err(LockError::Held { pid, .. }) => assert_eq!(pid, std::process::id()),
            other => panic!("expected Held, got {other:?}"),
        }
        drop(lock);
        assert!(!dir.path().join(LOCK_FILE).exists());
        assert!(OutLock::acquire(dir.path()).is_ok());
    }
}
