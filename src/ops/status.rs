//! `status`: a dry plan of the whole pipeline, per stage: jobs up to date, stale (run
//! before, inputs changed: why), missing (never run), on the remote, and stages whose jobs
//! are known only once upstream has run; beside it, the Slurm jobs a dead run left.

use super::{plan, OpsError, Workspace};
use hangar_engine::cache::submissions::Ledger;
use hangar_engine::cache::Cache;
use hangar_engine::exec::scheduler::{JobResult, RunOutcome};
use hangar_engine::exec::slurm::{self, InFlight};
use hangar_engine::pipeline::Pipeline;
use indexmap::IndexMap;
use serde::Serialize;

/// What `status` found, stage by stage in the pipeline's order.
#[derive(Debug, Serialize)]
pub struct Status {
    pub pipeline: String,
    pub stages: IndexMap<String, StageStatus>,
    /// Cluster jobs a run submitted and did not see end (its orchestrator died): the next
    /// `run --executor slurm` waits on them instead of submitting them again.
    pub cluster_jobs: Vec<InFlight>,
}

impl Status {
    /// Whether nothing would run, pull or wait for upstream.
    pub fn up_to_date(&self) -> bool {
        self.stages.values().all(|s| s.stale == 0 && s.missing == 0 && s.pullable == 0 && !s.pending_expansion)
    }
}

#[derive(Debug, Serialize, Default)]
pub struct StageStatus {
    pub total: usize,
    pub up_to_date: usize,
    pub stale: usize,
    pub missing: usize,
    /// Not in the local cache, but the remote cache has them (a run pulls them).
    #[serde(skip_serializing_if = "is_zero")]
    pub pullable: usize,
    /// Jobs not known until upstream jobs run (`foreach: <stage>`).
    pub pending_expansion: bool,
    /// The jobs not up to date, and those up to date only by a restore from the cache.
    pub jobs: Vec<JobStatus>,
}

#[derive(Debug, Serialize)]
pub struct JobStatus {
    pub job: String,
    /// `stale`, `missing`, `pullable`, `up_to_date` (restorable) or `error`.
    pub state: &'static str,
    pub reasons: Vec<String>,
}

/// Plans `p` dry against `cache` (every GPU job counts as placeable: status asks what is
/// stale, not what fits here) and reads the submission ledger (no records, no Slurm call).
pub fn status(ws: &Workspace, p: &Pipeline, cache: &Cache) -> Result<Status, OpsError> {
    let out = plan::schedule(ws, p, cache, None, plan::dry_options(u32::MAX), None)?;
    let stages = by_stage(p, &out);
    let cluster_jobs = slurm::in_flight(&Ledger::new(&cache.dir));
    Ok(Status { pipeline: p.id.clone(), stages, cluster_jobs })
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
