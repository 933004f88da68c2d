//! A run's final metrics: the numbers in the JSON files a pipeline lists under `metrics:`,
//! flattened to dotted keys (`faces.conformal.coverage`), stored in the run record so that
//! `hangar log` and `hangar report` can show what a run achieved without its outputs.

use crate::cache::runs::Metrics;
use crate::exec::scheduler::{JobResult, RunOutcome};
use crate::pipeline::Pipeline;
use serde_json::{Map, Value};
use std::path::Path;

/// Object nesting followed below a file's top level; arrays (per-epoch curves, confusion
/// matrices) are skipped: a run record holds summary numbers, not data sets.
const MAX_DEPTH: usize = 3;

fn error(why: String) -> Map<String, Value> {
    Map::from_iter([("error".to_string(), Value::String(why))])
}

/// [`collect`] of the files run `out` of `pipeline` made or kept: a file whose stage did
/// not take part (`--only`), or one of whose jobs did not end with its outputs current
/// (failed, skipped, interrupted), maps to `{"error": why}` instead of the numbers a
/// previous run left in the workspace. `run_stages`: the stages the run had.
pub fn collect_made(workspace: &Path, pipeline: &Pipeline, run_stages: &[&str], out: &RunOutcome) -> Metrics {
    let current = |r: JobResult| {
        matches!(
            r,
            JobResult::Ran | JobResult::Cached | JobResult::Restorable | JobResult::Restored | JobResult::Pulled
        )
    };
    let mut all = Metrics::new();
    for f in &pipeline.metrics {
        let writers = pipeline.stages_writing(f);
        let stale = if let Some(s) = writers.iter().find(|s| !run_stages.contains(s)) {
            Some(format!("not made by this run: stage `{s}` was not part of it"))
        } else {
            out.jobs
                .iter()
                .find(|j| writers.contains(&j.stage.as_str()) && !current(j.result))
                .map(|j| format!("not made by this run: job `{}` {}", j.job, j.result.word()))
        };
        match stale {
            Some(why) => {
                all.insert(f.clone(), error(why));
            }
            None => all.extend(collect(workspace, std::slice::from_ref(f))),
        }
    }
    all
}

/// `{file: {dotted key: number}}` for every listed file; a missing or unreadable file maps
/// to `{"error": why}` so a run record says why a metric is absent.
pub fn collect(workspace: &Path, files: &[String]) -> Metrics {
    let mut all = Metrics::new();
    for f in files {
        let entry = match std::fs::read(workspace.join(f)) {
            Err(e) => error(e.to_string()),
            Ok(bytes) => match serde_json::from_slice::<Value>(&bytes) {
                Err(e) => error(format!("not JSON: {e}")),
                Ok(v) => {
                    let mut out = Map::new();
                    flatten(&v, "", 0, &mut out);
                    out
                }
            },
        };
        all.insert(f.clone(), entry);
    }
    all
}

fn flatten(v: &Value, prefix: &str, depth: usize, out: &mut Map<String, Value>) {
    match v {
        Value::Number(_) if !prefix.is_empty() => {
            out.insert(prefix.to_string(), v.clone());
        }
        Value::Object(m) if depth <= MAX_DEPTH => {
            for (k, child) in m {
                let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                flatten(child, &key, depth + 1, out);
            }
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_flattened_and_arrays_and_strings_skipped() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("m.json"),
            r#"{"acc": 0.5, "model": "gat", "epochs": [1, 2], "faces": {"n": 3, "conformal": {"coverage": 0.9}}}"#,
        )
        .unwrap();
        let v = collect(dir.path(), &["m.json".into(), "missing.json".into()]);
        assert_eq!(
            Value::Object(v["m.json"].clone()),
            serde_json::json!({"acc": 0.5, "faces.n": 3, "faces.conformal.coverage": 0.9})
        );
        assert!(v["missing.json"]["error"].as_str().unwrap().contains("No such file"));
    }
}
