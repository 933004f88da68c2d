//! The journal of finished jobs: one JSON line per job record, appended (one `write`)
//! after the job's objects are in the store and *before* its outputs are placed in the
//! workspace. The sled index is committed in batches and flushed at the end of a run; a
//! kill in between loses none of the work, because the next process to open the cache
//! replays the journal into the index first (see [`super::Cache::open`]).
//!
//! A line survives a SIGKILL of hangar as soon as `write` returns (it is in the kernel's
//! page cache). Replay checks that every object a record names is present with its size
//! and runs `syncfs` before the index refers to them, so the index invariant (objects
//! durable before the entry) holds for replayed entries too. Space for the journal is
//! reserved up front, so that a full disk does not stop the lines being written.

use super::{JobRecord, LatestEntry};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{self, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Bytes reserved for the journal when it is created (without changing its size).
const RESERVE: i64 = 1 << 20;

#[derive(Serialize, Deserialize)]
struct Line {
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

/// One replayed job: its key, record, latest entry, and whether its push is owed.
pub type Entry = (String, JobRecord, Option<(String, LatestEntry)>, bool);

pub struct Journal {
    path: PathBuf,
    file: Mutex<Option<File>>,
}

impl Journal {
    pub fn new(path: PathBuf) -> Journal {
        Journal { path, file: Mutex::new(None) }
    }

    /// Appends the record of a finished job, with its latest entry; `push`: a write-mode
    /// run owes the remote this job.
    pub fn append(
        &self,
        key: &str,
        record: &JobRecord,
        latest: Option<&(String, LatestEntry)>,
        push: bool,
    ) -> io::Result<()> {
        let line = Line { key: key.to_string(), record: record.clone(), latest: latest.cloned(), push };
        let mut line = serde_json::to_vec(&line)?;
        line.push(b'\n');
        let mut f = self.file.lock().unwrap_or_else(|p| p.into_inner());
        if f.is_none() {
            let file = std::fs::OpenOptions::new().create(true).append(true).open(&self.path)?;
            // SAFETY: plain syscall on an open descriptor; failure only means no reservation.
            unsafe { libc::fallocate(file.as_raw_fd(), libc::FALLOC_FL_KEEP_SIZE, 0, RESERVE) };
            *f = Some(file);
        }
        f.as_mut().expect("just opened").write_all(&line)
    }

    /// The records in the journal (a torn last line is skipped, and so is a line whose
    /// record could not be placed: `JobRecord::check_outputs`; a hand-made line naming
    /// `.git/` never reaches the index).
    pub fn read(path: &Path) -> Vec<Entry> {
        let Ok(text) = std::fs::read(path) else { return vec![] };
        text.split(|b| *b == b'\n')
            .filter(|l| !l.is_empty())
            .filter_map(|l| serde_json::from_slice::<Line>(l).ok())
            .filter(|l| l.record.check_outputs().is_ok())
            .map(|l| (l.key, l.record, l.latest, l.push))
            .collect()
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Empties the journal once the index holding its records is flushed.
    pub fn clear(&self) -> io::Result<()> {
        let mut f = self.file.lock().unwrap_or_else(|p| p.into_inner());
        *f = None;
        match std::fs::remove_file(&self.path) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => Err(e),
            _ => Ok(()),
        }
    }
}
