//! Running jobs: the job description handed to an executor, the executor trait (local
//! processes now; a cluster executor needs only a shared file system), built-in stage
//! kinds, resource slots, progress display, and the scheduler that drives it all.

pub mod builtin;
pub(crate) mod envs;
pub mod local;
mod plain_command;
pub mod progress;
pub(crate) mod resources;
pub mod scheduler;
pub mod slurm;

use crate::pipeline::Resources;
use serde::{Deserialize, Serialize};
use std::future::Future;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

/// Everything needed to run one job anywhere that sees the workspace: serialisable, so a
/// remote executor can write it to a file and run `hangar` on it on another host.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JobSpec {
    pub id: String,
    pub stage: String,
    pub action: JobAction,
    /// Working directory of the job: the workspace root.
    pub workspace: PathBuf,
    /// Where the job writes its outs: `staging/<out path>`.
    pub staging: PathBuf,
    /// Declared outs, workspace-relative (a trailing `/` marks a directory).
    pub outs: Vec<String>,
    /// Input files (workspace-relative), in dependency order: shared, since an aggregate's
    /// are 10^5 paths and an attempt clones its spec.
    pub deps: std::sync::Arc<Vec<String>>,
    pub env: Vec<(String, String)>,
    pub log_out: PathBuf,
    pub log_err: PathBuf,
    pub timeout: Option<Duration>,
    pub resources: Resources,
    /// The managed Python environment the job runs in, made ready before it starts.
    #[serde(default)]
    pub python_env: Option<PythonEnvRef>,
    /// The job's key (what a cluster executor re-attaches a dead run's task by); set when
    /// the attempt starts.
    #[serde(default)]
    pub key: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PythonEnvRef {
    pub hash: String,
    /// Absolute path of the requirements file.
    pub requirements: PathBuf,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum JobAction {
    /// A `sh` script.
    Shell { script: String },
    /// A built-in kind with its rendered arguments.
    Builtin { kind: String, with: serde_json::Value },
}

impl JobSpec {
    /// The staging path of out `out`.
    pub fn staged(&self, out: &str) -> PathBuf {
        self.staging.join(out.trim_end_matches('/'))
    }
}

/// How one attempt of a job ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    Success,
    Failed { exit_code: Option<i32>, message: String },
    TimedOut,
    Cancelled,
}

/// The result of one attempt, with where it ran.
#[derive(Debug, Clone)]
pub struct Attempt {
    pub outcome: Outcome,
    pub host: String,
    pub executor_id: Option<String>,
}

pub(crate) type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

/// Runs jobs. The scheduler decides *what* runs; an executor decides *where*, and must
/// leave outputs under the job's staging directory, which the scheduler then publishes.
pub trait Executor: Send + Sync {
    fn name(&self) -> &'static str;
    fn execute(&self, spec: Arc<JobSpec>) -> BoxFuture<Attempt>;
    /// Called once, before the first job of a run starts, on the thread that drives the
    /// run (which lives as long as the process): a run with nothing to execute pays none
    /// of what this sets up.
    fn prepare(&self) {}
    /// Stops every job in flight (Ctrl-C, SIGTERM): each is asked to stop and given a
    /// moment to.
    fn cancel_all(&self);
    /// Stops every job in flight now (a second Ctrl-C or SIGTERM): nothing waits.
    fn kill_all(&self) {
        self.cancel_all()
    }
}

/// Resolves when `sig` delivers (a SIGTERM handler), never when there is none.
pub(crate) async fn signalled(sig: &mut Option<tokio::signal::unix::Signal>) {
    match sig.as_mut() {
        Some(s) => {
            s.recv().await;
        }
        None => std::future::pending().await,
    }
}

/// The last `n` lines of a job's stderr, each as `  | line`, for a failure message.
pub(crate) fn quoted_tail(text: &str, n: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    let start = lines.len().saturating_sub(n);
    lines[start..].iter().map(|l| format!("  | {l}")).collect::<Vec<_>>().join("\n")
}
