//! Per-run job sets: which key every job of a run had, so that two runs can be told apart
//! stage by stage (`hangar compare --stages`) and an older run's outputs put back into the
//! workspace (`hangar checkout`) after `latest` and `hangar.lock` have moved on.
//!
//! A set is stored once per distinct content (`job_sets`: blake3 of its bytes -> bytes) and
//! a run names its set by that hash (`run_jobs`: run id -> hash). A run that changes
//! nothing has the set of the run before it, so it writes 64 bytes, not a copy of every
//! key: this stays cheap at 10^5 jobs. Kept apart from the run record, which `hangar log`
//! reads whole for every run.

use super::Cache;
use std::collections::BTreeMap;

/// Stage -> job id -> key, of the jobs a run completed (ran, cached or restored).
#[derive(Debug, Default, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(transparent)]
pub struct JobSet {
    pub stages: BTreeMap<String, BTreeMap<String, String>>,
}

impl JobSet {
    pub fn insert(&mut self, stage: &str, job: &str, key: &str) {
        self.stages.entry(stage.to_string()).or_default().insert(job.to_string(), key.to_string());
    }

    /// Every (stage, job, key), stages and jobs in sorted order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &str, &str)> {
        self.stages.iter().flat_map(|(s, jobs)| jobs.iter().map(move |(j, k)| (s.as_str(), j.as_str(), k.as_str())))
    }

    pub fn len(&self) -> usize {
        self.stages.values().map(BTreeMap::len).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// What this cache last wrote to a workspace's `hangar.lock`: the blake3 of the file's bytes
/// and, per pipeline, the hash of the job set its entry was made from. When both still
/// hold, a run with that job set leaves the file as it is without reading it.
#[derive(Debug, Default, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LockState {
    pub file: String,
    pub pipelines: BTreeMap<String, String>,
    /// `pipelines` names every pipeline the file holds (states written before this was
    /// recorded may name only some).
    #[serde(default)]
    pub lists_all: bool,
}

impl Cache {
    /// Records `set` as the job set of `run_id` and returns the set's hash (not flushed:
    /// [`Cache::store_run`], which follows it, flushes both).
    pub fn store_job_set(&self, run_id: &str, set: &JobSet) -> std::io::Result<String> {
        let bytes = serde_json::to_vec(set).map_err(std::io::Error::other)?;
        let hash = blake3::hash(&bytes).to_hex();
        if !self.job_sets.contains_key(hash.as_bytes()).map_err(std::io::Error::other)? {
            self.job_sets.insert(hash.as_bytes(), bytes).map_err(std::io::Error::other)?;
        }
        self.run_jobs.insert(run_id.as_bytes(), hash.as_bytes()).map_err(std::io::Error::other)?;
        Ok(hash.to_string())
    }

    /// The hash of `run_id`'s job set: two runs with the same one had the same keys.
    pub fn job_set_hash(&self, run_id: &str) -> Option<String> {
        let v = self.run_jobs.get(run_id.as_bytes()).ok()??;
        String::from_utf8(v.to_vec()).ok()
    }

    /// The job set of `run_id`; `None` for a run recorded before sets were kept (or a dry
    /// run), and for a set that does not read.
    pub fn job_set(&self, run_id: &str) -> Result<Option<JobSet>, sled::Error> {
        let Some(hash) = self.run_jobs.get(run_id.as_bytes())? else { return Ok(None) };
        let Some(bytes) = self.job_sets.get(&hash)? else { return Ok(None) };
        Ok(serde_json::from_slice(&bytes).ok())
    }

    /// The named hashes that made `key` (as `status` explains them); `None` when they were
    /// not recorded (a key made before they were kept, or dropped by `gc` with its job).
    pub fn components(&self, key: &str) -> Result<Option<Vec<(String, String)>>, sled::Error> {
        let Some(v) = self.components.get(key.as_bytes())? else { return Ok(None) };
        Ok(serde_json::from_slice(&v).ok())
    }

    /// What this cache last wrote to the `hangar.lock` of `workspace`.
    pub fn lock_state(&self, workspace: &std::path::Path) -> Option<LockState> {
        let v = self.lock_state.get(workspace.to_string_lossy().as_bytes()).ok()??;
        serde_json::from_slice(&v).ok()
    }

    pub fn store_lock_state(&self, workspace: &std::path::Path, state: &LockState) -> std::io::Result<()> {
        let bytes = serde_json::to_vec(state).map_err(std::io::Error::other)?;
        self.lock_state.insert(workspace.to_string_lossy().as_bytes(), bytes).map_err(std::io::Error::other)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_with_the_same_jobs_share_one_stored_set() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        let mut set = JobSet::default();
        set.insert("b", "b[x=1]", "k2");
        set.insert("a", "a", "k1");
        cache.store_job_set("r1", &set).unwrap();
        cache.store_job_set("r2", &set).unwrap();
        assert_eq!(cache.job_sets.len(), 1);
        assert_eq!(cache.job_set("r2").unwrap(), Some(set.clone()));
        assert_eq!(set.iter().collect::<Vec<_>>(), [("a", "a", "k1"), ("b", "b[x=1]", "k2")]);
        set.insert("a", "a", "k3");
        cache.store_job_set("r3", &set).unwrap();
        assert_eq!(cache.job_sets.len(), 2);
        assert_eq!(cache.job_set("r1").unwrap().unwrap().stages["a"]["a"], "k1");
        assert_eq!(cache.job_set("never").unwrap(), None);
    }
}
