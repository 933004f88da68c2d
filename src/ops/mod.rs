//! Operations: what the pipeline commands do, as plain functions over typed requests that
//! return typed results, for any front end (the CLI, a test, a service). The CLI parses
//! its arguments, opens what it must (saying on stderr what it recovered), makes one call
//! here and renders the result; nothing here prints.
//!
//! - [`Workspace`]: the workspace, its cache folder and remote settings of one invocation.
//! - [`plan`]: expanding a pipeline and running (or, dry, planning) it on the local or the
//!   Slurm executor; the planned stage graph; the part `--only` selects.
//! - [`run`]: a whole run: scheduled, recorded, stored, `hangar.lock` updated.
//! - [`cluster`]: a cluster run's accounting record.
//! - [`transfer`]: `push` and `pull` of a `hangar.lock` entry's jobs, many at a time.
//! - [`status`]: what a run would do, per stage and job, with why.
//! - [`checkout`]: a recorded run's outputs put back from the cache.
//! - [`compare`]: recorded runs side by side: params, metrics, job keys by stage.
//! - [`store`]: the cache's housekeeping, `gc` and `verify`.
//! - [`report`]: what the HTML report of a run (or of several) reads.
//! - [`bench`]: the orchestrator's benchmarks, through the binary.
//! - [`recorded`]: naming recorded runs by id, unique prefix or name.

pub mod bench;
pub mod checkout;
pub mod cluster;
pub mod compare;
pub mod plan;
pub mod recorded;
pub mod report;
pub mod run;
pub mod status;
pub mod store;
pub mod transfer;

use hangar_engine::cache::objects::LinkMode;
use hangar_engine::pipeline::error::PipelineError;
use hangar_engine::remote::{self, Remote, RemoteConfig, RemoteMode};
use hangar_util::hint::Hint;
use std::path::PathBuf;
use std::sync::Arc;

/// Why an operation failed; each says what to do next ([`Hint`]).
#[derive(Debug, thiserror::Error)]
pub enum OpsError {
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    #[error(transparent)]
    Cache(#[from] hangar_engine::cache::CacheError),
    #[error(transparent)]
    Config(#[from] remote::config::ConfigFileError),
    #[error(transparent)]
    Remote(#[from] remote::RemoteError),
    #[error("{0}")]
    Slurm(String),
    /// The remote stopped answering part way (its first error, as it was classified).
    #[error("{0}")]
    RemoteStopped(String),
    /// The run stopped on its index (`hint`: what to do, which depends on why).
    #[error("{message}")]
    Index { message: String, hint: String },
    #[error("{message}")]
    Usage { message: String, hint: Option<String> },
    #[error("{context}: {source}")]
    Io { context: String, source: std::io::Error },
    /// No recorded run is the one named, or it lacks what the operation needs.
    #[error("{message}")]
    NoRun { message: String, hint: Option<String> },
    /// Some of a run's jobs are no longer in the cache: nothing was changed.
    #[error("{message}")]
    RunGone { message: String, hint: String, run_id: String, missing: Vec<String>, jobs: usize },
    /// The index could not be read (a damaged tree, an I/O error beneath it).
    #[error("cannot read the cache index: {0}")]
    IndexRead(#[source] Box<dyn std::error::Error + Send + Sync>),
    #[error(transparent)]
    Report(#[from] crate::report::ReportError),
    /// A benchmark could not measure what it measures (a run failed or did other work).
    #[error("{0}")]
    Bench(String),
}

impl Hint for OpsError {
    fn hint(&self) -> Option<String> {
        match self {
            OpsError::Pipeline(e) => e.hint(),
            OpsError::Cache(e) => e.hint(),
            OpsError::Config(e) => e.hint(),
            OpsError::Remote(e) => e.hint(),
            OpsError::Index { hint, .. } => Some(hint.clone()),
            OpsError::Usage { hint, .. } => hint.clone(),
            OpsError::RemoteStopped(_) => {
                Some("check the remote (network, credentials) and run the command again".into())
            }
            OpsError::NoRun { hint, .. } => hint.clone(),
            OpsError::RunGone { hint, .. } => Some(hint.clone()),
            OpsError::IndexRead(_) => {
                Some("`hangar verify` checks the store; a run rebuilds what the index lost".into())
            }
            OpsError::Report(e) => e.hint(),
            OpsError::Slurm(_) | OpsError::Io { .. } | OpsError::Bench(_) => None,
        }
    }
}

/// The workspace of one invocation: where jobs run, the cache they use, how outputs are
/// placed, and the remote flags (before the config files).
#[derive(Debug, Clone)]
pub struct Workspace {
    /// Absolute: jobs run with the workspace as their current directory, so a relative
    /// path would point somewhere else inside them.
    pub workspace: PathBuf,
    pub cache_dir: PathBuf,
    pub link: LinkMode,
    /// `--remote` / `HANGAR_REMOTE` and `--remote-mode`, before the config files.
    pub remote_url: Option<String>,
    pub remote_mode: Option<RemoteMode>,
}

impl Workspace {
    /// The remote `url` names, else the config files' (see `remote::config::resolve`).
    pub fn remote_config(&self, url: Option<&str>) -> Result<Option<RemoteConfig>, OpsError> {
        Ok(remote::config::resolve(url, self.remote_mode, &self.workspace)?)
    }

    /// The remote cache configured for this workspace (`None` without one, or with mode
    /// `off`). Opening sends nothing; a bad URL or config file is an error here.
    pub fn remote(&self) -> Result<Option<Arc<Remote>>, OpsError> {
        match self.remote_config(self.remote_url.as_deref())? {
            Some(c) if c.mode != RemoteMode::Off => Ok(Some(Arc::new(Remote::open(&c)?))),
            _ => Ok(None),
        }
    }
}
