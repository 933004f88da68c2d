//! The cache: a sled index (job key -> output manifest and run record, the latest key of
//! every job, run summaries, the stat cache) beside the content-addressed object store,
//! job logs and staging directories, all under one directory (`cache/` by default).
//!
//! Invariant: an index entry is written only after the objects it names are in the store
//! and durable (see `commit`); staging directories are private to one run and are swept
//! when the next run takes the lock.
//!
//! Taking the lock also recovers from a killed holder, in this order: its jobs still
//! running are stopped ([`orphans`]), its staging directories and the temporaries it left
//! beside workspace files are removed (the journal's `placing` lines), and the jobs it
//! had finished are replayed from the [`journal`] into the index. docs/store.md has the
//! whole store: what is kept, which write publishes a job, what recovery does.
//!
//! Only this module touches sled trees ([`index`] opens them, when first asked for):
//! publication and restoring go through [`publish`], latest-key upkeep and commit batching
//! through [`latest`].

mod error;
pub mod gc;
pub(crate) mod index;
pub(crate) mod journal;
pub(crate) mod latest;
mod lock;
pub(crate) mod memo;
pub mod objects;
pub(crate) mod orphans;
pub(crate) mod publish;
pub mod run_jobs;
pub mod runs;
pub(crate) mod snapshot;
pub mod submissions;

pub use lock::hostname;

use crate::fingerprint::{Fingerprinter, Hash};
pub use error::CacheError;
use journal::Journal;
use objects::ObjectStore;
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io;
use std::path::{Component, Path, PathBuf};

/// One output file of a job, as recorded in its manifest.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq)]
pub struct OutputFile {
    /// Workspace-relative path.
    pub path: String,
    /// blake3, hex.
    pub hash: String,
    pub size: u64,
    #[serde(default)]
    pub exec: bool,
}

impl OutputFile {
    /// The hash its hex says (all zeros for text that is not 64 hex digits, which no
    /// object has).
    pub fn hash(&self) -> Hash {
        Hash::from(hex_32(self.hash.as_bytes()).unwrap_or([0; 32]))
    }
}

/// 64 hex digits (either case) as 32 bytes. By a table, a byte a digit pair: an aggregate
/// over 10^5 jobs decodes as many hashes to be keyed, and `Hash::from_hex`'s digit-by-digit
/// matching was most of it.
fn hex_32(hex: &[u8]) -> Option<[u8; 32]> {
    const INVALID: u8 = 0xff;
    const VALUE: [u8; 256] = {
        let mut t = [INVALID; 256];
        let mut i = 0;
        while i < 10 {
            t[b'0' as usize + i] = i as u8;
            i += 1;
        }
        let mut i = 0;
        while i < 6 {
            t[b'a' as usize + i] = 10 + i as u8;
            t[b'A' as usize + i] = 10 + i as u8;
            i += 1;
        }
        t
    };
    if hex.len() != 64 {
        return None;
    }
    let mut out = [0u8; 32];
    for (byte, pair) in out.iter_mut().zip(hex.chunks_exact(2)) {
        let (hi, lo) = (VALUE[pair[0] as usize], VALUE[pair[1] as usize]);
        if hi == INVALID || lo == INVALID {
            return None;
        }
        *byte = hi << 4 | lo;
    }
    Some(out)
}

/// Where and how a job ran.
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
pub struct RunInfo {
    pub run_id: String,
    pub started_ms: u64,
    pub ended_ms: u64,
    pub exit_code: Option<i32>,
    pub host: String,
    pub attempts: u32,
    pub log_out: String,
    pub log_err: String,
    /// Executor-specific id (e.g. a Slurm job id).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub executor_id: Option<String>,
}

/// What the index holds under a job key.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JobRecord {
    pub stage: String,
    pub job: String,
    /// The declared outs (files or directories), workspace-relative.
    pub outs: Vec<String>,
    pub outputs: Vec<OutputFile>,
    pub run: RunInfo,
}

impl JobRecord {
    /// Whether this record can be placed at all, whoever wrote it (a remote, a journal line,
    /// an index entry): every out is a plain workspace-relative path that no workspace
    /// policy protects ([`protected_out`]), and every output file lies inside one out as
    /// placing reads it, with a well-formed hash. Checked before a record from outside this
    /// process enters the index and before a record places anything.
    pub fn check_outputs(&self) -> Result<(), String> {
        for out in &self.outs {
            if let Some(why) = protected_out(out) {
                return Err(format!("its record declares out `{out}`, {why}"));
            }
        }
        for o in &self.outputs {
            let inside =
                !o.path.is_empty() && Path::new(&o.path).components().all(|c| matches!(c, Component::Normal(_)));
            let covered = self.outs.iter().any(|out| self.out_holds(out, &o.path));
            let hex = o.hash.len() == 64 && o.hash.bytes().all(|b| b.is_ascii_hexdigit());
            if !(inside && covered && hex) {
                return Err(format!("its record lists a bad output `{}`", o.path));
            }
        }
        Ok(())
    }

    /// Whether `path` is a file that out `out` can hold as placing reads it: an out is
    /// either one file (its own path; never for a `/` out) or a folder of files strictly
    /// below it, never both (placing cuts the folder's name off each of its files).
    fn out_holds(&self, out: &str, path: &str) -> bool {
        let dir = out.trim_end_matches('/');
        if path != dir {
            return publish::covers(dir, path);
        }
        !out.ends_with('/') && !self.outputs.iter().any(|p| p.path != dir && publish::covers(dir, &p.path))
    }
}

/// The workspace's own state, by its top-level name: version control, hangar's files, the
/// default cache. [`protected_out`] refuses an out in it; the pipeline loader also refuses
/// an out whose references could name one of these.
pub(crate) const WORKSPACE_STATE: &[&str] = &[".git", ".hg", ".svn", ".jj", "cache", "hangar.lock", ".hangar.yaml"];

/// Why a workspace-relative out may never be written by hangar, if it may not: not a plain
/// relative path below the workspace, or the workspace's own state (version control,
/// `hangar.lock`, `.hangar.yaml`, the default cache). The pipeline checks its outs against
/// this at load; placing checks every record against it again.
pub(crate) fn protected_out(out: &str) -> Option<&'static str> {
    let mut names = Vec::new();
    for c in Path::new(out.trim_end_matches('/')).components() {
        match c {
            Component::Normal(n) => names.push(n.to_string_lossy()),
            _ => return Some("which is not a path below the workspace"),
        }
    }
    let Some(first) = names.first() else { return Some("which is not a path below the workspace") };
    match first.as_ref() {
        ".git" | ".hg" | ".svn" | ".jj" => Some("which is version control's"),
        "cache" => Some("which is hangar's cache"),
        "hangar.lock" | ".hangar.yaml" if names.len() == 1 => Some("which is the workspace's own hangar file"),
        _ => None,
    }
}

#[cfg(test)]
mod protected_tests {
    #[test]
    fn every_name_of_the_workspace_state_is_protected() {
        for name in super::WORKSPACE_STATE {
            assert!(super::protected_out(name).is_some(), "{name}");
        }
        assert!(super::protected_out("build/hangar.lock").is_none());
        assert!(super::protected_out("./x").is_some() && super::protected_out("").is_some());
    }
}

/// The latest key of a job id in a pipeline, with the named hashes that made it, so that
/// `status` can say which of them changed.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct LatestEntry {
    pub key: String,
    pub components: Vec<(String, String)>,
}

/// What opening the cache found and repaired after a killed holder.
#[derive(Debug, Default, Clone, Serialize)]
pub struct Recovery {
    /// Process groups of jobs a dead hangar left running, now stopped.
    pub orphans_stopped: Vec<i32>,
    /// Temporaries removed beside workspace files.
    pub temps_removed: usize,
    /// Finished jobs taken from the journal into the index.
    pub jobs_replayed: usize,
}

impl Recovery {
    /// One line for the user, or nothing when there was nothing to recover.
    pub fn describe(&self) -> Option<String> {
        let mut parts = Vec::new();
        if !self.orphans_stopped.is_empty() {
            parts.push(format!("stopped {} job(s) a killed hangar left running", self.orphans_stopped.len()));
        }
        if self.jobs_replayed > 0 {
            parts.push(format!("kept {} finished job(s) from its journal", self.jobs_replayed));
        }
        if self.temps_removed > 0 {
            parts.push(format!("removed {} temporary file(s) it left in the workspace", self.temps_removed));
        }
        (!parts.is_empty()).then(|| format!("hangar: recovered from an interrupted run: {}", parts.join("; ")))
    }
}

/// The index and stores of one cache directory, held under an exclusive lock.
pub struct Cache {
    pub dir: PathBuf,
    /// The sled index, opened on first use ([`index`]).
    index: std::sync::Arc<index::Index>,
    pub objects: ObjectStore,
    pub fingerprints: Fingerprinter,
    /// The one log: published jobs, placements, deferred index entries ([`journal`]).
    pub journal: std::sync::Arc<Journal>,
    pub processes: orphans::ProcessRegistry,
    pub recovery: Recovery,
    /// The cache's lock; `None` for a [`snapshot`], which holds nothing.
    _lock: Option<File>,
    /// The workspace this process works on, locked ([`Cache::hold_workspace`]).
    workspace_lock: Option<File>,
    /// Set when this is a read-only copy of the index of a cache another process holds.
    snapshot: Option<snapshot::Snapshot>,
}

/// The stat cache over `index`'s `stat` tree (opened on demand when asked to, else only
/// when the index already is).
fn fingerprints_over(index: &std::sync::Arc<index::Index>) -> Fingerprinter {
    let index = index.clone();
    Fingerprinter::new(std::sync::Arc::new(move |open| match open {
        true => index.trees().ok().map(|t| t.stat.clone()),
        false => index.opened().map(|t| t.stat.clone()),
    }))
}

impl Cache {
    /// Opens (creating) the cache at `dir`, failing fast when another process holds it.
    pub fn open(dir: &Path) -> Result<Cache, CacheError> {
        let io_err = |source| CacheError::Io { dir: dir.to_path_buf(), source };
        std::fs::create_dir_all(dir).map_err(io_err)?;
        let lock = lock::take(dir)?;
        // We hold the lock: the previous holder is gone. Its jobs must stop before
        // anything else is touched (they may still write into tmp/).
        let processes = orphans::ProcessRegistry::new(dir);
        let mut recovery = Recovery { orphans_stopped: processes.reap(), ..Default::default() };
        // Whatever is in tmp/ belongs to a run that was killed, except the staging
        // directories of cluster jobs it submitted (they may still be running: a later run
        // re-attaches to them).
        submissions::sweep_tmp_keeping(&dir.join("tmp"), &submissions::Ledger::new(dir).staging_dirs());
        let journal = std::sync::Arc::new(Journal::new(dir.join("journal")));
        let index = std::sync::Arc::new(index::Index::new(dir, journal.clone()));
        journal.adopt_legacy(dir, || index.id()).map_err(io_err)?;
        // One read of the journal serves the sweep and the replay (the `index` lines that
        // no-op runs add up are not parsed).
        let contents = Journal::read_kinds(journal.path(), false);
        recovery.temps_removed = journal::sweep_targets(&contents.placing);
        let mut cache = Cache {
            dir: dir.to_path_buf(),
            fingerprints: fingerprints_over(&index),
            index,
            objects: ObjectStore::new(dir.join("objects")),
            journal,
            processes,
            recovery,
            _lock: Some(lock),
            workspace_lock: None,
            snapshot: None,
        };
        cache.recovery.jobs_replayed = cache.replay_journal(contents)?;
        Ok(cache)
    }

    /// Takes the records of jobs a killed run had finished into the index: those whose
    /// objects are all present with their sizes (the rest run again), after a `syncfs`.
    /// The journal then holds only what a closed index still waits for.
    fn replay_journal(&self, contents: journal::Contents) -> Result<usize, CacheError> {
        let index_err = |e: &dyn std::fmt::Display| CacheError::Index { dir: self.dir.clone(), message: e.to_string() };
        let only_waiting = contents.jobs.is_empty() && contents.placing.is_empty();
        let (usable, _): (Vec<journal::Entry>, Vec<_>) = contents.jobs.into_iter().partition(|(_, rec, _, _)| {
            rec.outputs.iter().all(|o| {
                std::fs::symlink_metadata(self.objects.path_of(&o.hash()))
                    .is_ok_and(|m| m.is_file() && m.len() == o.size)
            })
        });
        let replayed = usable.len();
        if replayed > 0 {
            self.index.open_now()?;
            let mut records = Vec::with_capacity(replayed);
            let mut latest = Vec::new();
            let mut unpushed = Vec::new();
            for (key, rec, l, push) in usable {
                latest.extend(l.map(|(k, entry)| (k.into_bytes(), entry)));
                if push {
                    unpushed.push(key.clone());
                }
                records.push((key, rec));
            }
            // The same commit as a run's: objects made durable first, then the index.
            self.commit_marked(&records, &latest, &unpushed).map_err(|e| index_err(&e))?;
            self.flush().map_err(|e| index_err(&e))?;
        }
        // An open index took the deferred entries in; a closed one still waits for them
        // (a journal of nothing else is left as it is: the no-op path writes nothing).
        if self.index.started() {
            self.journal.clear().map_err(|e| index_err(&e))?;
        } else if !only_waiting {
            let waiting = Journal::read(self.journal.path()).index;
            self.journal.keep_only(waiting).map_err(|e| index_err(&e))?;
        }
        Ok(replayed)
    }

    /// The index's trees, opened on first use: an index that cannot be opened is an
    /// error here, at every call.
    pub fn index(&self) -> Result<&index::Trees, sled::Error> {
        self.index.trees()
    }

    /// Opens the index now (commands that always read it), with the cache's error.
    pub fn open_index(&self) -> Result<&index::Trees, CacheError> {
        self.index.open_now()
    }

    /// Whether the index is open (an open that failed counts: its readers get the error).
    pub fn index_is_open(&self) -> bool {
        self.index.started()
    }

    /// Starts opening the index on a thread, for a run that will need it (see
    /// [`index::Index::open_in_background`]).
    pub fn open_index_in_background(&self) {
        self.index.open_in_background();
    }

    /// Closes the cache and, after a process that committed many entries, opens its index
    /// once more so that sled writes its snapshot now rather than in the next run (see
    /// [`index::CHECKPOINT_FROM`]). Best effort: a cache another process took meanwhile is
    /// left as it is.
    pub fn close(self) {
        let (dir, checkpoint) = (self.dir.clone(), self.index.wrote_many() && self.snapshot.is_none());
        drop(self);
        if checkpoint {
            if let Ok(cache) = Cache::open(&dir) {
                let _ = cache.open_index();
            }
        }
    }

    /// Stores `value` under `key` in a tree a no-op run writes, without opening the index
    /// for it (see [`index::Index::put_deferred`]).
    pub fn put_deferred(&self, tree: index::Deferred, key: &str, value: &str) -> io::Result<()> {
        self.index.put_deferred(tree, key, value)
    }

    pub fn tmp_dir(&self) -> PathBuf {
        self.dir.join("tmp")
    }

    pub fn logs_dir(&self) -> PathBuf {
        self.dir.join("logs")
    }

    /// The record under `key`; a record that does not parse is a miss, an index that
    /// cannot be read an error.
    pub fn job(&self, key: &str) -> Result<Option<JobRecord>, sled::Error> {
        let Some(v) = self.index()?.jobs.get(key.as_bytes())? else { return Ok(None) };
        Ok(serde_json::from_slice(&v).ok())
    }

    pub fn latest_key(pipeline: &str, job: &str) -> Vec<u8> {
        let mut k = Vec::with_capacity(pipeline.len() + job.len() + 1);
        k.extend_from_slice(pipeline.as_bytes());
        k.push(0);
        k.extend_from_slice(job.as_bytes());
        k
    }

    /// The latest entry of `job` in `scope` (`<workspace>\0<pipeline>`).
    pub fn latest(&self, scope: &str, job: &str) -> Result<Option<LatestEntry>, sled::Error> {
        let Some(v) = self.index()?.latest.get(Cache::latest_key(scope, job))? else { return Ok(None) };
        Ok(serde_json::from_slice(&v).ok())
    }

    /// Makes a batch of finished work durable, in order: objects (each, or a `syncfs` for
    /// many), then index.
    pub fn commit(&self, records: &[(String, JobRecord)], latest: &[(Vec<u8>, LatestEntry)]) -> io::Result<()> {
        self.commit_marked(records, latest, &[])
    }

    /// [`Cache::commit`], marking `unpushed` keys as owed to the remote first (sled's log
    /// keeps its order: a record that survives a crash has its mark).
    pub fn commit_marked(
        &self,
        records: &[(String, JobRecord)],
        latest: &[(Vec<u8>, LatestEntry)],
        unpushed: &[String],
    ) -> io::Result<()> {
        let hashes: Vec<Hash> = records.iter().flat_map(|(_, r)| r.outputs.iter().map(OutputFile::hash)).collect();
        if hashes.len() > objects::SYNC_EACH_UP_TO {
            objects::sync_filesystem(&self.dir)?;
        } else if !hashes.is_empty() {
            objects::sync_objects(&self.objects, &hashes)?;
        }
        if !records.is_empty() || !latest.is_empty() {
            // Before the writes: a memo never outlives what it summarised.
            self.bump_generation()?;
        }
        self.index.wrote(records.len() + latest.len());
        if !unpushed.is_empty() {
            let mut marks = sled::Batch::default();
            for key in unpushed {
                marks.insert(key.as_bytes(), &[][..]);
            }
            self.index()?.unpushed.apply_batch(marks).map_err(io::Error::other)?;
        }
        let mut jobs = sled::Batch::default();
        for (key, rec) in records {
            jobs.insert(key.as_bytes(), serde_json::to_vec(rec)?);
        }
        self.index()?.jobs.apply_batch(jobs).map_err(io::Error::other)?;
        let (mut lb, mut cb) = (sled::Batch::default(), sled::Batch::default());
        for (k, e) in latest {
            lb.insert(k.clone(), serde_json::to_vec(e)?);
            cb.insert(e.key.as_bytes(), serde_json::to_vec(&e.components)?);
        }
        self.index()?.latest.apply_batch(lb).map_err(io::Error::other)?;
        self.index()?.components.apply_batch(cb).map_err(io::Error::other)?;
        Ok(())
    }

    /// The keys of jobs a write-mode run published whose push was never confirmed.
    pub fn unpushed(&self) -> Result<Vec<String>, sled::Error> {
        let mut keys = Vec::new();
        for kv in self.index()?.unpushed.iter() {
            let (k, _) = kv?;
            keys.push(String::from_utf8_lossy(&k).into_owned());
        }
        Ok(keys)
    }

    /// The remote has these jobs now (or they are gone here): their marks go.
    pub fn confirm_pushed(&self, keys: &[String]) -> Result<(), sled::Error> {
        if keys.is_empty() {
            return Ok(());
        }
        let mut b = sled::Batch::default();
        for k in keys {
            b.remove(k.as_bytes());
        }
        self.index()?.unpushed.apply_batch(b)
    }

    /// Flushes the index when it is open: a run that never opened it wrote nothing to it.
    pub fn flush(&self) -> io::Result<()> {
        self.index.flush()
    }
}

/// Opens the sled index. sled 0.34 panics on some damaged files (a truncated segment)
/// instead of returning an error: that is caught here and becomes the same error.
pub(super) fn open_sled(path: &Path) -> Result<sled::Db, String> {
    sweep_sled_temporaries(path);
    let config = sled::Config::new().path(path).cache_capacity(32 * 1024 * 1024).flush_every_ms(Some(1000));
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let started = std::time::Instant::now();
    let mut seen_free = false;
    let opened = loop {
        let config = config.clone();
        let opened = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || config.open()));
        // sled's own lock on its file (a `flock`) can be held for a moment by a child
        // being started, between fork and exec, by the holder that has just closed it (or
        // by another thread of this process): we hold `cache/lock`, so nothing else can.
        // Told by the lock itself, not by sled's message: an I/O failure while the file's
        // lock is held (or was, until a moment ago: one more try) is waited out.
        match &opened {
            Ok(Err(sled::Error::Io(_))) if started.elapsed() < lock::GRACE => {
                if !lock::flock_held(&path.join("db")) && std::mem::replace(&mut seen_free, true) {
                    break opened;
                }
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            _ => break opened,
        }
    };
    std::panic::set_hook(hook);
    match opened {
        Ok(Ok(db)) => {
            start_writeback(path.join("db"));
            Ok(db)
        }
        Ok(Err(e)) => Err(e.to_string()),
        Err(panic) => {
            let what = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            Err(format!("the index is damaged ({what})"))
        }
    }
}

/// Removes the snapshots sled 0.34 was writing when its process stopped
/// (`snap.<lsn>.generating`). sled writes a snapshot into that name and renames it when
/// whole, but its reader skips only another suffix (`.in___motion`), so a leftover (an
/// empty one, after a full disk) was read as the newest snapshot and every later open
/// failed "Read corrupted data". The caller holds `cache/lock`: no writer is alive.
fn sweep_sled_temporaries(path: &Path) {
    let Ok(entries) = std::fs::read_dir(path) else { return };
    for e in entries.flatten() {
        let name = e.file_name();
        let name = name.to_string_lossy();
        if name.starts_with("snap.") && name.ends_with(".generating") {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Starts writing the index file back to disk, on a thread of its own, without waiting.
/// sled 0.34's open rewrites every free segment of the file with a marker, whether it
/// holds one or not (38 MB at 10^5 jobs), and the run's first flush `fsync`s the file: it
/// then wrote those pages itself, 20-60 ms of each sync while the disk was still busy
/// with an earlier run's writeback. Started now, the writeback is over long before.
fn start_writeback(file: PathBuf) {
    let _ = std::thread::Builder::new().name("hangar-writeback".into()).spawn(move || {
        if let Ok(f) = std::fs::File::open(&file) {
            use std::os::fd::AsRawFd;
            // SAFETY: a plain syscall on a descriptor this closure owns.
            unsafe { libc::sync_file_range(f.as_raw_fd(), 0, 0, libc::SYNC_FILE_RANGE_WRITE) };
        }
    });
}

#[cfg(test)]
mod tests {
    use super::Cache;
    use std::sync::atomic::{AtomicBool, Ordering};

    #[test]
    fn an_outputs_hash_is_its_hex_decoded_as_blake3_decodes_it() {
        let file = |hash: String| super::OutputFile { path: "a".into(), hash, size: 0, exec: false };
        for i in 0..200u32 {
            let h = blake3::hash(&i.to_le_bytes());
            let hex = h.to_hex().to_string();
            assert_eq!(file(hex.clone()).hash(), h);
            assert_eq!(file(hex.to_uppercase()).hash(), blake3::Hash::from_hex(hex.to_uppercase()).unwrap());
        }
        let zero = blake3::Hash::from([0; 32]);
        let good = blake3::hash(b"x").to_hex().to_string();
        for bad in [
            String::new(),
            good[..62].to_string(),
            format!("{good}00"),
            format!("g{}", &good[1..]),
            format!("{}/", &good[..63]),
            format!("{}é", &good[..62]),
        ] {
            assert!(blake3::Hash::from_hex(&bad).is_err(), "{bad}");
            assert_eq!(file(bad).hash(), zero);
        }
    }

    fn snapshots(dir: &std::path::Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir.join("index"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("snap.") && !n.ends_with(".generating"))
            .collect();
        names.sort();
        names
    }

    /// sled writes its snapshot only when it opens: closing after many commits opens the
    /// index once more, so the next run's open has little log to replay; after few it
    /// does not, and either way the cache is free again.
    #[test]
    fn closing_after_many_commits_checkpoints_the_index() {
        let dir = tempfile::tempdir().unwrap();
        for (many, checkpointed) in [(false, false), (true, true)] {
            let cache = Cache::open(dir.path()).unwrap();
            cache.index().unwrap().runs.insert(format!("run-{many}"), &b"{}"[..]).unwrap();
            cache.flush().unwrap();
            if many {
                cache.index.wrote(super::index::CHECKPOINT_FROM);
            }
            let before = snapshots(dir.path());
            cache.close();
            assert_eq!(snapshots(dir.path()) != before, checkpointed, "many: {many}");
            drop(Cache::open(dir.path()).expect("free again"));
        }
    }

    /// Children started by other threads inherit the index file's descriptor, and with it
    /// sled's lock, until they exec: reopening the cache meanwhile must wait, not fail.
    #[test]
    fn reopening_while_other_threads_start_children_succeeds() {
        let dir = tempfile::tempdir().unwrap();
        drop(Cache::open(dir.path()).unwrap());
        let stop = AtomicBool::new(false);
        std::thread::scope(|s| {
            for _ in 0..2 {
                s.spawn(|| {
                    while !stop.load(Ordering::Relaxed) {
                        let _ = std::process::Command::new("true").status();
                    }
                });
            }
            for i in 0..100 {
                if let Err(e) = Cache::open(dir.path()) {
                    stop.store(true, Ordering::Relaxed);
                    panic!("open {i}: {e}");
                }
            }
            stop.store(true, Ordering::Relaxed);
        });
    }
}
