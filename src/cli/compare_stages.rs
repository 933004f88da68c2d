//! `hangar compare --stages RUN_A RUN_B`: renders [`crate::ops::compare::stages`], which
//! stages' job keys differ between two runs, and why.

use super::context::Env;
use super::error::CliError;
use crate::ops::compare;
use hangar_engine::cache::runs::RunRecord;
use hangar_engine::cache::Cache;

pub fn print(env: &Env, cache: &Cache, runs: &[&RunRecord]) -> Result<i32, CliError> {
    // The pipeline's file order when its file still loads (records store stages sorted).
    let p = runs.last().and_then(|b| env.load(std::path::Path::new(&b.pipeline)).ok());
    let order: Vec<&str> = p.iter().flat_map(|p| p.stages.iter().map(|s| s.name.as_str())).collect();
    let compare::StagesCompared { differ, same } = compare::stages(cache, runs, &order)?;
    let (a, b) = (runs[0], runs[1]);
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
