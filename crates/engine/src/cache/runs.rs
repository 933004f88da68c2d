//! The run record: what one `hangar run` did (job counts in all and per stage, summed job
//! seconds, failures, the pipeline's metrics), as `hangar run --json` prints it and as the
//! cache's `runs` tree stores it (run id -> JSON), for `hangar log` and `hangar report`.
//!
//! The JSON is a format on disk: records written by older versions must still read, so
//! every field added after the first version is `#[serde(default)]`. Records are stored
//! and printed through [`RunRecord::to_json`], a JSON value whose object keys are sorted,
//! which is what the bytes have always been.

use super::Cache;
use indexmap::IndexMap;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Metric name (dotted, `faces.conformal.coverage`) -> number, per metrics file; a file
/// that could not be read has the one entry `error` (why) instead.
pub type Metrics = BTreeMap<String, serde_json::Map<String, serde_json::Value>>;

/// Job counts of a run or of one of its stages.
#[derive(Debug, Default, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Counts {
    pub total: usize,
    pub ran: usize,
    pub cached: usize,
    pub restored: usize,
    /// Taken from the remote cache (absent when none).
    #[serde(skip_serializing_if = "is_zero")]
    pub pulled: usize,
    /// Dry run only: not in the local cache, but the remote has them.
    #[serde(skip_serializing_if = "is_zero")]
    pub pullable: usize,
    pub failed: usize,
    pub skipped: usize,
    /// Dry run only: jobs that would run.
    pub would_run: usize,
    /// Seconds spent in the jobs that ran (summed over jobs, so it can exceed the run's wall
    /// time when jobs ran side by side); stored to the millisecond.
    #[serde(serialize_with = "millis")]
    pub wall_s: f64,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

fn millis<S: serde::Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_f64(round_millis(*v))
}

/// `v` rounded to the millisecond, as records store seconds.
pub fn round_millis(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

/// A job that failed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    pub job: String,
    pub stage: String,
    /// The first reason it failed (empty when none was given).
    pub message: String,
    /// Its stderr log, when it has one.
    pub log: Option<String>,
    /// What to do about it, when something can be said.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hint: Option<String>,
}

/// A job a dry run would run, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WouldRun {
    pub job: String,
    pub reasons: Vec<String>,
    /// What it would run (absent when its inputs are not known yet).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command: Option<String>,
}

/// One run. Field order is the order of `hangar run --json`'s summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// A UTC timestamp and the pid (`20261201T120000Z-4242`): [`by_time`] orders runs by it.
    pub run_id: String,
    /// The pipeline's id (its file, relative to the workspace).
    pub pipeline: String,
    #[serde(default)]
    pub dry_run: bool,
    #[serde(default)]
    pub cancelled: bool,
    pub jobs: Counts,
    /// Per stage of the pipeline that ran (with `--only`, that part of it), in file order.
    pub stages: IndexMap<String, Counts>,
    /// The run's wall time, seconds (to the millisecond).
    pub wall_s: f64,
    #[serde(default)]
    pub failures: Vec<Failure>,
    /// `None` (null) for a dry run, which reads no outputs.
    #[serde(default)]
    pub metrics: Option<Metrics>,
    /// Dry runs only (null otherwise).
    #[serde(default)]
    pub would_run: Option<Vec<WouldRun>>,
    /// `hangar run --name` (absent when not given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The params `--set`/`--params-file` overrode, dotted key -> value (absent when none).
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub overrides: std::collections::BTreeMap<String, serde_json::Value>,
    /// What the remote cache did (absent without one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remote: Option<crate::remote::RemoteSummary>,
    /// Cluster runs only: submissions, each job's cluster id and accounting.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cluster: Option<ClusterRecord>,
    /// Where and with what it ran (absent in records of older versions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<Provenance>,
}

/// What a report's provenance section says of a run besides its id (its start, UTC) and
/// wall time.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Provenance {
    /// The host the orchestrator ran on.
    pub host: String,
    /// `hangar --version`'s number.
    pub hangar: String,
    /// blake3 of the pipeline file's bytes.
    pub pipeline_hash: String,
}

/// What a cluster executor did in a run, with the cluster's own accounting of each job.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ClusterRecord {
    /// `slurm`.
    pub executor: String,
    /// Where the figures come from: `sacct`, or why only `scontrol` could say.
    pub accounting: String,
    /// `sbatch` calls this run made.
    pub submissions: usize,
    /// Jobs of a dead orchestrator this run waited on instead of submitting again.
    pub reattached: usize,
    /// Per stage (file order), the jobs that ran on the cluster.
    pub stages: IndexMap<String, ClusterStage>,
    /// Every job that ran on the cluster, in the order they finished.
    pub jobs: Vec<ClusterJob>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ClusterStage {
    pub jobs: usize,
    /// Allocated core-hours (elapsed x cpus), what the cluster charges.
    pub cpu_hours: f64,
    /// The largest MaxRSS among the stage's jobs (absent without sacct).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_rss_bytes: Option<u64>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ClusterJob {
    pub job: String,
    pub stage: String,
    /// The cluster's id: `<array id>_<index>` for an array task.
    pub executor_id: String,
    /// Slurm's final state (`COMPLETED`, `FAILED`, ...; absent when it did not say).
    pub state: Option<String>,
    /// `code:signal`.
    pub exit_code: Option<String>,
    pub elapsed_s: Option<f64>,
    /// Allocated core-seconds.
    pub cpu_s: Option<f64>,
    pub max_rss_bytes: Option<u64>,
    /// Submitted by an orchestrator that died; this run re-attached to it.
    pub reattached: bool,
}

/// The order of run ids in time: by their UTC second, then by the pid after it as a
/// number. A plain string order put `…Z-1006` before `…Z-984` within one second (and `gc`
/// kept the wrong twenty job sets when 22 runs fell in one). Pids wrap (at 32,768 by
/// default): two pids of one second further apart than `PID_WRAP_GAP` are taken to
/// straddle a wrap, the smaller one later (a CI run's `gc` test met one).
pub fn by_time(a: &str, b: &str) -> std::cmp::Ordering {
    let split = |id: &str| -> (String, Option<u64>, String) {
        let (stamp, pid) = id.split_once('-').unwrap_or((id, ""));
        (stamp.to_string(), pid.parse::<u64>().ok(), pid.to_string())
    };
    let ((sa, pa, ta), (sb, pb, tb)) = (split(a), split(b));
    sa.cmp(&sb).then_with(|| match (pa, pb) {
        (Some(x), Some(y)) if x.abs_diff(y) > PID_WRAP_GAP => y.cmp(&x),
        _ => (pa, ta).cmp(&(pb, tb)),
    })
}

/// Half the smallest default `pid_max`: no machine starts that many processes in one
/// second, so a larger gap between two pids of one second is a wrap.
const PID_WRAP_GAP: u64 = 16_384;

impl RunRecord {
    /// The record as JSON with sorted object keys: the bytes `hangar run --json` prints and
    /// the cache stores.
    pub fn to_json(&self) -> serde_json::Value {
        // Only maps with string keys and finite-or-null numbers: this cannot fail.
        let mut v = serde_json::to_value(self).unwrap_or_default();
        // Derived, for readers of the JSON (read back, it is derived again).
        v["kind"] = self.kind().into();
        v
    }

    /// Parses a stored record; `None` for bytes that are not one (a damaged or foreign entry
    /// is skipped by its readers, not an error).
    pub fn from_slice(bytes: &[u8]) -> Option<RunRecord> {
        serde_json::from_slice(bytes).ok()
    }

    /// How the run is shown in tables, legends and messages: its `--name`, else its id.
    pub fn label(&self) -> String {
        self.name.clone().unwrap_or_else(|| self.run_id.clone())
    }

    /// What kind of run it was, as `hangar log` shows it: `interrupted` (cancelled),
    /// `failed` (a job failed), `no-op` (nothing ran, was restored or pulled), `restored`
    /// (outputs put back from a cache, nothing ran) or `ran`.
    pub fn kind(&self) -> &'static str {
        let j = &self.jobs;
        if self.cancelled {
            "interrupted"
        } else if j.failed > 0 {
            "failed"
        } else if j.ran > 0 {
            "ran"
        } else if j.restored + j.pulled > 0 {
            "restored"
        } else {
            "no-op"
        }
    }

    /// This run's counts of `stage`, if the stage was part of it.
    pub fn stage(&self, stage: &str) -> Option<&Counts> {
        self.stages.get(stage)
    }
}

impl Cache {
    /// Stores `record` under its run id, flushed with the rest of the index when the run
    /// opened it (the record outlives a crash after the run); a run that did not open it
    /// defers the record ([`super::index`]).
    pub fn store_run(&self, record: &RunRecord) -> std::io::Result<()> {
        let text = serde_json::to_string(&record.to_json()).map_err(std::io::Error::other)?;
        self.put_deferred(super::index::Deferred::Runs, &record.run_id, &text)?;
        self.flush()
    }

    /// Every run record that reads, in no particular order (entries that do not parse are
    /// skipped).
    pub fn read_runs(&self) -> Vec<RunRecord> {
        let Ok(t) = self.index() else { return Vec::new() };
        t.runs.iter().flatten().filter_map(|(_, v)| RunRecord::from_slice(&v)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> RunRecord {
        let c = Counts { total: 2, ran: 1, cached: 1, wall_s: 1.23456, ..Default::default() };
        RunRecord {
            run_id: "20261201T000000Z-1".into(),
            pipeline: "p.yaml".into(),
            dry_run: false,
            cancelled: false,
            jobs: c.clone(),
            stages: [("b".to_string(), c.clone()), ("a".to_string(), Counts::default())].into_iter().collect(),
            wall_s: 2.5,
            failures: vec![Failure {
                job: "a".into(),
                stage: "a".into(),
                message: "boom".into(),
                log: None,
                hint: None,
            }],
            metrics: Some([("m.json".to_string(), serde_json::Map::new())].into_iter().collect()),
            would_run: None,
            name: None,
            overrides: Default::default(),
            remote: None,
            cluster: None,
            provenance: None,
        }
    }

    #[test]
    fn run_ids_of_one_second_order_by_their_pid_as_a_number() {
        let mut ids = vec!["20261224T015828Z-1006", "20261224T015828Z-984", "20261224T015827Z-2000"];
        ids.sort_by(|a, b| by_time(a, b));
        assert_eq!(ids, ["20261224T015827Z-2000", "20261224T015828Z-984", "20261224T015828Z-1006"]);
        // Across a pid wrap within one second: 32,700 ran before 595 and 617.
        let mut ids = vec!["20261224T135648Z-617", "20261224T135648Z-32700", "20261224T135648Z-595"];
        ids.sort_by(|a, b| by_time(a, b));
        assert_eq!(ids, ["20261224T135648Z-32700", "20261224T135648Z-595", "20261224T135648Z-617"]);
    }

    #[test]
    fn the_json_has_sorted_keys_and_seconds_to_the_millisecond() {
        let s = record().to_json().to_string();
        assert!(s.starts_with(r#"{"cancelled":false,"dry_run":false,"failures":[{"job":"a","log":null,"#), "{s}");
        assert!(s.contains(r#""stages":{"a":{"cached":0,"#), "{s}");
        assert!(s.contains(r#""wall_s":1.235,"would_run":0}"#), "{s}");
        assert!(s.ends_with(r#""wall_s":2.5,"would_run":null}"#), "{s}");
    }

    #[test]
    fn a_record_reads_back_and_old_records_without_later_fields_still_read() {
        let r = record();
        let back = RunRecord::from_slice(r.to_json().to_string().as_bytes()).unwrap();
        assert_eq!(back.to_json(), r.to_json());
        // The first records had neither metrics, failures, would_run nor cancelled.
        let old = r#"{"run_id":"x","pipeline":"p.yaml","dry_run":false,"jobs":{"total":1,"ran":1},"stages":{"a":{"total":1,"ran":1}},"wall_s":0.5}"#;
        let old = RunRecord::from_slice(old.as_bytes()).unwrap();
        assert_eq!(old.jobs.ran, 1);
        assert_eq!(old.stage("a").map(|c| c.total), Some(1));
        assert!(old.metrics.is_none() && old.failures.is_empty());
        assert!(RunRecord::from_slice(b"not json").is_none());
    }
}
