//! `compare`: recorded runs side by side. [`Comparison`] holds which params differ
//! between the runs and every metric any of them has; [`stages`] says which stages' job
//! keys differ between two runs, and why, in the words `status` uses (a param, an input,
//! an upstream output, the command changed), read from the runs' job sets and the
//! components recorded for each key, so it works long after `latest` and the workspace
//! have moved on.

use super::{recorded, OpsError};
use hangar_engine::cache::run_jobs::JobSet;
use hangar_engine::cache::runs::RunRecord;
use hangar_engine::cache::Cache;
use hangar_engine::exec::scheduler::explain_change;
use serde::Serialize;
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};

/// Runs compared when none are named.
const DEFAULT_RUNS: usize = 2;

/// The runs `wanted` names (ids, unique prefixes, `--name`s), or the two latest; an
/// error when there are none.
pub fn choose<'r>(cache: &Cache, runs: &'r [RunRecord], wanted: &[String]) -> Result<Vec<&'r RunRecord>, OpsError> {
    let chosen = recorded::choose(runs, wanted, DEFAULT_RUNS)?;
    if chosen.is_empty() {
        return Err(OpsError::NoRun { message: format!("no runs recorded in {}", cache.dir.display()), hint: None });
    }
    Ok(chosen)
}

/// The comparison: the params that differ, the metrics, a row per run.
pub struct Comparison<'a> {
    pub runs: &'a [&'a RunRecord],
    /// The overrides whose values differ between the runs.
    pub params: Vec<String>,
    /// `file:key` of every metric any of the runs has.
    pub metrics: Vec<(String, String)>,
}

impl<'a> Comparison<'a> {
    pub fn new(runs: &'a [&'a RunRecord]) -> Comparison<'a> {
        let keys: BTreeSet<&String> = runs.iter().flat_map(|r| r.overrides.keys()).collect();
        let params = keys
            .into_iter()
            .filter(|k| runs.iter().map(|r| r.overrides.get(*k)).collect::<Vec<_>>().windows(2).any(|w| w[0] != w[1]))
            .cloned()
            .collect();
        let metrics: BTreeSet<(String, String)> = runs
            .iter()
            .flat_map(|r| r.metrics.iter().flatten())
            .flat_map(|(f, m)| m.keys().map(move |k| (f.clone(), k.clone())))
            .collect();
        Comparison { runs, params, metrics: metrics.into_iter().collect() }
    }

    /// Run `r`'s value of metric `file:key`.
    pub fn value(r: &'a RunRecord, (file, key): &(String, String)) -> Option<&'a Value> {
        r.metrics.as_ref()?.get(file)?.get(key)
    }

    /// `x` against the first run's: `+0.0123`, or nothing for a non-number or the first row.
    pub fn delta(&self, i: usize, m: &(String, String)) -> Option<f64> {
        if i == 0 {
            return None;
        }
        let x = Self::value(self.runs[i], m)?.as_f64()?;
        let base = Self::value(self.runs[0], m)?.as_f64()?;
        Some(x - base)
    }

    /// Whether every run has the same value of metric `m`.
    pub fn unchanged(&self, m: &(String, String)) -> bool {
        self.runs.windows(2).all(|w| Self::value(w[0], m) == Self::value(w[1], m))
    }
}

/// Stages whose job keys differ between two runs, and those that do not.
#[derive(Debug, Serialize)]
pub struct StagesCompared {
    pub differ: Vec<StageDiff>,
    pub same: Vec<String>,
}

/// Which stages of `runs` (two of them) have different job keys, and why; `order` is the
/// pipeline's stage order when its file still loads (records store stages sorted).
pub fn stages(cache: &Cache, runs: &[&RunRecord], order: &[&str]) -> Result<StagesCompared, OpsError> {
    let [a, b] = runs else {
        return Err(OpsError::Usage {
            message: format!("compare --stages takes two runs, not {}", runs.len()),
            hint: Some("`hangar compare --stages RUN_A RUN_B`".into()),
        });
    };
    let set = |r: &RunRecord| -> Result<JobSet, OpsError> {
        cache.job_set(&r.run_id).map_err(|e| OpsError::IndexRead(Box::new(e)))?.ok_or_else(|| OpsError::NoRun {
            message: format!(
                "run {} has no job keys recorded (it ran before hangar kept them per run, or `hangar gc` dropped them: it keeps those of named runs and of the latest {})",
                r.label(),
                hangar_engine::cache::gc::KEEP_RECENT_JOB_SETS
            ),
            hint: Some("run it again to record them".into()),
        })
    };
    let (sa, sb) = (set(a)?, set(b)?);
    let (differ, same) = diff(&sa, &sb, order, |k| cache.components(k).ok().flatten());
    Ok(StagesCompared { differ, same })
}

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
