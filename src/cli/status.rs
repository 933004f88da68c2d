//! `hangar status`: a dry plan of the whole pipeline, per stage: jobs up to date, stale
//! (run before, inputs changed: why), missing (never run), and stages whose jobs are known
//! only once upstream has run.

use super::context::Env;
use super::error::CliError;
use crate::ops::plan;
use hangar_engine::cache::submissions::Ledger;
use hangar_engine::exec::scheduler::{JobResult, RunOutcome};
use hangar_engine::exec::slurm;
use hangar_engine::pipeline::Pipeline;
use indexmap::IndexMap;
use serde::Serialize;
use std::path::Path;

#[derive(Serialize, Default)]
struct StageStatus {
    total: usize,
    up_to_date: usize,
    stale: usize,
    missing: usize,
    /// Not in the local cache, but the remote cache has them (`hangar run` pulls them).
    #[serde(skip_serializing_if = "is_zero")]
    pullable: usize,
    /// Jobs not known until upstream jobs run (`foreach: <stage>`).
    pending_expansion: bool,
    jobs: Vec<JobStatus>,
}

#[derive(Serialize)]
struct JobStatus {
    job: String,
    state: &'static str,
    reasons: Vec<String>,
}

pub fn status(env: &Env, path: &Path) -> Result<i32, CliError> {
    let p = env.load(path)?;
    env.preflight(&p)?;
    let cache = env.open_cache_to_read()?;
    // Every GPU job counts as placeable: status asks what is stale, not what fits here.
    let out = plan::schedule(env, &p, &cache, None, plan::dry_options(u32::MAX), None)?;
    let stages = by_stage(&p, &out);
    // Cluster jobs a run submitted and did not see end (its orchestrator died): the next
    // `hangar run --executor slurm` waits on them instead of submitting them again.
    // No records, no Slurm call.
    let in_flight = slurm::in_flight(&Ledger::new(&cache.dir));
    if env.json {
        let all_fresh =
            stages.values().all(|s| s.stale == 0 && s.missing == 0 && s.pullable == 0 && !s.pending_expansion);
        outln!(
            "{}",
            serde_json::json!({ "pipeline": p.id, "up_to_date": all_fresh, "stages": stages, "cluster_jobs": in_flight })
        );
    } else {
        print_human(&stages);
        if !in_flight.is_empty() {
            outln!("in flight on Slurm ({} job(s), re-attached by the next run):", in_flight.len());
            for j in &in_flight {
                outln!("  {} {} {}", j.executor_id, j.state, j.job);
            }
        }
    }
    Ok(0)
}

fn by_stage(p: &Pipeline, out: &RunOutcome) -> IndexMap<String, StageStatus> {
    let mut stages: IndexMap<String, StageStatus> =
        p.stages.iter().map(|s| (s.name.clone(), StageStatus::default())).collect();
    for s in &out.unknown_stages {
        if let Some(st) = stages.get_mut(s) {
            st.pending_expansion = true;
        }
    }
    for j in &out.jobs {
        let Some(st) = stages.get_mut(&j.stage) else { continue };
        st.total += 1;
        let state = match j.result {
            JobResult::Cached | JobResult::Restorable => "up_to_date",
            JobResult::Pullable => "pullable",
            JobResult::WouldRun | JobResult::Blocked if j.seen_before => "stale",
            JobResult::WouldRun | JobResult::Blocked => "missing",
            _ => "error",
        };
        match state {
            "up_to_date" => st.up_to_date += 1,
            "stale" => st.stale += 1,
            "missing" => st.missing += 1,
            "pullable" => st.pullable += 1,
            _ => {}
        }
        if state != "up_to_date" || j.result == JobResult::Restorable {
            st.jobs.push(JobStatus { job: j.job.clone(), state, reasons: j.reasons.clone() });
        }
    }
    stages
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

fn print_human(stages: &IndexMap<String, StageStatus>) {
    for (name, s) in stages {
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
}
