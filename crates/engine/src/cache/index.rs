//! The sled index (`cache/index/`), opened on first use, and the two things a run reads
//! or writes without opening it: the index *generation* and its deferred entries.
//!
//! Opening sled 0.34 is the one wait left on a no-op run: it replays its log, writes and
//! fsyncs a snapshot when the last process wrote anything, rewrites every free segment,
//! and flushes again when dropped (at 10^3 jobs that was half of a no-op's 20-60 ms, more
//! on a busy disk). A run whose memo decides every job needs none of the index, so the
//! index opens only when something asks for a tree:
//! - The generation ([`Generation`]) lives in `index/generation`, a 24-byte file, not in
//!   sled: reading it is what says whether a memo is valid. It is bumped (rewritten in
//!   place and `fdatasync`ed) before the first write to the `jobs` or `latest` tree after
//!   a memo was written or the process started, so a memo never outlives what it summarised, a crash
//!   included: the bump is on disk before sled can flush the write it announces.
//! - What a no-op run writes (its run record, its job set's name) goes to the cache's
//!   journal as `index` lines while the index is closed ([`super::journal`]), tagged with
//!   the index's id, and into the trees whenever it opens, before anything reads them.
//!   They are not synced: a power loss may lose a no-op's run record, never anything a
//!   job made.
//!
//! The generation sits inside `index/`: deleting the index deletes it, a new index is a
//! new generation, and the entries deferred for the old one are dropped.

use super::journal::{IndexLine, Journal};
use super::memo::Generation;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

/// The trees of the index.
pub struct Trees {
    pub db: sled::Db,
    /// Job key -> [`super::JobRecord`].
    pub jobs: sled::Tree,
    /// `<scope>\0<job>` -> [`super::LatestEntry`].
    pub latest: sled::Tree,
    pub runs: sled::Tree,
    /// Run id -> the hash of its job set (see [`super::run_jobs`]).
    pub run_jobs: sled::Tree,
    /// Job-set hash -> the set: stage -> job -> key, shared by runs that had the same.
    pub job_sets: sled::Tree,
    /// Job key -> the named hashes that made it, for explaining two runs' differences
    /// after the `latest` tree has moved on.
    pub components: sled::Tree,
    /// Workspace -> what this cache last wrote to its `hangar.lock` before that moved to
    /// a file of its own ([`super::run_jobs::LockState`]): read once, when the file is missing.
    pub lock_state: sled::Tree,
    /// The stat cache ([`crate::fingerprint`]).
    pub stat: sled::Tree,
    /// Job key -> nothing: a job published by a write-mode run whose push the remote has
    /// not confirmed yet (a kill stopped it). The next write-mode run pushes these first.
    pub unpushed: sled::Tree,
}

/// The trees a deferred entry goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Deferred {
    Runs = 1,
    RunJobs = 2,
}

impl Deferred {
    fn from_byte(b: u8) -> Option<Deferred> {
        match b {
            1 => Some(Deferred::Runs),
            2 => Some(Deferred::RunJobs),
            _ => None,
        }
    }

    fn tree(self, t: &Trees) -> &sled::Tree {
        match self {
            Deferred::Runs => &t.runs,
            Deferred::RunJobs => &t.run_jobs,
        }
    }
}

/// The index of one cache directory, opened when first asked for.
pub struct Index {
    /// The cache directory (the error messages name it).
    cache_dir: PathBuf,
    trees: OnceLock<Result<Trees, String>>,
    /// Where entries wait while the index is closed.
    journal: std::sync::Arc<Journal>,
    /// Held while deferred entries are appended or taken in, so that an entry goes either
    /// into the journal before the index opens or into the trees after.
    deferring: Mutex<()>,
    generation: Mutex<GenerationState>,
    /// An open on a thread has been asked for.
    opening: std::sync::atomic::AtomicBool,
    /// That thread, until waited for: a process must not end while sled creates or
    /// recovers its files (a command failing right after asking for the open left an index
    /// that no longer opened).
    opener: Mutex<Option<std::thread::JoinHandle<()>>>,
    /// Entries this process committed to `jobs` and `latest` (see [`Index::wrote_many`]).
    written: std::sync::atomic::AtomicUsize,
}

/// Committed entries from which a process checkpoints the index before it exits: sled
/// 0.34 writes its snapshot only when it opens, so the first open after a cold run of
/// 10^5 jobs replayed all its log (0.15 s at 5*10^4, on the first change after it).
pub const CHECKPOINT_FROM: usize = 8192;

#[derive(Default)]
struct GenerationState {
    current: Option<Generation>,
    /// Whether the current generation was bumped by this process and no memo has been
    /// written at it since: further writes need no new bump.
    fresh: bool,
}

impl Index {
    pub fn new(cache_dir: &Path, journal: std::sync::Arc<Journal>) -> Index {
        Index {
            cache_dir: cache_dir.to_path_buf(),
            trees: OnceLock::new(),
            journal,
            deferring: Mutex::new(()),
            generation: Mutex::new(GenerationState::default()),
            opening: Default::default(),
            opener: Mutex::new(None),
            written: Default::default(),
        }
    }

    /// Counts `n` entries committed to the `jobs` and `latest` trees.
    pub fn wrote(&self, n: usize) {
        self.written.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
    }

    /// Whether this process committed [`CHECKPOINT_FROM`] entries or more.
    pub fn wrote_many(&self) -> bool {
        self.written.load(std::sync::atomic::Ordering::Relaxed) >= CHECKPOINT_FROM
    }

    /// Starts opening the index on a thread of its own (once), for a run that will need
    /// it: its first reader then waits only for what is left of the open.
    pub fn open_in_background(self: &std::sync::Arc<Self>) {
        if self.started() || self.opening.swap(true, std::sync::atomic::Ordering::Relaxed) {
            return;
        }
        let index = self.clone();
        let opener = std::thread::Builder::new().name("hangar-index".into()).spawn(move || {
            let _ = index.trees();
        });
        *self.opener.lock().unwrap_or_else(|e| e.into_inner()) = opener.ok();
    }

    /// Waits for an open [`Index::open_in_background`] started, if any is still going.
    pub fn wait_for_background_open(&self) {
        let opener = self.opener.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some(opener) = opener {
            let _ = opener.join();
        }
    }

    fn dir(&self) -> PathBuf {
        self.cache_dir.join("index")
    }

    /// The trees, the index opened (and the deferred entries taken in) on first use.
    /// An index that cannot be opened is the same error at every call.
    pub fn trees(&self) -> Result<&Trees, sled::Error> {
        self.open_now().map_err(|e| sled::Error::Io(io::Error::other(e.to_string())))
    }

    /// Whether the index has been opened (or failed to open).
    pub fn started(&self) -> bool {
        self.trees.get().is_some()
    }

    /// The trees when the index is already open.
    pub fn opened(&self) -> Option<&Trees> {
        self.trees.get().and_then(|r| r.as_ref().ok())
    }

    /// Opens the index: the cache's `open` error when it cannot be.
    pub fn open_now(&self) -> Result<&Trees, super::CacheError> {
        let opened = match self.trees.get() {
            Some(t) => t,
            // Held until the trees are in place, not only while the journal is read: a
            // deferred write in between would go to the journal after its entries were
            // taken in, and be emptied with it.
            None => {
                let _deferring = self.deferring.lock().unwrap_or_else(|e| e.into_inner());
                self.trees.get_or_init(|| self.open())
            }
        };
        opened
            .as_ref()
            .map_err(|message| super::CacheError::Index { dir: self.cache_dir.clone(), message: message.clone() })
    }

    /// Opens sled and takes in the journal's entries for this index; `deferring` is held.
    fn open(&self) -> Result<Trees, String> {
        let db = super::open_sled(&self.dir())?;
        let tree = |name: &str| db.open_tree(name).map_err(|e| e.to_string());
        let trees = Trees {
            jobs: tree("jobs")?,
            latest: tree("latest")?,
            runs: tree("runs")?,
            run_jobs: tree("run_jobs")?,
            job_sets: tree("job_sets")?,
            components: tree("components")?,
            lock_state: tree("lock_state")?,
            stat: tree("stat")?,
            unpushed: tree("unpushed")?,
            db,
        };
        let id = self.id().map_err(|e| format!("cannot read {}: {e}", self.generation_path().display()))?;
        for e in Journal::read(self.journal.path()).index.into_iter().filter(|e| e.index == id) {
            e.tree.tree(&trees).insert(e.key.as_bytes(), e.value.as_bytes()).map_err(|e| e.to_string())?;
        }
        Ok(trees)
    }

    /// The index's id, in hex, as deferred entries are tagged with it.
    pub fn id(&self) -> io::Result<String> {
        Ok(self.generation()?.index.iter().map(|b| format!("{b:02x}")).collect())
    }

    /// Stores `value` under `key` in `tree`: straight into the tree when the index is open,
    /// else as an `index` line of the journal, which the next open takes in first.
    pub fn put_deferred(&self, tree: Deferred, key: &str, value: &str) -> io::Result<()> {
        let _deferring = self.deferring.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(t) = self.trees.get() {
            let t = t.as_ref().map_err(|m| io::Error::other(m.clone()))?;
            tree.tree(t).insert(key, value).map_err(io::Error::other)?;
            return Ok(());
        }
        let entry = IndexLine { index: self.id()?, tree, key: key.to_string(), value: value.to_string() };
        self.journal.append_index(entry)
    }

    /// Flushes the index when it is open (nothing to flush otherwise). The journal lines
    /// it took in stay until the caller empties the journal (a command that never does
    /// leaves them, to be taken in again: the same entries, the same trees).
    pub fn flush(&self) -> io::Result<()> {
        match self.trees.get() {
            Some(Ok(t)) => t.db.flush().map(|_| ()).map_err(io::Error::other),
            Some(Err(m)) => Err(io::Error::other(m.clone())),
            None => Ok(()),
        }
    }

    fn generation_path(&self) -> PathBuf {
        self.dir().join("generation")
    }

    /// The index's current generation (made with a new random id when there is none).
    pub fn generation(&self) -> io::Result<Generation> {
        let mut state = self.generation.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(g) = state.current {
            return Ok(g);
        }
        let g = match std::fs::read(self.generation_path()).ok().and_then(|b| super::memo::decode_generation(&b)) {
            Some(g) => g,
            None => {
                let g = Generation { index: super::memo::new_index_id(), counter: 0 };
                self.write_generation(g)?;
                g
            }
        };
        state.current = Some(g);
        Ok(g)
    }

    /// Voids every memo written at the current generation: called before any write to the
    /// `jobs` or `latest` tree. Once per process until a memo is written again.
    pub fn bump_generation(&self) -> io::Result<()> {
        let g = self.generation()?;
        let mut state = self.generation.lock().unwrap_or_else(|e| e.into_inner());
        if state.fresh {
            return Ok(());
        }
        let next = Generation { counter: g.counter + 1, ..g };
        self.write_generation(next)?;
        *state = GenerationState { current: Some(next), fresh: true };
        Ok(())
    }

    /// A memo has been written at the current generation: the next write bumps it.
    pub fn memo_written(&self) {
        self.generation.lock().unwrap_or_else(|e| e.into_inner()).fresh = false;
    }

    /// Writes `g` durably. An existing file is overwritten in place, its 24 bytes within
    /// one sector, and `fdatasync`ed: no allocation, so no journal commit waiting on other
    /// files' data. A new one is a temporary synced, renamed, the folder synced.
    fn write_generation(&self, g: Generation) -> io::Result<()> {
        let path = self.generation_path();
        let bytes = super::memo::encode_generation(g);
        if let Ok(f) = std::fs::OpenOptions::new().write(true).open(&path) {
            if f.metadata()?.len() == bytes.len() as u64 {
                use std::os::unix::fs::FileExt;
                f.write_all_at(&bytes, 0)?;
                return f.sync_data();
            }
        }
        std::fs::create_dir_all(self.dir())?;
        hangar_util::atomic::replace_with(&path, "gen", |tmp| {
            let mut f = std::fs::File::create(tmp)?;
            f.write_all(&bytes)?;
            f.sync_all()
        })?;
        std::fs::File::open(self.dir())?.sync_all()
    }
}

/// One entry of the deferred log a cache kept in `index/deferred.log` before the journal
/// took its entries: tree, key length, value length (u32 LE), key, value, then the first
/// 16 bytes of the blake3 of all that. Written now only by tests of the adoption.
#[cfg(test)]
pub(super) fn encode_legacy_deferred(tree: Deferred, key: &[u8], value: &[u8]) -> Vec<u8> {
    let mut b = Vec::with_capacity(9 + key.len() + value.len() + 16);
    b.push(tree as u8);
    b.extend_from_slice(&(key.len() as u32).to_le_bytes());
    b.extend_from_slice(&(value.len() as u32).to_le_bytes());
    b.extend_from_slice(key);
    b.extend_from_slice(value);
    let h = blake3::hash(&b);
    b.extend_from_slice(&h.as_bytes()[..16]);
    b
}

/// The entries of an old deferred log up to the first that does not read whole.
pub(super) fn decode_legacy_deferred(bytes: &[u8]) -> Vec<(Deferred, &[u8], &[u8])> {
    let mut out = Vec::new();
    let mut at = 0;
    while bytes.len() - at >= 9 {
        let len = |r: std::ops::Range<usize>| u32::from_le_bytes(bytes[r].try_into().expect("4 bytes")) as usize;
        let (klen, vlen) = (len(at + 1..at + 5), len(at + 5..at + 9));
        let end = at + 9 + klen + vlen;
        let Some(sum) = bytes.get(end..end + 16) else { break };
        let (Some(tree), true) =
            (Deferred::from_byte(bytes[at]), &blake3::hash(&bytes[at..end]).as_bytes()[..16] == sum)
        else {
            break;
        };
        out.push((tree, &bytes[at + 9..at + 9 + klen], &bytes[at + 9 + klen..end]));
        at = end + 16;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn index_at(dir: &Path) -> Index {
        Index::new(dir, std::sync::Arc::new(Journal::new(dir.join("journal"))))
    }

    #[test]
    fn old_deferred_entries_read_back_up_to_a_torn_or_damaged_one() {
        let mut log = encode_legacy_deferred(Deferred::Runs, b"run-1", b"{\"a\":1}");
        log.extend(encode_legacy_deferred(Deferred::RunJobs, b"run-1", b""));
        let whole = log.len();
        log.extend(encode_legacy_deferred(Deferred::Runs, b"run-2", b"{}"));
        let read = decode_legacy_deferred(&log);
        assert_eq!(read.len(), 3);
        assert_eq!(read[0], (Deferred::Runs, &b"run-1"[..], &b"{\"a\":1}"[..]));
        assert_eq!(read[1], (Deferred::RunJobs, &b"run-1"[..], &b""[..]));
        for cut in whole..log.len() {
            assert_eq!(decode_legacy_deferred(&log[..cut]).len(), 2, "torn at {cut}");
        }
        let mut damaged = log.clone();
        damaged[whole + 10] ^= 1;
        assert_eq!(decode_legacy_deferred(&damaged).len(), 2);
        damaged[0] = 9;
        assert!(decode_legacy_deferred(&damaged).is_empty(), "an unknown tree ends the log");
    }

    #[test]
    fn a_deferred_write_reaches_the_tree_when_the_index_opens_and_only_that_index() {
        let dir = tempfile::tempdir().unwrap();
        let index = index_at(dir.path());
        index.put_deferred(Deferred::Runs, "r1", "one").unwrap();
        index.put_deferred(Deferred::RunJobs, "r1", "set").unwrap();
        assert!(index.opened().is_none(), "writing deferred opens nothing");
        assert_eq!(Journal::read(&dir.path().join("journal")).index.len(), 2);
        let reopened = index_at(dir.path());
        let t = reopened.trees().unwrap();
        assert_eq!(t.runs.get(b"r1").unwrap().as_deref(), Some(&b"one"[..]));
        assert_eq!(t.run_jobs.get(b"r1").unwrap().as_deref(), Some(&b"set"[..]));
        reopened.put_deferred(Deferred::Runs, "r2", "two").unwrap();
        assert_eq!(t.runs.get(b"r2").unwrap().as_deref(), Some(&b"two"[..]), "open: straight in");
        assert_eq!(Journal::read(&dir.path().join("journal")).index.len(), 2, "nothing more deferred");
        drop(reopened);
        // A deleted index is a new one: what waited for the old one is not taken in.
        std::fs::remove_dir_all(dir.path().join("index")).unwrap();
        let fresh = index_at(dir.path());
        assert!(fresh.trees().unwrap().runs.get(b"r1").unwrap().is_none());
    }

    #[test]
    fn a_generation_bumps_once_until_a_memo_is_written_and_survives_reopening() {
        let dir = tempfile::tempdir().unwrap();
        let index = index_at(dir.path());
        let g0 = index.generation().unwrap();
        index.bump_generation().unwrap();
        index.bump_generation().unwrap();
        let g1 = index.generation().unwrap();
        assert_eq!(g1.counter, g0.counter + 1, "one bump until a memo is written");
        index.memo_written();
        index.bump_generation().unwrap();
        assert_eq!(index.generation().unwrap().counter, g0.counter + 2);
        assert!(index.opened().is_none(), "the generation is not in sled");
        let again = index_at(dir.path());
        assert_eq!(again.generation().unwrap(), index.generation().unwrap());
        std::fs::remove_dir_all(dir.path().join("index")).unwrap();
        assert_ne!(index_at(dir.path()).generation().unwrap().index, g0.index, "a new index, a new id");
    }
}
