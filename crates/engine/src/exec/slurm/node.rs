//! What runs on the compute node: `hangar exec-job`, which reads its task's spec from the
//! submission's ledger file (or a spec file), runs it with the local executor and writes
//! the result file the orchestrator reads.

use super::*;

pub(super) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, String> {
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    serde_json::from_slice(&bytes).map_err(|e| e.to_string())
}

/// `hangar exec-job --submission <ledger file>`: the task `SLURM_ARRAY_TASK_ID` (0 for a
/// single job) of a recorded submission, run as [`exec_job`] runs a spec. A record or
/// spec that is gone (its run ended and swept it) writes nothing and exits 3.
pub fn exec_submission(ledger_file: &Path, registry: Arc<Registry>) -> i32 {
    let sub: Submission = match read_json(ledger_file) {
        Ok(s) => s,
        Err(e) => {
            hangar_util::errln!("hangar exec-job: the submission record {} is gone or unreadable ({e}): the run that submitted this job ended", ledger_file.display());
            return 3;
        }
    };
    let index = std::env::var("SLURM_ARRAY_TASK_ID").ok().and_then(|v| v.parse::<usize>().ok()).unwrap_or(0);
    let Some(task) = sub.tasks.get(index) else {
        hangar_util::errln!("hangar exec-job: submission {} has no task {index}", sub.token);
        return 2;
    };
    if !task.spec.is_file() {
        hangar_util::errln!("hangar exec-job: {} is gone (the run that submitted this job ended)", task.spec.display());
        return 3;
    }
    exec_job(&task.spec, registry)
}

/// `hangar exec-job <spec.json>`: runs one job here, as the local executor would, and
/// writes its result file into the staging directory. SIGTERM (scancel, or Slurm's time
/// limit) stops the job's process group. Returns the process exit code.
pub fn exec_job(spec_path: &Path, registry: Arc<Registry>) -> i32 {
    let spec: JobSpec = match read_json(spec_path) {
        Ok(s) => s,
        Err(e) => {
            hangar_util::errln!("hangar exec-job: cannot read the job spec {}: {e}", spec_path.display());
            return 2;
        }
    };
    let rt = match tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            hangar_util::errln!("hangar exec-job: cannot start the async runtime: {e}");
            return 2;
        }
    };
    let result_path = spec.staging.join(RESULT_FILE);
    let exec = LocalExecutor::new(registry);
    let attempt = rt.block_on(async {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
        let host = crate::cache::hostname();
        let mut job = exec.execute(Arc::new(spec));
        let sigterm = crate::exec::signalled(&mut term);
        tokio::select! {
            a = &mut job => a,
            _ = sigterm => {
                exec.cancel_all();
                let _ = tokio::time::timeout(Duration::from_secs(2), &mut job).await;
                Attempt { outcome: Outcome::Cancelled, host, executor_id: None }
            }
        }
    });
    let r = JobResult::from_attempt(&attempt);
    let tmp = result_path.with_extension("json.tmp");
    let written = serde_json::to_vec(&r)
        .map_err(std::io::Error::other)
        .and_then(|b| std::fs::write(&tmp, b))
        .and_then(|_| std::fs::rename(&tmp, &result_path));
    if let Err(e) = written {
        hangar_util::errln!("hangar exec-job: cannot write {}: {e}", result_path.display());
    }
    rt.shutdown_background();
    match attempt.outcome {
        Outcome::Success => 0,
        Outcome::Failed { message, .. } => {
            hangar_util::errln!("hangar exec-job: {message}");
            1
        }
        Outcome::TimedOut => {
            hangar_util::errln!("hangar exec-job: timed out");
            1
        }
        Outcome::Cancelled => {
            hangar_util::errln!("hangar exec-job: cancelled");
            1
        }
    }
}
