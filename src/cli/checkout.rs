//! `hangar checkout RUN`: renders [`crate::ops::checkout`], which puts a recorded run's
//! outputs back into the workspace from the cache.

use super::context::Env;
use super::error::CliError;
use crate::ops::checkout;

pub fn checkout(env: &Env, wanted: &str) -> Result<i32, CliError> {
    let cache = env.open_cache()?;
    let done = checkout::checkout(env, &cache, wanted)?;
    if let Some(e) = &done.lock_not_written {
        hangar_util::errln!("warning: cannot write {}: {e}", hangar_engine::lockfile::FILE);
    }
    let run = &done.run;
    if env.json {
        outln!(
            "{}",
            serde_json::json!({ "run_id": run.run_id, "name": run.name, "jobs": done.jobs, "files": done.files, "removed": done.removed })
        );
    } else {
        outln!(
            "checked out run {}: {} file(s) of {} job(s){}",
            run.label(),
            done.files,
            done.jobs,
            if done.removed > 0 {
                format!("; removed {} file(s) of jobs it does not have", done.removed)
            } else {
                String::new()
            }
        );
        outln!("  `hangar run {}` puts the pipeline's current outputs back", run.pipeline);
    }
    Ok(0)
}
