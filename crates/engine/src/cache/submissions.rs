//! The submission ledger: every batch of jobs handed to a cluster scheduler, recorded
//! durably before the orchestrator waits on it, so that a later run on the same cache can
//! re-attach to the jobs of an orchestrator that died instead of submitting them again.
//!
//! One file per submission, `submissions/<token>.json`, written whole (temporary, fsync,
//! rename, fsync of the folder) twice: before the submission (the tasks, the job name the
//! cluster will know it by) and after it (with the cluster's id). A crash between the two
//! leaves a record without an id, which the job name finds again. The file is removed
//! when every task in it has been handed back to a run. The staging directories it names
//! survive the sweep of `tmp/` when the cache is next opened ([`Cache::open`]); the
//! file is also what the job on the node reads to find its spec (the task index picks
//! the line).
//!
//! [`Cache::open`]: super::Cache::open

use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The ledger's folder inside a cache.
pub(crate) const DIR: &str = "submissions";

/// One submission: a job array, or a single job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Submission {
    /// Unique per submission; the file name and part of the cluster job name.
    pub token: String,
    /// The name the cluster knows the submission by (how a record without an id is found).
    pub job_name: String,
    /// The cluster's id (an array's job id), once the submission returned it.
    #[serde(default)]
    pub cluster_id: Option<String>,
    /// A job array (task ids `<id>_<index>`) or one job (`<id>`).
    pub array: bool,
    pub submitted_ms: u64,
    /// Task `i` is array index `i`.
    pub tasks: Vec<SubmittedTask>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubmittedTask {
    pub job: String,
    pub stage: String,
    /// The job's key: what a later run looks an inherited task up by.
    pub key: String,
    /// Where the task writes its outs.
    pub staging: PathBuf,
    /// The job spec the node runs.
    pub spec: PathBuf,
    /// The cluster's own output file for the task.
    pub log: PathBuf,
}

impl Submission {
    /// The cluster's id of task `i` (`None` before the submission returned one).
    pub fn task_id(&self, i: usize) -> Option<String> {
        let id = self.cluster_id.as_ref()?;
        Some(if self.array { format!("{id}_{i}") } else { id.clone() })
    }
}

/// The ledger of one cache.
#[derive(Debug, Clone)]
pub struct Ledger {
    dir: PathBuf,
}

impl Ledger {
    pub fn new(cache_dir: &Path) -> Ledger {
        Ledger { dir: cache_dir.join(DIR) }
    }

    pub fn path_of(&self, token: &str) -> PathBuf {
        self.dir.join(format!("{token}.json"))
    }

    /// Writes (or rewrites) `s` durably: after this returns, a crash keeps it.
    pub fn record(&self, s: &Submission) -> std::io::Result<PathBuf> {
        std::fs::create_dir_all(&self.dir)?;
        let path = self.path_of(&s.token);
        let bytes = serde_json::to_vec_pretty(s).map_err(std::io::Error::other)?;
        hangar_util::atomic::replace_with(&path, "ledger", |tmp| {
            let mut f = std::fs::File::create(tmp)?;
            f.write_all(&bytes)?;
            f.sync_all()
        })?;
        std::fs::File::open(&self.dir)?.sync_all()?;
        Ok(path)
    }

    /// Drops the record of `token` (every task handed back).
    pub fn remove(&self, token: &str) {
        let _ = std::fs::remove_file(self.path_of(token));
    }

    /// Every submission recorded, oldest first. Files that do not parse, or whose token
    /// is not their own name, are skipped: only whole files of this shape are ever
    /// renamed in, so they are foreign (and a token is used to name files to remove).
    pub fn load(&self) -> Vec<Submission> {
        let Ok(entries) = std::fs::read_dir(&self.dir) else { return vec![] };
        let mut v: Vec<Submission> = entries
            .flatten()
            .filter_map(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                let stem = name.strip_suffix(".json")?;
                let s: Submission = serde_json::from_slice(&std::fs::read(e.path()).ok()?).ok()?;
                (s.token == stem).then_some(s)
            })
            .collect();
        v.sort_by(|a, b| (a.submitted_ms, &a.token).cmp(&(b.submitted_ms, &b.token)));
        v
    }

    /// Whether `staging` lies inside this cache's `tmp/` (the only place a run stages):
    /// a record naming any other folder is never taken over.
    pub fn owns_staging(&self, staging: &Path) -> bool {
        let tmp = self.dir.parent().map(|c| c.join("tmp"));
        match (tmp.and_then(|t| std::fs::canonicalize(t).ok()), std::fs::canonicalize(staging)) {
            (Some(tmp), Ok(s)) => s.starts_with(&tmp) && s != tmp,
            _ => false,
        }
    }

    /// The staging directories recorded submissions write into: kept when `tmp/` is swept.
    pub fn staging_dirs(&self) -> HashSet<PathBuf> {
        self.load().into_iter().flat_map(|s| s.tasks.into_iter().map(|t| t.staging)).collect()
    }
}

/// Empties `tmp` except for the directories in `keep` (and the folders above them).
pub(crate) fn sweep_tmp_keeping(tmp: &Path, keep: &HashSet<PathBuf>) {
    // Compared as real paths: a record written through `../cache` names the same folder as
    // one written through `/home/u/cache`.
    let keep: HashSet<PathBuf> = keep.iter().filter_map(|p| std::fs::canonicalize(p).ok()).collect();
    let tmp = match std::fs::canonicalize(tmp) {
        Ok(t) if !keep.is_empty() => t,
        _ => {
            let _ = std::fs::remove_dir_all(tmp);
            return;
        }
    };
    let (tmp, keep) = (&tmp, &keep);
    fn walk(dir: &Path, keep: &HashSet<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for e in entries.flatten() {
            let p = e.path();
            if keep.contains(&p) {
                continue;
            }
            let is_dir = e.file_type().is_ok_and(|t| t.is_dir());
            if is_dir && keep.iter().any(|k| k.starts_with(&p)) {
                walk(&p, keep);
            } else {
                let _ = hangar_util::atomic::remove_any(&p);
            }
        }
    }
    walk(tmp, keep);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn task(staging: &Path) -> SubmittedTask {
        SubmittedTask {
            job: "a[x]".into(),
            stage: "a".into(),
            key: "k".into(),
            staging: staging.to_path_buf(),
            spec: staging.join(".hangar-spec.json"),
            log: "/l".into(),
        }
    }

    #[test]
    fn records_survive_and_keep_their_staging() {
        let d = tempfile::tempdir().unwrap();
        let tmp = d.path().join("tmp");
        let kept = tmp.join("run1/3");
        for p in [&kept, &tmp.join("run1/4"), &tmp.join("run2/1"), &tmp.join("run1-pull")] {
            std::fs::create_dir_all(p).unwrap();
        }
        std::fs::write(kept.join("out.txt"), "x").unwrap();
        let ledger = Ledger::new(d.path());
        let mut s = Submission {
            token: "t1".into(),
            job_name: "hangar:a:t1".into(),
            cluster_id: None,
            array: true,
            submitted_ms: 1,
            // Another spelling of the same folder: the sweep compares real paths.
            tasks: vec![task(&tmp.join("run2/../run1/3"))],
        };
        ledger.record(&s).unwrap();
        assert_eq!(s.task_id(0), None);
        s.cluster_id = Some("77".into());
        ledger.record(&s).unwrap();
        assert_eq!(ledger.load(), vec![s.clone()]);
        assert_eq!(s.task_id(0).as_deref(), Some("77_0"));
        sweep_tmp_keeping(&tmp, &ledger.staging_dirs());
        assert_eq!(std::fs::read_to_string(kept.join("out.txt")).unwrap(), "x");
        assert!(!tmp.join("run1/4").exists() && !tmp.join("run2").exists() && !tmp.join("run1-pull").exists());
        assert!(ledger.owns_staging(&kept));
        assert!(!ledger.owns_staging(d.path()) && !ledger.owns_staging(&tmp));
        // A record whose token is not its file name is foreign: never loaded, never
        // used to name a file to remove.
        let mut foreign = s.clone();
        foreign.token = "../../elsewhere".into();
        std::fs::write(ledger.path_of("t2"), serde_json::to_vec(&foreign).unwrap()).unwrap();
        assert_eq!(ledger.load(), vec![s.clone()]);
        std::fs::remove_file(ledger.path_of("t2")).unwrap();
        ledger.remove("t1");
        assert!(ledger.load().is_empty());
        sweep_tmp_keeping(&tmp, &ledger.staging_dirs());
        assert!(!tmp.exists());
    }
}
