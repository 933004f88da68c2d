//! The journal: the cache's one append-only log, `cache/journal`, one JSON line per event,
//! of three kinds:
//! - `job`: a finished job's record (and its `latest` entry), appended (one `write`) after
//!   the job's objects are in the store and *before* its outputs are placed. This is the
//!   write that publishes a job: the sled index is committed in batches, and the next
//!   holder replays these lines into it first ([`super::Cache::open`]).
//! - `placing`: a workspace file about to be replaced; the next holder removes the
//!   temporaries a kill left beside it.
//! - `index`: an entry for the `runs`/`run_jobs` trees written by a run that never opened
//!   the index (a no-op's run record), tagged with the index's id: it enters the trees
//!   when the index next opens, and only that index (a deleted and recreated index drops
//!   it, as it dropped the old `index/deferred.log` with it).
//!
//! A line survives a SIGKILL of hangar as soon as `write` returns (it is in the kernel's
//! page cache); a torn last line does not parse and is skipped. Replay checks that every
//! object a `job` line names is present with its size and runs `syncfs` before the index
//! refers to them. The journal is emptied once the index holding all of it is flushed;
//! a run that never opened the index leaves its `index` lines for the next one.
//! Space is reserved with the first `job` line, so a full disk does not stop them.
//!
//! Before this log, the three kinds were three files of three formats (`journal`,
//! `placing.log`, `index/deferred.log`); [`Journal::adopt_legacy`] takes in what a
//! cache of that layout left.

use super::index::Deferred;
use super::{JobRecord, LatestEntry};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{self, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

/// Bytes reserved for the journal with its first `job` line (without changing its size).
const RESERVE: i64 = 1 << 20;

#[derive(Serialize, Deserialize)]
struct JobLine {
    key: String,
    record: JobRecord,
    /// The job's `latest` entry (its tree key, as UTF-8): without it a `gc` right after
    /// the replay would not know the record is live.
    #[serde(default)]
    latest: Option<(String, LatestEntry)>,
    /// Published by a write-mode run: its push is owed to the remote (the `unpushed` tree).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    push: bool,
}

/// An entry for a tree of the index, waiting for it to open.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct IndexLine {
    /// The id of the index it was written for, in hex ([`super::memo::Generation::index`]).
    pub index: String,
    pub tree: Deferred,
    pub key: String,
    pub value: String,
}

#[derive(Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum Line {
    Job(Box<JobLine>),
    Placing(String),
    Index(IndexLine),
}

/// A line as written now, or a `job` line as the journal wrote it before it had kinds.
#[derive(Deserialize)]
#[serde(untagged)]
enum AnyLine {
    Now(Line),
    Legacy(Box<JobLine>),
}

/// One replayed job: its key, record, latest entry, and whether its push is owed.
pub type Entry = (String, JobRecord, Option<(String, LatestEntry)>, bool);

/// What a journal holds, by kind.
#[derive(Default)]
pub struct Contents {
    pub jobs: Vec<Entry>,
    pub placing: Vec<PathBuf>,
    pub index: Vec<IndexLine>,
}

pub struct Journal {
    path: PathBuf,
    file: Mutex<Open>,
    /// A placement failed part way: the end of the run sweeps its temporaries.
    unclean: AtomicBool,
}

#[derive(Default)]
struct Open {
    file: Option<File>,
    reserved: bool,
}

impl Journal {
    pub fn new(path: PathBuf) -> Journal {
        Journal { path, file: Mutex::new(Open::default()), unclean: false.into() }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn append(&self, line: &Line, reserve: bool) -> io::Result<()> {
        let mut bytes = serde_json::to_vec(line)?;
        bytes.push(b'\n');
        let mut open = self.file.lock().unwrap_or_else(|p| p.into_inner());
        if open.file.is_none() {
            let file = std::fs::OpenOptions::new().create(true).read(true).append(true).open(&self.path)?;
            // A line a kill or a full disk tore (a journal of only `index` lines is kept
            // across runs) ends here: the next line must not run into it.
            let len = file.metadata()?.len();
            let mut last = [0u8];
            if len > 0 && std::os::unix::fs::FileExt::read_at(&file, &mut last, len - 1)? == 1 && last[0] != b'\n' {
                bytes.insert(0, b'\n');
            }
            open.file = Some(file);
        }
        if reserve && !open.reserved {
            let file = open.file.as_ref().expect("just opened");
            let end = file.metadata()?.len() as i64;
            // SAFETY: plain syscall on an open descriptor; failure only means no reservation.
            // From the end: the lines already there (a no-op's) must not use it up.
            unsafe { libc::fallocate(file.as_raw_fd(), libc::FALLOC_FL_KEEP_SIZE, end, RESERVE) };
            open.reserved = true;
        }
        open.file.as_mut().expect("just opened").write_all(&bytes)
    }

    /// Appends the record of a finished job, with its latest entry; `push`: a write-mode
    /// run owes the remote this job. The publishing write.
    pub fn append_job(
        &self,
        key: &str,
        record: &JobRecord,
        latest: Option<&(String, LatestEntry)>,
        push: bool,
    ) -> io::Result<()> {
        let line = JobLine { key: key.to_string(), record: record.clone(), latest: latest.cloned(), push };
        self.append(&Line::Job(Box::new(line)), true)
    }

    /// Notes that `target` is about to be replaced.
    pub fn note_placing(&self, target: &Path) -> io::Result<()> {
        self.append(&Line::Placing(target.to_string_lossy().into_owned()), false)
    }

    /// Appends an entry for a tree of the (closed) index whose id is `index`.
    pub fn append_index(&self, entry: IndexLine) -> io::Result<()> {
        self.append(&Line::Index(entry), false)
    }

    /// A placement failed part way: [`Journal::sweep_placements`] with `always` false
    /// sweeps.
    pub fn mark_unclean(&self) {
        self.unclean.store(true, Ordering::Relaxed);
    }

    /// What the journal at `path` holds (a torn line is skipped, and so is a `job` line
    /// whose record could not be placed: `JobRecord::check_outputs`; a hand-made line
    /// naming `.git/` never reaches the index).
    pub fn read(path: &Path) -> Contents {
        Journal::read_kinds(path, true)
    }

    /// [`Journal::read`], leaving the `index` lines unread unless `with_index`: the lines
    /// that no-op runs add up are not parsed at every open.
    pub fn read_kinds(path: &Path, with_index: bool) -> Contents {
        let mut c = Contents::default();
        let Ok(text) = std::fs::read(path) else { return c };
        for l in text.split(|b| *b == b'\n').filter(|l| !l.is_empty()) {
            if !with_index && l.starts_with(br#"{"index":"#) {
                continue;
            }
            match serde_json::from_slice::<AnyLine>(l) {
                Ok(AnyLine::Now(Line::Job(j)) | AnyLine::Legacy(j)) if j.record.check_outputs().is_ok() => {
                    let j = *j;
                    c.jobs.push((j.key, j.record, j.latest, j.push))
                }
                Ok(AnyLine::Now(Line::Placing(p))) => c.placing.push(PathBuf::from(p)),
                Ok(AnyLine::Now(Line::Index(e))) => c.index.push(e),
                _ => {}
            }
        }
        c
    }

    /// Removes the temporaries a replacement of each noted target may have left (every
    /// noted one when `always`, else only after a failed placement); how many. The lines
    /// stay until the journal is emptied.
    pub fn sweep_placements(&self, always: bool) -> usize {
        if !always && !self.unclean.swap(false, Ordering::Relaxed) {
            return 0;
        }
        let _open = self.file.lock().unwrap_or_else(|p| p.into_inner());
        sweep_targets(&Journal::read_kinds(&self.path, false).placing)
    }

    /// Empties the journal: the index holding its records and entries is flushed.
    pub fn clear(&self) -> io::Result<()> {
        let mut open = self.file.lock().unwrap_or_else(|p| p.into_inner());
        *open = Open::default();
        match std::fs::remove_file(&self.path) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => Err(e),
            _ => Ok(()),
        }
    }

    /// Rewrites the journal with only `index` (the entries a closed index still waits
    /// for), replacing it atomically; empties it when there are none.
    pub fn keep_only(&self, index: Vec<IndexLine>) -> io::Result<()> {
        if index.is_empty() {
            return self.clear();
        }
        let mut bytes = Vec::new();
        for e in index {
            bytes.extend(serde_json::to_vec(&Line::Index(e))?);
            bytes.push(b'\n');
        }
        let mut open = self.file.lock().unwrap_or_else(|p| p.into_inner());
        *open = Open::default();
        hangar_util::atomic::write(&self.path, &bytes)
    }

    /// Takes in the side files a cache of the layout before this log left: the old
    /// placement log's targets become `placing` lines, the old deferred log's entries
    /// `index` lines for `index_id`; each old file is removed once its lines are written.
    pub fn adopt_legacy(&self, cache_dir: &Path, index_id: impl FnOnce() -> io::Result<String>) -> io::Result<()> {
        let placing = cache_dir.join("placing.log");
        if let Ok(text) = std::fs::read(&placing) {
            for l in text.split(|b| *b == b'\n') {
                if let Ok(p) = serde_json::from_slice::<String>(l) {
                    self.note_placing(Path::new(&p))?;
                }
            }
            std::fs::remove_file(&placing)?;
        }
        let deferred = cache_dir.join("index").join("deferred.log");
        if let Ok(bytes) = std::fs::read(&deferred) {
            let index = index_id()?;
            for (tree, key, value) in super::index::decode_legacy_deferred(&bytes) {
                let (key, value) =
                    (String::from_utf8_lossy(key).into_owned(), String::from_utf8_lossy(value).into_owned());
                self.append_index(IndexLine { index: index.clone(), tree, key, value })?;
            }
            std::fs::remove_file(&deferred)?;
        }
        Ok(())
    }
}

/// Removes the temporaries a replacement of each of `targets` may have left; how many.
pub fn sweep_targets(targets: &[PathBuf]) -> usize {
    let mut seen = std::collections::HashSet::new();
    targets.iter().filter(|t| seen.insert(*t)).map(|t| hangar_util::atomic::sweep_siblings(t)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> JobRecord {
        let hash = "0".repeat(64);
        serde_json::from_value(serde_json::json!({
            "stage": "s", "job": "j", "outs": ["a.txt"], "outputs": [{"path": "a.txt", "hash": hash, "size": 1}],
            "run": {"run_id": "r", "started_ms": 0, "ended_ms": 0, "exit_code": 0, "host": "h",
                    "attempts": 1, "log_out": "", "log_err": ""}
        }))
        .expect("a minimal record")
    }

    #[test]
    fn every_kind_reads_back_and_a_torn_or_legacy_line_is_handled() {
        let dir = tempfile::tempdir().unwrap();
        let j = Journal::new(dir.path().join("journal"));
        j.append_job("k1", &record(), None, true).unwrap();
        j.note_placing(&dir.path().join("a.txt")).unwrap();
        let entry = IndexLine { index: "ab".into(), tree: Deferred::Runs, key: "r1".into(), value: "{}".into() };
        j.append_index(entry.clone()).unwrap();
        // A line as the journal wrote it before it had kinds, then a torn one.
        let legacy = serde_json::to_string(&JobLine { key: "k0".into(), record: record(), latest: None, push: false });
        let mut f = std::fs::OpenOptions::new().append(true).open(j.path()).unwrap();
        writeln!(f, "{}", legacy.unwrap()).unwrap();
        f.write_all(b"{\"job\":{\"key\":\"k2\",\"rec").unwrap();
        let c = Journal::read(j.path());
        let keys: Vec<&str> = c.jobs.iter().map(|e| e.0.as_str()).collect();
        assert_eq!(keys, ["k1", "k0"]);
        assert!(c.jobs[0].3, "the push flag survives");
        assert_eq!(c.placing, [dir.path().join("a.txt")]);
        assert_eq!(c.index, std::slice::from_ref(&entry));
        j.keep_only(vec![entry.clone()]).unwrap();
        let c = Journal::read(j.path());
        assert!(c.jobs.is_empty() && c.placing.is_empty() && c.index == [entry]);
        j.keep_only(vec![]).unwrap();
        assert!(!j.path().exists());
    }

    /// A journal of only `index` lines is kept across runs, so a line a kill tore at its
    /// end must not swallow the next run's first line (a published job).
    #[test]
    fn a_line_after_a_torn_one_reads_whole() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal");
        std::fs::write(&path, br#"{"index":{"index":"ab","tree":"runs","key":"r1","val"#).unwrap();
        let j = Journal::new(path.clone());
        j.append_job("k1", &record(), None, false).unwrap();
        let c = Journal::read_kinds(&path, false);
        assert_eq!(c.jobs.len(), 1, "{}", std::fs::read_to_string(&path).unwrap());
        assert!(Journal::read(&path).index.is_empty(), "the torn line is skipped");
    }

    #[test]
    fn placements_are_swept_only_when_asked_or_after_a_failure() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("a.txt");
        std::fs::write(&target, "a").unwrap();
        std::fs::write(hangar_util::atomic::tmp_sibling(&target, "place"), "half").unwrap();
        std::fs::write(dir.path().join(".a.txt.other"), "not ours").unwrap();
        let j = Journal::new(dir.path().join("journal"));
        j.note_placing(&target).unwrap();
        assert_eq!(j.sweep_placements(false), 0, "a clean run sweeps nothing");
        j.mark_unclean();
        assert_eq!(j.sweep_placements(false), 1);
        let mut names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, [".a.txt.other", "a.txt", "journal"]);
    }

    #[test]
    fn the_old_side_files_become_lines_and_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("placing.log"), "\"/w/a.txt\"\n").unwrap();
        std::fs::create_dir_all(dir.path().join("index")).unwrap();
        let old = super::super::index::encode_legacy_deferred(Deferred::RunJobs, b"r1", b"set");
        std::fs::write(dir.path().join("index/deferred.log"), old).unwrap();
        let j = Journal::new(dir.path().join("journal"));
        j.adopt_legacy(dir.path(), || Ok("id".into())).unwrap();
        let c = Journal::read(j.path());
        assert_eq!(c.placing, [PathBuf::from("/w/a.txt")]);
        let want = IndexLine { index: "id".into(), tree: Deferred::RunJobs, key: "r1".into(), value: "set".into() };
        assert_eq!(c.index, [want]);
        assert!(!dir.path().join("placing.log").exists() && !dir.path().join("index/deferred.log").exists());
    }
}
