//! `hangar status`: renders [`crate::ops::status`]: a line per stage (up to date, stale,
//! missing, on the remote), the jobs that are not up to date with why, and the Slurm jobs
//! the next run re-attaches to.

use super::context::Env;
use super::error::CliError;
use crate::ops::status::{self, Status};
use std::path::Path;

pub fn status(env: &Env, path: &Path) -> Result<i32, CliError> {
    let p = env.load(path)?;
    env.preflight(&p)?;
    let cache = env.open_cache_to_read()?;
    let s = status::status(env, &p, &cache)?;
    if env.json {
        outln!(
            "{}",
            serde_json::json!({ "pipeline": s.pipeline, "up_to_date": s.up_to_date(), "stages": s.stages, "cluster_jobs": s.cluster_jobs })
        );
    } else {
        print_human(&s);
    }
    Ok(0)
}

fn print_human(s: &Status) {
    for (name, s) in &s.stages {
        let pullable = if s.pullable > 0 { format!(", {} on the remote", s.pullable) } else { String::new() };
        outln!(
            "{name}: {} job(s): {} up to date, {} stale, {} missing{pullable}{}",
            s.total,
            s.up_to_date,
            s.stale,
            s.missing,
            if s.pending_expansion { " (more jobs once upstream runs)" } else { "" }
        );
        for j in &s.jobs {
            outln!("  {} {}: {}", j.state.replace('_', " "), j.job, j.reasons.join("; "));
        }
    }
    if !s.cluster_jobs.is_empty() {
        outln!("in flight on Slurm ({} job(s), re-attached by the next run):", s.cluster_jobs.len());
        for j in &s.cluster_jobs {
            outln!("  {} {} {}", j.executor_id, j.state, j.job);
        }
    }
}
