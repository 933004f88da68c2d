//! The Slurm executor: each job is one `sbatch` submission whose batch script runs
//! `hangar exec-job <spec.json>` on the compute node (the same code as the local executor,
//! over the shared file system), writing outs into the job's staging directory, which the
//! scheduler on the login node then publishes as for local jobs.
//!
//! - Submission: one `sbatch --parsable` at a time (serialised, so a fan-out of thousands
//!   of jobs makes at most one submission in flight: tens per second, not a storm).
//!   Resources map to `--cpus-per-task`, `--mem` (MB), `--gres=gpu:N` and `--time` (the
//!   job's timeout rounded up to whole minutes: the node-side timeout fires first, Slurm's
//!   limit is the backstop); partition, account and extra `sbatch` flags come from the CLI.
//! - Status: one poller task per executor, one `squeue --states=all -j <all in-flight ids>`
//!   call per poll interval, whatever the number of jobs; ids `squeue` no longer knows are
//!   asked of `sacct` (when accounting is on) in one call, and after a few misses resolved
//!   from the job's result file.
//! - Result: `exec-job` writes `<staging>/.hangar-result.json` (written aside, renamed in)
//!   with the outcome as the local executor saw it (exit code, timeout). A `COMPLETED`
//!   Slurm job without that file is a failure: nothing half-written is trusted.
//! - Cancel: `scancel` of every id submitted and not finished; jobs still being submitted
//!   when the run stops are cancelled as soon as `sbatch` returns their id.
//! - Restart: an orchestrator that was killed (not interrupted: Ctrl-C and SIGTERM cancel
//!   their jobs) does not re-attach. Staging directories are per run and swept when the
//!   cache is next opened, so a new run re-submits what has not been published; a stray
//!   job of the dead run finds its spec gone and exits without writing anything.

use super::builtin::Registry;
use super::local::LocalExecutor;
use super::{Attempt, BoxFuture, Executor, JobSpec, Outcome};
use crate::pipeline::template::shell_quote;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::oneshot;

/// File names inside a job's staging directory.
pub const SPEC_FILE: &str = ".hangar-spec.json";
pub const SCRIPT_FILE: &str = ".hangar-job.sh";
pub const RESULT_FILE: &str = ".hangar-result.json";

/// The shortest poll interval accepted (the rate bound on `squeue` calls).
pub const MIN_POLL: Duration = Duration::from_millis(200);
/// A Slurm client command taking longer than this counts as failed.
const COMMAND_TIMEOUT: Duration = Duration::from_secs(60);
/// Consecutive polls an id may be missing from `squeue` (and `sacct`) before it is
/// resolved from its result file.
const MISSING_POLLS: u32 = 3;
/// Consecutive failed polls (controller unreachable) before every job in flight fails.
const FAILED_POLLS: u32 = 120;

/// What the user configures.
#[derive(Debug, Clone)]
pub struct SlurmConfig {
    pub partition: Option<String>,
    pub account: Option<String>,
    /// Extra `sbatch` flags, passed as given.
    pub extra: Vec<String>,
    pub poll: Duration,
    /// The `hangar` binary the node runs (`std::env::current_exe()`).
    pub hangar: PathBuf,
}

impl SlurmConfig {
    pub fn new(hangar: PathBuf) -> SlurmConfig {
        SlurmConfig { partition: None, account: None, extra: vec![], poll: Duration::from_secs(1), hangar }
    }
}

/// Where a Slurm job stands.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SlurmState {
    Pending,
    Running,
    /// A final state, normalised (`CANCELLED by 0` -> `CANCELLED`).
    Done(String),
}

/// Maps a state word of `squeue %T` or `sacct State`.
pub fn classify(state: &str) -> SlurmState {
    let word = state.split_whitespace().next().unwrap_or("").trim_end_matches('+').to_ascii_uppercase();
    match word.as_str() {
        "PENDING" | "CONFIGURING" | "REQUEUED" | "REQUEUE_FED" | "REQUEUE_HOLD" | "RESV_DEL_HOLD" | "RESIZING" => {
            SlurmState::Pending
        }
        "RUNNING" | "COMPLETING" | "SUSPENDED" | "STOPPED" | "SIGNALING" | "STAGE_OUT" => SlurmState::Running,
        "" => SlurmState::Pending,
        _ => SlurmState::Done(word),
    }
}

/// What `exec-job` leaves in the staging directory.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct JobResult {
    /// `success`, `failed`, `timed_out` or `cancelled`.
    pub outcome: String,
    #[serde(default)]
    pub exit_code: Option<i32>,
    #[serde(default)]
    pub message: String,
    pub host: String,
}

impl JobResult {
    pub fn from_attempt(a: &Attempt) -> JobResult {
        let (outcome, exit_code, message) = match &a.outcome {
            Outcome::Success => ("success", Some(0), String::new()),
            Outcome::Failed { exit_code, message } => ("failed", *exit_code, message.clone()),
            Outcome::TimedOut => ("timed_out", None, String::new()),
            Outcome::Cancelled => ("cancelled", None, String::new()),
        };
        JobResult { outcome: outcome.into(), exit_code, message, host: a.host.clone() }
    }

    pub fn outcome(&self) -> Outcome {
        match self.outcome.as_str() {
            "success" => Outcome::Success,
            "timed_out" => Outcome::TimedOut,
            "cancelled" => Outcome::Cancelled,
            _ => Outcome::Failed { exit_code: self.exit_code, message: self.message.clone() },
        }
    }
}

/// The outcome of Slurm job `id` that ended in `state`, given its result file (if any)
/// and whether this executor cancelled it. `VANISHED` stands for an id Slurm forgot.
pub fn final_outcome(id: &str, state: &str, result: Option<&JobResult>, cancelled_by_us: bool) -> Outcome {
    let failed = |m: String| Outcome::Failed { exit_code: None, message: m };
    match (state, result) {
        ("TIMEOUT" | "DEADLINE", _) => Outcome::TimedOut,
        ("CANCELLED", _) if cancelled_by_us => Outcome::Cancelled,
        ("CANCELLED", _) => failed(format!("Slurm job {id} was cancelled outside hangar (CANCELLED)")),
        ("NODE_FAIL", _) => failed(format!("Slurm job {id}: its node failed (NODE_FAIL)")),
        ("OUT_OF_MEMORY", _) => {
            failed(format!("Slurm job {id} ran out of memory (OUT_OF_MEMORY): raise the stage's resources.mem_mb"))
        }
        ("BOOT_FAIL", _) => failed(format!("Slurm job {id}: its node failed to boot (BOOT_FAIL)")),
        ("PREEMPTED", _) => failed(format!("Slurm job {id} was preempted (PREEMPTED)")),
        ("COMPLETED" | "FAILED" | "VANISHED", Some(r)) => r.outcome(),
        ("COMPLETED", None) => failed(format!(
            "Slurm job {id} completed but left no result file: does the node see the staging directory \
             (the cache must be on a file system shared with the nodes)?"
        )),
        ("FAILED", None) => failed(format!("Slurm job {id} failed before hangar could run the job on its node")),
        ("VANISHED", None) => failed(format!("Slurm job {id} left Slurm's queue without a final state or a result")),
        (other, _) => failed(format!("Slurm job {id} ended in state {other}")),
    }
}

/// `sbatch` flags for a job (everything but the script path).
pub fn sbatch_args(cfg: &SlurmConfig, spec: &JobSpec, slurm_log: &Path) -> Vec<String> {
    let r = spec.resources;
    let mut a = vec![
        "--parsable".to_string(),
        format!("--job-name=hangar:{}", spec.id),
        format!("--chdir={}", spec.workspace.display()),
        format!("--output={}", slurm_log.display()),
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

/// The batch script: runs the spec on the node unless its staging directory is gone (the
/// run that submitted it ended: nothing is written then).
pub fn batch_script(hangar: &Path, spec_file: &Path) -> String {
    let spec = shell_quote(&spec_file.to_string_lossy());
    format!(
        "#!/bin/sh\n# Written by hangar: runs one job on this node.\n\
         if [ ! -f {spec} ]; then\n  echo \"hangar: \"{spec}\" is gone (the run that submitted this job ended)\" >&2\n  exit 3\nfi\n\
         exec {} exec-job {spec}\n",
        shell_quote(&hangar.to_string_lossy()),
    )
}

/// Parses `squeue -h -o '%i|%T|%N'` (or `sacct -n -P -o JobID,State`) lines.
pub fn parse_states(text: &str) -> HashMap<String, (String, String)> {
    let mut m = HashMap::new();
    for line in text.lines() {
        let mut f = line.split('|');
        let (Some(id), Some(state)) = (f.next(), f.next()) else { continue };
        let id = id.trim();
        if id.is_empty() || id.contains('.') {
            continue; // job steps (sacct without -X)
        }
        m.insert(id.to_string(), (state.trim().to_string(), f.next().unwrap_or("").trim().to_string()));
    }
    m
}

/// The job id in `sbatch --parsable` output (`id` or `id;cluster`).
pub fn parse_job_id(stdout: &str) -> Option<String> {
    let line = stdout.lines().map(str::trim).find(|l| !l.is_empty())?;
    let id = line.split(';').next()?.trim();
    (!id.is_empty() && id.chars().all(|c| c.is_ascii_digit() || c == '_')).then(|| id.to_string())
}

/// Whether `prog` is an executable on PATH.
pub fn on_path(prog: &str) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::env::var_os("PATH").is_some_and(|p| {
        std::env::split_paths(&p)
            .any(|d| std::fs::metadata(d.join(prog)).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0))
    })
}

/// Why a Slurm run cannot start ([`preflight`]); each message is the whole text for the user.
#[derive(Debug, thiserror::Error)]
pub enum PreflightError {
    #[error(
        "`{0}` is not on PATH: the Slurm executor needs Slurm's client commands \
         (install slurm-client, or load your cluster's slurm module)"
    )]
    NotOnPath(&'static str),
    #[error("cannot run `scontrol show partition {partition}`: {source}")]
    Scontrol { partition: String, source: std::io::Error },
    /// `known` is what `sinfo` lists (empty when it says nothing).
    #[error(
        "Slurm partition `{partition}` does not exist{}",
        if known.is_empty() { String::new() } else { format!(" (partitions: {})", known.join(", ")) }
    )]
    NoPartition { partition: String, known: Vec<String> },
    /// `scontrol` failed otherwise; `output` is what it printed, trimmed.
    #[error("cannot ask Slurm about partition `{partition}`: {output}")]
    Partition { partition: String, output: String },
}

/// Checks before a run: the client commands exist, the controller answers, and the
/// partition (if one is given) exists.
pub fn preflight(cfg: &SlurmConfig) -> Result<(), PreflightError> {
    for prog in ["sbatch", "squeue", "scancel"] {
        if !on_path(prog) {
            return Err(PreflightError::NotOnPath(prog));
        }
    }
    if let Some(p) = &cfg.partition {
        let out = std::process::Command::new("scontrol")
            .args(["show", "partition", p])
            .output()
            .map_err(|source| PreflightError::Scontrol { partition: p.clone(), source })?;
        if !out.status.success() {
            let err = String::from_utf8_lossy(&out.stderr);
            let text = format!("{}{err}", String::from_utf8_lossy(&out.stdout));
            if text.contains("not found") {
                let known = std::process::Command::new("sinfo")
                    .args(["-h", "-o", "%R"])
                    .output()
                    .map(|o| String::from_utf8_lossy(&o.stdout).split_whitespace().map(str::to_string).collect())
                    .unwrap_or_default();
                return Err(PreflightError::NoPartition { partition: p.clone(), known });
            }
            return Err(PreflightError::Partition { partition: p.clone(), output: text.trim().to_string() });
        }
    }
    Ok(())
}

/// Runs a Slurm client command: (success, stdout, stderr).
async fn slurm_cmd(prog: &str, args: &[String]) -> Result<(bool, String, String), String> {
    let mut cmd = tokio::process::Command::new(prog);
    cmd.args(args).stdin(std::process::Stdio::null()).kill_on_drop(true);
    match tokio::time::timeout(COMMAND_TIMEOUT, cmd.output()).await {
        Err(_) => Err(format!("`{prog}` did not answer in {}s", COMMAND_TIMEOUT.as_secs())),
        Ok(Err(e)) if e.kind() == std::io::ErrorKind::NotFound => {
            Err(format!("`{prog}` is not on PATH: the Slurm executor needs Slurm's client commands"))
        }
        Ok(Err(e)) => Err(format!("cannot run `{prog}`: {e}")),
        Ok(Ok(o)) => Ok((
            o.status.success(),
            String::from_utf8_lossy(&o.stdout).into_owned(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )),
    }
}

/// How a submitted job ended, as the poller saw it.
struct Ended {
    state: String,
    node: String,
}

struct Waiter {
    tx: oneshot::Sender<Ended>,
    node: String,
    missing: u32,
}

#[derive(Default)]
struct State {
    /// In flight: submitted, not yet seen in a final state.
    waiting: HashMap<String, Waiter>,
    cancelled: bool,
    poller: bool,
    /// Every id this executor submitted, in order (for tests and diagnostics).
    submitted: Vec<String>,
}

pub struct SlurmExecutor {
    cfg: Arc<SlurmConfig>,
    state: Arc<Mutex<State>>,
    /// Serialises submissions.
    submit: Arc<tokio::sync::Mutex<()>>,
}

impl SlurmExecutor {
    pub fn new(cfg: SlurmConfig) -> SlurmExecutor {
        SlurmExecutor { cfg: Arc::new(cfg), state: Default::default(), submit: Default::default() }
    }

    /// Ids submitted so far.
    pub fn submitted(&self) -> Vec<String> {
        self.state.lock().unwrap().submitted.clone()
    }
}

/// The file Slurm writes the batch script's own output to (next to the job's logs).
pub fn slurm_log(spec: &JobSpec) -> PathBuf {
    spec.log_err.with_extension("slurm")
}

fn failed(message: String) -> Outcome {
    Outcome::Failed { exit_code: None, message }
}

fn tail(path: &Path, lines: usize) -> String {
    let Ok(text) = std::fs::read_to_string(path) else { return String::new() };
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

fn read_result(path: &Path) -> Option<JobResult> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

async fn run_job(
    cfg: Arc<SlurmConfig>,
    state: Arc<Mutex<State>>,
    submit: Arc<tokio::sync::Mutex<()>>,
    spec: JobSpec,
) -> Attempt {
    let attempt = |outcome, host: String, id: Option<String>| Attempt { outcome, host, executor_id: id };
    let spec_file = spec.staging.join(SPEC_FILE);
    let script = spec.staging.join(SCRIPT_FILE);
    let log = slurm_log(&spec);
    let written = serde_json::to_vec_pretty(&spec)
        .map_err(|e| e.to_string())
        .and_then(|json| std::fs::write(&spec_file, json).map_err(|e| e.to_string()))
        .and_then(|_| std::fs::write(&script, batch_script(&cfg.hangar, &spec_file)).map_err(|e| e.to_string()));
    if let Err(e) = written {
        return attempt(failed(format!("cannot write the job's batch script: {e}")), "slurm".into(), None);
    }
    let mut args = sbatch_args(&cfg, &spec, &log);
    args.push(script.to_string_lossy().into_owned());
    let (rx, id) = {
        let _one_at_a_time = submit.lock().await;
        if state.lock().unwrap().cancelled {
            return attempt(Outcome::Cancelled, "slurm".into(), None);
        }
        let (ok, stdout, stderr) = match slurm_cmd("sbatch", &args).await {
            Ok(r) => r,
            Err(e) => return attempt(failed(e), "slurm".into(), None),
        };
        let id = match (ok, parse_job_id(&stdout)) {
            (true, Some(id)) => id,
            _ => {
                let why = stderr.lines().filter(|l| !l.trim().is_empty()).collect::<Vec<_>>().join("; ");
                let why = if why.is_empty() { stdout.trim().to_string() } else { why };
                return attempt(failed(format!("Slurm refused the job (sbatch): {why}")), "slurm".into(), None);
            }
        };
        let (tx, rx) = oneshot::channel();
        let mut st = state.lock().unwrap();
        st.submitted.push(id.clone());
        if st.cancelled {
            drop(st);
            let _ = std::process::Command::new("scancel").arg(&id).status();
            return attempt(Outcome::Cancelled, "slurm".into(), Some(id));
        }
        st.waiting.insert(id.clone(), Waiter { tx, node: String::new(), missing: 0 });
        if !st.poller {
            st.poller = true;
            tokio::spawn(poll(state.clone(), cfg.poll.max(MIN_POLL)));
        }
        (rx, id)
    };
    let ended = rx.await.unwrap_or(Ended { state: "VANISHED".into(), node: String::new() });
    let result_path = spec.staging.join(RESULT_FILE);
    let mut result = read_result(&result_path);
    if result.is_none() && ended.state == "COMPLETED" {
        // A shared file system may show the node's file a moment late.
        for _ in 0..20 {
            tokio::time::sleep(Duration::from_millis(250)).await;
            result = read_result(&result_path);
            if result.is_some() {
                break;
            }
        }
    }
    let cancelled = state.lock().unwrap().cancelled;
    let mut outcome = final_outcome(&id, &ended.state, result.as_ref(), cancelled);
    if let Outcome::Failed { message, .. } = &mut outcome {
        if result.is_none() {
            let t = tail(&log, 10);
            message.push_str(&format!(" (Slurm's log: {})", log.display()));
            if !t.is_empty() {
                message.push_str(&format!("\n{t}"));
            }
        }
    }
    let host = match (result, ended.node.is_empty()) {
        (Some(r), _) => r.host,
        (None, false) => ended.node,
        (None, true) => "slurm".into(),
    };
    attempt(outcome, host, Some(id))
}

/// The poller: one `squeue` call per interval for every job in flight; ends when none is.
async fn poll(state: Arc<Mutex<State>>, every: Duration) {
    let mut errors = 0u32;
    loop {
        tokio::time::sleep(every).await;
        let ids: Vec<String> = {
            let mut st = state.lock().unwrap();
            if st.waiting.is_empty() {
                st.poller = false;
                return;
            }
            st.waiting.keys().cloned().collect()
        };
        let args = vec![
            "-h".to_string(),
            "--states=all".into(),
            format!("--jobs={}", ids.join(",")),
            "-o".into(),
            "%i|%T|%N".into(),
        ];
        let seen = match slurm_cmd("squeue", &args).await {
            Ok((true, out, _)) => parse_states(&out),
            // Every id unknown (purged): squeue says so and fails.
            Ok((false, _, err)) if err.contains("Invalid job id") => HashMap::new(),
            Ok((false, _, err)) => {
                errors += 1;
                if errors >= FAILED_POLLS {
                    fail_all(&state, &format!("squeue keeps failing: {}", err.trim()));
                }
                continue;
            }
            Err(e) => {
                errors += 1;
                if errors >= FAILED_POLLS {
                    fail_all(&state, &e);
                }
                continue;
            }
        };
        errors = 0;
        let missing: Vec<&String> = ids.iter().filter(|id| !seen.contains_key(*id)).collect();
        let from_sacct = if missing.is_empty() {
            HashMap::new()
        } else {
            let args = vec![
                "-n".to_string(),
                "-P".into(),
                "-X".into(),
                "-o".into(),
                "JobID,State,NodeList".into(),
                format!("--jobs={}", missing.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(",")),
            ];
            match slurm_cmd("sacct", &args).await {
                Ok((true, out, _)) => parse_states(&out),
                _ => HashMap::new(),
            }
        };
        let mut st = state.lock().unwrap();
        for id in &ids {
            let Some(w) = st.waiting.get_mut(id) else { continue };
            let ended = match seen.get(id).or_else(|| from_sacct.get(id)) {
                Some((s, node)) => {
                    if !node.is_empty() && node != "(null)" && node != "None assigned" {
                        w.node = node.clone();
                    }
                    match classify(s) {
                        SlurmState::Done(s) => Some(s),
                        _ => None,
                    }
                }
                None => {
                    w.missing += 1;
                    (w.missing >= MISSING_POLLS).then(|| "VANISHED".to_string())
                }
            };
            if let Some(s) = ended {
                let w = st.waiting.remove(id).expect("present");
                let _ = w.tx.send(Ended { state: s, node: w.node });
            }
        }
    }
}

fn fail_all(state: &Mutex<State>, why: &str) {
    let mut st = state.lock().unwrap();
    for (_, w) in st.waiting.drain() {
        let _ = w.tx.send(Ended { state: format!("UNKNOWN ({why})"), node: w.node });
    }
}

impl Executor for SlurmExecutor {
    fn name(&self) -> &'static str {
        "slurm"
    }

    fn execute(&self, spec: JobSpec) -> BoxFuture<Attempt> {
        Box::pin(run_job(self.cfg.clone(), self.state.clone(), self.submit.clone(), spec))
    }

    fn cancel_all(&self) {
        let ids: Vec<String> = {
            let mut st = self.state.lock().unwrap();
            st.cancelled = true;
            st.waiting.keys().cloned().collect()
        };
        if !ids.is_empty() {
            // The poller sees them CANCELLED and ends their attempts.
            if let Err(e) = std::process::Command::new("scancel").args(&ids).status() {
                eprintln!("hangar: cannot run scancel for Slurm jobs {}: {e}", ids.join(","));
            }
        }
    }
}

/// `hangar exec-job <spec.json>`: runs one job here, as the local executor would, and
/// writes its result file into the staging directory. SIGTERM (scancel, or Slurm's time
/// limit) stops the job's process group. Returns the process exit code.
pub fn exec_job(spec_path: &Path, registry: Arc<Registry>) -> i32 {
    let spec: JobSpec = match std::fs::read(spec_path)
        .map_err(|e| e.to_string())
        .and_then(|b| serde_json::from_slice(&b).map_err(|e| e.to_string()))
    {
        Ok(s) => s,
        Err(e) => {
            eprintln!("hangar exec-job: cannot read the job spec {}: {e}", spec_path.display());
            return 2;
        }
    };
    let rt = match tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("hangar exec-job: cannot start the async runtime: {e}");
            return 2;
        }
    };
    let result_path = spec.staging.join(RESULT_FILE);
    let exec = LocalExecutor::new(registry);
    let attempt = rt.block_on(async {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
        let host = crate::cache::hostname();
        let mut job = exec.execute(spec);
        let sigterm = super::signalled(&mut term);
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
        eprintln!("hangar exec-job: cannot write {}: {e}", result_path.display());
    }
    rt.shutdown_background();
    match attempt.outcome {
        Outcome::Success => 0,
        Outcome::Failed { message, .. } => {
            eprintln!("hangar exec-job: {message}");
            1
        }
        Outcome::TimedOut => {
            eprintln!("hangar exec-job: timed out");
            1
        }
        Outcome::Cancelled => {
            eprintln!("hangar exec-job: cancelled");
            1
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exec::JobAction;
    use crate::pipeline::Resources;

    #[test]
    fn preflight_messages_are_whole_sentences() {
        assert_eq!(
            PreflightError::NotOnPath("sbatch").to_string(),
            "`sbatch` is not on PATH: the Slurm executor needs Slurm's client commands \
             (install slurm-client, or load your cluster's slurm module)"
        );
        let e = |known: &[&str]| PreflightError::NoPartition {
            partition: "gpu".into(),
            known: known.iter().map(|s| s.to_string()).collect(),
        };
        assert_eq!(e(&[]).to_string(), "Slurm partition `gpu` does not exist");
        assert_eq!(e(&["a", "b"]).to_string(), "Slurm partition `gpu` does not exist (partitions: a, b)");
    }

    fn spec(resources: Resources, timeout: Option<Duration>) -> JobSpec {
        JobSpec {
            id: "work[a]".into(),
            stage: "work".into(),
            action: JobAction::Shell { script: "true".into() },
            workspace: "/ws".into(),
            staging: "/ws/cache/tmp/r/1".into(),
            outs: vec![],
            deps: vec![],
            env: vec![],
            log_out: "/ws/cache/logs/r/work/1.out".into(),
            log_err: "/ws/cache/logs/r/work/1.err".into(),
            timeout,
            resources,
            python_env: None,
        }
    }

    #[test]
    fn states_classify() {
        assert_eq!(classify("PENDING"), SlurmState::Pending);
        assert_eq!(classify("CONFIGURING"), SlurmState::Pending);
        assert_eq!(classify("RUNNING"), SlurmState::Running);
        assert_eq!(classify("COMPLETING"), SlurmState::Running);
        for s in ["COMPLETED", "FAILED", "TIMEOUT", "CANCELLED", "NODE_FAIL", "OUT_OF_MEMORY", "PREEMPTED"] {
            assert_eq!(classify(s), SlurmState::Done(s.into()));
        }
        assert_eq!(classify("CANCELLED by 0"), SlurmState::Done("CANCELLED".into()));
        assert_eq!(classify("cancelled+"), SlurmState::Done("CANCELLED".into()));
    }

    #[test]
    fn states_map_to_outcomes() {
        let ok = JobResult { outcome: "success".into(), exit_code: Some(0), message: String::new(), host: "n1".into() };
        let bad =
            JobResult { outcome: "failed".into(), exit_code: Some(3), message: "exited 3".into(), host: "n1".into() };
        let slow = JobResult { outcome: "timed_out".into(), exit_code: None, message: String::new(), host: "n".into() };
        assert_eq!(final_outcome("7", "COMPLETED", Some(&ok), false), Outcome::Success);
        assert!(matches!(final_outcome("7", "COMPLETED", None, false), Outcome::Failed { .. }));
        assert_eq!(
            final_outcome("7", "FAILED", Some(&bad), false),
            Outcome::Failed { exit_code: Some(3), message: "exited 3".into() }
        );
        assert_eq!(final_outcome("7", "FAILED", Some(&slow), false), Outcome::TimedOut);
        assert!(matches!(final_outcome("7", "FAILED", None, false), Outcome::Failed { .. }));
        assert_eq!(final_outcome("7", "TIMEOUT", None, false), Outcome::TimedOut);
        assert_eq!(final_outcome("7", "CANCELLED", None, true), Outcome::Cancelled);
        let Outcome::Failed { message, .. } = final_outcome("7", "CANCELLED", None, false) else { panic!() };
        assert!(message.contains("outside hangar"), "{message}");
        let Outcome::Failed { message, .. } = final_outcome("7", "NODE_FAIL", Some(&ok), false) else { panic!() };
        assert!(message.contains("NODE_FAIL") && message.contains('7'), "{message}");
        let Outcome::Failed { message, .. } = final_outcome("7", "OUT_OF_MEMORY", None, false) else { panic!() };
        assert!(message.contains("mem_mb"), "{message}");
        assert_eq!(final_outcome("7", "VANISHED", Some(&ok), false), Outcome::Success);
        assert!(matches!(final_outcome("7", "VANISHED", None, false), Outcome::Failed { .. }));
        assert!(matches!(final_outcome("7", "SPECIAL_EXIT", Some(&ok), false), Outcome::Failed { .. }));
    }

    #[test]
    fn results_round_trip() {
        for o in [
            Outcome::Success,
            Outcome::TimedOut,
            Outcome::Cancelled,
            Outcome::Failed { exit_code: Some(2), message: "exited with status 2".into() },
        ] {
            let a = Attempt { outcome: o.clone(), host: "n".into(), executor_id: None };
            let r: JobResult =
                serde_json::from_str(&serde_json::to_string(&JobResult::from_attempt(&a)).unwrap()).unwrap();
            assert_eq!(r.outcome(), o);
        }
    }

    #[test]
    fn sbatch_flags_map_resources() {
        let cfg = SlurmConfig::new("/bin/hangar".into());
        let a = sbatch_args(&cfg, &spec(Resources::default(), None), Path::new("/l/1.slurm"));
        assert!(a.contains(&"--parsable".to_string()));
        assert!(a.contains(&"--cpus-per-task=1".to_string()));
        assert!(a.contains(&"--output=/l/1.slurm".to_string()));
        assert!(a.contains(&"--chdir=/ws".to_string()));
        assert!(a.contains(&"--job-name=hangar:work[a]".to_string()));
        assert!(!a.iter().any(|f| f.starts_with("--mem") || f.starts_with("--gres") || f.starts_with("--time")));
        assert!(!a.iter().any(|f| f.starts_with("--partition") || f.starts_with("--account")));

        let mut cfg = cfg;
        cfg.partition = Some("gpu".into());
        cfg.account = Some("lab".into());
        cfg.extra = vec!["--qos=high".into(), "--exclusive".into()];
        let r = Resources { cpus: 8, mem_mb: 16000, gpus: 2 };
        let a = sbatch_args(&cfg, &spec(r, Some(Duration::from_secs(90))), Path::new("/l/1.slurm"));
        for f in [
            "--cpus-per-task=8",
            "--mem=16000M",
            "--gres=gpu:2",
            "--time=2",
            "--partition=gpu",
            "--account=lab",
            "--qos=high",
            "--exclusive",
        ] {
            assert!(a.contains(&f.to_string()), "{f} missing from {a:?}");
        }
        // Extra flags come last (they override).
        assert_eq!(a.last().unwrap(), "--exclusive");
    }

    #[test]
    fn time_limits_round_up_to_minutes() {
        assert_eq!(time_minutes(Duration::from_millis(500)), 1);
        assert_eq!(time_minutes(Duration::from_secs(60)), 1);
        assert_eq!(time_minutes(Duration::from_secs(61)), 2);
        assert_eq!(time_minutes(Duration::from_secs(3600)), 60);
    }

    #[test]
    fn parses_slurm_output() {
        assert_eq!(parse_job_id("1234\n").as_deref(), Some("1234"));
        assert_eq!(parse_job_id("1234;cluster\n").as_deref(), Some("1234"));
        assert_eq!(parse_job_id("Submitted batch job 12"), None);
        assert_eq!(parse_job_id(""), None);
        let m = parse_states("12|RUNNING|n1\n13|PENDING|\n14|CANCELLED by 0|n2\n14.batch|CANCELLED|n2\n");
        assert_eq!(m["12"], ("RUNNING".into(), "n1".into()));
        assert_eq!(m["13"].0, "PENDING");
        assert_eq!(classify(&m["14"].0), SlurmState::Done("CANCELLED".into()));
        assert_eq!(m.len(), 3);
    }

    #[test]
    fn batch_script_quotes_paths() {
        let s = batch_script(Path::new("/opt/my hangar/hangar"), Path::new("/c/tmp/r 1/.hangar-spec.json"));
        assert!(s.starts_with("#!/bin/sh\n"));
        assert!(s.contains("exec '/opt/my hangar/hangar' exec-job '/c/tmp/r 1/.hangar-spec.json'"), "{s}");
        // A workspace path is data in the message too, never a command substitution.
        let s = batch_script(Path::new("/h"), Path::new("/w/$(touch PWNED)/.hangar-spec.json"));
        assert!(s.contains("echo \"hangar: \"'/w/$(touch PWNED)/.hangar-spec.json'\" is gone"), "{s}");
    }
}
