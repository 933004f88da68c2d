//! The job graph: stages expanded into jobs, each job's path deps resolved to the jobs
//! producing them, and readiness. A job is ready when everything it reads is final: the
//! stages it depends on, the upstream job that produced its item, the jobs producing its
//! path deps. Jobs of a `foreach: <stage>` stage are created as their upstream jobs
//! finish ([`Plan::spawn_children`]).
//!
//! The plan knows no cache and runs nothing; the coordinator moves jobs through their
//! states and tells the plan when one is final ([`Plan::settle`]).

use super::node::new_node;
pub use super::node::{JobId, Node, StageId, Status};
use crate::jobs::{combos, input_items, referenced_files, Combo, Item, Vars};
use crate::pipeline::dag::StageGraph;
use crate::pipeline::error::PipelineError;
use crate::pipeline::{Action, Dep, Foreach, InputSet, Pipeline};
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};

/// Static stages with at least this many jobs are made on several threads.
const PARALLEL_EXPAND_FROM: usize = 4096;
const MAX_EXPAND_THREADS: usize = 8;
/// Jobs a thread makes in one round of [`Plan::create_all`].
const EXPAND_ROUND: usize = 8192;

#[derive(Default)]
pub struct StageState {
    pub jobs: Vec<JobId>,
    /// The job set is complete (static stages from the start; `foreach: <stage>` stages
    /// once their upstream stage is done).
    finalized: bool,
    unfinished: usize,
    pub done: bool,
    pub poisoned: bool,
    pub unknown: bool,
    waiters: Vec<JobId>,
    children: Vec<StageId>,
}

/// What creating the jobs for one upstream job's files gave.
pub enum Spawned {
    /// Created and wired.
    Wired,
    /// Created but cannot run: the coordinator fails it with this message and hint.
    Failed(JobId, String, Option<String>),
    /// Could not even be named (an out outside the workspace).
    Unnamed(PipelineError),
}

pub struct Plan<'a> {
    pub p: &'a Pipeline,
    ws: PathBuf,
    /// The cache directory relative to the workspace, when it lies inside it.
    cache_rel: Option<String>,
    pub nodes: Vec<Node>,
    pub stages: Vec<StageState>,
    pub graph: StageGraph,
    topo_pos: Vec<usize>,
    pub outs_map: BTreeMap<String, JobId>,
    /// Per stage: files its command names literally that no job produces.
    pub scripts: Vec<Vec<String>>,
    /// Jobs whose inputs are all final, in the order they became so.
    pub ready: VecDeque<JobId>,
    /// What the user should hear before anything runs (an input glob that matches nothing).
    pub warnings: Vec<String>,
    /// The static stages' items and the files commands name, listed and not yet made into
    /// jobs ([`Plan::list`]).
    listed: Option<Listed>,
    expanded: bool,
}

/// What a plan's static jobs are made of, listed before any is made.
pub struct Listed {
    /// Each static stage (topological order), its items and its parameter combinations.
    pub stages: Vec<(StageId, Vec<Item>, Vec<Combo>)>,
    /// Per stage (pipeline order): the workspace files its command names literally.
    pub named: Vec<Vec<String>>,
}

pub fn is_glob(p: &str) -> bool {
    p.contains(['*', '?', '['])
}

/// Whether output `o` is what path dep `dep` names (the file, a file under a directory
/// dep, or a file matching a glob dep).
pub fn dep_covers(dep: &str, o: &str) -> bool {
    if is_glob(dep) {
        return glob::Pattern::new(dep).is_ok_and(|g| g.matches(o));
    }
    crate::cache::publish::covers(dep.trim_end_matches('/'), o)
}

/// The template variables of job `n`.
pub fn vars<'v>(p: &'v Pipeline, n: &'v Node, outs: &'v [String], deps: &'v [String], deps_file: &'v str) -> Vars<'v> {
    Vars {
        pipeline: p,
        stage: &p.stages[n.stage.0],
        job_id: &n.id,
        item: &n.item,
        combo: &n.combo,
        outs,
        deps,
        deps_file,
    }
}

impl<'a> Plan<'a> {
    pub fn new(p: &'a Pipeline, ws: PathBuf, cache_rel: Option<String>) -> Result<Plan<'a>, PipelineError> {
        Ok(Plan {
            p,
            ws,
            cache_rel,
            nodes: Vec::new(),
            stages: (0..p.stages.len()).map(|_| StageState::default()).collect(),
            graph: StageGraph::new(p, &[])?,
            topo_pos: vec![0; p.stages.len()],
            outs_map: BTreeMap::new(),
            scripts: vec![],
            ready: VecDeque::new(),
            warnings: Vec::new(),
            listed: None,
            expanded: false,
        })
    }

    /// The cache directory relative to the workspace, when it lies inside it.
    pub fn cache_rel(&self) -> Option<&str> {
        self.cache_rel.as_deref()
    }

    /// Whether [`Plan::expand`] made the static jobs.
    pub fn is_expanded(&self) -> bool {
        self.expanded
    }

    pub fn stage_of(&self, j: JobId) -> StageId {
        self.nodes[j.0].stage
    }

    pub fn node(&self, j: JobId) -> &Node {
        &self.nodes[j.0]
    }

    pub fn node_mut(&mut self, j: JobId) -> &mut Node {
        &mut self.nodes[j.0]
    }

    fn stage_index(&self, name: &str) -> StageId {
        StageId(self.p.stage(name).expect("validated").index)
    }

    /// Creates a job and registers its outs.
    fn create(
        &mut self,
        stage: StageId,
        item: Item,
        combo: Combo,
        source: Option<JobId>,
    ) -> Result<JobId, PipelineError> {
        let node = new_node(self.p, self.cache_rel.as_deref(), stage, item, combo, source)?;
        self.register(node)
    }

    /// Adds `node` to the plan and its outs to the outs map.
    fn register(&mut self, node: Node) -> Result<JobId, PipelineError> {
        let s = &self.p.stages[node.stage.0];
        let me = JobId(self.nodes.len());
        for out in &node.outs {
            let k = out.trim_end_matches('/').to_string();
            // One search of the map, not two: 10^5 outs.
            match self.outs_map.entry(k) {
                std::collections::btree_map::Entry::Occupied(e) => {
                    return Err(self.p.error(
                        format!("stages.{}.outs", s.name),
                        format!(
                            "out `{}` is produced by both `{}` and `{}`",
                            e.key(),
                            self.nodes[e.get().0].id,
                            node.id
                        ),
                    ));
                }
                std::collections::btree_map::Entry::Vacant(e) => {
                    e.insert(me);
                }
            }
        }
        self.stages[node.stage.0].jobs.push(me);
        self.stages[node.stage.0].unfinished += 1;
        self.nodes.push(node);
        Ok(me)
    }

    /// The jobs of static stage `si`, one per item and combo, in that order: made on
    /// several threads when there are many (what a job is depends on its stage, item and
    /// combo alone), then registered one by one, so the first error is the one a single
    /// thread meets first. At 10^5 items making them was 0.2 s on one core of two.
    fn create_all(&mut self, si: StageId, items: Vec<Item>, cs: &[Combo]) -> Result<(), PipelineError> {
        let mut jobs: Vec<(Item, Combo)> = Vec::with_capacity(items.len() * cs.len());
        if let Some((last, rest)) = cs.split_last() {
            for item in items {
                jobs.extend(rest.iter().map(|c| (item.clone(), c.clone())));
                jobs.push((item, last.clone()));
            }
        }
        self.nodes.reserve(jobs.len());
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(MAX_EXPAND_THREADS);
        if jobs.len() < PARALLEL_EXPAND_FROM || threads < 2 {
            for (item, combo) in jobs {
                self.create(si, item, combo, None)?;
            }
            return Ok(());
        }
        let cache_dir = self.cache_rel.clone();
        let (p, cache_rel) = (self.p, cache_dir.as_deref());
        let make = move |part: Vec<(Item, Combo)>| -> Vec<Result<Node, PipelineError>> {
            let mut out = Vec::with_capacity(part.len());
            for (item, combo) in part {
                let n = new_node(p, cache_rel, si, item, combo, None);
                let failed = n.is_err();
                out.push(n);
                if failed {
                    break;
                }
            }
            out
        };
        // In rounds, so that the nodes made but not yet registered stay a few MB beside
        // the plan's own (all of them at once were a second copy of every node).
        let mut jobs = jobs.into_iter();
        loop {
            let mut parts: Vec<Vec<(Item, Combo)>> =
                (0..threads).map(|_| jobs.by_ref().take(EXPAND_ROUND).collect()).collect();
            parts.retain(|p| !p.is_empty());
            if parts.is_empty() {
                return Ok(());
            }
            let made: Vec<Vec<Result<Node, PipelineError>>> = std::thread::scope(|sc| {
                let mut parts = parts.into_iter();
                let first = parts.next().unwrap_or_default();
                let handles: Vec<_> = parts.map(|part| sc.spawn(move || make(part))).collect();
                let mut all = vec![make(first)];
                all.extend(handles.into_iter().map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))));
                all
            });
            for node in made.into_iter().flatten() {
                self.register(node?)?;
            }
        }
    }

    /// Renders a job's path deps and finds the jobs producing them; returns the stage
    /// edges (upstream, downstream) they add.
    fn resolve_deps(&mut self, j: JobId) -> Result<Vec<(usize, usize)>, PipelineError> {
        let s = &self.p.stages[self.nodes[j.0].stage.0];
        let mut resolved = Vec::new();
        let mut edges = Vec::new();
        for (i, d) in s.deps.iter().enumerate() {
            let Dep::Path(t) = d else { continue };
            let field = format!("stages.{}.deps[{i}]", s.name);
            let n = &self.nodes[j.0];
            let path = vars(self.p, n, &[], &[], "").render_read_path(t).map_err(|m| self.p.error(&field, m))?;
            let mut producers: Vec<JobId> = if is_glob(&path) {
                let pat = glob::Pattern::new(&path).map_err(|e| self.p.error(&field, format!("bad glob: {e}")))?;
                self.outs_map.iter().filter(|(o, _)| pat.matches(o)).map(|(_, &k)| k).collect()
            } else {
                let key = path.trim_end_matches('/');
                // The out itself, a directory out containing it, or outs inside a directory dep.
                let mut v: Vec<JobId> = Path::new(key)
                    .ancestors()
                    .filter_map(|a| self.outs_map.get(a.to_string_lossy().as_ref()).copied())
                    .collect();
                let prefix = format!("{key}/");
                v.extend(
                    self.outs_map.range(prefix.clone()..).take_while(|(o, _)| o.starts_with(&prefix)).map(|(_, &k)| k),
                );
                v
            };
            producers.sort_by(|a, b| self.nodes[a.0].id.cmp(&self.nodes[b.0].id));
            producers.dedup();
            if producers.contains(&j) {
                return Err(self.p.error(&field, format!("job `{}` depends on its own output `{path}`", n.id)));
            }
            for &k in &producers {
                let (up, down) = (self.nodes[k.0].stage, n.stage);
                if up == down {
                    return Err(self
                        .p
                        .error(&field, format!("`{}` depends on `{}` of the same stage", n.id, self.nodes[k.0].id)));
                }
                edges.push((up.0, down.0));
            }
            if producers.is_empty() {
                let exists = if is_glob(&path) {
                    glob::glob(&self.ws.join(&path).to_string_lossy()).map(|mut g| g.next().is_some()).unwrap_or(false)
                } else {
                    self.ws.join(&path).exists()
                };
                if !exists {
                    let e = self.p.error(&field, format!("dep `{path}` does not exist and no stage produces it"));
                    // A typo of a stage name reads as a path: name the stage it was meant to be.
                    let stage =
                        hangar_util::suggest::did_you_mean(&path, self.p.stages.iter().map(|s| s.name.as_str()));
                    let help = match stage {
                        Some(s) => format!("did you mean the stage `{s}`?"),
                        None => "create it, or name the stage that writes it in `deps`".into(),
                    };
                    return Err(PipelineError { help: Some(help), ..e });
                }
            }
            resolved.push((path, producers));
        }
        self.nodes[j.0].path_deps = resolved;
        Ok(edges)
    }

    /// Counts what job `j` waits for and registers it with each; readies it if nothing.
    fn wire(&mut self, j: JobId) {
        let stage = self.nodes[j.0].stage;
        let mut waiting = 0;
        for d in &self.p.stages[stage.0].deps {
            if let Dep::Stage(name) = d {
                let up = self.stage_index(name);
                if !self.stages[up.0].done {
                    self.stages[up.0].waiters.push(j);
                    waiting += 1;
                }
            }
        }
        let mut ups: Vec<JobId> = self.nodes[j.0].upstream_jobs().collect();
        ups.sort();
        ups.dedup();
        for k in ups {
            if !self.nodes[k.0].is_terminal() {
                self.nodes[k.0].dependents.push(j);
                waiting += 1;
            }
        }
        self.nodes[j.0].waiting = waiting;
        if waiting == 0 {
            self.ready.push_back(j);
        }
    }

    /// Lists what the static stages' jobs are made of (each one's items and parameter
    /// combinations, in topological order) and the files each stage's command names,
    /// without making any job: all a whole-run no-op needs to know that the plan is the
    /// one its run memo was written for ([`super::replay`]).
    pub fn list(&mut self) -> Result<(), PipelineError> {
        if self.listed.is_some() {
            return Ok(());
        }
        let order = self.graph.order.clone();
        for (pos, &si) in order.iter().enumerate() {
            self.topo_pos[si] = pos;
        }
        for (si, s) in self.p.stages.iter().enumerate() {
            if let Some(Foreach::Stage { stage, .. }) = &s.foreach {
                let up = self.stage_index(stage);
                self.stages[up.0].children.push(StageId(si));
            }
        }
        let mut stages = Vec::with_capacity(order.len());
        for &si in &order {
            let s = &self.p.stages[si];
            let items = match &s.foreach {
                None => vec![Item::Unit],
                Some(Foreach::Input(name)) => {
                    let items = input_items(self.p, name, &self.ws)?;
                    if let (true, InputSet::Glob(pats)) = (items.is_empty(), &self.p.inputs[name]) {
                        self.warnings.push(format!(
                            "input set `{name}` ({}) matches no file under {}: stage `{}` has no jobs",
                            pats.join(", "),
                            self.ws.display(),
                            s.name
                        ));
                    }
                    items
                }
                Some(Foreach::Stage { .. }) => continue,
            };
            stages.push((StageId(si), items, combos(s)));
        }
        let named = self
            .p
            .stages
            .iter()
            .map(|s| match &s.action {
                Action::Shell(t) => referenced_files(t, &self.ws),
                Action::Builtin { .. } => vec![],
            })
            .collect();
        self.listed = Some(Listed { stages, named });
        Ok(())
    }

    /// What [`Plan::list`] found, until the jobs are made of it.
    pub fn listed(&self) -> Option<&Listed> {
        self.listed.as_ref()
    }

    /// Expands every stage whose items are known now, wires them, checks the graph.
    pub fn expand(&mut self) -> Result<(), PipelineError> {
        self.list()?;
        let Listed { stages: static_stages, named } = self.listed.take().expect("listed above");
        // Every static stage's items first, so that the nodes are allocated once: at 10^5
        // jobs, a last one-job stage copied the 31 MB of nodes into a vector twice that.
        self.nodes.reserve_exact(static_stages.iter().map(|(_, items, cs)| items.len() * cs.len()).sum());
        for (si, items, cs) in static_stages {
            self.stages[si.0].finalized = true;
            self.create_all(si, items, &cs)?;
        }
        // Files a command names literally count as its inputs, unless a job produces them
        // (then they are deps, and whether they exist yet must not change the key).
        for named in named {
            let produced =
                |f: &String| Path::new(f).ancestors().any(|a| self.outs_map.contains_key(a.to_string_lossy().as_ref()));
            self.scripts.push(named.into_iter().filter(|f| !produced(f)).collect());
        }
        let mut edges = Vec::new();
        for j in 0..self.nodes.len() {
            edges.extend(self.resolve_deps(JobId(j))?);
        }
        edges.sort();
        edges.dedup();
        self.graph = StageGraph::new(self.p, &edges)?;
        for (pos, &si) in self.graph.order.clone().iter().enumerate() {
            self.topo_pos[si] = pos;
        }
        for j in 0..self.nodes.len() {
            self.wire(JobId(j));
        }
        for si in self.graph.order.clone() {
            self.maybe_stage_done(StageId(si));
        }
        self.expanded = true;
        Ok(())
    }

    /// Records that job `j` reached terminal `status` and lets everything waiting on it
    /// move on. Returns the `foreach: <stage>` stages that fan out over its outputs.
    pub fn settle(&mut self, j: JobId, status: Status) -> Vec<StageId> {
        let stage = self.nodes[j.0].stage;
        self.nodes[j.0].status = status;
        self.nodes[j.0].spec = None;
        self.nodes[j.0].keep_input_components();
        if status != Status::Done {
            self.stages[stage.0].poisoned = true;
        }
        if self.nodes[j.0].unknown {
            self.stages[stage.0].unknown = true;
        }
        for d in std::mem::take(&mut self.nodes[j.0].dependents) {
            self.release(d);
        }
        if status == Status::Done && !self.nodes[j.0].unknown {
            self.stages[stage.0].children.clone()
        } else {
            vec![]
        }
    }

    /// The second half of [`Plan::settle`], once the children are spawned: the stage has
    /// one unfinished job less.
    pub fn settled(&mut self, j: JobId) {
        let stage = self.nodes[j.0].stage;
        self.stages[stage.0].unfinished -= 1;
        self.maybe_stage_done(stage);
    }

    fn release(&mut self, d: JobId) {
        let n = &mut self.nodes[d.0];
        n.waiting -= 1;
        if n.waiting == 0 && n.status == Status::Waiting {
            self.ready.push_back(d);
        }
    }

    /// Creates the jobs of `foreach: <stage>` stage `child` for the files job `j` produced.
    pub fn spawn_children(&mut self, child: StageId, j: JobId) -> Vec<Spawned> {
        let Some(Foreach::Stage { glob: pat, .. }) = &self.p.stages[child.0].foreach else { return vec![] };
        let pat = pat.as_ref().and_then(|g| glob::Pattern::new(g).ok().map(|p| (p, g.contains('/'))));
        let files: Vec<String> = self.nodes[j.0]
            .outputs
            .iter()
            .map(|o| o.path.clone())
            .filter(|path| match &pat {
                None => true,
                Some((p, true)) => p.matches(path),
                Some((p, false)) => p.matches(path.rsplit('/').next().unwrap_or(path)),
            })
            .collect();
        let cs = combos(&self.p.stages[child.0]);
        let mut spawned = Vec::new();
        for f in files {
            for c in &cs {
                spawned.push(match self.create(child, Item::File(f.clone()), c.clone(), Some(j)) {
                    Ok(k) => match self.resolve_deps(k) {
                        Ok(edges) => match edges.iter().find(|(up, _)| self.topo_pos[*up] >= self.topo_pos[child.0]) {
                            Some(&(up, _)) => {
                                let msg = format!(
                                    "`{}` reads a file that stage `{}` writes later",
                                    self.nodes[k.0].id, self.p.stages[up].name
                                );
                                Spawned::Failed(k, msg, None)
                            }
                            None => {
                                self.wire(k);
                                Spawned::Wired
                            }
                        },
                        Err(e) => Spawned::Failed(k, e.to_string(), hangar_util::hint::Hint::hint(&e)),
                    },
                    Err(e) => {
                        self.stages[child.0].poisoned = true;
                        Spawned::Unnamed(e)
                    }
                });
            }
        }
        spawned
    }

    fn maybe_stage_done(&mut self, s: StageId) {
        let st = &self.stages[s.0];
        if st.done || !st.finalized || st.unfinished > 0 {
            return;
        }
        self.stages[s.0].done = true;
        for w in std::mem::take(&mut self.stages[s.0].waiters) {
            self.release(w);
        }
        for child in self.stages[s.0].children.clone() {
            self.stages[child.0].finalized = true;
            self.stages[child.0].poisoned |= self.stages[s.0].poisoned;
            self.stages[child.0].unknown |= self.stages[s.0].unknown;
            self.maybe_stage_done(child);
        }
    }

    /// The stages job `j` depends on by name.
    fn dep_stages(&self, j: JobId) -> impl Iterator<Item = (&'a str, StageId)> + '_ {
        let p: &'a Pipeline = self.p;
        p.stages[self.nodes[j.0].stage.0].deps.iter().filter_map(move |d| match d {
            Dep::Stage(name) => Some((name.as_str(), self.stage_index(name))),
            Dep::Path(_) => None,
        })
    }

    /// Why job `j` cannot run because something it reads did not complete.
    pub fn upstream_problem(&self, j: JobId) -> Option<String> {
        for (name, up) in self.dep_stages(j) {
            if self.stages[up.0].poisoned {
                return Some(format!("upstream stage `{name}` did not complete"));
            }
        }
        for k in self.nodes[j.0].upstream_jobs() {
            if matches!(self.nodes[k.0].status, Status::Failed | Status::Skipped) {
                return Some(format!("upstream `{}` did not complete", self.nodes[k.0].id));
            }
        }
        None
    }

    /// Dry run: the stage or job whose outputs job `j` reads but which would run first.
    pub fn upstream_unknown(&self, j: JobId) -> Option<String> {
        for (name, up) in self.dep_stages(j) {
            if self.stages[up.0].unknown {
                return Some(name.to_string());
            }
        }
        self.nodes[j.0].upstream_jobs().find(|k| self.nodes[k.0].unknown).map(|k| self.nodes[k.0].id.clone())
    }

    /// Whether every stage completed, each without a failure.
    pub fn all_done(&self) -> bool {
        self.stages.iter().all(|s| s.done && !s.poisoned)
    }

    /// Stages (dry run) whose jobs depend on outputs not produced yet.
    pub fn unknown_stages(&self) -> Vec<String> {
        self.p
            .stages
            .iter()
            .zip(&self.stages)
            .filter(|(_, st)| st.unknown && st.jobs.is_empty())
            .map(|(s, _)| s.name.clone())
            .collect()
    }
}

#[cfg(test)]
#[path = "plan_tests.rs"]
mod tests;
