//! Dispatch: a job that must run becomes a [`JobSpec`] (its templates rendered against
//! its staging directory), and one attempt of it is carried out in a task: its managed
//! Python environment made ready, its staging prepared, the executor called, and on
//! success its outs published. The task reports a [`Finished`] back to the coordinator.

use super::error::JobError;
use super::input_guard::InputGuard;
use super::plan::{vars, JobId, Node};
use crate::cache::publish::{PublishError, Publisher, Staged};
use crate::cache::{JobRecord, LatestEntry, RunInfo};
use crate::exec::envs::{self, EnvManager};
use crate::exec::{Attempt, Executor, JobAction, JobSpec, Outcome, PythonEnvRef};
use crate::pipeline::template::{Mode, TemplateError};
use crate::pipeline::{Action, Pipeline};
use hangar_util::hint::Hint;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::OnceLock;
use std::time::{SystemTime, UNIX_EPOCH};

pub fn now_ms() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_millis() as u64).unwrap_or(0)
}

/// The identities of managed Python environments; the interpreter is asked its version
/// once, when a stage first needs one.
#[derive(Default)]
pub struct PythonEnvs {
    version: OnceLock<Result<String, envs::EnvError>>,
}

impl PythonEnvs {
    /// The environment hash of requirements file `req` (workspace-relative).
    pub fn hash(&self, ws: &Path, req: &str) -> Result<String, JobError> {
        let version = self.version.get_or_init(|| envs::interpreter_version(&envs::interpreter())).clone()?;
        let content =
            std::fs::read(ws.join(req)).map_err(|source| JobError::Requirements { path: req.to_string(), source })?;
        Ok(envs::env_hash(&version, &content))
    }
}

/// Where a run's jobs stage their outs and write their logs.
pub struct Places<'x> {
    pub ws: &'x Path,
    /// `<cache>/tmp/<run id>`.
    pub staging: PathBuf,
    /// `<cache>/logs/<run id>`.
    pub logs: PathBuf,
}

/// The spec of attempt number `seq` of job `n` (unique within the run).
pub fn render_spec(
    p: &Pipeline,
    places: &Places,
    python: &PythonEnvs,
    n: &Node,
    seq: u64,
    deps: Vec<String>,
) -> Result<JobSpec, JobError> {
    let s = &p.stages[n.stage.0];
    let staging = places.staging.join(seq.to_string());
    let staged: Vec<String> =
        n.outs.iter().map(|o| staging.join(o.trim_end_matches('/')).to_string_lossy().into_owned()).collect();
    let deps_file = staging.join(DEPS_FILE).to_string_lossy().into_owned();
    let vars = vars(p, n, &staged, &deps, &deps_file);
    let action = match &s.action {
        Action::Shell(t) => JobAction::Shell { script: vars.render(t, Mode::Shell)? },
        Action::Builtin { kind, with } => JobAction::Builtin { kind: kind.clone(), with: vars.render_with(with)? },
    };
    let env = s
        .env
        .iter()
        .map(|(k, t)| Ok((k.clone(), vars.render(t, Mode::Plain)?)))
        .collect::<Result<_, TemplateError>>()?;
    let logs = places.logs.join(&s.name);
    Ok(JobSpec {
        id: n.id.clone(),
        stage: s.name.clone(),
        action,
        workspace: places.ws.to_path_buf(),
        staging,
        outs: n.outs.clone(),
        deps: Arc::new(deps),
        env,
        log_out: logs.join(format!("{seq}.out")),
        log_err: logs.join(format!("{seq}.err")),
        timeout: s.timeout,
        resources: n.resources,
        python_env: match &s.python_env {
            Some(req) => Some(PythonEnvRef { hash: python.hash(places.ws, req)?, requirements: places.ws.join(req) }),
            None => None,
        },
        key: n.key.clone().unwrap_or_default(),
    })
}

/// What job `n` would run, for a dry run to show: its script with each out at its
/// workspace path (a real attempt writes into a staging folder instead), or the built-in
/// kind with its rendered arguments.
pub fn command_preview(p: &Pipeline, n: &Node, deps: &[String]) -> Result<String, JobError> {
    let s = &p.stages[n.stage.0];
    let outs: Vec<String> = n.outs.iter().map(|o| o.trim_end_matches('/').to_string()).collect();
    let vars = vars(p, n, &outs, deps, DEPS_FILE);
    Ok(match &s.action {
        Action::Shell(t) => vars.render(t, Mode::Plain)?.trim_end().to_string(),
        Action::Builtin { kind, with } => format!("uses {kind} with {}", vars.render_with(with)?),
    })
}

/// A fresh staging directory with the parents of every out (and the out itself for a
/// directory out), and the deps list for `${deps_file}`.
fn prepare_staging(spec: &JobSpec) -> std::io::Result<()> {
    let _ = std::fs::remove_dir_all(&spec.staging);
    std::fs::create_dir_all(&spec.staging)?;
    for o in &spec.outs {
        let staged = spec.staged(o);
        if o.ends_with('/') {
            std::fs::create_dir_all(&staged)?;
        } else if let Some(parent) = staged.parent() {
            std::fs::create_dir_all(parent)?;
        }
    }
    if let Some(parent) = spec.log_out.parent() {
        std::fs::create_dir_all(parent)?;
    }
    // Only a job whose command names `${deps_file}` reads it (one file fewer a job).
    let named = match &spec.action {
        JobAction::Shell { script } => script.contains(DEPS_FILE),
        JobAction::Builtin { with, .. } => with.to_string().contains(DEPS_FILE),
    };
    if !named {
        return Ok(());
    }
    let mut list = spec.deps.join("\n");
    list.push('\n');
    std::fs::write(spec.staging.join(DEPS_FILE), list)
}

/// The staging folder's list of a job's input files, `${deps_file}`.
const DEPS_FILE: &str = ".hangar-deps";

/// How one attempt went, as the coordinator learns it.
pub struct Finished {
    pub job: JobId,
    pub attempt: Attempt,
    /// The record of a published job (already in the journal).
    pub published: Option<Result<JobRecord, PublishError>>,
    /// What to do about a failure found here rather than by the executor (an input that
    /// moved).
    pub hint: Option<String>,
    pub started_ms: u64,
    pub ended_ms: u64,
}

/// Everything one attempt needs, owned, so it can run in a task.
pub struct Dispatch {
    pub job: JobId,
    /// Shared with the job's node (which keeps it for a retry): never copied but for a
    /// job with a Python environment.
    pub spec: Arc<JobSpec>,
    pub key: String,
    /// The job's latest-key entry, journalled with its record.
    pub latest: Option<(String, LatestEntry)>,
    /// The files this job's last record placed (they may be replaced).
    pub previous: Vec<String>,
    /// The key's input files with their hashes: held still across the attempt
    /// ([`InputGuard`]).
    pub inputs: Vec<(String, crate::fingerprint::Hash)>,
    pub outs: Vec<String>,
    pub attempts: u32,
    pub run_id: String,
    pub executor: Arc<dyn Executor>,
    pub publisher: Publisher,
    pub envs: Arc<EnvManager>,
    /// For the parts of files a built-in reads ([`InputGuard::before`]).
    pub registry: Arc<crate::exec::builtin::Registry>,
}

impl Dispatch {
    /// Carries out the attempt and cleans its staging directory.
    pub async fn run(self) -> Finished {
        let Dispatch {
            job,
            mut spec,
            key,
            latest,
            previous,
            inputs,
            outs,
            attempts,
            run_id,
            executor,
            publisher,
            envs,
            registry,
        } = self;
        let started_ms = now_ms();
        let part_of = |rel: &str, abs: &Path| match &spec.action {
            JobAction::Builtin { kind, with } => registry.get(kind).and_then(|b| b.input_part(with, rel, abs)),
            JobAction::Shell { .. } => None,
        };
        let guard = InputGuard::before(&publisher.ws, inputs, &publisher.fingerprints, &part_of);
        let env_ready = python_env_ready(&envs, &mut spec).await;
        let mut hint = guard.as_ref().err().and_then(Hint::hint);
        let mut attempt = match guard.as_ref().map_err(ToString::to_string).and_then(|_| {
            env_ready
                .map_err(|e| format!("cannot set up the job's Python environment: {e}"))
                .and_then(|_| prepare_staging(&spec).map_err(|e| format!("cannot prepare the staging directory: {e}")))
        }) {
            Ok(()) => executor.execute(Arc::clone(&spec)).await,
            Err(message) => Attempt {
                outcome: Outcome::Failed { exit_code: None, message },
                host: crate::cache::hostname(),
                executor_id: None,
            },
        };
        if let (Outcome::Success, Ok(guard)) = (&attempt.outcome, &guard) {
            if let Err(e) = guard.after() {
                hint = e.hint();
                attempt.outcome = Outcome::Failed { exit_code: None, message: e.to_string() };
            }
        }
        let staging = spec.staging.clone();
        let published = if attempt.outcome == Outcome::Success {
            let publish = Publish { spec, key, latest, previous, outs, attempts, run_id, started_ms, publisher };
            Some(publish.run(&attempt).await)
        } else {
            None
        };
        let _ = tokio::task::spawn_blocking(move || std::fs::remove_dir_all(staging)).await;
        Finished { job, attempt, published, hint, started_ms, ended_ms: now_ms() }
    }
}

/// Makes the job's managed Python environment ready (when it has one) and puts it first
/// on the job's `PATH`.
async fn python_env_ready(envs: &EnvManager, spec: &mut Arc<JobSpec>) -> Result<(), String> {
    match spec.python_env.clone() {
        None => Ok(()),
        Some(pe) => envs.ensure(&pe.hash, &pe.requirements).await.map_err(|e| e.to_string()).map(|dir| {
            let path = std::env::var("PATH").unwrap_or_default();
            // The one change an attempt makes to its spec: copied here, for such jobs only.
            let spec = Arc::make_mut(spec);
            spec.env.push(("PATH".into(), format!("{}:{path}", dir.join("bin").display())));
            spec.env.push(("VIRTUAL_ENV".into(), dir.display().to_string()));
        }),
    }
}

/// What publishing a successful attempt needs of its [`Dispatch`], owned: it moves to the
/// publishing thread.
struct Publish {
    spec: Arc<JobSpec>,
    key: String,
    latest: Option<(String, LatestEntry)>,
    previous: Vec<String>,
    outs: Vec<String>,
    attempts: u32,
    run_id: String,
    started_ms: u64,
    publisher: Publisher,
}

impl Publish {
    /// Publishes the staged outs under the key, on a blocking thread, with the record of
    /// `attempt`.
    async fn run(self, attempt: &Attempt) -> Result<JobRecord, PublishError> {
        let Publish { spec, key, latest, previous, outs, attempts, run_id, started_ms, publisher } = self;
        let (host, executor_id) = (attempt.host.clone(), attempt.executor_id.clone());
        // The spec moves to the publishing thread: what the record names is read from it
        // there, not copied.
        let r = tokio::task::spawn_blocking(move || {
            let record = |outputs| JobRecord {
                stage: spec.stage.clone(),
                job: spec.id.clone(),
                outs,
                outputs,
                run: RunInfo {
                    run_id,
                    started_ms,
                    ended_ms: now_ms(),
                    exit_code: Some(0),
                    host,
                    attempts,
                    log_out: spec.log_out.to_string_lossy().into_owned(),
                    log_err: spec.log_err.to_string_lossy().into_owned(),
                    executor_id,
                },
            };
            let staged = Staged { staging: &spec.staging, outs: &spec.outs };
            publisher.publish(staged, &key, latest.as_ref(), &previous, record)
        })
        .await;
        r.unwrap_or_else(|e| Err(PublishError::Panicked(e.to_string())))
    }
}
