//! `hangar.lock`: per pipeline, per stage, every job's key and output hashes after the
//! latest run, so that a result can be traced to exactly the inputs and code that made it.
//! A run that changes no job leaves the file untouched (`run` names the last run that
//! changed the entry).
//! JSON with sorted keys; other pipelines' entries in the same workspace are kept. The one
//! type ([`Lockfile`]) that `hangar run` writes and `hangar report` reads.

use hangar_engine::cache::Cache;
use hangar_engine::exec::scheduler::{JobReport, JobResult, RunOutcome};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashSet};
use std::path::Path;

pub const FILE: &str = "hangar.lock";

/// The whole file: pipeline id -> its entry.
#[derive(Debug, Default, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Lockfile {
    pub pipelines: BTreeMap<String, PipelineLock>,
}

/// One pipeline's latest run and the jobs whose outputs the workspace holds.
#[derive(Debug, Default, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PipelineLock {
    /// The last run that changed this entry (a later no-op run leaves it).
    pub run: String,
    /// Stage -> job id -> job.
    pub stages: BTreeMap<String, BTreeMap<String, JobLock>>,
}

/// One job: its key and what it produced.
#[derive(Debug, Default, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct JobLock {
    pub key: Option<String>,
    /// Workspace-relative path -> blake3 (hex).
    pub outputs: BTreeMap<String, String>,
}

impl Lockfile {
    /// `<workspace>/hangar.lock`; empty when there is none, and when it does not read (it is
    /// then rewritten whole by the next run). An entry that does not read is left out.
    pub fn read(workspace: &Path) -> Lockfile {
        std::fs::read(workspace.join(FILE)).map(|b| Lockfile::parse(&b)).unwrap_or_default()
    }

    /// The file's bytes as a lockfile (see [`Lockfile::read`]).
    fn parse(bytes: &[u8]) -> Lockfile {
        let Ok(all) = serde_json::from_slice::<BTreeMap<String, serde_json::Value>>(bytes) else {
            return Lockfile::default();
        };
        let pipelines = all.into_iter().filter_map(|(id, v)| Some((id, serde_json::from_value(v).ok()?))).collect();
        Lockfile { pipelines }
    }

    /// The file's bytes: pretty JSON, keys sorted.
    fn to_bytes(&self) -> std::io::Result<Vec<u8>> {
        serde_json::to_vec_pretty(self).map_err(std::io::Error::other)
    }

    /// Writes `<workspace>/hangar.lock` atomically.
    pub fn write(&self, workspace: &Path) -> std::io::Result<()> {
        hangar_util::atomic::write(&workspace.join(FILE), &self.to_bytes()?)
    }

    /// Merges `out` into the entry of its pipeline. Jobs that did not complete keep their
    /// previous entry; jobs of a stage that ran that the run no longer has are dropped;
    /// stages the run did not include (`--only`) keep theirs. The entry's `run` becomes
    /// `out`'s only when its jobs changed: a run that changes nothing leaves the file's
    /// bytes as they were (a committed `hangar.lock` stays clean).
    pub fn merge(&mut self, out: &RunOutcome) {
        let entry = self.pipelines.entry(out.pipeline.clone()).or_default();
        let mut changed = false;
        let present: HashSet<(&str, &str)> = out.jobs.iter().map(|j| (j.stage.as_str(), j.job.as_str())).collect();
        let ran_stages: HashSet<&str> = out.jobs.iter().map(|j| j.stage.as_str()).collect();
        for (stage, jobs) in entry.stages.iter_mut() {
            if ran_stages.contains(stage.as_str()) {
                let had = jobs.len();
                jobs.retain(|job, _| present.contains(&(stage.as_str(), job.as_str())));
                changed |= jobs.len() != had;
            }
        }
        for j in &out.jobs {
            if !matches!(j.result, JobResult::Ran | JobResult::Cached | JobResult::Restored | JobResult::Pulled) {
                continue;
            }
            let outputs = j.outputs.iter().map(|o| (o.path.clone(), o.hash.clone())).collect();
            let new = JobLock { key: j.key.clone(), outputs };
            let jobs = entry.stages.entry(j.stage.clone()).or_default();
            if jobs.get(&j.job) != Some(&new) {
                jobs.insert(j.job.clone(), new);
                changed = true;
            }
        }
        if changed || entry.run.is_empty() {
            entry.run = out.run_id.clone();
        }
    }
}

/// Merges `out` into `<workspace>/hangar.lock` (see [`Lockfile::merge`]), rewriting the file
/// only when its bytes change. When the file is still what this cache last wrote and its
/// entry for the pipeline was made from the job set `set_hash` (the run's), the entry
/// already says what the merge would, and the file is not even read: at 10^5 jobs it is
/// ~30 MB, and reading, merging and writing it was a quarter of a no-op run. When the file
/// is what this cache last wrote, holds this pipeline alone, and `out` is `whole` (every
/// stage, every job completed), the new file is `out`'s entry alone: it is written without
/// reading the old one.
pub fn update(workspace: &Path, cache: &Cache, out: &RunOutcome, set_hash: &str, whole: bool) -> std::io::Result<()> {
    let path = workspace.join(FILE);
    let on_disk = cache.fingerprints.file(FILE, &path).ok().map(|h| h.to_hex().to_string());
    let mut state = cache.lock_state(workspace).unwrap_or_default();
    if on_disk.as_deref() != Some(state.file.as_str()) {
        // Written by someone else (or gone): what the state says of its entries is void.
        state.pipelines.clear();
        state.lists_all = false;
    } else if state.pipelines.get(&out.pipeline).map(String::as_str) == Some(set_hash) {
        return Ok(());
    }
    let completed = |j: &JobReport| {
        matches!(j.result, JobResult::Ran | JobResult::Cached | JobResult::Restored | JobResult::Pulled)
    };
    let alone = state.lists_all && state.pipelines.len() == 1 && state.pipelines.contains_key(&out.pipeline);
    let (bytes, pipelines) = if alone && whole && out.jobs.iter().all(completed) {
        // The file becomes `out`'s entry alone: written straight from the reports, the
        // bytes a merge into an empty file would give (10^5 jobs: no map built and freed).
        let bytes = serde_json::to_vec_pretty(&WholeFile(out)).map_err(std::io::Error::other)?;
        hangar_util::atomic::write(&path, &bytes)?;
        (bytes, vec![out.pipeline.clone()])
    } else {
        let old = std::fs::read(&path).ok();
        let mut lock = old.as_deref().map(Lockfile::parse).unwrap_or_default();
        lock.merge(out);
        let bytes = lock.to_bytes()?;
        if old.as_deref() != Some(&bytes[..]) {
            hangar_util::atomic::write(&path, &bytes)?;
        }
        (bytes, lock.pipelines.into_keys().collect())
    };
    let hash = hangar_engine::fingerprint::hash_bytes(&bytes);
    if let Ok(md) = std::fs::metadata(&path) {
        cache.fingerprints.remember(FILE, &md, &hash);
    }
    state.file = hash.to_hex().to_string();
    // Every pipeline the file now holds, so that "alone" above is known; the job sets of
    // the others are not (an empty hash matches none).
    for id in pipelines {
        state.pipelines.entry(id).or_default();
    }
    state.lists_all = true;
    state.pipelines.insert(out.pipeline.clone(), set_hash.to_string());
    cache.store_lock_state(workspace, &state)
}

/// A lockfile holding `out`'s entry alone, every job of it completed, serialized as the
/// [`Lockfile`] [`Lockfile::merge`] makes of it in an empty file: keys in sorted order.
struct WholeFile<'o>(&'o RunOutcome);

impl Serialize for WholeFile<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        #[derive(Serialize)]
        struct Entry<'o> {
            run: &'o str,
            stages: Stages<'o>,
        }
        let mut jobs: Vec<&JobReport> = self.0.jobs.iter().collect();
        jobs.sort_unstable_by(|a, b| (a.stage.as_str(), a.job.as_str()).cmp(&(b.stage.as_str(), b.job.as_str())));
        let mut m = s.serialize_map(Some(1))?;
        m.serialize_entry(&self.0.pipeline, &Entry { run: &self.0.run_id, stages: Stages(&jobs) })?;
        m.end()
    }
}

/// Jobs sorted by stage and id, as stage -> job id -> job.
struct Stages<'o>(&'o [&'o JobReport]);

impl Serialize for Stages<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_map(self.0.chunk_by(|a, b| a.stage == b.stage).map(|jobs| (&jobs[0].stage, Jobs(jobs))))
    }
}

struct Jobs<'o>(&'o [&'o JobReport]);

impl Serialize for Jobs<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct Job<'o> {
            key: &'o Option<String>,
            outputs: BTreeMap<&'o str, &'o str>,
        }
        s.collect_map(self.0.iter().map(|j| {
            let outputs = j.outputs.iter().map(|o| (o.path.as_str(), o.hash.as_str())).collect();
            (&j.job, Job { key: &j.key, outputs })
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_file_reads_back_as_written_and_keeps_its_layout() {
        let dir = tempfile::tempdir().unwrap();
        let text = r#"{
  "p.yaml": {
    "run": "20261201T000000Z-1",
    "stages": {
      "a": {
        "a": {
          "key": "k1",
          "outputs": {
            "out/a.txt": "h1"
          }
        }
      }
    }
  },
  "q.yaml": {
    "run": "20261202T000000Z-1",
    "stages": {}
  }
}"#;
        std::fs::write(dir.path().join(FILE), text).unwrap();
        let lock = Lockfile::read(dir.path());
        assert_eq!(lock.pipelines["p.yaml"].stages["a"]["a"].key.as_deref(), Some("k1"));
        lock.write(dir.path()).unwrap();
        assert_eq!(std::fs::read_to_string(dir.path().join(FILE)).unwrap(), text);
    }

    #[test]
    fn a_missing_or_damaged_file_reads_empty() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(Lockfile::read(dir.path()), Lockfile::default());
        std::fs::write(dir.path().join(FILE), "{\"p.yaml\": 3, \"q.yaml\": {\"run\": \"r\"}}").unwrap();
        let lock = Lockfile::read(dir.path());
        assert_eq!(lock.pipelines.keys().collect::<Vec<_>>(), ["q.yaml"]);
        std::fs::write(dir.path().join(FILE), "not json").unwrap();
        assert_eq!(Lockfile::read(dir.path()), Lockfile::default());
    }

    #[test]
    fn a_whole_file_written_from_the_reports_is_what_a_merge_makes() {
        use hangar_engine::cache::OutputFile;
        use std::sync::Arc;
        let report = |stage: &str, job: &str, outs: &[&str]| JobReport {
            job: job.into(),
            stage: stage.into(),
            result: JobResult::Cached,
            reasons: vec![],
            seen_before: true,
            key: Some(format!("key of {job}")),
            wall_s: 0.0,
            log_err: None,
            executor_id: None,
            outputs: Arc::new(
                outs.iter()
                    .map(|p| OutputFile { path: p.to_string(), hash: format!("h{p}"), size: 1, exec: false })
                    .collect(),
            ),
        };
        let out = RunOutcome {
            run_id: "20261216T000000Z-1".into(),
            pipeline: "p.yaml".into(),
            dry_run: false,
            cancelled: false,
            jobs: vec![
                report("z", "z", &["total.txt"]),
                report("b", "b[x=2]", &["out/2.b", "out/2.a"]),
                report("b", "b[x=10]", &[]),
                report("a", "a", &["a.txt"]),
            ],
            unknown_stages: vec![],
            wall_s: 0.0,
            index_error: None,
            remote: None,
            cluster: None,
            job_set: None,
        };
        let mut lock = Lockfile::default();
        lock.merge(&out);
        let direct = serde_json::to_vec_pretty(&WholeFile(&out)).unwrap();
        assert_eq!(String::from_utf8(direct).unwrap(), String::from_utf8(lock.to_bytes().unwrap()).unwrap());
    }
}
