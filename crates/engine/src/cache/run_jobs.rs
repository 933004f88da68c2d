//! Per-run job sets: which key every job of a run had, so that two runs can be told apart
//! stage by stage (`hangar compare --stages`) and an older run's outputs put back into the
//! workspace (`hangar checkout`) after `latest` and `hangar.lock` have moved on.
//!
//! A set is stored once per distinct content (`job_sets`: blake3 of its bytes -> bytes) and
//! a run names its set by that hash (`run_jobs`: run id -> hash). A run that changes
//! nothing has the set of the run before it, so it writes 64 bytes, not a copy of every
//! key. A run that changed a few jobs stores its set as a *delta* on the set of the run
//! before it (the jobs it put, the ids it dropped): at 10^5 jobs a whole set is ~10 MB,
//! and one per add-one run was a tenth of the run and grew the cache by as much. The
//! scheduler chooses a delta only while the run memo is appended to (see `memo`), so a
//! chain is as long as the memo's delta sections at most. Two sets with one hash are the
//! same set; one set may have several hashes (whole, or as deltas). Kept apart from the
//! run record, which `hangar log` reads whole for every run.

use super::Cache;
use std::collections::BTreeMap;

/// What a stored delta starts with (a whole set is a JSON object: `{`).
const DELTA_MAGIC: &[u8] = b"hangar-job-set-delta-v1\n";
/// Deeper chains than this do not read (a loop, or a damaged index).
const MAX_CHAIN: usize = 256;

/// A set stored as a change to another: `base` with `put` inserted and `drop` removed.
#[derive(serde::Serialize, serde::Deserialize)]
struct Delta {
    base: String,
    put: JobSet,
    drop: Vec<String>,
}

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

    /// Removes job `job` from whichever stage has it (job ids are unique in a pipeline).
    fn remove(&mut self, job: &str) {
        for jobs in self.stages.values_mut() {
            if jobs.remove(job).is_some() {
                break;
            }
        }
        self.stages.retain(|_, jobs| !jobs.is_empty());
    }
}

/// (stage, job, key) triples sorted by stage then job, no job twice, serialized as the
/// [`JobSet`] they make without building it (10^5 jobs: no maps of cloned strings).
pub struct SortedJobs<'e>(pub &'e [(&'e str, &'e str, &'e str)]);

impl serde::Serialize for SortedJobs<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        struct Stage<'e>(&'e [(&'e str, &'e str, &'e str)]);
        impl serde::Serialize for Stage<'_> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.collect_map(self.0.iter().map(|(_, job, key)| (job, key)))
            }
        }
        s.collect_map(self.0.chunk_by(|a, b| a.0 == b.0).map(|jobs| (jobs[0].0, Stage(jobs))))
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
    /// The file's stat-cache entry when this cache wrote it: the next run knows the file
    /// unchanged from a `stat` alone, without the stat cache's tree.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stat: Option<Vec<u8>>,
}

impl LockState {
    /// [`LockState::stat`] as the entry it is.
    pub fn stat_entry(&self) -> Option<crate::fingerprint::StatEntry> {
        self.stat.as_deref()?.try_into().ok()
    }
}

/// Where the lock state of `workspace` is kept: a small file beside the run memos (like
/// them, something a run remembers to skip work, which may be deleted at any time), read
/// by every run without opening the index.
fn lock_state_path(cache_dir: &std::path::Path, workspace: &std::path::Path) -> std::path::PathBuf {
    cache_dir.join("memo").join(format!("{}.lock.json", workspace_name(workspace)))
}

/// A workspace's path as a file name: the first 32 hex digits of its blake3.
fn workspace_name(workspace: &std::path::Path) -> String {
    blake3::hash(workspace.to_string_lossy().as_bytes()).to_hex()[..32].to_string()
}

/// Where a cache before the store's consolidation kept it (read when the file above is
/// missing).
fn old_lock_state_path(cache_dir: &std::path::Path, workspace: &std::path::Path) -> std::path::PathBuf {
    cache_dir.join("lock-state").join(format!("{}.json", workspace_name(workspace)))
}

impl Cache {
    /// Records `set` as the job set of `run_id` and returns the set's hash (not flushed:
    /// [`Cache::store_run`], which follows it, flushes both).
    pub fn store_job_set(&self, run_id: &str, set: &JobSet) -> std::io::Result<String> {
        self.store_job_set_bytes(run_id, serde_json::to_vec(set).map_err(std::io::Error::other)?)
    }

    /// [`Cache::store_job_set`] of the set `jobs` make.
    pub fn store_sorted_jobs(&self, run_id: &str, jobs: SortedJobs) -> std::io::Result<String> {
        self.store_job_set_bytes(run_id, serde_json::to_vec(&jobs).map_err(std::io::Error::other)?)
    }

    fn store_job_set_bytes(&self, run_id: &str, bytes: Vec<u8>) -> std::io::Result<String> {
        let hash = blake3::hash(&bytes).to_hex();
        if !self.index()?.job_sets.contains_key(hash.as_bytes()).map_err(std::io::Error::other)? {
            self.index()?.job_sets.insert(hash.as_bytes(), bytes).map_err(std::io::Error::other)?;
        }
        self.index()?.run_jobs.insert(run_id.as_bytes(), hash.as_bytes()).map_err(std::io::Error::other)?;
        Ok(hash.to_string())
    }

    /// Records as the job set of `run_id` the stored set `base` with `put` inserted and the
    /// jobs `drop` removed, and returns its hash: `base` itself when there is no change.
    pub fn store_job_set_delta(
        &self,
        run_id: &str,
        base: &str,
        put: JobSet,
        drop: Vec<String>,
    ) -> std::io::Result<String> {
        if put.is_empty() && drop.is_empty() {
            // A no-op run: naming the set is all it writes, without opening the index.
            self.put_deferred(super::index::Deferred::RunJobs, run_id, base)?;
            return Ok(base.to_string());
        }
        let hash = {
            let mut bytes = DELTA_MAGIC.to_vec();
            serde_json::to_writer(&mut bytes, &Delta { base: base.to_string(), put, drop })
                .map_err(std::io::Error::other)?;
            let hash = blake3::hash(&bytes).to_hex().to_string();
            self.index()?.job_sets.insert(hash.as_bytes(), bytes).map_err(std::io::Error::other)?;
            hash
        };
        self.index()?.run_jobs.insert(run_id.as_bytes(), hash.as_bytes()).map_err(std::io::Error::other)?;
        Ok(hash)
    }

    /// The stored set `hash` names, its deltas applied; `None` when it or a set it is
    /// based on is missing or does not read.
    fn resolve_job_set(&self, hash: &[u8]) -> Result<Option<JobSet>, sled::Error> {
        let mut deltas = Vec::new();
        let mut at = hash.to_vec();
        let mut set = loop {
            let Some(bytes) = self.index()?.job_sets.get(&at)? else { return Ok(None) };
            let Some(delta) = bytes.strip_prefix(DELTA_MAGIC) else {
                match serde_json::from_slice::<JobSet>(&bytes) {
                    Ok(set) => break set,
                    Err(_) => return Ok(None),
                }
            };
            let Ok(delta) = serde_json::from_slice::<Delta>(delta) else { return Ok(None) };
            if deltas.len() == MAX_CHAIN {
                return Ok(None);
            }
            at = delta.base.clone().into_bytes();
            deltas.push(delta);
        };
        for d in deltas.into_iter().rev() {
            for job in &d.drop {
                set.remove(job);
            }
            for (stage, jobs) in d.put.stages {
                set.stages.entry(stage).or_default().extend(jobs);
            }
        }
        Ok(Some(set))
    }

    /// The stored sets `hash` is based on (itself included): what `gc` keeps with it.
    pub(crate) fn job_set_chain(&self, hash: &[u8]) -> Result<Vec<Vec<u8>>, sled::Error> {
        let mut chain = vec![hash.to_vec()];
        while chain.len() <= MAX_CHAIN {
            let Some(bytes) = self.index()?.job_sets.get(chain.last().expect("not empty"))? else { break };
            let Some(base) = bytes
                .strip_prefix(DELTA_MAGIC)
                .and_then(|d| serde_json::from_slice::<Delta>(d).ok())
                .map(|d| d.base.into_bytes())
            else {
                break;
            };
            chain.push(base);
        }
        Ok(chain)
    }

    /// The hash of `run_id`'s job set: two runs with the same one had the same keys.
    pub fn job_set_hash(&self, run_id: &str) -> Option<String> {
        let v = self.index().ok()?.run_jobs.get(run_id.as_bytes()).ok()??;
        String::from_utf8(v.to_vec()).ok()
    }

    /// The job set of `run_id`; `None` for a run recorded before sets were kept (or a dry
    /// run), and for a set that does not read.
    pub fn job_set(&self, run_id: &str) -> Result<Option<JobSet>, sled::Error> {
        let Some(hash) = self.index()?.run_jobs.get(run_id.as_bytes())? else { return Ok(None) };
        self.resolve_job_set(&hash)
    }

    /// The named hashes that made `key` (as `status` explains them); `None` when they were
    /// not recorded (a key made before they were kept, or dropped by `gc` with its job).
    pub fn components(&self, key: &str) -> Result<Option<Vec<(String, String)>>, sled::Error> {
        let Some(v) = self.index()?.components.get(key.as_bytes())? else { return Ok(None) };
        Ok(serde_json::from_slice(&v).ok())
    }

    /// What this cache last wrote to `workspace`'s `hangar.lock`: its file, else (a cache
    /// from before the file, or before it moved into `memo/`) the old file or the index's
    /// `lock_state` entry, moved into the file.
    pub fn lock_state(&self, workspace: &std::path::Path) -> Option<LockState> {
        let path = lock_state_path(&self.dir, workspace);
        match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes).ok(),
            Err(_) if old_lock_state_path(&self.dir, workspace).exists() => {
                let old = old_lock_state_path(&self.dir, workspace);
                let state: LockState = serde_json::from_slice(&std::fs::read(&old).ok()?).ok()?;
                if self.store_lock_state(workspace, &state).is_ok() {
                    let _ = std::fs::remove_file(&old);
                    let _ = std::fs::remove_dir(old.parent().expect("in lock-state/"));
                }
                Some(state)
            }
            Err(_) => {
                let v = self.index().ok()?.lock_state.get(workspace.to_string_lossy().as_bytes()).ok()??;
                let state: LockState = serde_json::from_slice(&v).ok()?;
                let _ = self.store_lock_state(workspace, &state);
                Some(state)
            }
        }
    }

    /// Replaces `workspace`'s lock state (not synced: a state lost says the file is
    /// unknown, and the next run reads it whole).
    pub fn store_lock_state(&self, workspace: &std::path::Path, state: &LockState) -> std::io::Result<()> {
        let bytes = serde_json::to_vec(state).map_err(std::io::Error::other)?;
        let path = lock_state_path(&self.dir, workspace);
        std::fs::create_dir_all(path.parent().expect("in memo/"))?;
        hangar_util::atomic::write(&path, &bytes)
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
        assert_eq!(cache.index().unwrap().job_sets.len(), 1);
        assert_eq!(cache.job_set("r2").unwrap(), Some(set.clone()));
        assert_eq!(set.iter().collect::<Vec<_>>(), [("a", "a", "k1"), ("b", "b[x=1]", "k2")]);
        set.insert("a", "a", "k3");
        cache.store_job_set("r3", &set).unwrap();
        assert_eq!(cache.index().unwrap().job_sets.len(), 2);
        assert_eq!(cache.job_set("r1").unwrap().unwrap().stages["a"]["a"], "k1");
        assert_eq!(cache.job_set("never").unwrap(), None);
    }

    #[test]
    fn sorted_jobs_serialize_as_the_set_they_make() {
        let jobs = [("a", "a[1]", "k1"), ("a", "a[2]", "k2"), ("b", "b", "k3")];
        let mut set = JobSet::default();
        for (s, j, k) in jobs.iter().rev() {
            set.insert(s, j, k);
        }
        assert_eq!(serde_json::to_vec(&SortedJobs(&jobs)).unwrap(), serde_json::to_vec(&set).unwrap());
        assert_eq!(serde_json::to_vec(&SortedJobs(&[])).unwrap(), b"{}");
    }

    #[test]
    fn a_delta_reads_as_its_base_with_the_change_and_keeps_its_base_from_gc() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        let mut set = JobSet::default();
        set.insert("a", "a[1]", "k1");
        set.insert("a", "a[2]", "k2");
        set.insert("b", "b", "k3");
        let whole = cache.store_job_set("r1", &set).unwrap();
        assert_eq!(cache.store_job_set_delta("r2", &whole, JobSet::default(), vec![]).unwrap(), whole);
        assert_eq!(cache.job_set("r2").unwrap(), Some(set.clone()), "no change: the base itself");

        let mut put = JobSet::default();
        put.insert("a", "a[3]", "k4");
        put.insert("b", "b", "k5");
        let second = cache.store_job_set_delta("r3", &whole, put, vec!["a[1]".into()]).unwrap();
        let mut third_put = JobSet::default();
        third_put.insert("c", "c", "k6");
        let third = cache.store_job_set_delta("r4", &second, third_put, vec!["a[2]".into(), "a[3]".into()]).unwrap();
        let mut want = JobSet::default();
        want.insert("a", "a[2]", "k2");
        want.insert("a", "a[3]", "k4");
        want.insert("b", "b", "k5");
        assert_eq!(cache.job_set("r3").unwrap(), Some(want));
        let mut want = JobSet::default();
        want.insert("b", "b", "k5");
        want.insert("c", "c", "k6");
        assert_eq!(cache.job_set("r4").unwrap(), Some(want), "a stage left empty is gone");
        assert_eq!(
            cache.job_set_chain(third.as_bytes()).unwrap(),
            [third.as_bytes().to_vec(), second.as_bytes().to_vec(), whole.as_bytes().to_vec()]
        );

        // A missing base makes the delta unreadable, never a different set.
        cache.index().unwrap().job_sets.remove(whole.as_bytes()).unwrap();
        assert_eq!(cache.job_set("r4").unwrap(), None);
    }
}
