//! The cache's two locks: `cache/lock` (one holder per cache; the file names it, `pid N on
//! HOST`, while it holds it, and is emptied when it ends) and an `flock` on the workspace
//! folder (one run per workspace, whatever its cache). Readers take neither
//! ([`super::snapshot`]).

use super::{orphans, Cache, CacheError};
use std::fs::File;
use std::io::Write;
use std::path::Path;

/// Takes `dir`'s lock (the folder exists), failing fast when a live process holds it, and
/// writes this process's name into it.
pub(super) fn take(dir: &Path) -> Result<File, CacheError> {
    let io_err = |source| CacheError::Io { dir: dir.to_path_buf(), source };
    let lock_path = dir.join("lock");
    let mut lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(&lock_path)
        .map_err(io_err)?;
    let started = std::time::Instant::now();
    loop {
        match lock.try_lock() {
            Ok(()) => break,
            Err(std::fs::TryLockError::WouldBlock) => {
                let text = std::fs::read_to_string(&lock_path).unwrap_or_default();
                // A holder that has just died (or this process's own last one) can
                // leave the lock held for a moment by a child being started (between
                // fork and exec the child shares the lock's open file): wait for that,
                // never for another live holder.
                if holder_may_be_a_child(&text) && started.elapsed() < GRACE {
                    std::thread::sleep(std::time::Duration::from_millis(10));
                    continue;
                }
                let holder = Some(text.trim().to_string())
                    .filter(|s| !s.is_empty())
                    .map(|s| format!(" ({s})"))
                    .unwrap_or_default();
                return Err(CacheError::Locked { dir: dir.to_path_buf(), holder });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io_err(e)),
        }
    }
    lock.set_len(0).map_err(io_err)?;
    let _ = write!(lock, "pid {} on {}", std::process::id(), hostname());
    Ok(lock)
}

impl Drop for Cache {
    /// A holder that ends says so in the lock file (readers name a live holder from it);
    /// one that is killed leaves its pid, which they find dead. An index open started on a
    /// thread is waited for first.
    /// A holder that opened the index leaves no journal it took in: what waited for the
    /// index is in it once flushed (the `job` lines of a command that failed before its
    /// commit are left, for the next holder to replay).
    fn drop(&mut self) {
        // An open started on a thread ends first: sled's files are never left half made.
        self.index.wait_for_background_open();
        if let Some(lock) = &self._lock {
            if self.index.opened().is_some() {
                self.journal.sweep_placements(false);
                let left = super::journal::Journal::read_kinds(self.journal.path(), false);
                if left.jobs.is_empty() && self.index.flush().is_ok() {
                    let _ = self.journal.clear();
                }
            }
            let _ = lock.set_len(0);
        }
    }
}

impl Cache {
    /// Takes the workspace `ws` for this process, beside its cache: one hangar per workspace,
    /// whatever cache each uses (two runs with different caches wrote each other's outputs,
    /// and each recorded the other's bytes under its own keys). The lock is an `flock` on
    /// the workspace folder itself: nothing is created there, and it ends with the process.
    pub fn hold_workspace(&mut self, ws: &Path) -> Result<(), CacheError> {
        let dir = File::open(ws).map_err(|source| CacheError::Io { dir: ws.to_path_buf(), source })?;
        let started = std::time::Instant::now();
        loop {
            match dir.try_lock() {
                Ok(()) => break,
                // As for the cache's lock: a child between fork and exec may hold it a moment.
                Err(std::fs::TryLockError::WouldBlock) if started.elapsed() < GRACE => {
                    std::thread::sleep(std::time::Duration::from_millis(10));
                }
                Err(std::fs::TryLockError::WouldBlock) => {
                    return Err(CacheError::WorkspaceLocked { ws: ws.to_path_buf() })
                }
                Err(std::fs::TryLockError::Error(source)) => {
                    return Err(CacheError::Io { dir: ws.to_path_buf(), source })
                }
            }
        }
        self.workspace_lock = Some(dir);
        Ok(())
    }
}

/// How long to wait for the lock of a holder that has exited (see [`take`]).
pub(super) const GRACE: std::time::Duration = std::time::Duration::from_secs(3);

/// Whether someone holds the `flock` of the file at `path` right now (one that cannot be
/// opened: nobody). Taken and dropped at once when free.
pub(super) fn flock_held(path: &Path) -> bool {
    File::open(path).is_ok_and(|f| matches!(f.try_lock(), Err(std::fs::TryLockError::WouldBlock)))
}

/// The pid and host of a lock file's `pid N on HOST`.
fn parse_holder(text: &str) -> Option<(i32, &str)> {
    let mut words = text.split_whitespace();
    let (Some("pid"), Some(pid), Some("on"), Some(host)) = (words.next(), words.next(), words.next(), words.next())
    else {
        return None;
    };
    Some((pid.parse::<i32>().ok().filter(|p| *p > 0)?, host))
}

/// The holder `text` (a lock file's `pid N on HOST`) names, when that process runs here.
pub(super) fn live_holder(text: &str) -> Option<String> {
    let (pid, host) = parse_holder(text)?;
    (host == hostname() && orphans::ProcStat::running(pid)).then(|| text.trim().to_string())
}

/// Whether the lock file's `pid N on HOST` names a holder that can only be a child in the
/// window between fork and exec: a process of this host that is gone, or this process
/// itself (which holds a cache once at a time; its last holder was dropped, while a child
/// another thread was starting still shared the lock's open file).
fn holder_may_be_a_child(text: &str) -> bool {
    // Empty: its holder ended (see `Drop`), or a new one is about to write its name.
    if text.trim().is_empty() {
        return true;
    }
    let Some((pid, host)) = parse_holder(text) else { return false };
    if host != hostname() {
        return false;
    }
    pid == std::process::id() as i32 || !orphans::ProcStat::running(pid)
}

pub fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is valid for its length; gethostname NUL-terminates within it.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if rc != 0 {
        return "unknown".into();
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use std::time::{Duration, Instant};

    #[test]
    fn the_index_waits_for_a_moment_on_its_files_lock_and_fails_past_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("index");
        drop(super::super::open_sled(&path).unwrap());
        // sled's own threads may hold the file a moment past the close.
        let t = Instant::now();
        while super::flock_held(&path.join("db")) && t.elapsed() < super::GRACE {
            std::thread::sleep(Duration::from_millis(10));
        }
        assert!(!super::flock_held(&path.join("db")));
        // Held for a moment (a child between fork and exec): the open waits it out.
        let holder = std::fs::File::open(path.join("db")).unwrap();
        holder.lock().unwrap();
        assert!(super::flock_held(&path.join("db")));
        let t = Instant::now();
        let release = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(300));
            drop(holder);
        });
        super::super::open_sled(&path).expect("opens once the lock is free");
        assert!(t.elapsed() >= Duration::from_millis(250), "{:?}", t.elapsed());
        release.join().unwrap();
        // Held for good: the open fails after the grace, not at once and not never.
        let holder = std::fs::File::open(path.join("db")).unwrap();
        holder.lock().unwrap();
        let t = Instant::now();
        assert!(super::super::open_sled(&path).is_err());
        assert!(t.elapsed() >= super::GRACE, "{:?}", t.elapsed());
    }
}
