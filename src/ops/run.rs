//! A whole run: the pipeline (or the part `--only` names) scheduled on the local or the
//! Slurm executor (the scheduler stores the run's job set), its run record built and
//! stored in the cache, and `hangar.lock` updated (not for a dry run).

use super::{plan, OpsError, Workspace};
use hangar_engine::cache::runs::{round_millis, Counts, Failure, Provenance, RunRecord, WouldRun};
use hangar_engine::cache::Cache;
use hangar_engine::exec::scheduler::{JobReport, JobResult, Options, RunOutcome};
use hangar_engine::exec::slurm::SlurmConfig;
use hangar_engine::lockfile;
use hangar_engine::pipeline::overrides::Override;
use hangar_engine::pipeline::Pipeline;

/// What to run and how.
pub struct RunRequest {
    /// These stages and what they depend on (empty: all).
    pub only: Vec<String>,
    pub sched: Options,
    /// Run on Slurm instead of here.
    pub slurm: Option<SlurmConfig>,
    /// The run's name, for `log`, `compare`, `checkout` and gc's roots.
    pub name: Option<String>,
    /// The params overrides the pipeline was loaded with, for the record.
    pub overrides: Vec<Override>,
}

/// What a run did.
pub struct RunResult {
    /// As stored in the cache (and printed by `hangar run --json`).
    pub record: RunRecord,
    pub outcome: RunOutcome,
    /// `hangar.lock` could not be written: the run stands, the lock file says what it said.
    pub lock_error: Option<std::io::Error>,
    /// The cache the run used: close it ([`Cache::close`]) once the result is shown, as
    /// a large index is checkpointed then.
    pub cache: Cache,
}

impl RunResult {
    /// The process exit code the run ends with: 130 cancelled, 1 a job failed, else 0.
    pub fn exit_code(&self) -> i32 {
        if self.record.cancelled {
            130
        } else if self.record.jobs.failed > 0 {
            1
        } else {
            0
        }
    }
}

/// Runs `full` as `req` says, with the cache `open` opens (while the jobs are expanded,
/// for a whole run).
pub fn run<E: From<OpsError> + Send>(
    ws: &Workspace,
    full: &Pipeline,
    req: RunRequest,
    open: impl FnOnce() -> Result<Cache, E> + Send,
) -> Result<RunResult, E> {
    // `--only` needs the cache to choose the jobs; a whole run expands them while it opens.
    let only;
    let (cache, p, prepared) = if req.only.is_empty() {
        let (cache, prepared) = plan::open_and_prepare(ws, full, req.sched.dry_run, open)?;
        (cache, full, Some(prepared))
    } else {
        let cache = open()?;
        // Choosing the jobs reads the index: a damaged one is this command's error now.
        cache.open_index().map_err(OpsError::from)?;
        only = plan::upstream_of(ws, full, &req.only)?;
        (cache, &only, None)
    };
    let outcome = plan::schedule(ws, p, &cache, prepared, req.sched, req.slurm.as_ref())?;
    let mut record = record(ws, full, p, &outcome);
    record.name = req.name;
    record.overrides =
        req.overrides.iter().map(|ov| (ov.key.clone(), serde_json::to_value(&ov.value).unwrap_or_default())).collect();
    let mut lock_error = None;
    if !record.dry_run {
        // The run happened whatever becomes of its record: a record or lockfile that cannot
        // be written does not fail it.
        let _ = cache.store_run(&record);
        // The scheduler stored the run's job set; without it the entry cannot be tied to one.
        let locked = match &outcome.job_set {
            Some(h) => lockfile::update(&ws.workspace, &cache, &outcome, h, req.only.is_empty()),
            None => Err(std::io::Error::other("the run's job set was not recorded")),
        };
        lock_error = locked.err();
    }
    Ok(RunResult { record, outcome, lock_error, cache })
}

/// Counts `j` in `c`.
fn tally(c: &mut Counts, j: &JobReport) {
    c.total += 1;
    if j.result == JobResult::Ran {
        c.wall_s += j.wall_s;
    }
    match j.result {
        JobResult::Ran => c.ran += 1,
        JobResult::Cached | JobResult::Restorable => c.cached += 1,
        JobResult::Restored => c.restored += 1,
        JobResult::Pulled => c.pulled += 1,
        JobResult::Pullable => c.pullable += 1,
        JobResult::Failed => c.failed += 1,
        JobResult::Skipped => c.skipped += 1,
        JobResult::WouldRun | JobResult::Blocked => c.would_run += 1,
    }
}

fn would_run(j: &JobReport) -> bool {
    matches!(j.result, JobResult::WouldRun | JobResult::Blocked)
}

/// `hangar run summary` or `hangar run build/summary.txt`, read as make and Snakemake read
/// a target: an argument that is no pipeline file but names a stage of the default
/// pipeline, or a path one of its stages writes, is built as `--only STAGE` builds it (the
/// stage and what it needs). A word that is neither gets a did-you-mean. `None`: the
/// argument is a pipeline file.
/// The record of `out`, a run of `p`: counts, failures, and the metrics it produced (a dry
/// run: the jobs it would run instead); `full` is the pipeline `p` is part of (`--only`).
fn record(ws: &Workspace, full: &Pipeline, p: &Pipeline, out: &RunOutcome) -> RunRecord {
    let mut jobs = Counts::default();
    let mut stages: indexmap::IndexMap<String, Counts> =
        p.stages.iter().map(|s| (s.name.clone(), Counts::default())).collect();
    for j in &out.jobs {
        tally(&mut jobs, j);
        // The scheduler reports jobs of the pipeline's stages only.
        if let Some(c) = stages.get_mut(&j.stage) {
            tally(c, j);
        }
    }
    let failures = out
        .jobs
        .iter()
        .filter(|j| j.result == JobResult::Failed)
        .map(|j| Failure {
            job: j.job.clone(),
            stage: j.stage.clone(),
            message: j.reasons.first().cloned().unwrap_or_default(),
            log: j.log_err.clone(),
            hint: j.hint.clone(),
        })
        .collect();
    let dry = out.dry_run;
    RunRecord {
        run_id: out.run_id.clone(),
        pipeline: out.pipeline.clone(),
        dry_run: dry,
        cancelled: out.cancelled,
        jobs,
        stages,
        wall_s: round_millis(out.wall_s),
        failures,
        metrics: (!dry).then(|| {
            let stages: Vec<&str> = p.stages.iter().map(|s| s.name.as_str()).collect();
            hangar_engine::metrics::collect_made(&ws.workspace, full, &stages, out)
        }),
        name: None,
        overrides: Default::default(),
        remote: out.remote.clone(),
        cluster: out.cluster.clone(),
        provenance: Some(Provenance {
            host: hangar_engine::cache::hostname(),
            hangar: env!("CARGO_PKG_VERSION").into(),
            pipeline_hash: std::fs::read(&full.file)
                .map(|b| hangar_engine::fingerprint::hash_bytes(&b).to_hex().to_string())
                .unwrap_or_default(),
        }),
        would_run: dry.then(|| {
            out.jobs
                .iter()
                .filter(|j| would_run(j))
                .map(|j| WouldRun { job: j.job.clone(), reasons: j.reasons.clone(), command: j.command.clone() })
                .collect()
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hangar_engine::cache::objects::LinkMode;
    use hangar_engine::exec::progress::ProgressMode;

    fn request() -> RunRequest {
        let sched = Options {
            jobs: 2,
            gpus: 0,
            keep_going: false,
            force: vec![],
            dry_run: false,
            progress: ProgressMode::Quiet,
            partial: false,
        };
        RunRequest { only: vec![], sched, slurm: None, name: Some("lib".into()), overrides: vec![] }
    }

    /// A front end other than the CLI runs a pipeline with one call: the record, the
    /// stored run and `hangar.lock` are the ones `hangar run` makes, and a second call is
    /// a no-op.
    #[test]
    fn a_library_caller_runs_a_pipeline_in_one_call() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().canonicalize().unwrap();
        std::fs::write(root.join("in.txt"), "hello\n").unwrap();
        let yaml = "stages:\n  a:\n    run: tr a-z A-Z < in.txt > ${out}\n    outs: [build/a.txt]\n  b:\n    deps: [a]\n    run: cat ${deps} ${deps} > ${out}\n    outs: [build/b.txt]\n";
        std::fs::write(root.join("p.yaml"), yaml).unwrap();
        let ws = Workspace {
            workspace: root.clone(),
            cache_dir: root.join("cache"),
            link: LinkMode::Copy,
            remote_url: None,
            remote_mode: None,
        };
        let registry = hangar_stages::shared_registry();
        let p = hangar_engine::pipeline::load_with(&root.join("p.yaml"), &root, registry.as_ref(), &[]).unwrap();
        let open = || -> Result<Cache, OpsError> {
            let mut c = Cache::open(&ws.cache_dir)?;
            c.hold_workspace(&ws.workspace)?;
            Ok(c)
        };
        let r = run(&ws, &p, request(), open).unwrap();
        assert_eq!((r.record.jobs.ran, r.record.jobs.failed, r.exit_code()), (2, 0, 0));
        assert_eq!(r.record.name.as_deref(), Some("lib"));
        assert!(r.lock_error.is_none());
        assert_eq!(std::fs::read_to_string(root.join("build/b.txt")).unwrap(), "HELLO\nHELLO\n");
        let lock = lockfile::Lockfile::read(&root);
        assert_eq!(lock.pipelines[&p.id].stages.len(), 2, "hangar.lock names both stages");
        assert_eq!(r.cache.read_runs().len(), 1, "the run is stored");
        r.cache.close();
        let again = run(&ws, &p, request(), open).unwrap();
        assert_eq!((again.record.jobs.ran, again.record.jobs.cached), (0, 2));
    }
}
