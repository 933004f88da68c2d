//! `hangar.lock`: per pipeline, per stage, every job's key and output hashes after the
//! latest run, so that a result can be traced to exactly the inputs and code that made it.
//! JSON with sorted keys; other pipelines' entries in the same workspace are kept.

use hangar_engine::exec::scheduler::{JobResult, RunOutcome};
use std::collections::BTreeMap;
use std::path::Path;

pub const FILE: &str = "hangar.lock";

/// Merges `out` into `<workspace>/hangar.lock` (written atomically). Jobs that did not
/// complete keep their previous entry.
pub fn update(workspace: &Path, out: &RunOutcome) -> std::io::Result<()> {
    let path = workspace.join(FILE);
    let mut all: BTreeMap<String, serde_json::Value> =
        std::fs::read(&path).ok().and_then(|b| serde_json::from_slice(&b).ok()).unwrap_or_default();
    let mut stages: BTreeMap<String, BTreeMap<String, serde_json::Value>> = all
        .get(&out.pipeline)
        .and_then(|v| v.get("stages"))
        .and_then(|v| serde_json::from_value(v.clone()).ok())
        .unwrap_or_default();
    let present: std::collections::HashSet<(&str, &str)> =
        out.jobs.iter().map(|j| (j.stage.as_str(), j.job.as_str())).collect();
    // Stages this run did not include (`--only`) keep their entries as they were.
    let ran_stages: std::collections::HashSet<&str> = out.jobs.iter().map(|j| j.stage.as_str()).collect();
    for (stage, jobs) in stages.iter_mut() {
        if ran_stages.contains(stage.as_str()) {
            jobs.retain(|job, _| present.contains(&(stage.as_str(), job.as_str())));
        }
    }
    for j in &out.jobs {
        if !matches!(j.result, JobResult::Ran | JobResult::Cached | JobResult::Restored) {
            continue;
        }
        let outputs: BTreeMap<&str, &str> = j.outputs.iter().map(|o| (o.path.as_str(), o.hash.as_str())).collect();
        stages
            .entry(j.stage.clone())
            .or_default()
            .insert(j.job.clone(), serde_json::json!({ "key": j.key, "outputs": outputs }));
    }
    all.insert(out.pipeline.clone(), serde_json::json!({ "run": out.run_id, "stages": stages }));
    hangar_util::atomic::replace_with(&path, "lock", |tmp| {
        std::fs::write(tmp, serde_json::to_vec_pretty(&all).unwrap_or_default())
    })
}
