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
pub const SPEC_FILE: &str = ".hangar-spec.json";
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
pub const DEFAULT_MAX_ARRAY_SIZE: u32 = 1001;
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
/// partition (if one is given) exists; reads the cluster's `MaxArraySize` into `cfg`.
pub fn preflight(cfg: &mut SlurmConfig) -> Result<(), PreflightError> {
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
    if let Ok(out) = std::process::Command::new("scontrol").args(["show", "config"]).output() {
        if let Some(n) = max_array_size(&String::from_utf8_lossy(&out.stdout)) {
            cfg.max_array_size = n;
        }
    }
    Ok(())
}

/// `MaxArraySize = N` in `scontrol show config` output.
pub fn max_array_size(config: &str) -> Option<u32> {
    config.lines().find_map(|l| {
        let (k, v) = l.split_once('=')?;
        (k.trim() == "MaxArraySize").then(|| v.trim().parse().ok())?
    })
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
    spec: JobSpec,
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

/// Base ids per `squeue`/`sacct` call: command lines stay far below the kernel's limits.
const IDS_PER_CALL: usize = 1000;

/// The `squeue -r` states of the arrays (and jobs) `ids` belong to: task id -> (state,
/// node); `None` when Slurm could not be asked. Tasks Slurm has forgotten are absent.
pub fn task_states(ids: &[String]) -> Option<HashMap<String, (String, String)>> {
    let mut all = HashMap::new();
    for chunk in accounting::distinct_bases(ids).chunks(IDS_PER_CALL) {
        let o = std::process::Command::new("squeue").args(squeue_args(chunk)).output().ok()?;
        let err = String::from_utf8_lossy(&o.stderr);
        if !o.status.success() && !err.contains("Invalid job id") {
            return None;
        }
        all.extend(parse_states(&String::from_utf8_lossy(&o.stdout)));
    }
    Some(all)
}

/// `squeue` asked for every task of the arrays (and jobs) `bases`: `id|state|node` lines.
fn squeue_args(bases: &[String]) -> Vec<String> {
    let jobs = format!("--jobs={}", bases.join(","));
    ["-r", "-h", "--states=all", "-o", "%i|%T|%N", &jobs].map(String::from).to_vec()
}

/// Whether a `squeue`/`sacct` state word is pending or running (not a final state).
fn is_active(state: &str) -> bool {
    !matches!(classify(state), SlurmState::Done(_))
}

/// The array (or job) id Slurm gave the submission named `name`: `squeue`, then `sacct`.
/// `Ok(None)`: neither knows it (it was never submitted); `Err`: Slurm could not be asked.
pub fn lookup_name(name: &str) -> Result<Option<String>, String> {
    let first_id = |out: &[u8]| {
        String::from_utf8_lossy(out)
            .lines()
            .map(|l| accounting::base_id(l.trim()).to_string())
            .find(|l| !l.is_empty() && l.chars().all(|c| c.is_ascii_digit()))
    };
    let name_arg = format!("--name={name}");
    let q = std::process::Command::new("squeue")
        .args(["-h", "--states=all", &name_arg, "-o", "%F"])
        .output()
        .map_err(|e| format!("cannot run squeue: {e}"))?;
    if !q.status.success() {
        return Err(format!("squeue failed: {}", String::from_utf8_lossy(&q.stderr).trim()));
    }
    if let Some(id) = first_id(&q.stdout) {
        return Ok(Some(id));
    }
    let a = std::process::Command::new("sacct")
        .args(["-n", "-X", "-P", "--starttime=now-30days", &name_arg, "-o", "JobID"])
        .output()
        .map_err(|e| format!("cannot run sacct: {e}"))?;
    if !a.status.success() {
        let err = String::from_utf8_lossy(&a.stderr);
        // Without accounting, squeue's answer (MinJobAge) is all there is.
        if err.contains("accounting storage is disabled") {
            return Ok(None);
        }
        return Err(format!("sacct failed: {}", err.trim()));
    }
    Ok(first_id(&a.stdout))
}

/// One in-flight task of a recorded submission, as `hangar status` shows it.
#[derive(Debug, Clone, Serialize)]
pub struct InFlight {
    pub job: String,
    pub stage: String,
    pub executor_id: String,
    pub state: String,
}

/// The recorded tasks Slurm still has pending or running (a dead orchestrator's, which
/// the next run re-attaches to).
pub fn in_flight(ledger: &Ledger) -> Vec<InFlight> {
    let subs = ledger.load();
    let ids: Vec<String> = subs.iter().flat_map(|s| (0..s.tasks.len()).filter_map(move |i| s.task_id(i))).collect();
    let states = task_states(&ids).unwrap_or_default();
    let mut v = vec![];
    for s in &subs {
        for (i, t) in s.tasks.iter().enumerate() {
            let Some(id) = s.task_id(i) else { continue };
            if let Some((state, _)) = states.get(&id).filter(|(st, _)| is_active(st)) {
                v.push(InFlight { job: t.job.clone(), stage: t.stage.clone(), executor_id: id, state: state.clone() });
            }
        }
    }
    v
}

/// The file Slurm writes a single job's batch output to (next to the job's logs).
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

/// Registers a waiter for task `id` (starting the poller if none runs).
fn wait_for(state: &Arc<Mutex<State>>, st: &mut State, id: &str, every: Duration) -> oneshot::Receiver<Ended> {
    let (tx, rx) = oneshot::channel();
    st.waiting.insert(id.to_string(), Waiter { tx, node: String::new(), missing: 0 });
    if !st.poller {
        st.poller = true;
        tokio::spawn(poll(state.clone(), every));
    }
    rx
}

async fn run_job(cfg: Arc<SlurmConfig>, state: Arc<Mutex<State>>, ledger: Ledger, spec: JobSpec) -> Attempt {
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

/// A job whose key a dead orchestrator's record holds: waits on that task instead of
/// submitting it again. `None`: there is none, or it did not succeed (submit afresh).
async fn reattach(cfg: &SlurmConfig, state: &Arc<Mutex<State>>, ledger: &Ledger, spec: &JobSpec) -> Option<Attempt> {
    if spec.key.is_empty() {
        return None;
    }
    let (token, index, task, id) = {
        let mut st = state.lock().unwrap();
        let (token, index) = st.inherited.remove(&spec.key)?;
        let o = st.open.get(&token)?;
        let task = o.sub.tasks.get(index)?.clone();
        (token, index, task, o.sub.task_id(index))
    };
    // Only a staging directory of this cache is ever taken over (a record is data).
    if !ledger.owns_staging(&task.staging) {
        state.lock().unwrap().resolve(ledger, &token, index);
        return None;
    }
    let id = match id {
        Some(id) => Some(id),
        // Recorded, but the orchestrator died before it learnt the id: find it by name.
        None => match find_by_name(ledger, state, &token).await {
            Ok(found) => found.and_then(|()| state.lock().unwrap().open.get(&token).and_then(|o| o.sub.task_id(index))),
            // Submitting again could make two writers of one staging directory.
            Err(why) => {
                let m = format!("cannot tell whether the killed run's Slurm submission of this job exists: {why}");
                return Some(attempt(failed(m), "slurm".into(), None));
            }
        },
    };
    let Some(id) = id else {
        state.lock().unwrap().resolve(ledger, &token, index);
        return None;
    };
    let ended = {
        let mut st = state.lock().unwrap();
        if st.cancelled {
            return Some(attempt(Outcome::Cancelled, "slurm".into(), None));
        }
        wait_for(state, &mut st, &id, cfg.poll.max(MIN_POLL))
    };
    let (outcome, host) = outcome_of(state, &id, ended, &task.staging, &task.log).await;
    let adopted = match &outcome {
        Outcome::Success => adopt(&task, spec).map_err(|e| format!("cannot take over its staging directory: {e}")),
        Outcome::Cancelled => {
            state.lock().unwrap().resolve(ledger, &token, index);
            return Some(attempt(Outcome::Cancelled, host, Some(id)));
        }
        Outcome::Failed { message, .. } => Err(message.clone()),
        Outcome::TimedOut => Err("timed out".into()),
    };
    state.lock().unwrap().resolve(ledger, &token, index);
    match adopted.and_then(|()| consume_result(&spec.staging).map_err(|e| e.to_string())) {
        Ok(()) => {
            state.lock().unwrap().reattached.push(id.clone());
            Some(attempt(Outcome::Success, host, Some(id)))
        }
        Err(why) => {
            hangar_util::errln!(
                "hangar: {} (re-attached Slurm task {id}) did not succeed ({why}); submitting it again",
                spec.id
            );
            let _ = std::fs::remove_dir_all(&task.staging);
            None
        }
    }
}

/// Removes a successful task's result file, durably, before its outputs are published: if
/// this process dies while publishing, a later run finds no result in the (kept) staging
/// directory and runs the job again instead of adopting a half-moved output.
fn consume_result(staging: &Path) -> std::io::Result<()> {
    std::fs::remove_file(staging.join(RESULT_FILE))?;
    std::fs::File::open(staging)?.sync_all()
}

/// Moves a finished inherited task's staging directory (and its logs) to this run's.
fn adopt(task: &SubmittedTask, spec: &JobSpec) -> std::io::Result<()> {
    let old = std::fs::read(&task.spec).ok().and_then(|b| serde_json::from_slice::<JobSpec>(&b).ok());
    if let Some(old) = old {
        let _ = std::fs::copy(&old.log_out, &spec.log_out);
        let _ = std::fs::copy(&old.log_err, &spec.log_err);
    }
    std::fs::remove_dir_all(&spec.staging)?;
    std::fs::rename(&task.staging, &spec.staging)
}

/// The id of submission `token`, which was recorded but not yet given an id when its
/// orchestrator died: asked of Slurm by the job name. `Ok(None)`: never submitted.
async fn find_by_name(ledger: &Ledger, state: &Mutex<State>, token: &str) -> Result<Option<()>, String> {
    let Some(name) = state.lock().unwrap().open.get(token).map(|o| o.sub.job_name.clone()) else {
        return Ok(None);
    };
    let found = tokio::task::spawn_blocking(move || lookup_name(&name)).await.map_err(|e| e.to_string())??;
    let Some(id) = found else { return Ok(None) };
    let mut st = state.lock().unwrap();
    let Some(o) = st.open.get_mut(token) else { return Ok(None) };
    o.sub.cluster_id = Some(id);
    if let Err(e) = ledger.record(&o.sub) {
        hangar_util::errln!("hangar: cannot update the submission record {}: {e}", ledger.path_of(token).display());
    }
    Ok(Some(()))
}

/// Collects the jobs handed over within a short window (longer while more keep coming),
/// then submits them as arrays; ends when the queue stays empty.
async fn submitter(cfg: Arc<SlurmConfig>, state: Arc<Mutex<State>>, ledger: Ledger) {
    loop {
        let started = std::time::Instant::now();
        tokio::time::sleep(cfg.batch_window).await;
        let mut seen = state.lock().unwrap().queue.len();
        while started.elapsed() < MAX_BATCH_WAIT {
            tokio::time::sleep(cfg.batch_window / 2).await;
            let now = state.lock().unwrap().queue.len();
            if now == seen {
                break;
            }
            seen = now;
        }
        let (batch, cancelled) = {
            let mut st = state.lock().unwrap();
            if st.queue.is_empty() {
                st.submitter = false;
                return;
            }
            (std::mem::take(&mut st.queue), st.cancelled)
        };
        if cancelled {
            for r in batch {
                let _ = r.tx.send(Err(attempt(Outcome::Cancelled, "slurm".into(), None)));
            }
            continue;
        }
        // Jobs with the same flags form one array, in the order they came.
        let mut groups: Vec<(Vec<String>, Vec<Request>)> = vec![];
        for r in batch {
            let flags = sbatch_args(&cfg, &r.spec);
            match groups.iter_mut().find(|(f, g)| *f == flags && g[0].spec.stage == r.spec.stage) {
                Some((_, g)) => g.push(r),
                None => groups.push((flags, vec![r])),
            }
        }
        let chunk = if cfg.arrays && cfg.max_array_size > 0 { cfg.max_array_size as usize } else { 1 };
        for (flags, reqs) in groups {
            let mut reqs = reqs.into_iter().peekable();
            while reqs.peek().is_some() {
                let part: Vec<Request> = reqs.by_ref().take(chunk).collect();
                submit(&cfg, &state, &ledger, &flags, part).await;
            }
        }
    }
}

fn now_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as u64).unwrap_or(0)
}

/// One `sbatch` for `reqs` (an array unless arrays are off): recorded in the ledger
/// before and after, then every job is told its task id.
async fn submit(cfg: &SlurmConfig, state: &Arc<Mutex<State>>, ledger: &Ledger, flags: &[String], reqs: Vec<Request>) {
    let fail_all_reqs = |reqs: Vec<Request>, why: String| {
        for r in reqs {
            let _ = r.tx.send(Err(attempt(failed(why.clone()), "slurm".into(), None)));
        }
    };
    // A cluster with MaxArraySize=0 has arrays switched off.
    let array = cfg.arrays && cfg.max_array_size > 0;
    let token = {
        let mut st = state.lock().unwrap();
        st.seq += 1;
        format!("{}-{}-{}", now_ms(), std::process::id(), st.seq)
    };
    let first = &reqs[0].spec;
    // Looked up with `--name`, which splits at commas: only the stage's safe characters.
    let stage: String =
        first.stage.chars().map(|c| if c.is_ascii_alphanumeric() || "_-.".contains(c) { c } else { '_' }).collect();
    let job_name = format!("hangar:{stage}#{token}");
    let log_dir = first.log_err.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut tasks = Vec::with_capacity(reqs.len());
    for (i, r) in reqs.iter().enumerate() {
        let spec_file = r.spec.staging.join(SPEC_FILE);
        let written = serde_json::to_vec_pretty(&r.spec)
            .map_err(std::io::Error::other)
            .and_then(|json| std::fs::write(&spec_file, json));
        if let Err(e) = written {
            return fail_all_reqs(reqs, format!("cannot write the job spec {}: {e}", spec_file.display()));
        }
        let log = if array { log_dir.join(format!("{token}_{i}.slurm")) } else { slurm_log(&r.spec) };
        tasks.push(SubmittedTask {
            job: r.spec.id.clone(),
            stage: r.spec.stage.clone(),
            key: r.spec.key.clone(),
            staging: r.spec.staging.clone(),
            spec: spec_file,
            log,
        });
    }
    let mut sub = Submission {
        token: token.clone(),
        job_name: job_name.clone(),
        cluster_id: None,
        array,
        submitted_ms: now_ms(),
        tasks,
    };
    let ledger_file = match ledger.record(&sub) {
        Ok(p) => p,
        Err(e) => {
            return fail_all_reqs(
                reqs,
                format!("cannot record the Slurm submission in {}: {e}", ledger.path_of(&token).display()),
            )
        }
    };
    let script = script_path(ledger, &token);
    if let Err(e) = std::fs::write(&script, batch_script(&cfg.hangar, &ledger_file)) {
        ledger.remove(&token);
        return fail_all_reqs(reqs, format!("cannot write the batch script {}: {e}", script.display()));
    }
    let mut args = vec!["--parsable".to_string(), format!("--job-name={job_name}")];
    if array {
        args.push(format!("--output={}", log_dir.join(format!("{token}_%a.slurm")).display()));
        let limit = cfg.array_limit.map(|n| format!("%{n}")).unwrap_or_default();
        args.push(format!("--array=0-{}{limit}", reqs.len() - 1));
    } else {
        args.push(format!("--output={}", sub.tasks[0].log.display()));
    }
    args.extend(flags.iter().cloned());
    args.push(script.to_string_lossy().into_owned());
    if state.lock().unwrap().cancelled {
        ledger.remove(&token);
        let _ = std::fs::remove_file(&script);
        for r in reqs {
            let _ = r.tx.send(Err(attempt(Outcome::Cancelled, "slurm".into(), None)));
        }
        return;
    }
    let res = slurm_cmd("sbatch", &args).await;
    state.lock().unwrap().sbatch_calls += 1;
    let id = match res {
        Err(e) => Err(e),
        Ok((ok, stdout, stderr)) => match (ok, parse_job_id(&stdout)) {
            (true, Some(id)) => Ok(id),
            _ => {
                let why = stderr.lines().filter(|l| !l.trim().is_empty()).collect::<Vec<_>>().join("; ");
                let why = if why.is_empty() { stdout.trim().to_string() } else { why };
                Err(format!("Slurm refused the job (sbatch): {why}"))
            }
        },
    };
    let id = match id {
        Ok(id) => id,
        Err(why) => {
            ledger.remove(&token);
            let _ = std::fs::remove_file(&script);
            return fail_all_reqs(reqs, why);
        }
    };
    sub.cluster_id = Some(id.clone());
    if let Err(e) = ledger.record(&sub) {
        // The first record stands: a later run finds the id by the job name.
        hangar_util::errln!("hangar: cannot record Slurm job {id} in {}: {e}", ledger_file.display());
    }
    let mut st = state.lock().unwrap();
    let every = cfg.poll.max(MIN_POLL);
    let ids: Vec<String> = (0..reqs.len()).map(|i| sub.task_id(i).expect("the id is set")).collect();
    st.open.insert(token.clone(), Open { sub: sub.clone(), outstanding: (0..reqs.len()).collect(), inherited: false });
    if st.cancelled {
        drop(st);
        let _ = std::process::Command::new("scancel").arg(&id).status();
        let mut st = state.lock().unwrap();
        for (i, r) in reqs.into_iter().enumerate() {
            st.resolve(ledger, &token, i);
            let _ = r.tx.send(Err(attempt(Outcome::Cancelled, "slurm".into(), Some(ids[i].clone()))));
        }
        return;
    }
    for (i, r) in reqs.into_iter().enumerate() {
        st.submitted.push(ids[i].clone());
        let ended = wait_for(state, &mut st, &ids[i], every);
        let log = sub.tasks[i].log.clone();
        let _ = r.tx.send(Ok(Submitted { id: ids[i].clone(), token: token.clone(), index: i, log, ended }));
    }
}

/// The poller: one `squeue -r` call per interval for every array in flight; ends when
/// nothing is.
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
        let mut seen = HashMap::new();
        let mut error = None;
        for chunk in accounting::distinct_bases(&ids).chunks(IDS_PER_CALL) {
            match slurm_cmd("squeue", &squeue_args(chunk)).await {
                Ok((true, out, _)) => seen.extend(parse_states(&out)),
                // Every id unknown (purged): squeue says so and fails.
                Ok((false, _, err)) if err.contains("Invalid job id") => {}
                Ok((false, _, err)) => error = Some(format!("squeue keeps failing: {}", err.trim())),
                Err(e) => error = Some(e),
            }
        }
        if let Some(e) = error {
            errors += 1;
            if errors >= FAILED_POLLS {
                fail_all(&state, &e);
            }
            continue;
        }
        errors = 0;
        let missing: Vec<&String> = ids.iter().filter(|id| !seen.contains_key(*id)).collect();
        let mut from_sacct = HashMap::new();
        for chunk in missing.chunks(IDS_PER_CALL) {
            let args = vec![
                "-n".to_string(),
                "-P".into(),
                "-X".into(),
                "-o".into(),
                "JobID,State,NodeList".into(),
                format!("--jobs={}", chunk.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(",")),
            ];
            if let Ok((true, out, _)) = slurm_cmd("sacct", &args).await {
                from_sacct.extend(parse_states(&out));
            }
        }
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

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, String> {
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
            deps: Default::default(),
            env: vec![],
            log_out: "/ws/cache/logs/r/work/1.out".into(),
            log_err: "/ws/cache/logs/r/work/1.err".into(),
            timeout,
            resources,
            python_env: None,
            key: "k".into(),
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
        let a = sbatch_args(&cfg, &spec(Resources::default(), None));
        assert!(a.contains(&"--cpus-per-task=1".to_string()));
        assert!(a.contains(&"--chdir=/ws".to_string()));
        // Name, output and array are the submission's, not the job's: equal flags batch.
        assert!(!a
            .iter()
            .any(|f| f.starts_with("--job-name") || f.starts_with("--output") || f.starts_with("--array")));
        assert!(!a.iter().any(|f| f.starts_with("--mem") || f.starts_with("--gres") || f.starts_with("--time")));
        assert!(!a.iter().any(|f| f.starts_with("--partition") || f.starts_with("--account")));

        let mut cfg = cfg;
        cfg.partition = Some("gpu".into());
        cfg.account = Some("lab".into());
        cfg.extra = vec!["--qos=high".into(), "--exclusive".into()];
        let r = Resources { cpus: 8, mem_mb: 16000, gpus: 2 };
        let a = sbatch_args(&cfg, &spec(r, Some(Duration::from_secs(90))));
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
        let s = batch_script(Path::new("/opt/my hangar/hangar"), Path::new("/c/submissions/t 1.json"));
        assert!(s.starts_with("#!/bin/sh\n"));
        assert!(s.contains("exec '/opt/my hangar/hangar' exec-job --submission '/c/submissions/t 1.json'"), "{s}");
        // A cache path is data, never a command substitution.
        let s = batch_script(Path::new("/h"), Path::new("/w/$(touch PWNED)/t.json"));
        assert!(s.contains("--submission '/w/$(touch PWNED)/t.json'"), "{s}");
    }

    #[test]
    fn reads_max_array_size() {
        let conf = "MaxArraySize            = 1001\nMaxJobCount             = 50000\n";
        assert_eq!(max_array_size(conf), Some(1001));
        assert_eq!(max_array_size("MaxJobCount = 3\n"), None);
    }
}
