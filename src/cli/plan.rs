//! Driving the engine's scheduler for the commands: a run or a dry plan ([`schedule`]),
//! the planned stage graph that `hangar dag` prints and the report draws, and the part of
//! a pipeline that `--only` selects.

use super::context::Env;
use super::error::{io_err, CliError};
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

fn runtime() -> Result<tokio::runtime::Runtime, CliError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(io_err("cannot start the async runtime"))
}

/// Opens the cache while `p`'s jobs are expanded and its run memo read (see
/// [`Scheduler::prepare`]); a cache error comes first, as it would opened alone.
pub fn open_and_prepare<'p>(env: &Env, p: &'p Pipeline) -> Result<(Cache, Prepared<'p>), CliError> {
    let (cache, prepared) = std::thread::scope(|s| {
        let opening = s.spawn(|| env.open_cache_deferred());
        let prepared = Scheduler::prepare(p, &env.workspace, &env.cache_dir);
        (opening.join().unwrap_or_else(|e| std::panic::resume_unwind(e)), prepared)
    });
    Ok((cache?, prepared?))
}

/// Runs (or, dry, plans) `p` on the local executor, or on Slurm when `slurm` is given;
/// `prepared` when [`open_and_prepare`] made it, else it is made here.
pub fn schedule<'p>(
    env: &Env,
    p: &'p Pipeline,
    cache: &Cache,
    prepared: Option<Prepared<'p>>,
    opts: Options,
    slurm: Option<&SlurmConfig>,
) -> Result<RunOutcome, CliError> {
    let prepared = match prepared {
        Some(prepared) => prepared,
        None => Scheduler::prepare(p, &env.workspace, &env.cache_dir)?,
    };
    let registry = hangar_stages::shared_registry();
    let mut cluster = None;
    let executor: Arc<dyn hangar_engine::exec::Executor> = match slurm {
        Some(cfg) if !opts.dry_run => {
            let mut cfg = cfg.clone();
            hangar_engine::exec::slurm::preflight(&mut cfg).map_err(|e| CliError::new("slurm", e.to_string()))?;
            let e = Arc::new(SlurmExecutor::new(cfg, Ledger::new(&cache.dir)));
            cluster = Some(e.clone());
            e
        }
        _ => Arc::new(LocalExecutor::new(registry.clone()).with_processes(cache.processes.clone())),
    };
    let rt = runtime()?;
    let remote = env.remote()?;
    let sched = Scheduler::new(p, cache, prepared, opts, registry, executor)?
        .with_remote(remote)
        .with_recorded_outputs(hangar_engine::lockfile::recorded_outputs(&env.workspace));
    let mut out = rt.block_on(sched.run())?;
    // A built-in abandoned after a cancel or a timeout still runs on its thread; the run
    // is over, so its end is not waited for (dropping the runtime would).
    rt.shutdown_timeout(std::time::Duration::from_millis(100));
    if let Some(slurm) = cluster {
        slurm.close();
        out.cluster = Some(super::cluster::record(p, &out, &slurm.summary()));
    }
    if let Some(failure) = out.index_error {
        let help = if failure.disk_full {
            format!(
                "free space on the disk holding {}, then run again: the jobs that finished are kept in its journal",
                env.cache_dir.display()
            )
        } else {
            format!(
                "run the command again (what an interrupted write left in {} is removed at open, every intact entry kept); `hangar verify --repair` re-checks the object store",
                env.cache_dir.join("index").display()
            )
        };
        return Err(CliError::new("cache_index", failure.message).with_hint(help));
    }
    Ok(out)
}

/// The stage graph with the edges that path deps on produced files add (planned dry:
/// nothing runs or is restored), as `hangar dag` prints it.
pub fn planned_graph(env: &Env, p: &Pipeline, cache: &Cache) -> Result<StageGraph, CliError> {
    let registry = hangar_stages::shared_registry();
    let executor = Arc::new(LocalExecutor::new(registry.clone()));
    let prepared = Scheduler::prepare(p, &env.workspace, &env.cache_dir)?;
    Ok(Scheduler::new(p, cache, prepared, dry_options(0), registry, executor)?.planned_graph())
}

/// The part of `p` that `--only STAGE...` runs: those stages and all they depend on,
/// including dependencies through files another stage produces (as `hangar dag` sees them).
pub fn upstream_of(env: &Env, p: &Pipeline, cache: &Cache, only: &[String]) -> Result<Pipeline, CliError> {
    for name in only {
        if p.stage(name).is_none() {
            let help = pipeline::error::did_you_mean(name, p.stages.iter().map(|s| s.name.as_str()));
            return Err(CliError::usage(format!(
                "--only names no stage `{name}`{}",
                help.map(|h| format!(" (did you mean `{h}`?)")).unwrap_or_default()
            )));
        }
    }
    let g = planned_graph(env, p, cache)?;
    let mut keep = vec![false; p.stages.len()];
    let mut todo: Vec<usize> = only.iter().filter_map(|n| p.stage(n)).map(|s| s.index).collect();
    while let Some(i) = todo.pop() {
        if !std::mem::replace(&mut keep[i], true) {
            todo.extend(g.upstream(i));
        }
    }
    Ok(p.subset(&keep))
}
