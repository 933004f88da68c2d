//! A job of the plan: its identity (index, stage), its state, what it waits for and what
//! it made; [`new_node`] makes one from a stage, an item and a parameter combination, with
//! its outs rendered and checked against the cache directory.

use super::keys::KeyComponent;
use super::plan::{dep_covers, vars};
use crate::cache::OutputFile;
use crate::exec::JobSpec;
use crate::fingerprint::Hash;
use crate::jobs::{job_id, Combo, Item};
use crate::pipeline::error::PipelineError;
use crate::pipeline::{Pipeline, Resources};
use std::sync::Arc;

/// Job (`stage`, `item`, `combo`) with its id and rendered outs, not yet in any plan.
/// `cache_rel`: the cache directory relative to the workspace, when inside it (no out may
/// lie in it).
pub(super) fn new_node(
    p: &Pipeline,
    cache_rel: Option<&str>,
    stage: StageId,
    item: Item,
    combo: Combo,
    source: Option<JobId>,
) -> Result<Node, PipelineError> {
    let s = &p.stages[stage.0];
    let id = job_id(&s.name, &item, &combo);
    let mut node = Node {
        stage,
        id,
        item,
        combo,
        outs: vec![],
        path_deps: vec![],
        source,
        status: Status::Waiting,
        waiting: 0,
        dependents: vec![],
        outputs: Arc::new(vec![]),
        unknown: false,
        attempts: 0,
        key: None,
        components: vec![],
        spec: None,
        resources: s.resources,
        seen_before: false,
    };
    let mut outs = Vec::with_capacity(s.outs.len());
    for (i, t) in s.outs.iter().enumerate() {
        let field = || format!("stages.{}.outs[{i}]", s.name);
        let out = vars(p, &node, &[], &[], "")
            .render_path(t)
            .map_err(|m| p.error(field(), format!("{m} (in job `{}`)", node.id)))?;
        if let Some(c) = cache_rel {
            if dep_covers(c, &out) || dep_covers(&out, c) {
                return Err(p.error(field(), format!("out `{out}` lies inside the cache directory")));
            }
        }
        outs.push(out);
    }
    node.outs = outs;
    Ok(node)
}

/// A job: its index in the plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct JobId(pub usize);

/// A stage: its index in the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct StageId(pub usize);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    Waiting,
    Queued,
    Running,
    Done,
    Failed,
    Skipped,
}

pub struct Node {
    pub stage: StageId,
    pub id: String,
    pub item: Item,
    pub combo: Combo,
    /// Declared outs, rendered.
    pub outs: Vec<String>,
    /// Rendered path deps with the jobs producing them.
    pub path_deps: Vec<(String, Vec<JobId>)>,
    /// The upstream job whose output is this job's item (`foreach: <stage>`).
    pub source: Option<JobId>,
    pub status: Status,
    pub(super) waiting: usize,
    pub(super) dependents: Vec<JobId>,
    pub outputs: Arc<Vec<OutputFile>>,
    /// Dry run: this job's outputs are not known (it would run).
    pub unknown: bool,
    pub attempts: u32,
    pub key: Option<String>,
    pub components: Vec<(KeyComponent, Hash)>,
    /// Boxed: a spec is large and only queued or running jobs have one (10^5 nodes stay small).
    pub spec: Option<Arc<JobSpec>>,
    pub resources: Resources,
    pub seen_before: bool,
}

impl Node {
    /// The jobs this one reads from: its path deps' producers and its item's source.
    pub fn upstream_jobs(&self) -> impl Iterator<Item = JobId> + '_ {
        self.path_deps.iter().flat_map(|(_, v)| v.iter().copied()).chain(self.source)
    }

    /// Drops the key components a settled job no longer needs: its key and latest entry
    /// are made, its attempts are over, and only its input files' paths are read again
    /// (for its run-memo entry, `job_paths`). At 10^5 jobs the rest, cloned
    /// upstream ids and paths included, was ~40 MB held to the run's end.
    pub(super) fn keep_input_components(&mut self) {
        self.components.retain(|(c, _)| matches!(c, KeyComponent::Input { .. }));
        self.components.shrink_to_fit();
    }

    pub fn is_terminal(&self) -> bool {
        matches!(self.status, Status::Done | Status::Failed | Status::Skipped)
    }
}
