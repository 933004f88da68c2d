//! Driving the engine's scheduler: a run or a dry plan ([`schedule`]) on the local or the
//! Slurm executor, the planned stage graph that `hangar dag` prints and the report draws,
//! and the part of a pipeline that `--only` selects.

use super::{OpsError, Workspace};
use hangar_engine::cache::submissions::Ledger;
use hangar_engine::cache::Cache;
use hangar_engine::exec::local::LocalExecutor;
use hangar_engine::exec::progress::ProgressMode;
use hangar_engine::exec::scheduler::{Options, Prepared, RunOutcome, Scheduler};
use hangar_engine::exec::slurm::{SlurmConfig, SlurmExecutor};
use hangar_engine::pipeline::dag::StageGraph;
use hangar_engine::pipeline::{self, Pipeline};
use std::sync::Arc;

/// Options of a plan that runs and restores nothing (`status`, `dag`, `--only`).
pub fn dry_options(gpus: u32) -> Options {
    Options {
        jobs: 1,
        gpus,
        keep_going: true,
        force: vec![],
        dry_run: true,
        progress: ProgressMode::Quiet,
        partial: false,
    }
}

fn runtime() -> Result<tokio::runtime::Runtime, OpsError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|source| OpsError::Io { context: "cannot start the async runtime".into(), source })
}

/// Opens the cache with `open` while `p`'s jobs are expanded and its run memo read (see
/// [`Scheduler::prepare_to_run`], or [`Scheduler::prepare`] for a dry run); a cache error
/// comes first, as it would opened alone. The cache's index starts opening as soon as
/// preparing shows the run needs it.
pub fn open_and_prepare<'p, E: From<OpsError> + Send>(
    ws: &Workspace,
    p: &'p Pipeline,
    dry_run: bool,
    open: impl FnOnce() -> Result<Cache, E> + Send,
) -> Result<(Cache, Prepared<'p>), E> {
    let (cache, prepared) = std::thread::scope(|s| {
        // Made in the scope: a panic while preparing drops the sender, so the thread ends.
        let (needed, index_needed) = std::sync::mpsc::channel::<()>();
        let opening = s.spawn(move || {
            let cache = open();
            // The signal, or preparing over without one (the sender dropped).
            if let (Ok(cache), Ok(())) = (&cache, index_needed.recv()) {
                cache.open_index_in_background();
            }
            cache
        });
        let prepared = match dry_run {
            true => Scheduler::prepare(p, &ws.workspace, &ws.cache_dir),
            false => Scheduler::prepare_to_run(p, &ws.workspace, &ws.cache_dir, &|| {
                let _ = needed.send(());
            }),
        };
        drop(needed);
        (opening.join().unwrap_or_else(|e| std::panic::resume_unwind(e)), prepared)
    });
    Ok((cache?, prepared.map_err(OpsError::from)?))
}

/// Runs (or, dry, plans) `p` on the local executor, or on Slurm when `slurm` is given;
/// `prepared` when [`open_and_prepare`] made it, else it is made here.
pub fn schedule<'p>(
    ws: &Workspace,
    p: &'p Pipeline,
    cache: &Cache,
    prepared: Option<Prepared<'p>>,
    opts: Options,
    slurm: Option<&SlurmConfig>,
) -> Result<RunOutcome, OpsError> {
    let prepared = match prepared {
        Some(prepared) => prepared,
        None => Scheduler::prepare(p, &ws.workspace, &ws.cache_dir)?,
    };
    let registry = hangar_stages::shared_registry();
    let mut cluster = None;
    let executor: Arc<dyn hangar_engine::exec::Executor> = match slurm {
        Some(cfg) if !opts.dry_run => {
            let mut cfg = cfg.clone();
            hangar_engine::exec::slurm::preflight(&mut cfg).map_err(|e| OpsError::Slurm(e.to_string()))?;
            let e = Arc::new(SlurmExecutor::new(cfg, Ledger::new(&cache.dir)));
            cluster = Some(e.clone());
            e
        }
        _ => Arc::new(LocalExecutor::new(registry.clone()).with_processes(cache.processes.clone())),
    };
    let rt = runtime()?;
    let remote = ws.remote()?;
    let sched = Scheduler::new(p, cache, prepared, opts, registry, executor)?
        .with_remote(remote)
        .with_recorded_outputs(hangar_engine::lockfile::recorded_outputs(&ws.workspace));
    let mut out = rt.block_on(sched.run())?;
    // A built-in abandoned after a cancel or a timeout still runs on its thread; the run
    // is over, so its end is not waited for (dropping the runtime would).
    rt.shutdown_timeout(std::time::Duration::from_millis(100));
    if cluster.is_none() {
        // Every job's process has ended (a shell job is waited for, even cancelled).
        cache.processes.close();
    }
    if let Some(slurm) = cluster {
        slurm.close();
        out.cluster = Some(super::cluster::record(p, &out, &slurm.summary()));
    }
    if let Some(failure) = out.index_error {
        let help = if failure.disk_full {
            format!(
                "free space on the disk holding {}, then run again: the jobs that finished are kept in its journal",
                ws.cache_dir.display()
            )
        } else {
            format!(
                "run the command again (what an interrupted write left in {} is removed at open, every intact entry kept); `hangar verify --repair` re-checks the object store",
                ws.cache_dir.join("index").display()
            )
        };
        return Err(OpsError::Index { message: failure.message, hint: help });
    }
    Ok(out)
}

/// The stage graph with the edges that path deps on produced files add (planned dry:
/// nothing runs or is restored, no scheduler is made), as `hangar dag` prints it, and the
/// expansion's warnings.
pub fn planned_graph(ws: &Workspace, p: &Pipeline) -> Result<(StageGraph, Vec<String>), OpsError> {
    Ok(Scheduler::prepare(p, &ws.workspace, &ws.cache_dir)?.planned_graph()?)
}

/// The part of `p` that `--only STAGE...` runs: those stages and all they depend on,
/// including dependencies through files another stage produces (as `hangar dag` sees them).
pub fn upstream_of(ws: &Workspace, p: &Pipeline, only: &[String]) -> Result<Pipeline, OpsError> {
    for name in only {
        if p.stage(name).is_none() {
            let help = pipeline::error::did_you_mean(name, p.stages.iter().map(|s| s.name.as_str()));
            return Err(OpsError::Usage {
                message: format!(
                    "--only names no stage `{name}`{}",
                    help.map(|h| format!(" (did you mean `{h}`?)")).unwrap_or_default()
                ),
                hint: Some("`hangar dag` lists the stages".into()),
            });
        }
    }
    // The run that follows warns of what its part expands to.
    let (g, _) = planned_graph(ws, p)?;
    let mut keep = vec![false; p.stages.len()];
    let mut todo: Vec<usize> = only.iter().filter_map(|n| p.stage(n)).map(|s| s.index).collect();
    while let Some(i) = todo.pop() {
        if !std::mem::replace(&mut keep[i], true) {
            todo.extend(g.upstream(i));
        }
    }
    Ok(p.subset(&keep))
}
