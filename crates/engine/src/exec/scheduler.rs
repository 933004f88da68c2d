//! The scheduler: expands stages into jobs, decides for each whether it is fresh (cached,
//! restorable) or must run, and drives an executor with at most `--jobs` cpu slots.
//!
//! One coordinator owns all state; executors and publishing run in tokio tasks that
//! report back over a channel. A job becomes ready when everything it reads is final: the
//! stages it depends on, the upstream job that produced its item, the jobs producing its
//! path deps. Its key is computed only then, from the *content hashes* of those outputs,
//! so a re-run that reproduces identical bytes does not ripple downstream (early cutoff).
//! Jobs of a stage with `foreach: <stage>` are created as the upstream jobs finish.

use super::envs::{self, EnvManager};
use super::progress::{Progress, ProgressMode};
use super::publish::{prepare_staging, Publisher};
use super::resources::Pool;
use super::{Attempt, Executor, JobAction, JobSpec, Outcome, PythonEnvRef};
use crate::cache::objects::CorruptObject;
use crate::cache::{Cache, JobRecord, LatestEntry, OutputFile, RunInfo};
use crate::exec::builtin::Registry;
use crate::fingerprint::{hash_bytes, walk_files, Fingerprinter, Hash};
use crate::jobs::{combos, input_items, job_id, normalize, referenced_files, Combo, Item, Vars};
use crate::pipeline::dag::StageGraph;
use crate::pipeline::error::PipelineError;
use crate::pipeline::template::{lookup_path, Mode};
use crate::pipeline::{Action, Dep, Foreach, Pipeline, Resources};
use serde::Serialize;
use std::collections::{BTreeMap, HashSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Bumped when the way job keys are computed changes: every key changes with it.
const KEY_VERSION: &str = "hangar-job-v1";
const COMMIT_EVERY: Duration = Duration::from_millis(250);
const COMMIT_BATCH: usize = 512;
const STDERR_TAIL_LINES: usize = 12;

#[derive(Debug, Clone)]
pub struct Options {
    /// cpu slots.
    pub jobs: u32,
    pub gpus: u32,
    pub keep_going: bool,
    /// Stages whose jobs run even when cached.
    pub force: Vec<String>,
    /// Plan only: nothing runs, nothing is restored, nothing is written.
    pub dry_run: bool,
    pub progress: ProgressMode,
    /// The pipeline given is a part of the file's (`--only`): jobs of the stages left out
    /// keep their latest keys, so `gc` and `status` still know them.
    pub partial: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JobResult {
    Ran,
    Cached,
    Restored,
    Failed,
    Skipped,
    /// Dry run: the job's key is not cached.
    WouldRun,
    /// Dry run: cached, but outputs would be restored from the cache.
    Restorable,
    /// Dry run: an upstream job would run first, so this key is not known yet.
    Blocked,
}

#[derive(Debug, Clone, Serialize)]
pub struct JobReport {
    pub job: String,
    pub stage: String,
    pub result: JobResult,
    /// Why the job runs (dry run) or why it failed or was skipped.
    pub reasons: Vec<String>,
    /// Whether the pipeline ever recorded a key for this job.
    pub seen_before: bool,
    pub key: Option<String>,
    pub wall_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub log_err: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub executor_id: Option<String>,
    /// The job's output manifest (for the lockfile), when it has one.
    #[serde(skip)]
    pub outputs: Arc<Vec<OutputFile>>,
}

/// What a run did.
#[derive(Debug, Serialize)]
pub struct RunOutcome {
    pub run_id: String,
    pub pipeline: String,
    pub dry_run: bool,
    pub cancelled: bool,
    pub jobs: Vec<JobReport>,
    /// Stages (dry run) whose jobs depend on outputs not produced yet.
    pub unknown_stages: Vec<String>,
    pub wall_s: f64,
    /// The index could not be read or written: the run stopped, nothing after it was
    /// recorded (the journal keeps what finished).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub index_error: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Status {
    Waiting,
    Queued,
    Running,
    Done,
    Failed,
    Skipped,
}

struct Node {
    stage: usize,
    id: String,
    item: Item,
    combo: Combo,
    /// Declared outs, rendered.
    outs: Vec<String>,
    /// Rendered path deps with the jobs producing them.
    path_deps: Vec<(String, Vec<usize>)>,
    source: Option<usize>,
    status: Status,
    waiting: usize,
    dependents: Vec<usize>,
    outputs: Arc<Vec<OutputFile>>,
    /// Dry run: this job's outputs are not known (it would run).
    unknown: bool,
    attempts: u32,
    key: Option<String>,
    components: Vec<(String, String)>,
    spec: Option<JobSpec>,
    resources: Resources,
    seen_before: bool,
}

#[derive(Default)]
struct StageState {
    jobs: Vec<usize>,
    /// The job set is complete (static stages from the start; `foreach: <stage>` stages
    /// once their upstream stage is done).
    finalized: bool,
    unfinished: usize,
    done: bool,
    poisoned: bool,
    unknown: bool,
    waiters: Vec<usize>,
    children: Vec<usize>,
}

struct Finished {
    job: usize,
    attempt: Attempt,
    /// The record of a published job (already in the journal).
    published: Option<Result<JobRecord, String>>,
    started_ms: u64,
    ended_ms: u64,
}

pub struct Scheduler<'a> {
    p: &'a Pipeline,
    cache: &'a Cache,
    ws: PathBuf,
    opts: Options,
    registry: Arc<Registry>,
    executor: Arc<dyn Executor>,
    run_id: String,
    nodes: Vec<Node>,
    stages: Vec<StageState>,
    graph: StageGraph,
    topo_pos: Vec<usize>,
    outs_map: BTreeMap<String, usize>,
    scripts: Vec<Vec<String>>,
    force: Vec<bool>,
    ready: VecDeque<usize>,
    queue: VecDeque<usize>,
    pool: Pool,
    running: usize,
    stopping: bool,
    cancelled: bool,
    reports: Vec<Option<JobReport>>,
    pending_records: Vec<(String, JobRecord)>,
    pending_latest: Vec<(Vec<u8>, LatestEntry)>,
    last_commit: Instant,
    progress: Progress,
    tx: tokio::sync::mpsc::UnboundedSender<Finished>,
    rx: tokio::sync::mpsc::UnboundedReceiver<Finished>,
    seq: u64,
    started: Instant,
    envs: Arc<EnvManager>,
    publisher: Publisher,
    /// `latest` keys of this pipeline in this workspace: `<workspace>\0<pipeline>`, so
    /// workspaces sharing one cache never share or drop each other's entries.
    scope: String,
    /// The first failure to read or write the index; the run stops at it.
    index_error: Option<String>,
    /// The interpreter version, asked once, when a stage first needs an environment.
    python_version: std::cell::OnceCell<Result<String, String>>,
}

pub fn now_ms() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_millis() as u64).unwrap_or(0)
}

/// A sortable, readable run id: `20261214T225415Z-<pid>`.
pub fn new_run_id() -> String {
    let secs = now_ms() / 1000;
    let (days, rem) = ((secs / 86400) as i64, secs % 86400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719468;
    let era = z.div_euclid(146097);
    let doe = z - era * 146097;
    let yoe = (doe - doe / 1460 + doe / 36524 - doe / 146096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z-{}", rem / 3600, rem / 60 % 60, rem % 60, std::process::id())
}

fn is_glob(p: &str) -> bool {
    p.contains(['*', '?', '['])
}

/// Whether output `o` is what path dep `dep` names (the file, a file under a directory
/// dep, or a file matching a glob dep).
fn dep_covers(dep: &str, o: &str) -> bool {
    if is_glob(dep) {
        return glob::Pattern::new(dep).is_ok_and(|g| g.matches(o));
    }
    super::publish::covers(dep.trim_end_matches('/'), o)
}

impl<'a> Scheduler<'a> {
    pub fn new(
        p: &'a Pipeline,
        cache: &'a Cache,
        workspace: &Path,
        opts: Options,
        registry: Arc<Registry>,
        executor: Arc<dyn Executor>,
    ) -> Result<Scheduler<'a>, PipelineError> {
        let graph = StageGraph::new(p, &[])?;
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        let names: Vec<String> = p.stages.iter().map(|s| s.name.clone()).collect();
        for f in &opts.force {
            if p.stage(f).is_none() {
                let help = crate::pipeline::error::did_you_mean(f, names.iter().map(String::as_str));
                return Err(PipelineError {
                    file: p.file.clone(),
                    pos: None,
                    field: String::new(),
                    message: format!("--force names no stage `{f}`"),
                    help: help.map(|h| format!("did you mean `{h}`?")),
                });
            }
        }
        let force = p.stages.iter().map(|s| opts.force.contains(&s.name)).collect();
        let pool =
            Pool::new(Resources { cpus: opts.jobs.max(1), mem_mb: super::resources::host_mem_mb(), gpus: opts.gpus });
        let progress = Progress::new(opts.progress, &names);
        let opts_quiet = opts.progress == ProgressMode::Quiet;
        let ws = std::fs::canonicalize(workspace).unwrap_or_else(|_| workspace.to_path_buf());
        let publisher = Publisher {
            objects: cache.objects.clone(),
            fingerprints: cache.fingerprints.clone(),
            journal: cache.journal.clone(),
            placements: cache.placements.clone(),
            ws: ws.clone(),
        };
        let scope = format!("{}\0{}", ws.to_string_lossy(), p.id);
        Ok(Scheduler {
            p,
            cache,
            ws,
            publisher,
            scope,
            index_error: None,
            opts,
            registry,
            executor,
            run_id: new_run_id(),
            nodes: Vec::new(),
            stages: (0..p.stages.len()).map(|_| StageState::default()).collect(),
            topo_pos: vec![0; p.stages.len()],
            graph,
            outs_map: BTreeMap::new(),
            scripts: vec![],
            force,
            ready: VecDeque::new(),
            queue: VecDeque::new(),
            pool,
            running: 0,
            stopping: false,
            cancelled: false,
            reports: Vec::new(),
            pending_records: Vec::new(),
            pending_latest: Vec::new(),
            last_commit: Instant::now(),
            progress,
            tx,
            rx,
            seq: 0,
            started: Instant::now(),
            envs: Arc::new(EnvManager::new(EnvManager::default_root(&cache.dir), opts_quiet)),
            python_version: std::cell::OnceCell::new(),
        })
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    fn vars<'v>(&'v self, n: &'v Node, outs: &'v [String], deps: &'v [String], deps_file: &'v str) -> Vars<'v> {
        Vars {
            pipeline: self.p,
            stage: &self.p.stages[n.stage],
            job_id: &n.id,
            item: &n.item,
            combo: &n.combo,
            outs,
            deps,
            deps_file,
        }
    }

    /// Creates a job and registers its outs; returns its index.
    fn create(
        &mut self,
        stage: usize,
        item: Item,
        combo: Combo,
        source: Option<usize>,
    ) -> Result<usize, PipelineError> {
        let s = &self.p.stages[stage];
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
        let cache_rel = self.cache_rel();
        let mut outs = Vec::new();
        for (i, t) in s.outs.iter().enumerate() {
            let field = format!("stages.{}.outs[{i}]", s.name);
            let out = self
                .vars(&node, &[], &[], "")
                .render_path(t)
                .map_err(|m| self.p.error(&field, format!("{m} (in job `{}`)", node.id)))?;
            if let Some(c) = &cache_rel {
                if dep_covers(c, &out) || dep_covers(&out, c) {
                    return Err(self.p.error(&field, format!("out `{out}` lies inside the cache directory")));
                }
            }
            outs.push(out);
        }
        let me = self.nodes.len();
        for out in &outs {
            let k = out.trim_end_matches('/').to_string();
            if let Some(&other) = self.outs_map.get(&k) {
                return Err(self.p.error(
                    format!("stages.{}.outs", s.name),
                    format!("out `{k}` is produced by both `{}` and `{}`", self.nodes[other].id, node.id),
                ));
            }
            self.outs_map.insert(k, me);
        }
        node.outs = outs;
        self.stages[stage].jobs.push(me);
        self.stages[stage].unfinished += 1;
        self.nodes.push(node);
        self.reports.push(None);
        self.progress.add_jobs(stage, 1);
        Ok(me)
    }

    fn cache_rel(&self) -> Option<String> {
        let c = std::fs::canonicalize(&self.cache.dir).ok()?;
        c.strip_prefix(&self.ws).ok().map(|r| r.to_string_lossy().into_owned())
    }

    /// Renders a job's path deps and finds the jobs producing them.
    fn resolve_deps(&mut self, j: usize) -> Result<Vec<(usize, usize)>, PipelineError> {
        let s = &self.p.stages[self.nodes[j].stage];
        let mut resolved = Vec::new();
        let mut edges = Vec::new();
        for (i, d) in s.deps.iter().enumerate() {
            let Dep::Path(t) = d else { continue };
            let field = format!("stages.{}.deps[{i}]", s.name);
            let n = &self.nodes[j];
            let path = self.vars(n, &[], &[], "").render_read_path(t).map_err(|m| self.p.error(&field, m))?;
            let mut producers: Vec<usize> = if is_glob(&path) {
                let pat = glob::Pattern::new(&path).map_err(|e| self.p.error(&field, format!("bad glob: {e}")))?;
                self.outs_map.iter().filter(|(o, _)| pat.matches(o)).map(|(_, &k)| k).collect()
            } else {
                let key = path.trim_end_matches('/');
                // The out itself, a directory out containing it, or outs inside a directory dep.
                let mut v: Vec<usize> = Path::new(key)
                    .ancestors()
                    .filter_map(|a| self.outs_map.get(a.to_string_lossy().as_ref()).copied())
                    .collect();
                let prefix = format!("{key}/");
                v.extend(
                    self.outs_map.range(prefix.clone()..).take_while(|(o, _)| o.starts_with(&prefix)).map(|(_, &k)| k),
                );
                v
            };
            producers.sort_by(|a, b| self.nodes[*a].id.cmp(&self.nodes[*b].id));
            producers.dedup();
            if producers.contains(&j) {
                return Err(self.p.error(&field, format!("job `{}` depends on its own output `{path}`", n.id)));
            }
            for &k in &producers {
                let (up, down) = (self.nodes[k].stage, n.stage);
                if up == down {
                    return Err(self
                        .p
                        .error(&field, format!("`{}` depends on `{}` of the same stage", n.id, self.nodes[k].id)));
                }
                edges.push((up, down));
            }
            if producers.is_empty() {
                let exists = if is_glob(&path) {
                    glob::glob(&self.ws.join(&path).to_string_lossy()).map(|mut g| g.next().is_some()).unwrap_or(false)
                } else {
                    self.ws.join(&path).exists()
                };
                if !exists {
                    return Err(self
                        .p
                        .error(&field, format!("dep `{path}` does not exist and no stage produces it"))
                        .with_help("create it, or name the stage that writes it in `deps`"));
                }
            }
            resolved.push((path, producers));
        }
        self.nodes[j].path_deps = resolved;
        Ok(edges)
    }

    /// Counts what job `j` waits for and registers it with each; queues it if nothing.
    fn wire(&mut self, j: usize) {
        let stage = self.nodes[j].stage;
        let mut waiting = 0;
        for d in &self.p.stages[stage].deps {
            if let Dep::Stage(name) = d {
                let up = self.p.stage(name).expect("validated").index;
                if !self.stages[up].done {
                    self.stages[up].waiters.push(j);
                    waiting += 1;
                }
            }
        }
        let mut ups: Vec<usize> = self.nodes[j].path_deps.iter().flat_map(|(_, v)| v.iter().copied()).collect();
        ups.extend(self.nodes[j].source);
        ups.sort();
        ups.dedup();
        for k in ups {
            if !self.is_terminal(k) {
                self.nodes[k].dependents.push(j);
                waiting += 1;
            }
        }
        self.nodes[j].waiting = waiting;
        if waiting == 0 {
            self.ready.push_back(j);
        }
    }

    fn is_terminal(&self, k: usize) -> bool {
        matches!(self.nodes[k].status, Status::Done | Status::Failed | Status::Skipped)
    }

    /// Expands every stage whose items are known now, wires them, checks the graph.
    fn plan(&mut self) -> Result<(), PipelineError> {
        let order = self.graph.order.clone();
        for (pos, &si) in order.iter().enumerate() {
            self.topo_pos[si] = pos;
        }
        for (si, s) in self.p.stages.iter().enumerate() {
            if let Some(Foreach::Stage { stage, .. }) = &s.foreach {
                let up = self.p.stage(stage).expect("validated").index;
                self.stages[up].children.push(si);
            }
        }
        for &si in &order {
            let s = &self.p.stages[si];
            let items = match &s.foreach {
                None => vec![Item::Unit],
                Some(Foreach::Input(name)) => input_items(self.p, name, &self.ws)?,
                Some(Foreach::Stage { .. }) => continue,
            };
            self.stages[si].finalized = true;
            let cs = combos(s);
            for item in items {
                for c in &cs {
                    self.create(si, item.clone(), c.clone(), None)?;
                }
            }
        }
        // Files a command names literally count as its inputs, unless a job produces them
        // (then they are deps, and whether they exist yet must not change the key).
        for s in &self.p.stages {
            let named = match &s.action {
                Action::Shell(t) => referenced_files(t, &self.ws),
                Action::Builtin { .. } => vec![],
            };
            let produced =
                |f: &String| Path::new(f).ancestors().any(|a| self.outs_map.contains_key(a.to_string_lossy().as_ref()));
            self.scripts.push(named.into_iter().filter(|f| !produced(f)).collect());
        }
        let mut edges = Vec::new();
        for j in 0..self.nodes.len() {
            edges.extend(self.resolve_deps(j)?);
        }
        edges.sort();
        edges.dedup();
        self.graph = StageGraph::new(self.p, &edges)?;
        for (pos, &si) in self.graph.order.clone().iter().enumerate() {
            self.topo_pos[si] = pos;
        }
        for j in 0..self.nodes.len() {
            self.wire(j);
        }
        for si in self.graph.order.clone() {
            self.maybe_stage_done(si);
        }
        Ok(())
    }

    /// Expands the jobs known before running and returns the stage graph with the edges
    /// that path deps on produced files add.
    pub fn planned_graph(mut self) -> Result<StageGraph, PipelineError> {
        self.plan()?;
        Ok(self.graph)
    }

    /// Plans and runs the pipeline to the end (or to the first failure without
    /// `--keep-going`, or to Ctrl-C).
    pub async fn run(mut self) -> Result<RunOutcome, PipelineError> {
        self.plan()?;
        if !self.opts.dry_run {
            if let Err(e) = self.migrate_legacy_latest() {
                self.index_failed(format!("cannot write the cache index: {e}"));
            }
        }
        let mut tick = tokio::time::interval(COMMIT_EVERY);
        #[cfg(unix)]
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
        let ctrl_c = tokio::signal::ctrl_c();
        tokio::pin!(ctrl_c);
        loop {
            while let Some(j) = self.ready.pop_front() {
                self.check(j);
            }
            self.launch();
            self.maybe_commit(false);
            if self.running == 0 && self.ready.is_empty() {
                break;
            }
            let sigterm = super::signalled(&mut term);
            tokio::select! {
                Some(f) = self.rx.recv() => self.finished(f),
                _ = tick.tick() => {}
                _ = &mut ctrl_c, if !self.cancelled => self.cancel("interrupted (Ctrl-C)"),
                _ = sigterm, if !self.cancelled => self.cancel("terminated (SIGTERM)"),
            }
        }
        Ok(self.finish())
    }

    fn cancel(&mut self, why: &str) {
        self.progress.message(&format!("hangar: {why}; stopping the jobs in flight"));
        self.cancelled = true;
        self.stopping = true;
        self.executor.cancel_all();
    }

    /// Decides what job `j` needs now that everything it reads is final.
    fn check(&mut self, j: usize) {
        if self.stopping {
            return self.skip(j, "the run stopped before this job started".into());
        }
        if let Some(reason) = self.upstream_problem(j) {
            return self.skip(j, reason);
        }
        if let Some(by) = self.upstream_unknown(j) {
            self.nodes[j].unknown = true;
            self.nodes[j].seen_before = self.latest_entry(j).is_some();
            return self.finish_job(
                j,
                Status::Done,
                JobResult::Blocked,
                vec![format!("upstream `{by}` would run first")],
                None,
                0.0,
            );
        }
        let (key, comps, deps) = match self.job_key(j) {
            Ok(k) => k,
            Err(msg) => return self.fail(j, msg, None),
        };
        let hex: Vec<(String, String)> = comps.iter().map(|(n, h)| (n.clone(), h.to_hex().to_string())).collect();
        let latest_key = self.latest_key(j);
        self.nodes[j].seen_before = latest_key.is_some();
        self.nodes[j].key = Some(key.clone());
        self.nodes[j].components = hex;
        let stage = self.nodes[j].stage;
        if !self.force[stage] {
            let cached = match self.cache.job(&key) {
                Ok(c) => c,
                Err(e) => {
                    self.index_failed(format!("cannot read the cache index: {e}"));
                    return self.skip(j, "the cache index cannot be read".into());
                }
            };
            if let Some(rec) = cached {
                match self.outputs_state(&rec) {
                    OutputsState::Present => {
                        self.nodes[j].outputs = Arc::new(rec.outputs);
                        self.note_latest(j, latest_key.as_deref());
                        return self.finish_job(j, Status::Done, JobResult::Cached, vec![], None, 0.0);
                    }
                    OutputsState::Restorable(missing) if self.opts.dry_run => {
                        self.nodes[j].outputs = Arc::new(rec.outputs);
                        let reasons = missing
                            .into_iter()
                            .map(|m| format!("output `{m}` missing or changed; it would be restored from the cache"))
                            .collect();
                        return self.finish_job(j, Status::Done, JobResult::Restorable, reasons, None, 0.0);
                    }
                    OutputsState::Restorable(missing) => match self.restore(&rec, &missing) {
                        Ok(()) => {
                            self.nodes[j].outputs = Arc::new(rec.outputs);
                            self.note_latest(j, latest_key.as_deref());
                            let reasons = missing.into_iter().map(|m| format!("restored `{m}`")).collect();
                            return self.finish_job(j, Status::Done, JobResult::Restored, reasons, None, 0.0);
                        }
                        Err(e) => {
                            let why = match CorruptObject::of(&e) {
                                Some(c) => format!("its cached object {} is corrupt (dropped)", c.hash),
                                None => format!("cannot restore it: {e}"),
                            };
                            self.progress.message(&format!("hangar: {}: {why}; running it again", self.nodes[j].id))
                        }
                    },
                    OutputsState::ObjectsMissing => {}
                }
            }
        }
        if self.opts.dry_run {
            self.nodes[j].unknown = true;
            let reasons = if self.force[stage] { vec!["forced with --force".into()] } else { self.explain(j) };
            return self.finish_job(j, Status::Done, JobResult::WouldRun, reasons, None, 0.0);
        }
        match self.exec_spec(j, deps) {
            Ok(spec) => {
                let fitted = self.pool.fit(self.nodes[j].resources);
                match fitted {
                    Ok(r) => {
                        self.nodes[j].resources = r;
                        self.nodes[j].spec = Some(spec);
                        self.nodes[j].status = Status::Queued;
                        self.queue.push_back(j);
                    }
                    Err(m) => self.fail(j, format!("job `{}` {m}", self.nodes[j].id), None),
                }
            }
            Err(m) => self.fail(j, m, None),
        }
    }

    fn latest_key(&self, j: usize) -> Option<String> {
        self.latest_entry(j).map(|e| e.key)
    }

    /// The latest entry of job `j`: this workspace's, else one written before entries
    /// carried their workspace (`<pipeline>\0<job>`), which a run then moves (see
    /// `migrate_legacy_latest`).
    fn latest_entry(&self, j: usize) -> Option<LatestEntry> {
        let id = &self.nodes[j].id;
        match self.cache.latest(&self.scope, id).ok().flatten() {
            Some(e) => Some(e),
            None => self.cache.latest(&self.p.id, id).ok().flatten(),
        }
    }

    /// Moves this pipeline's entries of the format without a workspace to this workspace's
    /// keys, once, in one batch (a run only: a dry run writes nothing).
    fn migrate_legacy_latest(&self) -> Result<(), sled::Error> {
        let prefix = Cache::latest_key(&self.p.id, "");
        let mut batch = sled::Batch::default();
        for item in self.cache.latest.scan_prefix(&prefix) {
            let (k, v) = item?;
            let job = &k[prefix.len()..];
            if job.contains(&0) {
                continue;
            }
            let scoped = Cache::latest_key(&self.scope, &String::from_utf8_lossy(job));
            if self.cache.latest.get(&scoped)?.is_none() {
                batch.insert(scoped, v);
            }
            batch.remove(k);
        }
        self.cache.latest.apply_batch(batch)
    }

    /// Queues the latest-key update of job `j` unless the index already has it.
    fn note_latest(&mut self, j: usize, previous: Option<&str>) {
        let n = &self.nodes[j];
        let Some(key) = &n.key else { return };
        if self.opts.dry_run || previous == Some(key.as_str()) {
            return;
        }
        self.pending_latest.push((
            Cache::latest_key(&self.scope, &n.id),
            LatestEntry { key: key.clone(), components: n.components.clone() },
        ));
    }

    /// Why job `j` would run: what differs from the last key recorded for it.
    fn explain(&self, j: usize) -> Vec<String> {
        let n = &self.nodes[j];
        let Some(prev) = self.latest_entry(j) else { return vec!["never run".into()] };
        if Some(&prev.key) == n.key.as_ref() {
            return vec!["its outputs are no longer in the cache".into()];
        }
        let old: BTreeMap<&str, &str> = prev.components.iter().map(|(a, b)| (a.as_str(), b.as_str())).collect();
        let new: BTreeMap<&str, &str> = n.components.iter().map(|(a, b)| (a.as_str(), b.as_str())).collect();
        let mut reasons = Vec::new();
        for (name, h) in &new {
            match old.get(name) {
                Some(o) if o == h => {}
                Some(_) => reasons.push(format!("{} changed", describe(name))),
                None => reasons.push(format!("{} added", describe(name))),
            }
        }
        for name in old.keys() {
            if !new.contains_key(name) {
                reasons.push(format!("{} removed", describe(name)));
            }
        }
        if reasons.is_empty() {
            reasons.push("the key derivation changed".into());
        }
        reasons
    }

    fn upstream_problem(&self, j: usize) -> Option<String> {
        let n = &self.nodes[j];
        for d in &self.p.stages[n.stage].deps {
            if let Dep::Stage(name) = d {
                let up = self.p.stage(name).expect("validated").index;
                if self.stages[up].poisoned {
                    return Some(format!("upstream stage `{name}` did not complete"));
                }
            }
        }
        let ups = n.path_deps.iter().flat_map(|(_, v)| v.iter()).chain(n.source.iter());
        for &k in ups {
            if matches!(self.nodes[k].status, Status::Failed | Status::Skipped) {
                return Some(format!("upstream `{}` did not complete", self.nodes[k].id));
            }
        }
        None
    }

    fn upstream_unknown(&self, j: usize) -> Option<String> {
        let n = &self.nodes[j];
        for d in &self.p.stages[n.stage].deps {
            if let Dep::Stage(name) = d {
                let up = self.p.stage(name).expect("validated").index;
                if self.stages[up].unknown {
                    return Some(name.clone());
                }
            }
        }
        let ups = n.path_deps.iter().flat_map(|(_, v)| v.iter()).chain(n.source.iter());
        ups.into_iter().find(|&&k| self.nodes[k].unknown).map(|&k| self.nodes[k].id.clone())
    }

    /// The job key: blake3 over named component hashes (what `status` diffs), plus the
    /// input file list for `${deps}`.
    #[allow(clippy::type_complexity)]
    fn job_key(&self, j: usize) -> Result<(String, Vec<(String, Hash)>, Vec<String>), String> {
        let n = &self.nodes[j];
        let s = &self.p.stages[n.stage];
        let fp: &Fingerprinter = &self.cache.fingerprints;
        let mut comps: Vec<(String, Hash)> = Vec::new();
        let mut deps: Vec<String> = Vec::new();
        let hash_disk =
            |path: &str| fp.file(path, &self.ws.join(path)).map_err(|e| format!("cannot read input `{path}`: {e}"));
        let from_outputs =
            |k: usize, filter: &dyn Fn(&str) -> bool, comps: &mut Vec<(String, Hash)>, deps: &mut Vec<String>| {
                for o in self.nodes[k].outputs.iter().filter(|o| filter(&o.path)) {
                    comps.push((format!("dep:{}:{}", self.nodes[k].id, o.path), o.hash()));
                    deps.push(o.path.clone());
                }
            };
        if let Item::File(path) = &n.item {
            match n.source {
                Some(k) => {
                    let o = self.nodes[k]
                        .outputs
                        .iter()
                        .find(|o| &o.path == path)
                        .ok_or_else(|| format!("`{path}` vanished from `{}`", self.nodes[k].id))?;
                    comps.push((format!("dep:{}:{path}", self.nodes[k].id), o.hash()));
                }
                None => comps.push((format!("input:{path}"), hash_disk(path)?)),
            }
        }
        let mut path_deps = n.path_deps.iter();
        for d in &s.deps {
            match d {
                Dep::Stage(name) => {
                    let up = self.p.stage(name).expect("validated").index;
                    // By job id, not creation order: jobs of a `foreach: <stage>` stage are
                    // created as their upstream jobs finish, in whatever order that is.
                    let mut jobs = self.stages[up].jobs.clone();
                    jobs.sort_by(|a, b| self.nodes[*a].id.cmp(&self.nodes[*b].id));
                    for k in jobs {
                        from_outputs(k, &|_| true, &mut comps, &mut deps);
                    }
                }
                Dep::Path(_) => {
                    let (path, producers) = path_deps.next().expect("one rendered path per path dep");
                    if !producers.is_empty() {
                        for &k in producers {
                            from_outputs(k, &|o| dep_covers(path, o), &mut comps, &mut deps);
                        }
                        continue;
                    }
                    let files: Vec<String> = if is_glob(path) {
                        let mut v: Vec<String> = glob::glob(&self.ws.join(path).to_string_lossy())
                            .map_err(|e| e.to_string())?
                            .flatten()
                            .filter(|p| p.is_file())
                            .map(|p| p.strip_prefix(&self.ws).unwrap_or(&p).to_string_lossy().into_owned())
                            .collect();
                        v.sort();
                        v
                    } else {
                        let abs = self.ws.join(path);
                        if abs.is_dir() {
                            let base = path.trim_end_matches('/');
                            walk_files(&abs)
                                .map_err(|e| format!("cannot read `{path}`: {e}"))?
                                .into_iter()
                                .map(|f| format!("{base}/{f}"))
                                .collect()
                        } else if abs.is_file() {
                            vec![path.clone()]
                        } else {
                            return Err(format!("dep `{path}` of `{}` does not exist", n.id));
                        }
                    };
                    for f in files {
                        comps.push((format!("input:{f}"), hash_disk(&f)?));
                        deps.push(f);
                    }
                }
            }
        }
        for script in &self.scripts[n.stage] {
            comps.push((format!("input:{script}"), hash_disk(script)?));
        }
        for p in &s.params {
            let segs: Vec<String> = p.split('.').map(str::to_string).collect();
            let v = lookup_path(&self.p.params, &segs).ok_or_else(|| format!("no param `{p}`"))?;
            comps.push((format!("param:{p}"), hash_bytes(&serde_json::to_vec(v).unwrap_or_default())));
        }
        let vars = self.vars(n, &n.outs, &deps, ".hangar-deps");
        match &s.action {
            Action::Shell(t) => comps.push(("cmd".into(), hash_bytes(vars.render(t, Mode::Shell)?.as_bytes()))),
            Action::Builtin { kind, with } => {
                let b = self.registry.get(kind).ok_or_else(|| format!("unknown built-in kind `{kind}`"))?;
                let w = vars.render_with(with)?;
                comps.push(("kind".into(), hash_bytes(format!("{kind}@{}:{w}", b.version()).as_bytes())));
                // Arguments naming workspace files (a spec, a rules database) are inputs:
                // their content is in the key, as for the files a shell command names.
                let mut named = Vec::new();
                json_strings(&w, &mut named);
                named.sort();
                named.dedup();
                for f in named {
                    let f = normalize(&f);
                    let known = comps.iter().any(|(c, _)| c.ends_with(&format!(":{f}")));
                    if known || crate::pipeline::check_read_path(&f).is_err() || self.outs_map.contains_key(&f) {
                        continue;
                    }
                    // Files may lie outside the workspace (`${params.data}/spec.json`);
                    // folders are walked only inside it.
                    let inside = crate::pipeline::check_rel_path(&f).is_ok();
                    let abs = self.ws.join(&f);
                    if abs.is_file() {
                        let h = match b.input_part(&w, &f, &abs) {
                            Some(part) => hash_bytes(&part),
                            None => hash_disk(&f)?,
                        };
                        comps.push((format!("input:{f}"), h));
                    } else if abs.is_dir() && inside && !f.is_empty() {
                        // A folder argument (a rules database): every file in it.
                        for rel in walk_files(&abs).map_err(|e| format!("cannot read `{f}`: {e}"))? {
                            let p = format!("{}/{rel}", f.trim_end_matches('/'));
                            comps.push((format!("input:{p}"), hash_disk(&p)?));
                        }
                    }
                }
            }
        }
        if !s.env.is_empty() {
            let env: Vec<(String, String)> = s
                .env
                .iter()
                .map(|(k, t)| Ok((k.clone(), vars.render(t, Mode::Plain)?)))
                .collect::<Result<_, String>>()?;
            comps.push(("env".into(), hash_bytes(&serde_json::to_vec(&env).unwrap_or_default())));
        }
        if let Some(req) = &s.python_env {
            comps.push((format!("input:{req}"), hash_disk(req)?));
            comps.push(("python-env".into(), Hash::from_hex(self.python_env_hash(req)?).map_err(|e| e.to_string())?));
        }
        comps.push(("outs".into(), hash_bytes(n.outs.join("\n").as_bytes())));
        let mut h = blake3::Hasher::new();
        h.update(KEY_VERSION.as_bytes());
        for (name, v) in &comps {
            h.update(name.as_bytes());
            h.update(&[0]);
            h.update(v.as_bytes());
        }
        Ok((h.finalize().to_hex().to_string(), comps, deps))
    }

    /// The environment hash of requirements file `req` (workspace-relative).
    fn python_env_hash(&self, req: &str) -> Result<String, String> {
        let version = self.python_version.get_or_init(|| envs::interpreter_version(&envs::interpreter())).clone()?;
        let content = std::fs::read(self.ws.join(req)).map_err(|e| format!("cannot read `{req}`: {e}"))?;
        Ok(envs::env_hash(&version, &content))
    }

    fn outputs_state(&self, rec: &JobRecord) -> OutputsState {
        let fp = &self.cache.fingerprints;
        let mut bad = Vec::new();
        for o in &rec.outputs {
            let ok = fp.file(&o.path, &self.ws.join(&o.path)).map(|h| h == o.hash()).unwrap_or(false);
            if !ok {
                bad.push(o.path.clone());
            }
        }
        // A directory out must hold exactly its recorded files.
        for out in rec.outs.iter().filter(|o| o.ends_with('/')) {
            let base = out.trim_end_matches('/');
            let listed: HashSet<String> = walk_files(&self.ws.join(base))
                .unwrap_or_default()
                .into_iter()
                .map(|f| format!("{base}/{f}"))
                .collect();
            let recorded: HashSet<&str> =
                rec.outputs.iter().filter(|o| dep_covers(base, &o.path)).map(|o| o.path.as_str()).collect();
            if listed.len() != recorded.len() || !listed.iter().all(|f| recorded.contains(f.as_str())) {
                bad.push(out.clone());
            }
        }
        if bad.is_empty() {
            return OutputsState::Present;
        }
        if rec.outputs.iter().all(|o| self.cache.objects.contains(&o.hash())) {
            OutputsState::Restorable(bad)
        } else {
            OutputsState::ObjectsMissing
        }
    }

    fn restore(&self, rec: &JobRecord, bad: &[String]) -> std::io::Result<()> {
        let outs: Vec<String> =
            rec.outs.iter().filter(|o| bad.iter().any(|b| dep_covers(o, b) || b == *o)).cloned().collect();
        self.publisher.place(&outs, &rec.outputs)
    }

    fn exec_spec(&mut self, j: usize, deps: Vec<String>) -> Result<JobSpec, String> {
        self.seq += 1;
        let n = &self.nodes[j];
        let s = &self.p.stages[n.stage];
        let staging = self.cache.tmp_dir().join(&self.run_id).join(self.seq.to_string());
        let staged: Vec<String> =
            n.outs.iter().map(|o| staging.join(o.trim_end_matches('/')).to_string_lossy().into_owned()).collect();
        let deps_file = staging.join(".hangar-deps").to_string_lossy().into_owned();
        let vars = self.vars(n, &staged, &deps, &deps_file);
        let action = match &s.action {
            Action::Shell(t) => JobAction::Shell { script: vars.render(t, Mode::Shell)? },
            Action::Builtin { kind, with } => JobAction::Builtin { kind: kind.clone(), with: vars.render_with(with)? },
        };
        let env =
            s.env.iter().map(|(k, t)| Ok((k.clone(), vars.render(t, Mode::Plain)?))).collect::<Result<_, String>>()?;
        let logs = self.cache.logs_dir().join(&self.run_id).join(&s.name);
        let spec = JobSpec {
            id: n.id.clone(),
            stage: s.name.clone(),
            action,
            workspace: self.ws.clone(),
            staging,
            outs: n.outs.clone(),
            deps,
            env,
            log_out: logs.join(format!("{}.out", self.seq)),
            log_err: logs.join(format!("{}.err", self.seq)),
            timeout: s.timeout,
            resources: n.resources,
            python_env: match &s.python_env {
                Some(req) => Some(PythonEnvRef { hash: self.python_env_hash(req)?, requirements: self.ws.join(req) }),
                None => None,
            },
        };
        Ok(spec)
    }

    /// Starts queued jobs while their resources are free (in order: a big job at the
    /// front is not overtaken forever by small ones).
    fn launch(&mut self) {
        while let Some(&j) = self.queue.front() {
            if self.stopping {
                self.queue.pop_front();
                self.skip(j, "the run stopped before this job started".into());
                continue;
            }
            if !self.pool.try_take(self.nodes[j].resources) {
                break;
            }
            self.queue.pop_front();
            let spec = self.nodes[j].spec.clone().expect("queued job has a spec");
            self.nodes[j].status = Status::Running;
            self.nodes[j].attempts += 1;
            self.running += 1;
            let exec = self.executor.clone();
            let tx = self.tx.clone();
            let publisher = self.publisher.clone();
            let envs = self.envs.clone();
            let key = self.nodes[j].key.clone().expect("a queued job has a key");
            let latest = String::from_utf8(Cache::latest_key(&self.scope, &self.nodes[j].id))
                .ok()
                .map(|k| (k, LatestEntry { key: key.clone(), components: self.nodes[j].components.clone() }));
            let (outs, attempts, run_id) = (self.nodes[j].outs.clone(), self.nodes[j].attempts, self.run_id.clone());
            tokio::spawn(async move {
                let started_ms = now_ms();
                let mut spec = spec;
                let env_ready = match spec.python_env.clone() {
                    None => Ok(()),
                    Some(pe) => envs.ensure(&pe.hash, &pe.requirements).await.map(|dir| {
                        let path = std::env::var("PATH").unwrap_or_default();
                        spec.env.push(("PATH".into(), format!("{}:{path}", dir.join("bin").display())));
                        spec.env.push(("VIRTUAL_ENV".into(), dir.display().to_string()));
                    }),
                };
                let attempt = match env_ready.and_then(|_| {
                    prepare_staging(&spec).map_err(|e| format!("cannot prepare the staging directory: {e}"))
                }) {
                    Ok(()) => exec.execute(spec.clone()).await,
                    Err(e) => Attempt {
                        outcome: Outcome::Failed {
                            exit_code: None,
                            message: format!("cannot prepare the staging directory: {e}"),
                        },
                        host: crate::cache::hostname(),
                        executor_id: None,
                    },
                };
                let published = if attempt.outcome == Outcome::Success {
                    let spec2 = spec.clone();
                    let (host, executor_id) = (attempt.host.clone(), attempt.executor_id.clone());
                    let record = move |outputs| JobRecord {
                        stage: spec2.stage.clone(),
                        job: spec2.id.clone(),
                        outs,
                        outputs,
                        run: RunInfo {
                            run_id,
                            started_ms,
                            ended_ms: now_ms(),
                            exit_code: Some(0),
                            host,
                            attempts,
                            log_out: spec2.log_out.to_string_lossy().into_owned(),
                            log_err: spec2.log_err.to_string_lossy().into_owned(),
                            executor_id,
                        },
                    };
                    let spec3 = spec.clone();
                    let r =
                        tokio::task::spawn_blocking(move || publisher.publish(&spec3, &key, latest.as_ref(), record))
                            .await;
                    Some(r.unwrap_or_else(|e| Err(format!("publishing panicked: {e}"))))
                } else {
                    None
                };
                let staging = spec.staging.clone();
                let _ = tokio::task::spawn_blocking(move || std::fs::remove_dir_all(staging)).await;
                let _ = tx.send(Finished { job: j, attempt, published, started_ms, ended_ms: now_ms() });
            });
        }
    }

    fn finished(&mut self, f: Finished) {
        let j = f.job;
        self.running -= 1;
        self.pool.give(self.nodes[j].resources);
        let secs = (f.ended_ms.saturating_sub(f.started_ms)) as f64 / 1000.0;
        let spec = self.nodes[j].spec.clone().expect("running job has a spec");
        let failure = match (&f.attempt.outcome, f.published) {
            (Outcome::Success, Some(Ok(rec))) => {
                let n = &mut self.nodes[j];
                n.outputs = Arc::new(rec.outputs.clone());
                let key = n.key.clone().expect("a job that ran has a key");
                self.pending_records.push((key, rec));
                self.note_latest(j, None);
                let reasons = if self.force[self.nodes[j].stage] { vec!["forced".into()] } else { vec![] };
                self.finish_job(j, Status::Done, JobResult::Ran, reasons, f.attempt.executor_id, secs);
                return;
            }
            (Outcome::Success, Some(Err(m))) => m,
            (Outcome::Success, None) => "the job was not published".into(),
            (Outcome::Failed { message, .. }, _) => message.clone(),
            (Outcome::TimedOut, _) => {
                format!("timed out after {:?} (its process group was killed)", spec.timeout.unwrap_or_default())
            }
            (Outcome::Cancelled, _) => "cancelled".into(),
        };
        let retries = self.p.stages[self.nodes[j].stage].retries;
        if !self.stopping && self.nodes[j].attempts <= retries {
            self.progress.message(&format!(
                "hangar: {} failed ({failure}); retry {} of {retries}",
                self.nodes[j].id, self.nodes[j].attempts
            ));
            self.nodes[j].status = Status::Queued;
            self.queue.push_front(j);
            return;
        }
        let tail = stderr_tail(&spec.log_err);
        let msg = if tail.is_empty() { failure } else { format!("{failure}\n{tail}") };
        self.fail(j, msg, Some(spec.log_err.to_string_lossy().into_owned()));
        let n = self.reports[j].as_mut().expect("just reported");
        n.wall_s = secs;
        n.executor_id = f.attempt.executor_id;
    }

    fn fail(&mut self, j: usize, message: String, log_err: Option<String>) {
        if !self.opts.keep_going && !self.stopping {
            self.stopping = true;
        }
        self.finish_job(j, Status::Failed, JobResult::Failed, vec![message], None, 0.0);
        if let Some(r) = self.reports[j].as_mut() {
            r.log_err = log_err;
        }
    }

    fn skip(&mut self, j: usize, reason: String) {
        self.finish_job(j, Status::Skipped, JobResult::Skipped, vec![reason], None, 0.0);
    }

    /// Records a terminal state and lets everything waiting on the job move on.
    fn finish_job(
        &mut self,
        j: usize,
        status: Status,
        result: JobResult,
        reasons: Vec<String>,
        executor_id: Option<String>,
        secs: f64,
    ) {
        let stage = self.nodes[j].stage;
        self.nodes[j].status = status;
        self.nodes[j].spec = None;
        let n = &self.nodes[j];
        self.progress.job_done(stage, &n.id, result_word(result), secs);
        self.reports[j] = Some(JobReport {
            job: n.id.clone(),
            stage: self.p.stages[stage].name.clone(),
            result,
            reasons,
            seen_before: n.seen_before,
            key: n.key.clone(),
            wall_s: secs,
            log_err: None,
            executor_id,
            outputs: n.outputs.clone(),
        });
        if status != Status::Done {
            self.stages[stage].poisoned = true;
        }
        if self.nodes[j].unknown {
            self.stages[stage].unknown = true;
        }
        for d in std::mem::take(&mut self.nodes[j].dependents) {
            self.release(d);
        }
        if status == Status::Done && !self.nodes[j].unknown {
            for child in self.stages[stage].children.clone() {
                self.spawn_children(child, j);
            }
        }
        self.stages[stage].unfinished -= 1;
        self.maybe_stage_done(stage);
    }

    fn release(&mut self, d: usize) {
        let n = &mut self.nodes[d];
        n.waiting -= 1;
        if n.waiting == 0 && n.status == Status::Waiting {
            self.ready.push_back(d);
        }
    }

    /// Creates the jobs of `foreach: <stage>` stage `child` for the files job `j` produced.
    fn spawn_children(&mut self, child: usize, j: usize) {
        let Some(Foreach::Stage { glob: pat, .. }) = &self.p.stages[child].foreach else { return };
        let pat = pat.as_ref().and_then(|g| glob::Pattern::new(g).ok().map(|p| (p, g.contains('/'))));
        let files: Vec<String> = self.nodes[j]
            .outputs
            .iter()
            .map(|o| o.path.clone())
            .filter(|path| match &pat {
                None => true,
                Some((p, true)) => p.matches(path),
                Some((p, false)) => p.matches(path.rsplit('/').next().unwrap_or(path)),
            })
            .collect();
        let cs = combos(&self.p.stages[child]);
        for f in files {
            for c in &cs {
                match self.create(child, Item::File(f.clone()), c.clone(), Some(j)) {
                    Ok(k) => match self.resolve_deps(k) {
                        Ok(edges) => match edges.iter().find(|(up, _)| self.topo_pos[*up] >= self.topo_pos[child]) {
                            Some(&(up, _)) => {
                                let msg = format!(
                                    "`{}` reads a file that stage `{}` writes later",
                                    self.nodes[k].id, self.p.stages[up].name
                                );
                                self.fail(k, msg, None)
                            }
                            None => self.wire(k),
                        },
                        Err(e) => self.fail(k, e.to_string(), None),
                    },
                    Err(e) => {
                        // The job cannot even be named (e.g. an out outside the workspace).
                        self.progress.message(&format!("hangar: {e}"));
                        self.stages[child].poisoned = true;
                        self.stopping |= !self.opts.keep_going;
                    }
                }
            }
        }
    }

    fn maybe_stage_done(&mut self, s: usize) {
        let st = &self.stages[s];
        if st.done || !st.finalized || st.unfinished > 0 {
            return;
        }
        self.stages[s].done = true;
        for w in std::mem::take(&mut self.stages[s].waiters) {
            self.release(w);
        }
        for child in self.stages[s].children.clone() {
            self.stages[child].finalized = true;
            self.stages[child].poisoned |= self.stages[s].poisoned;
            self.stages[child].unknown |= self.stages[s].unknown;
            self.maybe_stage_done(child);
        }
    }

    fn maybe_commit(&mut self, force: bool) {
        if self.index_error.is_some() {
            // The journal keeps what finished; the next process replays it.
            self.pending_records.clear();
            self.pending_latest.clear();
            return;
        }
        let due = self.pending_records.len() + self.pending_latest.len() >= COMMIT_BATCH
            || self.last_commit.elapsed() >= COMMIT_EVERY;
        if (force || due) && !(self.pending_records.is_empty() && self.pending_latest.is_empty()) {
            if let Err(e) = self.cache.commit(&self.pending_records, &self.pending_latest) {
                self.index_failed(format!("cannot write the cache index: {e}"));
            }
            self.pending_records.clear();
            self.pending_latest.clear();
            self.last_commit = Instant::now();
        }
    }

    /// Stops the run at the first index failure: going on would re-run every job and
    /// fail to record any of them.
    fn index_failed(&mut self, message: String) {
        if self.index_error.is_some() {
            return;
        }
        self.progress.message(&format!("hangar: {message}; stopping"));
        self.index_error = Some(message);
        if !self.cancelled {
            self.stopping = true;
            self.executor.cancel_all();
        }
    }

    fn finish(mut self) -> RunOutcome {
        for j in 0..self.nodes.len() {
            if !self.is_terminal(j) {
                self.skip(j, "the run stopped before this job started".into());
            }
        }
        self.maybe_commit(true);
        self.progress.finish();
        let clean = !self.opts.dry_run
            && !self.cancelled
            && self.index_error.is_none()
            && self.reports.iter().flatten().all(|r| r.result != JobResult::Failed && r.result != JobResult::Skipped);
        if clean && !self.opts.partial && self.stages.iter().all(|s| s.done && !s.poisoned) {
            if let Err(e) = self.prune_latest() {
                self.index_failed(format!("cannot write the cache index: {e}"));
            }
        }
        if !self.opts.dry_run && self.index_error.is_none() {
            // Everything journalled is in the index once it is flushed.
            match self.cache.flush() {
                Ok(()) => {
                    let _ = self.cache.journal.clear();
                }
                Err(e) => self.index_failed(format!("cannot flush the cache index: {e}")),
            }
        }
        self.cache.placements.sweep(false);
        let unknown_stages = self
            .p
            .stages
            .iter()
            .zip(&self.stages)
            .filter(|(_, st)| st.unknown && st.jobs.is_empty())
            .map(|(s, _)| s.name.clone())
            .collect();
        RunOutcome {
            run_id: self.run_id.clone(),
            pipeline: self.p.id.clone(),
            dry_run: self.opts.dry_run,
            cancelled: self.cancelled,
            jobs: self.reports.into_iter().flatten().collect(),
            unknown_stages,
            wall_s: self.started.elapsed().as_secs_f64(),
            index_error: self.index_error,
        }
    }

    /// Forgets latest keys of jobs that no longer exist in the pipeline (an item removed),
    /// so `gc` can drop their cache entries.
    fn prune_latest(&self) -> Result<(), sled::Error> {
        let ids: HashSet<&str> = self.nodes.iter().map(|n| n.id.as_str()).collect();
        let prefix = Cache::latest_key(&self.scope, "");
        let mut batch = sled::Batch::default();
        for item in self.cache.latest.scan_prefix(&prefix) {
            // An error ends the scan: a damaged index can yield errors forever.
            let (k, _) = item?;
            let id = String::from_utf8_lossy(&k[prefix.len()..]).into_owned();
            if !ids.contains(id.as_str()) {
                batch.remove(k);
            }
        }
        self.cache.latest.apply_batch(batch)
    }
}

fn json_strings(v: &serde_json::Value, out: &mut Vec<String>) {
    match v {
        serde_json::Value::String(s) => out.push(s.clone()),
        serde_json::Value::Array(a) => a.iter().for_each(|x| json_strings(x, out)),
        serde_json::Value::Object(o) => o.values().for_each(|x| json_strings(x, out)),
        _ => {}
    }
}

enum OutputsState {
    Present,
    Restorable(Vec<String>),
    ObjectsMissing,
}

fn describe(component: &str) -> String {
    if let Some(p) = component.strip_prefix("input:") {
        format!("input `{p}`")
    } else if let Some(p) = component.strip_prefix("param:") {
        format!("param `{p}`")
    } else if let Some(rest) = component.strip_prefix("dep:") {
        // dep:<job>:<path>; job ids may hold ':' only inside brackets, paths never first.
        match rest.rsplit_once(':') {
            Some((job, path)) => format!("upstream output `{path}` (of `{job}`)"),
            None => format!("upstream output `{rest}`"),
        }
    } else {
        match component {
            "cmd" => "the command".into(),
            "kind" => "the built-in kind, its version or its arguments".into(),
            "env" => "the environment".into(),
            "outs" => "the declared outs".into(),
            other => other.into(),
        }
    }
}

fn result_word(r: JobResult) -> &'static str {
    match r {
        JobResult::Ran => "ran",
        JobResult::Cached => "cached",
        JobResult::Restored => "restored",
        JobResult::Failed => "failed",
        JobResult::Skipped => "skipped",
        JobResult::WouldRun => "would-run",
        JobResult::Restorable => "restorable",
        JobResult::Blocked => "blocked",
    }
}

fn stderr_tail(path: &Path) -> String {
    let Ok(text) = std::fs::read_to_string(path) else { return String::new() };
    super::quoted_tail(&text, STDERR_TAIL_LINES)
}

trait Help {
    fn with_help(self, h: &str) -> Self;
}

impl Help for PipelineError {
    fn with_help(mut self, h: &str) -> Self {
        self.help = Some(h.to_string());
        self
    }
}
