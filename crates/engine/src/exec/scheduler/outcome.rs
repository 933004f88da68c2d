//! What a run is called and what it did: the run id, each job's result and reasons, the
//! run's outcome as the CLI, the lockfile and `status` read it.

use super::dispatch::now_ms;
use crate::cache::OutputFile;
use serde::Serialize;
use std::sync::Arc;

/// A sortable, readable run id: `20261214T225415Z-<pid>`.
pub fn new_run_id() -> String {
    let secs = now_ms() / 1000;
    let (days, rem) = ((secs / 86400) as i64, secs % 86400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719468;
    let era = z.div_euclid(146097);
    let doe = z - era * 146097;
    let yoe = (doe - doe / 1460 + doe / 36524 - doe / 146096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z-{}", rem / 3600, rem / 60 % 60, rem % 60, std::process::id())
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JobResult {
    Ran,
    Cached,
    Restored,
    /// Taken from the remote cache: its outputs downloaded, checked and placed.
    Pulled,
    Failed,
    Skipped,
    /// Dry run: the job's key is not cached.
    WouldRun,
    /// Dry run: cached, but outputs would be restored from the cache.
    Restorable,
    /// Dry run: the remote cache has it; a run would pull it.
    Pullable,
    /// Dry run: an upstream job would run first, so this key is not known yet.
    Blocked,
}

impl JobResult {
    /// The word the progress display shows.
    pub fn word(self) -> &'static str {
        match self {
            JobResult::Ran => "ran",
            JobResult::Cached => "cached",
            JobResult::Restored => "restored",
            JobResult::Pulled => "pulled",
            JobResult::Pullable => "pullable",
            JobResult::Failed => "failed",
            JobResult::Skipped => "skipped",
            JobResult::WouldRun => "would-run",
            JobResult::Restorable => "restorable",
            JobResult::Blocked => "blocked",
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct JobReport {
    pub job: String,
    pub stage: String,
    pub result: JobResult,
    /// Why the job runs (dry run) or why it failed or was skipped.
    pub reasons: Vec<String>,
    /// Whether the pipeline ever recorded a key for this job.
    pub seen_before: bool,
    pub key: Option<String>,
    pub wall_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub log_err: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub executor_id: Option<String>,
    /// The job's output manifest (for the lockfile), when it has one.
    #[serde(skip)]
    pub outputs: Arc<Vec<OutputFile>>,
    /// Dry run: what the job would run (`dispatch::command_preview`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub command: Option<String>,
    /// A failed job: what to do about it, when something can be said.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hint: Option<String>,
}

/// Why a run stopped on its index: what failed, and whether the disk was full (an
/// `ENOSPC` anywhere in the error's chain), which the caller's hint depends on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IndexFailure {
    pub message: String,
    pub disk_full: bool,
}

impl IndexFailure {
    /// `what` failed with `e`.
    pub fn new(what: &str, e: &(dyn std::error::Error + 'static)) -> IndexFailure {
        IndexFailure { message: format!("{what}: {e}"), disk_full: disk_full(e) }
    }
}

/// Whether `e` or an error under it is the disk being full: an `io::Error` (sled's own
/// wraps one) with `ENOSPC` or `StorageFull`.
pub fn disk_full(e: &(dyn std::error::Error + 'static)) -> bool {
    let full =
        |io: &std::io::Error| io.raw_os_error() == Some(libc::ENOSPC) || io.kind() == std::io::ErrorKind::StorageFull;
    let mut cur = Some(e);
    while let Some(err) = cur {
        if let Some(io) = err.downcast_ref::<std::io::Error>() {
            if full(io) {
                return true;
            }
            // An `io::Error::other(inner)` keeps its inner error.
            if let Some(inner) = io.get_ref() {
                if disk_full(inner) {
                    return true;
                }
            }
        }
        if let Some(sled::Error::Io(io)) = err.downcast_ref::<sled::Error>() {
            if full(io) {
                return true;
            }
        }
        cur = err.source();
    }
    false
}

/// What a run did.
#[derive(Debug, Serialize)]
pub struct RunOutcome {
    pub run_id: String,
    pub pipeline: String,
    pub dry_run: bool,
    pub cancelled: bool,
    pub jobs: Vec<JobReport>,
    /// Stages (dry run) whose jobs depend on outputs not produced yet.
    pub unknown_stages: Vec<String>,
    pub wall_s: f64,
    /// The index could not be read or written: the run stopped, nothing after it was
    /// recorded (the journal keeps what finished).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub index_error: Option<IndexFailure>,
    /// What the remote cache did, when one is configured.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub remote: Option<crate::remote::RemoteSummary>,
    /// What the cluster executor did (its caller fills this in after the run).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cluster: Option<crate::cache::runs::ClusterRecord>,
    /// The hash of the job set the run stored ([`crate::cache::run_jobs`]); `None` for a
    /// dry run, and when it could not be stored.
    #[serde(skip)]
    pub job_set: Option<String>,
    /// A no-op the run memo decided alone, no job made or keyed (`scheduler::replay`).
    #[serde(skip)]
    pub replayed: bool,
}

#[cfg(test)]
mod tests {
    #[test]
    fn run_ids_sort_by_time() {
        let id = super::new_run_id();
        let (stamp, pid) = id.split_once('-').unwrap();
        assert_eq!(stamp.len(), 16, "{id}");
        assert!(stamp.starts_with("20") && stamp.ends_with('Z') && &stamp[8..9] == "T", "{id}");
        assert_eq!(pid, std::process::id().to_string());
    }

    #[test]
    fn a_full_disk_is_known_by_its_error_code_not_its_message() {
        let enospc = || std::io::Error::from_raw_os_error(libc::ENOSPC);
        assert!(super::disk_full(&enospc()));
        assert!(super::disk_full(&std::io::Error::other(enospc())), "wrapped");
        assert!(super::disk_full(&sled::Error::Io(enospc())));
        let f = super::IndexFailure::new("cannot flush the cache index", &enospc());
        assert!(f.disk_full && f.message.starts_with("cannot flush the cache index: "));
        // A message that merely says so is not a full disk.
        assert!(!super::disk_full(&std::io::Error::other("No space left on device")));
        assert!(!super::disk_full(&std::io::Error::from_raw_os_error(libc::EIO)));
    }
}
