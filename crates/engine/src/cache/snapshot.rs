//! Reading a cache without holding it: `status`, `log`, `compare`, `dag` and `report`
//! must neither wait for a run nor make one that starts meanwhile fail on the lock, nor
//! touch what a run writes. sled 0.34 has one writer per folder and no read-only mode, so
//! the reader copies the index folder into a private temporary one and opens the copy:
//! the objects, the run memo and the submission ledger are read where they are, the
//! journal is copied for its deferred index entries, and nothing of a holder's (its
//! journal's jobs and placements, staging folders, processes) is recovered, swept or
//! written. What a killed run left is recovered by the next command
//! that takes the cache (a run, `gc`, `verify`); until then a reader sees the index as the
//! killed run last flushed it.
//!
//! The copy is taken while no file of the index changes (size and mtime the same before
//! and after; sled writes in bursts at most once a second, `flush_every_ms`), so it is the
//! index as of one moment, which sled opens as it opens one after a crash.

use super::journal::Journal;
use super::objects::ObjectStore;
use super::{index, orphans, Cache, CacheError, Recovery};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

/// How long a reader tries for a copy taken while nothing changed.
const STEADY_WITHIN: Duration = Duration::from_secs(5);

/// What a snapshot cache keeps alive: the copy, removed with it, and who held the cache.
pub struct Snapshot {
    /// `pid N on HOST`, as the cache's lock file names its holder, while that process
    /// lives.
    pub holder: Option<String>,
    _copy: tempfile::TempDir,
}

impl Cache {
    /// Opens the cache at `dir` to read it: a [`Snapshot`] of its index, whoever holds it;
    /// the lock is never taken, not even for a moment.
    pub fn open_to_read(dir: &Path) -> Result<Cache, CacheError> {
        let text = std::fs::read_to_string(dir.join("lock")).unwrap_or_default();
        Cache::snapshot(dir, super::lock::live_holder(&text))
    }

    /// A read-only view of the cache at `dir`; `holder` names the process holding it, if
    /// one does (see the module doc).
    pub fn snapshot(dir: &Path, holder: Option<String>) -> Result<Cache, CacheError> {
        let io_err = |source| CacheError::Io { dir: dir.to_path_buf(), source };
        let copy = tempfile::Builder::new().prefix("hangar-snapshot-").tempdir().map_err(io_err)?;
        // The holder's deferred entries (a no-op's run record) are taken in by the copy;
        // the copy's journal is the copy's to write. Copied before the index: a holder
        // empties its journal only after the index holding its entries is flushed, so
        // every entry is in one copy or the other.
        let journal = Arc::new(Journal::new(copy.path().join("journal")));
        match std::fs::copy(dir.join("journal"), journal.path()) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(io_err(e)),
            _ => {}
        }
        copy_steady(&dir.join("index"), &copy.path().join("index")).map_err(io_err)?;
        let index = Arc::new(index::Index::new(copy.path(), journal.clone()));
        // A cache of the old layout: its deferred log came with the index folder.
        journal.adopt_legacy(copy.path(), || index.id()).map_err(io_err)?;
        Ok(Cache {
            dir: dir.to_path_buf(),
            fingerprints: super::fingerprints_over(&index),
            index,
            objects: ObjectStore::new(dir.join("objects")),
            journal,
            processes: orphans::ProcessRegistry::new(copy.path()),
            recovery: Recovery::default(),
            _lock: None,
            workspace_lock: None,
            snapshot: Some(Snapshot { holder, _copy: copy }),
        })
    }

    /// The live process holding the cache this snapshot copies (`None`: nobody, or this
    /// is no snapshot).
    pub fn snapshot_of(&self) -> Option<&str> {
        self.snapshot.as_ref().and_then(|s| s.holder.as_deref())
    }
}

/// Size and mtime of every file under `dir`, sorted by path, but sled's half-written
/// snapshots (`snap.N.generating`, renamed when done): one is not part of the index (an
/// open would read it as the newest).
fn listing(dir: &Path) -> std::io::Result<Vec<(PathBuf, u64, SystemTime)>> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        let entries = match std::fs::read_dir(&d) {
            Ok(e) => e,
            // A cache whose first run has not opened its index yet.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound && d == dir => return Ok(out),
            Err(e) => return Err(e),
        };
        for e in entries {
            let e = e?;
            let m = e.metadata()?;
            if m.is_dir() {
                todo.push(e.path());
            } else if m.is_file() && !e.file_name().to_string_lossy().ends_with(".generating") {
                out.push((e.path(), m.len(), m.modified()?));
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Copies the files under `from` into `to` until one copy was taken while none of them
/// changed; a file that vanished mid-copy (sled replacing a snapshot) means another try.
fn copy_steady(from: &Path, to: &Path) -> std::io::Result<()> {
    let started = Instant::now();
    loop {
        let before = listing(from)?;
        let _ = std::fs::remove_dir_all(to);
        std::fs::create_dir_all(to)?;
        let copied = before.iter().try_for_each(|(path, _, _)| {
            let dest = to.join(path.strip_prefix(from).unwrap_or(path));
            if let Some(parent) = dest.parent() {
                std::fs::create_dir_all(parent)?;
            }
            std::fs::copy(path, dest).map(drop)
        });
        let steady = copied.is_ok() && listing(from).is_ok_and(|after| after == before);
        if steady {
            return Ok(());
        }
        if started.elapsed() > STEADY_WITHIN {
            return Err(copied.err().unwrap_or_else(|| {
                std::io::Error::other("its index kept changing while it was copied; run the command again")
            }));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_cache_is_read_from_a_copy_that_leaves_it_untouched() {
        let dir = tempfile::tempdir().unwrap();
        let holder = Cache::open(dir.path()).unwrap();
        holder.open_index().unwrap();
        let t = holder.index().unwrap();
        t.runs.insert(b"r1", b"{}".as_slice()).unwrap();
        holder.flush().unwrap();
        let reader = Cache::open_to_read(dir.path()).unwrap();
        let holder_says = reader.snapshot_of().unwrap().to_string();
        assert!(holder_says.starts_with(&format!("pid {}", std::process::id())), "{holder_says}");
        let rt = reader.index().unwrap();
        assert_eq!(rt.runs.get(b"r1").unwrap().as_deref(), Some(b"{}".as_slice()));
        // The reader's writes stay in its copy.
        rt.runs.insert(b"r2", b"{}".as_slice()).unwrap();
        drop(reader);
        assert!(t.runs.get(b"r2").unwrap().is_none());
        t.runs.insert(b"r3", b"{}".as_slice()).unwrap();
        holder.flush().unwrap();
        drop(holder);
        let after = Cache::open_to_read(dir.path()).unwrap();
        assert!(after.snapshot_of().is_none(), "nobody holds it now");
        // Reading never takes the lock: a run can start meanwhile.
        let run = Cache::open(dir.path()).unwrap();
        let at = after.index().unwrap();
        assert!(at.runs.get(b"r3").unwrap().is_some() && at.runs.get(b"r2").unwrap().is_none());
        drop(run);
    }
}
