//! The cache: a sled index (job key -> output manifest and run record, the latest key of
//! every job, run summaries, the stat cache) beside the content-addressed object store,
//! job logs and staging directories, all under one directory (`cache/` by default).
//!
//! Invariant: an index entry is written only after the objects it names are in the store
//! and durable (see `commit`); staging directories are private to one run and are swept
//! when the next run takes the lock.

pub mod gc;
pub mod objects;

use crate::fingerprint::{Fingerprinter, Hash};
use objects::ObjectStore;
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    #[error("the cache at {dir} is in use by another hangar process{holder}\n  help: wait for it to finish, or point this one at another cache with --cache-dir")]
    Locked { dir: PathBuf, holder: String },
    #[error("cannot open the cache at {dir}: {source}")]
    Io { dir: PathBuf, source: io::Error },
    #[error("the cache index at {dir} cannot be opened: {message}\n  help: `hangar verify` checks the object store; deleting {dir}/index forgets all cached jobs")]
    Index { dir: PathBuf, message: String },
}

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
    pub fn hash(&self) -> Hash {
        Hash::from_hex(&self.hash).unwrap_or_else(|_| Hash::from([0; 32]))
    }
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

/// The latest key of a job id in a pipeline, with the named hashes that made it, so that
/// `status` can say which of them changed.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct LatestEntry {
    pub key: String,
    pub components: Vec<(String, String)>,
}

/// The index and stores of one cache directory, held under an exclusive lock.
pub struct Cache {
    pub dir: PathBuf,
    pub db: sled::Db,
    pub jobs: sled::Tree,
    pub latest: sled::Tree,
    pub runs: sled::Tree,
    pub objects: ObjectStore,
    pub fingerprints: Fingerprinter,
    _lock: File,
}

impl Cache {
    /// Opens (creating) the cache at `dir`, failing fast when another process holds it.
    pub fn open(dir: &Path) -> Result<Cache, CacheError> {
        let io_err = |source| CacheError::Io { dir: dir.to_path_buf(), source };
        std::fs::create_dir_all(dir).map_err(io_err)?;
        let lock_path = dir.join("lock");
        let mut lock = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(&lock_path)
            .map_err(io_err)?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let holder = std::fs::read_to_string(&lock_path)
                    .ok()
                    .map(|s| s.trim().to_string())
                    .filter(|s| !s.is_empty())
                    .map(|s| format!(" ({s})"))
                    .unwrap_or_default();
                return Err(CacheError::Locked { dir: dir.to_path_buf(), holder });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io_err(e)),
        }
        lock.set_len(0).map_err(io_err)?;
        let _ = write!(lock, "pid {} on {}", std::process::id(), hostname());
        let db = sled::Config::new()
            .path(dir.join("index"))
            .cache_capacity(32 * 1024 * 1024)
            .flush_every_ms(Some(1000))
            .open()
            .map_err(|e| CacheError::Index { dir: dir.to_path_buf(), message: e.to_string() })?;
        let tree = |name: &str| {
            db.open_tree(name).map_err(|e| CacheError::Index { dir: dir.to_path_buf(), message: e.to_string() })
        };
        let cache = Cache {
            dir: dir.to_path_buf(),
            jobs: tree("jobs")?,
            latest: tree("latest")?,
            runs: tree("runs")?,
            fingerprints: Fingerprinter::new(tree("stat")?),
            objects: ObjectStore { root: dir.join("objects") },
            db,
            _lock: lock,
        };
        // We hold the lock: whatever is in tmp/ belongs to a run that was killed.
        let _ = std::fs::remove_dir_all(cache.tmp_dir());
        Ok(cache)
    }

    pub fn tmp_dir(&self) -> PathBuf {
        self.dir.join("tmp")
    }

    pub fn logs_dir(&self) -> PathBuf {
        self.dir.join("logs")
    }

    pub fn job(&self, key: &str) -> Option<JobRecord> {
        let v = self.jobs.get(key.as_bytes()).ok()??;
        serde_json::from_slice(&v).ok()
    }

    pub fn latest_key(pipeline: &str, job: &str) -> Vec<u8> {
        let mut k = Vec::with_capacity(pipeline.len() + job.len() + 1);
        k.extend_from_slice(pipeline.as_bytes());
        k.push(0);
        k.extend_from_slice(job.as_bytes());
        k
    }

    pub fn latest(&self, pipeline: &str, job: &str) -> Option<LatestEntry> {
        let v = self.latest.get(Cache::latest_key(pipeline, job)).ok()??;
        serde_json::from_slice(&v).ok()
    }

    /// Makes a batch of finished work durable, in order: objects (syncfs), then index.
    pub fn commit(&self, records: &[(String, JobRecord)], latest: &[(Vec<u8>, LatestEntry)]) -> io::Result<()> {
        if !records.is_empty() {
            objects::sync_filesystem(&self.dir)?;
        }
        let mut jobs = sled::Batch::default();
        for (key, rec) in records {
            jobs.insert(key.as_bytes(), serde_json::to_vec(rec)?);
        }
        self.jobs.apply_batch(jobs).map_err(io::Error::other)?;
        let mut lb = sled::Batch::default();
        for (k, e) in latest {
            lb.insert(k.clone(), serde_json::to_vec(e)?);
        }
        self.latest.apply_batch(lb).map_err(io::Error::other)?;
        Ok(())
    }

    pub fn flush(&self) -> io::Result<()> {
        self.db.flush().map(|_| ()).map_err(io::Error::other)
    }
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
