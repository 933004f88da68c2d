//! `hangar.lock`: per pipeline, per stage, every job's key and output hashes after the
//! latest run, so that a result can be traced to exactly the inputs and code that made it.
//! A run that changes no job leaves the file untouched (`run` names the last run that
//! changed the entry).
//! JSON with sorted keys; other pipelines' entries in the same workspace are kept. The one
//! type ([`Lockfile`]) that `hangar run` writes and `hangar report` reads.

use crate::cache::Cache;
use crate::exec::scheduler::{JobReport, JobResult, RunOutcome};
use crate::fingerprint::StatEntry;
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
    let mut state = cache.lock_state(workspace).unwrap_or_default();
    let known: Vec<(String, StatEntry)> = state.stat_entry().map(|e| (FILE.to_string(), e)).into_iter().collect();
    let on_disk = cache.fingerprints.file_knowing(&known, FILE, &path).ok().map(|h| h.to_hex().to_string());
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
    // The file is hashed (for the state) while it is written: ~30 MB at 10^5 jobs.
    // The file's bytes come in pieces (a whole file's large stage is written in parts).
    let write_and_hash = |pieces: &[&[u8]], write: bool| {
        std::thread::scope(|s| {
            let hashing = s.spawn(|| {
                let mut h = blake3::Hasher::new();
                pieces.iter().for_each(|p| {
                    h.update(p);
                });
                h.finalize()
            });
            let written = if write { hangar_util::atomic::write_pieces(&path, pieces) } else { Ok(()) };
            written.map(|()| hashing.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
        })
    };
    // No file to merge into (a first run) is as good as one holding this pipeline alone.
    let nothing_else = alone || on_disk.is_none();
    let (hash, pipelines) = if nothing_else && whole && out.jobs.iter().all(completed) {
        // The file becomes `out`'s entry alone: written straight from the reports, the
        // bytes a merge into an empty file would give (10^5 jobs: no map built and freed;
        // a first run's merge held ~110 MB of it at its peak).
        let pieces = whole_file(out);
        (write_and_hash(&pieces.iter().map(Vec::as_slice).collect::<Vec<_>>(), true)?, vec![out.pipeline.clone()])
    } else {
        let old = std::fs::read(&path).ok();
        let mut lock = old.as_deref().map(Lockfile::parse).unwrap_or_default();
        lock.merge(out);
        let bytes = lock.to_bytes()?;
        (write_and_hash(&[&bytes], old.as_deref() != Some(&bytes[..]))?, lock.pipelines.into_keys().collect())
    };
    // The file's stat entry is kept with the state, not in the stat cache: the next run
    // then checks it without opening the index.
    state.stat = None;
    if let Ok(md) = std::fs::metadata(&path) {
        state.stat = Some(crate::fingerprint::remembered(&md, &hash).to_vec());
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

/// A lockfile holding `out`'s entry alone, every job of it completed: the bytes
/// [`Lockfile::to_bytes`] gives for the [`Lockfile`] [`Lockfile::merge`] makes of it in an
/// empty file (pretty JSON, keys sorted), written straight from the reports: through serde
/// each job built and freed a map of its outputs. At 10^5 jobs this took 50-60 ms of the
/// lockfile's 0.11-0.26 s in an add-one run on one core (the rest is writing 27 MB); a
/// large stage is now written on every core. The file is the pieces one after another: a
/// large stage's parts are not copied into one buffer (27 MB more at its peak).
fn whole_file(out: &RunOutcome) -> Vec<Vec<u8>> {
    let mut jobs: Vec<&JobReport> = out.jobs.iter().collect();
    // Reports come stage by stage, each stage's jobs mostly in order already: the stable
    // sort merges those runs (one pass), where the unstable one took 13-16 ms at 10^5.
    // (stage, job) pairs are unique, so both give the same order.
    jobs.sort_by(|a, b| (a.stage.as_str(), a.job.as_str()).cmp(&(b.stage.as_str(), b.job.as_str())));
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let parallel = |stage: &[&JobReport]| stage.len() >= PARALLEL_FROM && threads > 1;
    let mut pieces: Vec<Vec<u8>> = Vec::new();
    // ~270 bytes a job with one output, those written in parts left out.
    let alone: usize = jobs.chunk_by(|a, c| a.stage == c.stage).filter(|s| !parallel(s)).map(<[_]>::len).sum();
    let mut b = Vec::with_capacity(256 + alone * 300);
    b.extend_from_slice(b"{\n  ");
    json_str(&mut b, &out.pipeline);
    b.extend_from_slice(b": {\n    \"run\": ");
    json_str(&mut b, &out.run_id);
    b.extend_from_slice(b",\n    \"stages\": ");
    if jobs.is_empty() {
        b.extend_from_slice(b"{}");
    } else {
        b.extend_from_slice(b"{");
        for (i, stage) in jobs.chunk_by(|a, c| a.stage == c.stage).enumerate() {
            b.extend_from_slice(if i == 0 { b"\n      " } else { b",\n      " });
            json_str(&mut b, &stage[0].stage);
            b.extend_from_slice(b": {");
            // A large stage's entries are written on every core, in consecutive parts
            // that follow in order (10^5 jobs: ~50 ms on one).
            if parallel(stage) {
                let size = stage.len().div_ceil(threads);
                let parts: Vec<Vec<u8>> = std::thread::scope(|s| {
                    let handles: Vec<_> = stage
                        .chunks(size)
                        .enumerate()
                        .map(|(k, part)| {
                            s.spawn(move || {
                                let mut p = Vec::with_capacity(part.len() * 300);
                                job_entries(&mut p, part, k == 0);
                                p
                            })
                        })
                        .collect();
                    handles.into_iter().map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))).collect()
                });
                pieces.push(std::mem::take(&mut b));
                pieces.extend(parts);
            } else {
                job_entries(&mut b, stage, true);
            }
            b.extend_from_slice(b"\n      }");
        }
        b.extend_from_slice(b"\n    }");
    }
    b.extend_from_slice(b"\n  }\n}");
    pieces.push(b);
    pieces
}

/// Jobs of one stage from which [`whole_file`] writes their entries on several threads.
const PARALLEL_FROM: usize = 8192;

/// The entries of `jobs` (of one stage, sorted) as [`whole_file`] writes them, each after
/// its separator (the stage's first entry, when `first`, after a plain line break).
fn job_entries(b: &mut Vec<u8>, jobs: &[&JobReport], first: bool) {
    let mut outputs: Vec<(&str, &str)> = Vec::new();
    for (k, j) in jobs.iter().enumerate() {
        b.extend_from_slice(if k == 0 && first { b"\n        " } else { b",\n        " });
        json_str(b, &j.job);
        b.extend_from_slice(b": {\n          \"key\": ");
        match &j.key {
            Some(key) => json_str(b, key),
            None => b.extend_from_slice(b"null"),
        }
        b.extend_from_slice(b",\n          \"outputs\": ");
        // A map: sorted by path, the last of equal paths kept.
        outputs.clear();
        outputs.extend(j.outputs.iter().map(|o| (o.path.as_str(), o.hash.as_str())));
        if !outputs.is_sorted_by(|x, y| x.0 < y.0) {
            outputs.sort_by(|x, y| x.0.cmp(y.0));
            outputs.dedup_by(|later, kept| {
                let same = later.0 == kept.0;
                if same {
                    *kept = *later;
                }
                same
            });
        }
        if outputs.is_empty() {
            b.extend_from_slice(b"{}");
        } else {
            b.extend_from_slice(b"{");
            for (m, (path, hash)) in outputs.iter().enumerate() {
                b.extend_from_slice(if m == 0 { b"\n            " } else { b",\n            " });
                json_str(b, path);
                b.extend_from_slice(b": ");
                json_str(b, hash);
            }
            b.extend_from_slice(b"\n          }");
        }
        b.extend_from_slice(b"\n        }");
    }
}

/// `s` as a JSON string, escaped as serde_json escapes it.
fn json_str(b: &mut Vec<u8>, s: &str) {
    if s.bytes().all(|c| c >= 0x20 && c != b'"' && c != b'\\') {
        b.push(b'"');
        b.extend_from_slice(s.as_bytes());
        b.push(b'"');
    } else {
        // Writing into a Vec cannot fail.
        let _ = serde_json::to_writer(&mut *b, s);
    }
}

/// Whether a workspace path is an output `hangar.lock` lists (any pipeline, any job): the
/// publisher asks it for a file at an out that its cache does not know (a new or deleted
/// cache, a clone with committed outputs). The file is read on the first question only:
/// a run that asks none reads nothing.
pub fn recorded_outputs(workspace: &std::path::Path) -> crate::cache::publish::RecordedOutputs {
    let ws = workspace.to_path_buf();
    let paths: std::sync::OnceLock<std::collections::HashSet<String>> = std::sync::OnceLock::new();
    std::sync::Arc::new(move |rel: &str| {
        paths
            .get_or_init(|| {
                let lock = Lockfile::read(&ws);
                lock.pipelines
                    .values()
                    .flat_map(|p| p.stages.values())
                    .flat_map(|jobs| jobs.values())
                    .flat_map(|j| j.outputs.keys().cloned())
                    .collect()
            })
            .contains(rel)
    })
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
        use crate::cache::OutputFile;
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
            command: None,
            hint: None,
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
                // Escapes, non-ASCII, and a manifest naming a path twice (the last wins).
                report("a", "a[name=\"q\\\tü\u{1}\"]", &["b.txt", "a.txt", "b.txt"]),
            ],
            unknown_stages: vec![],
            wall_s: 0.0,
            index_error: None,
            remote: None,
            cluster: None,
            job_set: None,
            replayed: false,
        };
        let mut out = out;
        out.jobs[4].outputs = Arc::new(
            [("b.txt", "first"), ("a.txt", "h"), ("b.txt", "last")]
                .iter()
                .map(|(p, h)| OutputFile { path: p.to_string(), hash: h.to_string(), size: 1, exec: false })
                .collect(),
        );
        out.jobs[1].key = None;
        let mut lock = Lockfile::default();
        lock.merge(&out);
        assert_eq!(
            String::from_utf8(whole_file(&out).concat()).unwrap(),
            String::from_utf8(lock.to_bytes().unwrap()).unwrap()
        );
        // A stage large enough to be written in parts, beside a small one.
        out.jobs = (0..PARALLEL_FROM + 3)
            .map(|i| report("big", &format!("big[i={i:05}]"), &[&format!("out/{i}.b"), &format!("out/{i}.a")]))
            .chain([report("a", "a", &["a.txt"])])
            .collect();
        let mut lock = Lockfile::default();
        lock.merge(&out);
        let pieces = whole_file(&out);
        assert!(pieces.len() > 2, "the big stage is written in parts");
        assert_eq!(pieces.concat(), lock.to_bytes().unwrap());
        out.jobs.clear();
        let mut lock = Lockfile::default();
        lock.merge(&out);
        assert_eq!(
            String::from_utf8(whole_file(&out).concat()).unwrap(),
            String::from_utf8(lock.to_bytes().unwrap()).unwrap()
        );
    }
}
