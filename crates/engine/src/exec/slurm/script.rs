//! The `sbatch` side of a submission: the flags a job's resources and limits map to, and
//! the batch script that runs `hangar exec-job` on the node.

use super::*;

/// The `sbatch` flags a job shares with the jobs it may be submitted with (everything but
/// the name, the output file, the array and the script): jobs with equal flags form one
/// array. The user's extra flags come last, so they override.
pub fn sbatch_args(cfg: &SlurmConfig, spec: &JobSpec) -> Vec<String> {
    let r = spec.resources;
    let mut a = vec![
        format!("--chdir={}", spec.workspace.display()),
        "--nodes=1".into(),
        "--ntasks=1".into(),
        format!("--cpus-per-task={}", r.cpus.max(1)),
    ];
    if r.mem_mb > 0 {
        a.push(format!("--mem={}M", r.mem_mb));
    }
    if r.gpus > 0 {
        a.push(format!("--gres=gpu:{}", r.gpus));
    }
    if let Some(t) = spec.timeout {
        a.push(format!("--time={}", time_minutes(t)));
    }
    if let Some(p) = &cfg.partition {
        a.push(format!("--partition={p}"));
    }
    if let Some(acc) = &cfg.account {
        a.push(format!("--account={acc}"));
    }
    a.extend(cfg.extra.iter().cloned());
    a
}

/// Slurm time limits are whole minutes: rounded up, at least one.
pub fn time_minutes(t: Duration) -> u64 {
    ((t.as_secs_f64() / 60.0).ceil() as u64).max(1)
}

/// The batch script of a submission: the node finds its task's spec in the ledger file
/// (`exec-job` refuses when the file or the spec is gone: nothing is written then).
pub fn batch_script(hangar: &Path, ledger_file: &Path) -> String {
    format!(
        "#!/bin/sh\n# Written by hangar: runs one task of a submission on this node.\n\
         exec {} exec-job --submission {}\n",
        shell_quote(&hangar.to_string_lossy()),
        shell_quote(&ledger_file.to_string_lossy()),
    )
}
