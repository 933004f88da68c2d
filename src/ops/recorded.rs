//! Naming recorded runs (`compare`, `checkout`, `report --compare`):
//! by run id, unique id prefix, or `--name` (the latest run of that name).

use super::OpsError;
use hangar_engine::cache::runs::RunRecord;
use hangar_engine::cache::Cache;

/// Every recorded run that is not a dry run, oldest first.
pub fn runs(cache: &Cache) -> Vec<RunRecord> {
    let mut runs: Vec<RunRecord> = cache.read_runs().into_iter().filter(|r| !r.dry_run).collect();
    // Oldest first.
    runs.sort_by(|a, b| hangar_engine::cache::runs::by_time(&a.run_id, &b.run_id));
    runs
}

/// The runs `wanted` names, in that order; none named: the `default` latest ones.
pub fn choose<'a>(runs: &'a [RunRecord], wanted: &[String], default: usize) -> Result<Vec<&'a RunRecord>, OpsError> {
    if wanted.is_empty() {
        return Ok(runs.iter().skip(runs.len().saturating_sub(default)).collect());
    }
    wanted.iter().map(|w| find(runs, w)).collect()
}

/// The run `w` names: its id, a unique prefix of one, or its `--name` (the latest of that name).
pub fn find<'a>(runs: &'a [RunRecord], w: &str) -> Result<&'a RunRecord, OpsError> {
    if let Some(r) = runs.iter().find(|r| r.run_id == w) {
        return Ok(r);
    }
    if let Some(r) = runs.iter().rev().find(|r| r.name.as_deref() == Some(w)) {
        return Ok(r);
    }
    let by_prefix: Vec<&RunRecord> = runs.iter().filter(|r| r.run_id.starts_with(w)).collect();
    match by_prefix.as_slice() {
        [r] => Ok(r),
        [] => {
            let names = runs.iter().filter_map(|r| r.name.as_deref()).chain(runs.iter().map(|r| r.run_id.as_str()));
            let hint = hangar_util::suggest::did_you_mean(w, names).map(|s| format!(" (did you mean `{s}`?)"));
            Err(OpsError::NoRun {
                message: format!("no recorded run is `{w}`{}", hint.unwrap_or_default()),
                hint: Some("`hangar log` lists the runs with their ids and names".into()),
            })
        }
        many => Err(OpsError::NoRun {
            message: format!("`{w}` starts {} run ids; give more of one", many.len()),
            hint: None,
        }),
    }
}
