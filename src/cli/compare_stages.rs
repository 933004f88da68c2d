//! `hangar compare --stages RUN_A RUN_B`: which stages' job keys differ between two runs,
//! and why, in the words `status` uses (a param, an input, an upstream output, the command
//! changed). Read from the runs' job sets and the components recorded for each key, so it
//! works long after `latest` and the workspace have moved on.

use super::context::Env;
use super::error::CliError;
use hangar_engine::cache::run_jobs::JobSet;
use hangar_engine::cache::runs::RunRecord;
use hangar_engine::cache::Cache;
use hangar_engine::exec::scheduler::explain_change;
use serde::Serialize;
use std::collections::BTreeMap;

/// One stage whose jobs differ.
#[derive(Debug, Serialize, PartialEq)]
pub struct StageDiff {
    pub stage: String,
    /// Jobs of both runs whose keys differ, with why.
    pub changed: Vec<JobDiff>,
    /// Jobs only the first run had.
    pub only_first: Vec<String>,
    /// Jobs only the second run had.
    pub only_second: Vec<String>,
}

#[derive(Debug, Serialize, PartialEq)]
pub struct JobDiff {
    pub job: String,
    pub reasons: Vec<String>,
}

/// The stages of `a` and `b` (in `order`, then any others) that differ, and those that do
/// not; `components` gives what made a key, when recorded.
pub fn diff(
    a: &JobSet,
    b: &JobSet,
    order: &[&str],
    components: impl Fn(&str) -> Option<Vec<(String, String)>>,
) -> (Vec<StageDiff>, Vec<String>) {
    let empty = BTreeMap::new();
    let mut stages: Vec<&str> = vec![];
    for s in order.iter().copied().chain(a.stages.keys().chain(b.stages.keys()).map(String::as_str)) {
        if !stages.contains(&s) {
            stages.push(s);
        }
    }
    let (mut differ, mut same) = (vec![], vec![]);
    for stage in stages {
        let (ja, jb) = (a.stages.get(stage).unwrap_or(&empty), b.stages.get(stage).unwrap_or(&empty));
        if ja.is_empty() && jb.is_empty() {
            continue;
        }
        let mut d = StageDiff { stage: stage.to_string(), changed: vec![], only_first: vec![], only_second: vec![] };
        for (job, ka) in ja {
            match jb.get(job) {
                None => d.only_first.push(job.clone()),
                Some(kb) if kb == ka => {}
                Some(kb) => {
                    let reasons = match (components(ka), components(kb)) {
                        (Some(ca), Some(cb)) => explain_change(&ca, &cb),
                        _ => vec!["its key differs (what made one of the keys is no longer recorded)".into()],
                    };
                    d.changed.push(JobDiff { job: job.clone(), reasons });
                }
            }
        }
        d.only_second = jb.keys().filter(|j| !ja.contains_key(*j)).cloned().collect();
        if d.changed.is_empty() && d.only_first.is_empty() && d.only_second.is_empty() {
            same.push(stage.to_string());
        } else {
            differ.push(d);
        }
    }
    (differ, same)
}

pub fn print(env: &Env, cache: &Cache, runs: &[&RunRecord]) -> Result<i32, CliError> {
    let [a, b] = runs else {
        return Err(CliError::usage(format!("compare --stages takes two runs, not {}", runs.len()))
            .with_hint("`hangar compare --stages RUN_A RUN_B`"));
    };
    let set = |r: &RunRecord| -> Result<JobSet, CliError> {
        cache.job_set(&r.run_id).map_err(|e| CliError::new("cache", e.to_string()))?.ok_or_else(|| {
            CliError::new(
                "no_run",
                format!(
                    "run {} has no job keys recorded (it ran before hangar kept them per run, or `hangar gc` dropped them: it keeps those of named runs and of the latest {})",
                    r.label(),
                    hangar_engine::cache::gc::KEEP_RECENT_JOB_SETS
                ),
            )
            .with_hint("run it again to record them")
        })
    };
    let (sa, sb) = (set(a)?, set(b)?);
    // The pipeline's file order when its file still loads (records store stages sorted).
    let p = env.load(std::path::Path::new(&b.pipeline)).ok();
    let order: Vec<&str> = p.iter().flat_map(|p| p.stages.iter().map(|s| s.name.as_str())).collect();
    let (differ, same) = diff(&sa, &sb, &order, |k| cache.components(k).ok().flatten());
    if env.json {
        outln!("{}", serde_json::json!({ "runs": [a.run_id, b.run_id], "stages": differ, "same": same }));
        return Ok(0);
    }
    outln!("{} -> {}", a.label(), b.label());
    if differ.is_empty() {
        outln!("every job has the same key");
    }
    for d in &differ {
        let n = d.changed.len() + d.only_first.len() + d.only_second.len();
        outln!("{}: {n} job(s) differ", d.stage);
        for j in &d.changed {
            outln!("  {}: {}", j.job, j.reasons.join("; "));
        }
        for j in &d.only_first {
            outln!("  {j}: only in {}", a.label());
        }
        for j in &d.only_second {
            outln!("  {j}: only in {}", b.label());
        }
    }
    if !same.is_empty() {
        outln!("same keys: {}", same.join(", "));
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_differ_by_changed_added_and_removed_jobs() {
        let mut a = JobSet::default();
        a.insert("calibrate", "calibrate", "k1");
        a.insert("train", "train", "t");
        a.insert("cadmap", "cadmap[m=x]", "c1");
        let mut b = a.clone();
        b.insert("calibrate", "calibrate", "k2");
        b.stages.get_mut("cadmap").unwrap().clear();
        b.insert("cadmap", "cadmap[m=y]", "c2");
        let comps = |k: &str| match k {
            "k1" => Some(vec![("param:alpha".to_string(), "01".to_string())]),
            "k2" => Some(vec![("param:alpha".to_string(), "02".to_string())]),
            _ => None,
        };
        let (differ, same) = diff(&a, &b, &["train", "calibrate", "cadmap"], comps);
        assert_eq!(same, ["train"]);
        assert_eq!(differ[0].stage, "calibrate");
        assert_eq!(
            differ[0].changed,
            [JobDiff { job: "calibrate".into(), reasons: vec!["param `alpha` changed".into()] }]
        );
        assert_eq!(
            (differ[1].only_first.as_slice(), differ[1].only_second.as_slice()),
            (&["cadmap[m=x]".to_string()][..], &["cadmap[m=y]".to_string()][..])
        );
    }
}
