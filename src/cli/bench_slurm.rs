//! `hangar bench slurm`: submitting N jobs to the cluster on PATH as job arrays, then one
//! `sbatch` per job, through the real Slurm executor. Jobs are submitted held
//! (`--hold`) and cancelled once all have ids, so the figure is submission alone: wall
//! seconds until the last job has its id, and the `sbatch` calls it took.

use super::error::{io_err, CliError};
use hangar_engine::cache::submissions::Ledger;
use hangar_engine::exec::slurm::{self, SlurmConfig, SlurmExecutor};
use hangar_engine::exec::{Executor, JobAction, JobSpec};
use std::sync::Arc;
use std::time::{Duration, Instant};

struct Figures {
    seconds: f64,
    sbatch_calls: usize,
}

fn specs(dir: &std::path::Path, n: usize) -> Result<Vec<JobSpec>, CliError> {
    (0..n)
        .map(|i| {
            let staging = dir.join(format!("tmp/bench/{i}"));
            std::fs::create_dir_all(&staging).map_err(io_err("cannot create the bench's staging folders"))?;
            Ok(JobSpec {
                id: format!("work[{i}]"),
                stage: "work".into(),
                action: JobAction::Shell { script: "true".into() },
                workspace: dir.to_path_buf(),
                staging,
                outs: vec![],
                deps: Default::default(),
                env: vec![],
                log_out: dir.join(format!("logs/work/{i}.out")),
                log_err: dir.join(format!("logs/work/{i}.err")),
                timeout: None,
                resources: Default::default(),
                python_env: None,
                key: format!("bench-{i}"),
            })
        })
        .collect()
}

fn submit_all(cfg: &SlurmConfig, n: usize) -> Result<Figures, CliError> {
    let dir = tempfile::Builder::new()
        .prefix("hangar-bench-slurm-")
        .tempdir_in(std::env::current_dir().map_err(io_err("cannot read the current folder"))?)
        .map_err(io_err("cannot create the bench folder"))?;
    std::fs::create_dir_all(dir.path().join("logs/work")).map_err(io_err("cannot create the bench's logs"))?;
    let specs = specs(dir.path(), n)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(io_err("cannot start the async runtime"))?;
    let exec = Arc::new(SlurmExecutor::new(cfg.clone(), Ledger::new(dir.path())));
    let t0 = Instant::now();
    let seconds = rt.block_on(async {
        let handles: Vec<_> = specs.into_iter().map(|s| tokio::spawn(exec.execute(std::sync::Arc::new(s)))).collect();
        while exec.submitted().len() < n && exec.summary().sbatch_calls < n {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let seconds = t0.elapsed().as_secs_f64();
        exec.cancel_all();
        for h in handles {
            let _ = h.await;
        }
        seconds
    });
    let s = exec.summary();
    if s.tasks_submitted < n {
        return Err(CliError::new("bench", format!("only {} of {n} jobs were submitted", s.tasks_submitted)));
    }
    Ok(Figures { seconds, sbatch_calls: s.sbatch_calls })
}

pub fn run(jobs: usize, json: bool) -> Result<i32, CliError> {
    let hangar = std::env::current_exe().map_err(io_err("cannot find the hangar binary"))?;
    let mut cfg = SlurmConfig::new(hangar);
    cfg.extra = vec!["--hold".into()];
    cfg.poll = Duration::from_secs(2);
    slurm::preflight(&mut cfg).map_err(|e| CliError::new("slurm", e.to_string()))?;
    let arrays = submit_all(&cfg, jobs)?;
    cfg.arrays = false;
    let single = submit_all(&cfg, jobs)?;
    let ratio = single.seconds / arrays.seconds.max(1e-9);
    if json {
        outln!(
            "{}",
            serde_json::json!({
                "jobs": jobs,
                "max_array_size": cfg.max_array_size,
                "arrays": { "seconds": arrays.seconds, "sbatch_calls": arrays.sbatch_calls },
                "one_per_job": { "seconds": single.seconds, "sbatch_calls": single.sbatch_calls },
                "speedup": ratio,
            })
        );
    } else {
        outln!("slurm submission bench: {jobs} jobs (held, then cancelled), MaxArraySize {}", cfg.max_array_size);
        for (name, f) in [("arrays", &arrays), ("one per job", &single)] {
            outln!(
                "  {name:<12} {:>8.2} s  {:>6} sbatch calls  {:>8.0} jobs/s",
                f.seconds,
                f.sbatch_calls,
                jobs as f64 / f.seconds.max(1e-9)
            );
        }
        outln!("  arrays are {ratio:.1}x faster to submit");
    }
    Ok(0)
}
