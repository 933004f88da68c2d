//! The Slurm executor: jobs become `sbatch` submissions whose batch script runs
//! `hangar exec-job --submission <ledger file>` on the compute node (the same code as the
//! local executor, over the shared file system), writing outs into each job's staging
//! directory, which the scheduler on the login node then publishes as for local jobs.
//!
//! - Submission: jobs handed over together (a stage's ready fan-out, or a dynamic one as
//!   its upstreams finish) are collected for a short window ([`SlurmConfig::batch_window`],
//!   extended while more keep arriving), grouped by their `sbatch` flags (stage, resources,
//!   time limit) and submitted as job arrays of at most the cluster's `MaxArraySize` tasks,
//!   `%N`-throttled on request; one `sbatch` at a time. `--no-slurm-arrays` submits one job
//!   per `sbatch` instead. A task that fails fails alone; a retry is a new, smaller array.
//! - Ledger: each submission is written to the cache's [`Ledger`] before `sbatch` runs
//!   (tasks, keys, staging paths, the job name) and again with the id it got, before
//!   anything waits on it. The node reads its task's spec from that file.
//! - Status: one poller task per executor, one `squeue -r --states=all` call per poll for
//!   every array in flight; ids `squeue` no longer knows are asked of `sacct` in one call,
//!   and after a few misses resolved from the task's result file.
//! - Result: `exec-job` writes `<staging>/.hangar-result.json` (written aside, renamed in)
//!   with the outcome as the local executor saw it. A `COMPLETED` Slurm job without that
//!   file is a failure: nothing half-written is trusted.
//! - Re-attach: ledger records found when the executor starts belong to an orchestrator
//!   that is gone (the cache's lock proves it). A job whose key such a record holds is not
//!   submitted again: the executor waits on the recorded task, and when it completed, its
//!   staging directory (kept through the cache's sweep of `tmp/`) becomes this run's, to be
//!   checked and published like any job's. Failed or vanished tasks are submitted afresh.
//!   Records nobody claims are dropped at [`SlurmExecutor::close`] once Slurm says they
//!   ended (still running: kept for the next run).
//! - Cancel: `scancel` of every task submitted and not finished; jobs still queued for
//!   submission when the run stops are answered as cancelled.
//! - Accounting: [`accounting::collect`] after the run (`sacct`, else `scontrol`).

pub mod accounting;
mod node;
mod poll;
mod probes;
mod reattach;
mod script;
mod submit;

pub use node::{exec_job, exec_submission};
use poll::wait_for;
use probes::{is_active, squeue_args, IDS_PER_CALL};
pub use probes::{
    lookup_name, max_array_size, on_path, parse_job_id, parse_states, preflight, task_states, PreflightError,
};
use reattach::{consume_result, reattach};
pub use reattach::{in_flight, InFlight};
pub use script::{batch_script, sbatch_args, time_minutes};
use submit::submitter;

use super::builtin::Registry;
use super::local::LocalExecutor;
use super::{Attempt, BoxFuture, Executor, JobSpec, Outcome};
use crate::cache::submissions::{Ledger, Submission, SubmittedTask};
use crate::pipeline::template::shell_quote;
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::oneshot;

/// File names inside a job's staging directory.
pub(crate) const SPEC_FILE: &str = ".hangar-spec.json";
pub(crate) const RESULT_FILE: &str = ".hangar-result.json";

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
    /// Job arrays (one `sbatch` per batch of jobs), or one `sbatch` per job.
    pub arrays: bool,
    /// `--array=...%N`: at most N tasks of one array run at once.
    pub array_limit: Option<u32>,
    /// Tasks per array: the cluster's `MaxArraySize` ([`preflight`] reads it).
    pub max_array_size: u32,
    /// How long a submission waits for more jobs to join it (longer while they keep coming).
    pub batch_window: Duration,
}

/// Slurm's default `MaxArraySize`.
pub(crate) const DEFAULT_MAX_ARRAY_SIZE: u32 = 1001;
/// The longest a submission waits for more jobs, however many keep arriving.
const MAX_BATCH_WAIT: Duration = Duration::from_secs(2);

impl SlurmConfig {
    pub fn new(hangar: PathBuf) -> SlurmConfig {
        SlurmConfig {
            partition: None,
            account: None,
            extra: vec![],
            poll: Duration::from_secs(1),
            hangar,
            arrays: true,
            array_limit: None,
            max_array_size: DEFAULT_MAX_ARRAY_SIZE,
            batch_window: Duration::from_millis(200),
        }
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
pub(crate) fn classify(state: &str) -> SlurmState {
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
pub(crate) fn final_outcome(id: &str, state: &str, result: Option<&JobResult>, cancelled_by_us: bool) -> Outcome {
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

/// How a submitted task ended, as the poller saw it.
struct Ended {
    state: String,
    node: String,
}

struct Waiter {
    tx: oneshot::Sender<Ended>,
    node: String,
    missing: u32,
}

/// A job waiting to be submitted.
struct Request {
    spec: Arc<JobSpec>,
    tx: oneshot::Sender<Result<Submitted, Attempt>>,
}

/// A job's task, once `sbatch` gave it an id.
struct Submitted {
    id: String,
    token: String,
    index: usize,
    log: PathBuf,
    ended: oneshot::Receiver<Ended>,
}

/// A recorded submission with tasks not yet handed back to a run.
struct Open {
    sub: Submission,
    outstanding: HashSet<usize>,
    /// Recorded by an orchestrator that is gone.
    inherited: bool,
}

#[derive(Default)]
struct State {
    /// In flight: task id -> waiter, until seen in a final state.
    waiting: HashMap<String, Waiter>,
    cancelled: bool,
    poller: bool,
    submitter: bool,
    queue: Vec<Request>,
    /// Every task id this executor submitted, in order.
    submitted: Vec<String>,
    sbatch_calls: usize,
    /// Tasks waited on again after their orchestrator died.
    reattached: Vec<String>,
    open: HashMap<String, Open>,
    /// Inherited tasks by job key: (token, index), the newest submission's.
    inherited: HashMap<String, (String, usize)>,
    seq: u64,
}

impl State {
    /// Task `index` of `token` was handed back: its record goes once all its tasks are.
    fn resolve(&mut self, ledger: &Ledger, token: &str, index: usize) {
        let Some(o) = self.open.get_mut(token) else { return };
        o.outstanding.remove(&index);
        if o.outstanding.is_empty() {
            self.open.remove(token);
            ledger.remove(token);
            let _ = std::fs::remove_file(script_path(ledger, token));
        }
    }
}

fn script_path(ledger: &Ledger, token: &str) -> PathBuf {
    ledger.path_of(token).with_extension("sh")
}

/// What [`SlurmExecutor`] did, for the run record.
#[derive(Debug, Clone, Default)]
pub struct SlurmSummary {
    pub sbatch_calls: usize,
    pub tasks_submitted: usize,
    pub reattached: Vec<String>,
}

pub struct SlurmExecutor {
    cfg: Arc<SlurmConfig>,
    state: Arc<Mutex<State>>,
    ledger: Ledger,
}

impl SlurmExecutor {
    /// An executor recording its submissions in `ledger`; the records already there are
    /// those of a dead orchestrator (the caller holds the cache's lock), to re-attach to.
    pub fn new(cfg: SlurmConfig, ledger: Ledger) -> SlurmExecutor {
        let mut st = State::default();
        for sub in ledger.load() {
            for (i, t) in sub.tasks.iter().enumerate() {
                st.inherited.insert(t.key.clone(), (sub.token.clone(), i));
            }
            let outstanding = (0..sub.tasks.len()).collect();
            st.open.insert(sub.token.clone(), Open { sub, outstanding, inherited: true });
        }
        SlurmExecutor { cfg: Arc::new(cfg), state: Arc::new(Mutex::new(st)), ledger }
    }

    /// Task ids submitted so far.
    pub fn submitted(&self) -> Vec<String> {
        self.state.lock().unwrap().submitted.clone()
    }

    pub fn summary(&self) -> SlurmSummary {
        let st = self.state.lock().unwrap();
        SlurmSummary {
            sbatch_calls: st.sbatch_calls,
            tasks_submitted: st.submitted.len(),
            reattached: st.reattached.clone(),
        }
    }

    /// At the end of a run: inherited records no job of this run claimed are dropped once
    /// Slurm says their tasks ended (their staging goes with the next sweep); tasks still
    /// pending or running keep their record for a later run.
    pub fn close(&self) {
        // Records that never got their id: the name says whether Slurm has them.
        let nameless: Vec<(String, String)> = {
            let st = self.state.lock().unwrap();
            st.open
                .iter()
                .filter(|(_, o)| o.inherited && o.sub.cluster_id.is_none() && !o.outstanding.is_empty())
                .map(|(tok, o)| (tok.clone(), o.sub.job_name.clone()))
                .collect()
        };
        for (tok, name) in nameless {
            match lookup_name(&name) {
                // Never submitted: nothing can write its staging.
                Ok(None) => {
                    let mut st = self.state.lock().unwrap();
                    let all: Vec<usize> =
                        st.open.get(&tok).map(|o| o.outstanding.iter().copied().collect()).unwrap_or_default();
                    for i in all {
                        st.resolve(&self.ledger, &tok, i);
                    }
                }
                Ok(Some(id)) => {
                    let mut st = self.state.lock().unwrap();
                    if let Some(o) = st.open.get_mut(&tok) {
                        o.sub.cluster_id = Some(id);
                        let _ = self.ledger.record(&o.sub);
                    }
                }
                Err(_) => {}
            }
        }
        let unclaimed: Vec<(String, usize, String)> = {
            let st = self.state.lock().unwrap();
            st.open
                .iter()
                .filter(|(_, o)| o.inherited)
                .flat_map(|(tok, o)| {
                    o.outstanding.iter().filter_map(move |&i| o.sub.task_id(i).map(|id| (tok.clone(), i, id)))
                })
                .collect()
        };
        if unclaimed.is_empty() {
            return;
        }
        let ids: Vec<String> = unclaimed.iter().map(|(_, _, id)| id.clone()).collect();
        // Slurm cannot be asked: keep every record (its tasks may be running).
        let Some(states) = task_states(&ids) else { return };
        let mut st = self.state.lock().unwrap();
        for (tok, i, id) in unclaimed {
            let active = states.get(&id).is_some_and(|(s, _)| is_active(s));
            if !active {
                st.resolve(&self.ledger, &tok, i);
            }
        }
    }
}

/// The file Slurm writes a single job's batch output to (next to the job's logs).
pub(crate) fn slurm_log(spec: &JobSpec) -> PathBuf {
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

fn attempt(outcome: Outcome, host: String, id: Option<String>) -> Attempt {
    Attempt { outcome, host, executor_id: id }
}

/// Waits for task `id` to end and reads its outcome from `staging`'s result file.
async fn outcome_of(
    state: &Mutex<State>,
    id: &str,
    ended: oneshot::Receiver<Ended>,
    staging: &Path,
    log: &Path,
) -> (Outcome, String) {
    let ended = ended.await.unwrap_or(Ended { state: "VANISHED".into(), node: String::new() });
    if ended.state == "VANISHED" || ended.state.starts_with("UNKNOWN") {
        // Given up on: make sure it cannot run on beside a retry in the same staging.
        let id = id.to_string();
        let _ = tokio::task::spawn_blocking(move || std::process::Command::new("scancel").arg(&id).output()).await;
    }
    let result_path = staging.join(RESULT_FILE);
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
    let mut outcome = final_outcome(id, &ended.state, result.as_ref(), cancelled);
    if let Outcome::Failed { message, .. } = &mut outcome {
        if result.is_none() {
            let t = tail(log, 10);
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
    (outcome, host)
}

async fn run_job(cfg: Arc<SlurmConfig>, state: Arc<Mutex<State>>, ledger: Ledger, spec: Arc<JobSpec>) -> Attempt {
    if let Some(a) = reattach(&cfg, &state, &ledger, &spec).await {
        return a;
    }
    let (tx, rx) = oneshot::channel();
    {
        let mut st = state.lock().unwrap();
        if st.cancelled {
            return attempt(Outcome::Cancelled, "slurm".into(), None);
        }
        st.queue.push(Request { spec: spec.clone(), tx });
        if !st.submitter {
            st.submitter = true;
            tokio::spawn(submitter(cfg.clone(), state.clone(), ledger.clone()));
        }
    }
    let sub = match rx.await {
        Ok(Ok(sub)) => sub,
        Ok(Err(a)) => return a,
        Err(_) => return attempt(failed("the Slurm submission was dropped".into()), "slurm".into(), None),
    };
    let (mut outcome, host) = outcome_of(&state, &sub.id, sub.ended, &spec.staging, &sub.log).await;
    if outcome == Outcome::Success {
        if let Err(e) = consume_result(&spec.staging) {
            outcome = failed(format!("cannot take the result of Slurm job {}: {e}", sub.id));
        }
    }
    state.lock().unwrap().resolve(&ledger, &sub.token, sub.index);
    attempt(outcome, host, Some(sub.id))
}

impl Executor for SlurmExecutor {
    fn name(&self) -> &'static str {
        "slurm"
    }

    fn execute(&self, spec: Arc<JobSpec>) -> BoxFuture<Attempt> {
        Box::pin(run_job(self.cfg.clone(), self.state.clone(), self.ledger.clone(), spec))
    }

    fn cancel_all(&self) {
        let (ids, queued) = {
            let mut st = self.state.lock().unwrap();
            st.cancelled = true;
            (st.waiting.keys().cloned().collect::<Vec<_>>(), std::mem::take(&mut st.queue))
        };
        for r in queued {
            let _ = r.tx.send(Err(attempt(Outcome::Cancelled, "slurm".into(), None)));
        }
        // The poller sees them CANCELLED and ends their attempts.
        for chunk in ids.chunks(1000) {
            if let Err(e) = std::process::Command::new("scancel").args(chunk).status() {
                hangar_util::errln!("hangar: cannot run scancel for Slurm jobs {}: {e}", chunk.join(","));
            }
        }
    }
}

#[cfg(test)]
mod tests;
