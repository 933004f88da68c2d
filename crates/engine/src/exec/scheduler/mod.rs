//! The scheduler's coordinator: it owns the run's state, decides for each ready job
//! whether it is fresh (cached, restorable) or must run, drives an executor with at most
//! `--jobs` cpu slots, retries failed attempts, and lets failures skip what is downstream.
//!
//! Its rooms: [`plan`] (the job graph and readiness), [`inputs`] and [`keys`] (what a
//! key is made of, and the key), [`status`] (freshness and why a job would run),
//! [`dispatch`] (spec rendering, one attempt in a task) and [`outcome`] (what the run
//! did). Executors and publishing run in tokio tasks that report back over a channel; a
//! job's key is computed only once everything it reads is final, from the *content hashes*
//! of those outputs, so a re-run that reproduces identical bytes does not ripple
//! downstream (early cutoff).

mod attempt;
mod dispatch;
mod error;
mod finish;
mod input_guard;
mod inputs;
pub(crate) mod keys;
mod node;
pub(crate) mod outcome;
mod plan;
mod probe;
mod replay;
mod restore;
mod status;
#[cfg(test)]
mod tests;

pub use dispatch::now_ms;
pub use outcome::{new_run_id, IndexFailure, JobReport, JobResult, RunOutcome};
pub use status::explain_change;

use super::envs::EnvManager;
use super::progress::{Progress, ProgressMode};
use super::resources::Pool;
use super::Executor;
use crate::cache::latest::CommitBatch;
use crate::cache::memo::{MemoWriter, RunMemo};
use crate::cache::publish::Publisher;
use crate::cache::run_jobs::{JobSet, SortedJobs};
use crate::cache::{Cache, LatestEntry};
use crate::exec::builtin::Registry;
use crate::fingerprint::StatEntry;
use crate::pipeline::dag::StageGraph;
use crate::pipeline::error::PipelineError;
use crate::pipeline::{Pipeline, Resources};
use crate::remote::transfer::RemoteRecord;
use crate::remote::Remote;
use dispatch::{Finished, Places, PythonEnvs};
use inputs::KeyInputs;
use plan::{JobId, Node, Plan, Status};
use probe::{Keyed, Probe, Prober, Read};
use restore::{Restorer, Settled};
use rustc_hash::FxHashMap;
use status::Freshness;
use std::collections::{HashSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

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

pub struct Scheduler<'a> {
    p: &'a Pipeline,
    cache: &'a Cache,
    ws: PathBuf,
    opts: Options,
    registry: Arc<Registry>,
    executor: Arc<dyn Executor>,
    run_id: String,
    plan: Plan<'a>,
    /// Per stage: `--force`d.
    force: Vec<bool>,
    /// Jobs that must run, waiting for their resources.
    queue: VecDeque<JobId>,
    pool: Pool,
    running: usize,
    stopping: bool,
    cancelled: bool,
    reports: Vec<Option<JobReport>>,
    batch: CommitBatch,
    progress: Progress,
    tx: tokio::sync::mpsc::UnboundedSender<Finished>,
    rx: tokio::sync::mpsc::UnboundedReceiver<Finished>,
    /// Attempts started, naming their staging directories and logs.
    seq: u64,
    started: Instant,
    envs: Arc<EnvManager>,
    publisher: Publisher,
    /// `latest` keys of this pipeline in this workspace: `<workspace>\0<pipeline>`, so
    /// workspaces sharing one cache never share or drop each other's entries.
    scope: String,
    /// The first failure to read or write the index; the run stops at it.
    index_error: Option<IndexFailure>,
    python: PythonEnvs,
    /// The remote cache: read for what the local one lacks, written with what runs here.
    remote: Option<Arc<Remote>>,
    /// Where pulled objects are downloaded (inside the cache's `tmp/`, swept like staging).
    pull_tmp: PathBuf,
    /// The scope's run memo, as prepared; from the start of the run, only when valid.
    memo: Option<RunMemo>,
    /// Queued jobs' previous outputs (what their last records placed), until launched.
    previous_outputs: FxHashMap<JobId, Vec<String>>,
    /// The plan's digests ([`replay`]), written with the memo; `None`: the plan has none.
    digest: Option<crate::cache::memo::PlanDigest>,
    /// What [`Prepared`] found: every job cached by the memo's word, or nothing.
    cached: Option<Vec<JobReport>>,
    /// Per static job (`JobId`): its memo entry's files all as recorded ([`replay::vouch`]).
    vouched: Vec<bool>,
}

/// What a run reads before it holds the cache: its jobs, expanded, and the scope's run memo
/// (trusted only once the index confirms its generation). Made while the cache opens on
/// another thread: at 10^5 jobs the expansion took 0.25 s and sled's recovery, which ends
/// in writing and syncing a snapshot, 0.04-0.2 s, one after the other. When the memo was
/// written for this very plan (its digest, [`replay`]) the jobs are only listed: the run
/// may be a no-op the memo decides, and makes them only if it is not.
pub struct Prepared<'a> {
    plan: Plan<'a>,
    ws: PathBuf,
    scope: String,
    memo: Option<RunMemo>,
    digest: Option<crate::cache::memo::PlanDigest>,
    /// What the memo's files said of the plan's jobs, when the plan is the memo's
    /// ([`replay::vouch`]).
    vouched: Option<replay::Vouched>,
    /// When preparing began: the run's clock (its plan is part of it).
    started: Instant,
}

impl Prepared<'_> {
    /// The stage graph with the edges that path deps on produced files add, as the
    /// expansion found them (nothing runs, nothing is read from the cache), and what the
    /// expansion warned of (input sets that match nothing: a run prints them).
    pub fn planned_graph(mut self) -> Result<(StageGraph, Vec<String>), PipelineError> {
        if !self.plan.is_expanded() {
            self.plan.expand()?;
        }
        Ok((self.plan.graph, self.plan.warnings))
    }
}

impl<'a> Scheduler<'a> {
    /// Expands `p`'s jobs in `workspace` and reads the memo its last run left under
    /// `cache_dir` (on a second thread): nothing the cache's lock guards is read.
    pub fn prepare(p: &'a Pipeline, workspace: &Path, cache_dir: &Path) -> Result<Prepared<'a>, PipelineError> {
        Self::prepare_with(p, workspace, cache_dir, None)
    }

    /// [`Scheduler::prepare`] for a run that writes (not dry, the whole pipeline): when the
    /// memo was written for this plan, its files are checked first, and the jobs are made
    /// only if the run is not a no-op the memo decides ([`replay`]). `index_needed` is
    /// called as soon as the plan and the memo show that jobs will run or be looked up
    /// (no memo, a plan with a digest that is not the memo's, a file of its changed): the
    /// caller starts opening the cache index then ([`Cache::open_index_in_background`]),
    /// while the rest is checked and the jobs made, rather than when a probe first waits
    /// for it (at 10^5 jobs the open took 0.04-0.2 s of a change's critical path).
    pub fn prepare_to_run(
        p: &'a Pipeline,
        workspace: &Path,
        cache_dir: &Path,
        index_needed: &dyn Fn(),
    ) -> Result<Prepared<'a>, PipelineError> {
        Self::prepare_with(p, workspace, cache_dir, Some(index_needed))
    }

    /// `replay`: a run that writes ([`Scheduler::prepare_to_run`]), with its signal.
    fn prepare_with(
        p: &'a Pipeline,
        workspace: &Path,
        cache_dir: &Path,
        replay: Option<&dyn Fn()>,
    ) -> Result<Prepared<'a>, PipelineError> {
        let started = Instant::now();
        let ws = std::fs::canonicalize(workspace).unwrap_or_else(|_| workspace.to_path_buf());
        let scope = format!("{}\0{}", ws.to_string_lossy(), p.id);
        // The cache may not exist yet (its first run); it is created on open anyway.
        let _ = std::fs::create_dir_all(cache_dir);
        let cache_rel = std::fs::canonicalize(cache_dir)
            .ok()
            .and_then(|c| c.strip_prefix(&ws).ok().map(|r| r.to_string_lossy().into_owned()));
        let mut plan = Plan::new(p, ws.clone(), cache_rel)?;
        // The memo (tens of MB at 10^5 jobs) is read while the plan is listed, and expanded
        // when it has no digest (no memo could spare making its jobs).
        let (listed, digest, expanded, memo) = std::thread::scope(|s| {
            let reader = s.spawn(|| crate::cache::memo::load(cache_dir, &scope));
            let listed = plan.list();
            let digest = replay::plan_digest(&plan, &scope);
            let expanded = (listed.is_ok() && digest.is_none()).then(|| plan.expand());
            (listed, digest, expanded, reader.join().ok().flatten())
        });
        listed?;
        // The memo's stages: its jobs' files are checked (the unchanged ones are cached on
        // its word); its whole plan: the run may be a no-op, and its jobs are made only if
        // it is not.
        let memo_plan = memo.as_ref().and_then(|m| m.plan).filter(|_| replay.is_some());
        let stages = memo_plan.zip(digest).is_some_and(|(m, d)| m.stages == d.stages);
        let whole = stages && memo_plan == digest;
        // Without a memo every job is looked up; a plan with a digest that is not the
        // memo's has jobs the memo lacks (or lost some, whose entries are pruned).
        let index_needed = || replay.into_iter().for_each(|signal| signal());
        if memo.is_none() || (digest.is_some() && !whole) {
            index_needed();
        }
        // Checked while the plan is listed only: what it lists is what expanding consumes.
        let vouched = memo.as_ref().filter(|_| stages).and_then(|m| replay::vouch(&plan, m, &ws, whole));
        if whole && vouched.as_ref().is_some_and(|v| v.cached.is_none()) {
            // A job's files changed: it runs, or is found under its new key.
            index_needed();
        }
        match expanded {
            Some(expanded) => expanded?,
            None if vouched.as_ref().is_some_and(|v| v.cached.is_some()) => {}
            None => plan.expand()?,
        }
        Ok(Prepared { plan, ws, scope, memo, digest, vouched, started })
    }

    pub fn new(
        p: &'a Pipeline,
        cache: &'a Cache,
        prepared: Prepared<'a>,
        opts: Options,
        registry: Arc<Registry>,
        executor: Arc<dyn Executor>,
    ) -> Result<Scheduler<'a>, PipelineError> {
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
        let Prepared { plan, ws, scope, memo, digest, vouched, started } = prepared;
        let (vouched, cached) = vouched.map_or((vec![], None), |v| (v.jobs, v.cached));
        for w in &plan.warnings {
            progress.message(&format!("warning: {w}"));
        }
        let publisher = cache.publisher(&ws);
        let run_id = new_run_id();
        Ok(Scheduler {
            p,
            cache,
            plan,
            ws,
            publisher,
            scope,
            index_error: None,
            opts,
            registry,
            executor,
            pull_tmp: cache.tmp_dir().join(format!("{run_id}-pull")),
            run_id,
            force,
            queue: VecDeque::new(),
            previous_outputs: FxHashMap::default(),
            pool,
            running: 0,
            stopping: false,
            cancelled: false,
            reports: Vec::new(),
            batch: CommitBatch::default(),
            progress,
            tx,
            rx,
            seq: 0,
            started,
            envs: Arc::new(EnvManager::new(EnvManager::default_root(&cache.dir), opts_quiet)),
            python: PythonEnvs::default(),
            remote: None,
            memo,
            digest,
            cached,
            vouched,
        })
    }

    /// Uses `remote` (unless its mode is `off`) for this run.
    pub fn with_remote(mut self, remote: Option<Arc<Remote>>) -> Self {
        self.remote = remote.filter(|r| r.reads());
        self.publisher.push = self.remote.as_ref().is_some_and(|r| r.writes()) && !self.opts.dry_run;
        self
    }

    /// What the workspace's own record lists as outputs (see `Publisher::recorded`).
    pub fn with_recorded_outputs(mut self, recorded: crate::cache::publish::RecordedOutputs) -> Self {
        self.publisher.recorded = Some(recorded);
        self
    }

    /// A write-mode run first pushes what earlier runs published but never confirmed
    /// pushed (a kill mid-upload): the remote converges without a manual `hangar push`.
    fn push_owed(&mut self) {
        let Some(r) = self.remote.clone().filter(|r| r.writes() && !self.opts.dry_run) else { return };
        let owed = match self.cache.unpushed() {
            Ok(k) => k,
            Err(e) => return self.index_failed("cannot read the cache index", &e),
        };
        let mut gone = Vec::new();
        for key in owed {
            match self.cache.job(&key) {
                Ok(Some(rec)) => {
                    let comps = self.cache.components(&key).ok().flatten().unwrap_or_default();
                    r.push_later(&self.cache.objects, RemoteRecord::new(&key, rec, comps));
                }
                // Gone from this cache (gc): nothing left to push.
                _ => gone.push(key),
            }
        }
        let _ = self.cache.confirm_pushed(&gone);
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// Gives the jobs the plan created since last asked a report slot and a progress tick.
    fn adopt_new_jobs(&mut self) {
        // The plan's first jobs exactly: grown by doubling, 10^5 reports (22 MB) were copied
        // into a 28 MB vector, the freed ones left behind. Jobs made later, as their
        // upstream jobs finish, amortized.
        let new = self.plan.nodes.len().saturating_sub(self.reports.len());
        match self.reports.is_empty() {
            true => self.reports.reserve_exact(new),
            false => self.reports.reserve(new),
        }
        for j in self.reports.len()..self.plan.nodes.len() {
            self.reports.push(None);
            self.progress.add_jobs(self.plan.node(JobId(j)).stage.0, 1);
        }
    }

    /// Plans and runs the pipeline to the end (or to the first failure without
    /// `--keep-going`, or to Ctrl-C).
    pub async fn run(mut self) -> Result<RunOutcome, PipelineError> {
        self.memo = self.memo.take().filter(|m| self.cache.is_current(m));
        if let Some(outcome) = self.replay() {
            return Ok(outcome);
        }
        if !self.plan.is_expanded() {
            self.plan.expand()?;
        }
        self.adopt_new_jobs();
        // A valid memo means a complete run of this scope migrated its legacy entries and
        // nothing was written since: no index read is needed to know there are none.
        if !self.opts.dry_run && self.memo.is_none() {
            if let Err(e) = self.cache.migrate_legacy_latest(&self.p.id, &self.scope) {
                self.index_failed("cannot write the cache index", &e);
            }
        }
        // Jobs the memo cannot decide need the index: when it is missing or the jobs are
        // not its jobs, the index opens now, on a thread, while the memo's are decided.
        if self.memo.as_ref().is_none_or(|m| m.jobs.len() != self.plan.nodes.len()) {
            self.cache.open_index_in_background();
        }
        self.push_owed();
        let mut tick = tokio::time::interval(CommitBatch::EVERY);
        #[cfg(unix)]
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
        let mut interrupt = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt()).ok();
        loop {
            while !self.plan.ready.is_empty() {
                let n = self.plan.ready.len().min(probe::BATCH);
                let batch: Vec<JobId> = self.plan.ready.drain(..n).collect();
                let mut probes = self.prober().probe_all(&batch);
                let settled = self.restorer().bring_back_all(&mut probes);
                for ((j, probe), settled) in batch.into_iter().zip(probes).zip(settled) {
                    self.check(j, probe, settled);
                }
                self.show_remote_warnings();
            }
            self.launch();
            self.maybe_commit(false);
            if self.running == 0 && self.plan.ready.is_empty() {
                break;
            }
            let sigterm = super::signalled(&mut term);
            let sigint = super::signalled(&mut interrupt);
            // The first signal asks the jobs to stop (built-ins check between their steps);
            // a second kills what is left at once.
            tokio::select! {
                Some(f) = self.rx.recv() => self.finished(f),
                _ = tick.tick() => {}
                _ = sigint => self.cancel("interrupted (Ctrl-C)"),
                _ = sigterm => self.cancel("terminated (SIGTERM)"),
            }
        }
        Ok(self.finish())
    }

    fn cancel(&mut self, why: &str) {
        if self.cancelled {
            self.progress.message(&format!("hangar: {why} again; killing the jobs in flight"));
            self.executor.kill_all();
            return;
        }
        self.progress.message(&format!(
            "hangar: {why}; stopping the jobs in flight (again to kill them now; finished jobs stay cached)"
        ));
        self.cancelled = true;
        self.stopping = true;
        self.executor.cancel_all();
    }

    fn latest_entry(&self, j: JobId) -> Option<LatestEntry> {
        self.cache.latest_or_legacy(&self.scope, &self.p.id, &self.plan.node(j).id)
    }

    /// What deciding ready jobs reads (see [`probe`]).
    fn prober(&self) -> Prober<'_, 'a> {
        Prober {
            plan: &self.plan,
            cache: self.cache,
            inputs: KeyInputs {
                ws: &self.ws,
                fingerprints: &self.cache.fingerprints,
                registry: &self.registry,
                python: &self.python,
            },
            scope: &self.scope,
            pipeline: &self.p.id,
            force: &self.force,
            remote: self.remote.as_deref(),
            memo: self.memo.as_ref(),
            vouched: &self.vouched,
        }
    }

    /// What putting back what the probes found writes with (see [`restore`]).
    fn restorer(&self) -> Restorer<'_> {
        Restorer {
            publisher: &self.publisher,
            dry_run: self.opts.dry_run,
            remote: self.remote.as_deref(),
            pull_tmp: &self.pull_tmp,
        }
    }

    fn show_remote_warnings(&self) {
        if let Some(r) = &self.remote {
            for w in r.take_warnings() {
                self.progress.message(&w);
            }
        }
    }

    /// Decides what job `j` needs now that everything it reads is final, from what
    /// `probe` read of it and what putting that back came to (`settled`).
    fn check(&mut self, j: JobId, probe: Probe, settled: Settled) {
        if self.stopping {
            return self.skip(j, "the run stopped before this job started".into());
        }
        if let Some(reason) = self.plan.upstream_problem(j) {
            return self.skip(j, reason);
        }
        let latest_key = probe.latest_key;
        if let Some(by) = self.plan.upstream_unknown(j) {
            let n = self.plan.node_mut(j);
            n.unknown = true;
            n.seen_before = latest_key.is_some();
            let reasons = vec![format!("upstream `{by}` would run first")];
            return self.finish_job(j, Status::Done, JobResult::Blocked, reasons, None, 0.0);
        }
        let Keyed { gathered, key, .. } = match probe.read {
            Read::Keyed(k) => *k,
            Read::Failed(e) => return self.fail(j, e.to_string(), None, None),
            // The plan said so when probed, and an upstream does not change back.
            Read::NotNeeded => return self.skip(j, "an upstream job did not complete".into()),
        };
        let n = self.plan.node_mut(j);
        n.seen_before = latest_key.is_some();
        n.key = Some(key);
        n.components = gathered.components;
        let settled = match settled {
            Some(Err(e)) => {
                self.index_failed("cannot read the cache index", &e);
                return self.skip(j, "the cache index cannot be read".into());
            }
            Some(Ok(fresh)) => self.settle_fresh(j, fresh, latest_key.as_deref()),
            None => false,
        };
        if settled {
            return;
        }
        if self.opts.dry_run {
            return self.would_run(j, &gathered.deps);
        }
        self.enqueue(j, latest_key.as_deref(), gathered.deps);
    }

    /// Finishes `j` when `fresh` says it needs no run (cached, restored, pulled, or so a
    /// dry run says); whether it did.
    fn settle_fresh(&mut self, j: JobId, fresh: Freshness, latest_key: Option<&str>) -> bool {
        let (result, outputs, reasons) = match fresh {
            Freshness::Cached(outputs) => (JobResult::Cached, outputs, vec![]),
            Freshness::Restorable(rec, missing) => {
                let why = |m| format!("output `{m}` missing or changed; it would be restored from the cache");
                (JobResult::Restorable, Arc::new(rec.outputs), missing.into_iter().map(why).collect())
            }
            Freshness::Restored(rec, missing) => {
                let reasons = missing.into_iter().map(|m| format!("restored `{m}`")).collect();
                (JobResult::Restored, Arc::new(rec.outputs), reasons)
            }
            Freshness::Pullable(rec) => {
                let why = vec!["not in the local cache; the remote has it".into()];
                (JobResult::Pullable, Arc::new(rec.outputs), why)
            }
            Freshness::Pulled(rec) => {
                let key = self.plan.node(j).key.clone().expect("keyed above");
                let outputs = Arc::new(rec.outputs.clone());
                self.batch.record(key, rec);
                (JobResult::Pulled, outputs, vec![])
            }
            Freshness::Stale(restore_failed) => {
                if let Some(why) = restore_failed {
                    let id = &self.plan.node(j).id;
                    self.progress.message(&format!("hangar: {id}: {why}; running it again"));
                }
                return false;
            }
        };
        self.plan.node_mut(j).outputs = outputs;
        // A dry run records nothing (`note_latest` knows).
        self.note_latest(j, latest_key);
        self.finish_job(j, Status::Done, result, reasons, None, 0.0);
        true
    }

    /// A dry run: `j` would run; why, and the command it would run.
    fn would_run(&mut self, j: JobId, deps: &[String]) {
        self.plan.node_mut(j).unknown = true;
        let reasons = if self.force[self.plan.stage_of(j).0] {
            vec!["forced with --force".into()]
        } else {
            let n = self.plan.node(j);
            status::explain(self.latest_entry(j).as_ref(), n.key.as_deref(), &n.components)
        };
        let command = dispatch::command_preview(self.p, self.plan.node(j), deps).ok();
        self.finish_job(j, Status::Done, JobResult::WouldRun, reasons, None, 0.0);
        if let Some(r) = self.reports[j.0].as_mut() {
            r.command = command;
        }
    }

    /// Queues `j` to run: its spec rendered, its resources fitted to the pool, and the
    /// files its last record placed noted (those its new outputs may replace; anything
    /// else at its outs must be hangar's, `Publisher::check_owned`).
    fn enqueue(&mut self, j: JobId, latest_key: Option<&str>, deps: Vec<String>) {
        self.seq += 1;
        let places = Places {
            ws: &self.ws,
            staging: self.cache.tmp_dir().join(&self.run_id),
            logs: self.cache.logs_dir().join(&self.run_id),
        };
        let spec = match dispatch::render_spec(self.p, &places, &self.python, self.plan.node(j), self.seq, deps) {
            Ok(spec) => spec,
            Err(e) => return self.fail(j, e.to_string(), None, None),
        };
        let resources = match self.pool.fit(self.plan.node(j).resources) {
            Ok(r) => r,
            Err(m) => return self.fail(j, format!("job `{}` {m}", self.plan.node(j).id), None, None),
        };
        let previous: Vec<String> = latest_key
            .and_then(|k| self.cache.job(k).ok().flatten())
            .map(|r| r.outputs.into_iter().map(|o| o.path).collect())
            .unwrap_or_default();
        if !previous.is_empty() {
            self.previous_outputs.insert(j, previous);
        }
        let n = self.plan.node_mut(j);
        n.resources = resources;
        n.spec = Some(Arc::new(spec));
        n.status = Status::Queued;
        self.queue.push_back(j);
    }

    /// The latest-key entry of job `j` as it stands now.
    fn latest_of(&self, j: JobId) -> Option<(Vec<u8>, LatestEntry)> {
        let n = self.plan.node(j);
        let key = n.key.clone()?;
        Some((Cache::latest_key(&self.scope, &n.id), LatestEntry { key, components: keys::stored(&n.components) }))
    }

    /// Queues the latest-key update of job `j` unless the index already has it.
    fn note_latest(&mut self, j: JobId, previous: Option<&str>) {
        // Asked first: building the entry (its stored components) is most of the cost.
        if self.opts.dry_run || previous.is_some_and(|p| self.plan.node(j).key.as_deref() == Some(p)) {
            return;
        }
        let Some((k, entry)) = self.latest_of(j) else { return };
        self.batch.latest(k, entry);
    }

    fn maybe_commit(&mut self, force: bool) {
        if self.index_error.is_some() {
            // The journal keeps what finished; the next process replays it.
            self.batch.discard();
            return;
        }
        if let Err(e) = self.batch.commit_if_due(self.cache, force) {
            self.index_failed("cannot write the cache index", &e);
        }
    }

    /// Stops the run at the first index failure: going on would re-run every job and
    /// fail to record any of them.
    fn index_failed(&mut self, what: &str, e: &(dyn std::error::Error + 'static)) {
        if self.index_error.is_some() {
            return;
        }
        let failure = IndexFailure::new(what, e);
        self.progress.message(&format!("hangar: {}; stopping", failure.message));
        self.index_error = Some(failure);
        if !self.cancelled {
            self.stopping = true;
            self.executor.cancel_all();
        }
    }
}

/// The reports that exist, in the vector that held them: at 10^5 jobs, collecting them
/// into a growing new one (whose size a `flatten` cannot tell) was a tenth of a no-op run,
/// most of it the kernel zeroing the pages of each bigger copy.
fn in_place(mut reports: Vec<Option<JobReport>>) -> Vec<JobReport> {
    reports.retain(Option::is_some);
    reports.into_iter().map(|r| r.expect("kept above")).collect()
}

/// The workspace files job `n` read (by content) and wrote: the paths of its memo entry.
fn job_paths(n: &Node) -> impl Iterator<Item = &str> {
    let inputs = n.components.iter().filter_map(|(c, _)| match c {
        keys::KeyComponent::Input { path } => Some(path.as_str()),
        _ => None,
    });
    inputs.chain(n.outputs.iter().map(|o| o.path.as_str()))
}
