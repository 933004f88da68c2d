//! A cluster run's record: every job's cluster id, what Slurm accounted for it (`sacct`,
//! else `scontrol`), and per stage the core-hours and the memory peak, for `hangar run
//! --json`, `hangar log` and the report's stage table.

use hangar_engine::cache::runs::{ClusterJob, ClusterRecord, ClusterStage};
use hangar_engine::exec::scheduler::{JobResult, RunOutcome};
use hangar_engine::exec::slurm::{accounting, SlurmSummary};
use hangar_engine::pipeline::Pipeline;
use std::collections::HashSet;

pub fn record(p: &Pipeline, out: &RunOutcome, s: &SlurmSummary) -> ClusterRecord {
    let ran: Vec<_> = out
        .jobs
        .iter()
        .filter(|j| matches!(j.result, JobResult::Ran | JobResult::Failed))
        .filter_map(|j| j.executor_id.as_ref().map(|id| (j, id.clone())))
        .collect();
    let ids: Vec<String> = ran.iter().map(|(_, id)| id.clone()).collect();
    let (source, figures) = accounting::collect(&ids);
    let reattached: HashSet<&String> = s.reattached.iter().collect();
    let mut stages: indexmap::IndexMap<String, ClusterStage> = indexmap::IndexMap::new();
    for st in &p.stages {
        if ran.iter().any(|(j, _)| j.stage == st.name) {
            stages.insert(st.name.clone(), ClusterStage::default());
        }
    }
    let mut jobs = Vec::with_capacity(ran.len());
    for (j, id) in &ran {
        let a = figures.get(id);
        if let Some(c) = stages.get_mut(&j.stage) {
            c.jobs += 1;
            c.cpu_hours += a.map_or(0.0, |a| a.cpu_s) / 3600.0;
            if let Some(rss) = a.and_then(|a| a.max_rss_bytes) {
                c.max_rss_bytes = Some(c.max_rss_bytes.map_or(rss, |m| m.max(rss)));
            }
        }
        jobs.push(ClusterJob {
            job: j.job.clone(),
            stage: j.stage.clone(),
            executor_id: id.clone(),
            state: a.map(|a| a.state.clone()),
            exit_code: a.map(|a| a.exit_code.clone()),
            elapsed_s: a.map(|a| a.elapsed_s),
            cpu_s: a.map(|a| a.cpu_s),
            max_rss_bytes: a.and_then(|a| a.max_rss_bytes),
            reattached: reattached.contains(id),
        });
    }
    ClusterRecord {
        executor: "slurm".into(),
        accounting: source.describe(),
        submissions: s.sbatch_calls,
        reattached: s.reattached.len(),
        stages,
        jobs,
    }
}
