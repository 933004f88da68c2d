//! What every pipeline command starts from: the workspace and cache directory of this
//! invocation ([`Env`]), opening the cache, loading a pipeline, and the domain preflight.

use super::args::{Cli, RemoteArgs};
use super::error::{io_err, CliError};
use crate::ops::Workspace;
use hangar_engine::cache::Cache;
use hangar_engine::pipeline::overrides::Override;
use hangar_engine::pipeline::{self, Pipeline};
use hangar_engine::remote::{Remote, RemoteConfig};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// What makes a folder a workspace root: its config file, its lock file, or a hangar
/// cache in it. The nearest folder from the current one up that holds one is the
/// workspace (as git looks for `.git`); with none, the current folder is (a first run
/// makes it one). A new workspace inside another starts with an empty `.hangar.yaml`.
pub const WORKSPACE_MARKERS: [&str; 3] = [".hangar.yaml", "hangar.lock", "cache/lock"];

/// The nearest folder from `start` up that holds a [`WORKSPACE_MARKERS`] entry.
pub fn find_workspace(start: &Path) -> Option<PathBuf> {
    start.ancestors().find(|d| WORKSPACE_MARKERS.iter().any(|m| d.join(m).exists())).map(Path::to_path_buf)
}

/// The global flags, resolved: the operations' [`Workspace`] (reached through `Deref`:
/// `env.workspace`, `env.cache_dir`) and how to print.
pub struct Env {
    pub ws: Workspace,
    pub json: bool,
}

impl std::ops::Deref for Env {
    type Target = Workspace;

    fn deref(&self) -> &Workspace {
        &self.ws
    }
}

impl Env {
    /// Resolves `-C` (which must exist: the command runs as if started there, as git's and
    /// cargo's `-C`), finds the workspace from there up ([`find_workspace`]) and resolves
    /// `--cache-dir` against the current directory.
    pub fn new(cli: &Cli) -> Result<Env, CliError> {
        if let Some(w) = &cli.workspace {
            std::env::set_current_dir(w).map_err(|e| {
                CliError::new("io", format!("cannot use workspace `{}`: {e}", w.display()))
                    .with_hint("-C names an existing folder")
            })?;
        }
        let cwd = std::env::current_dir().map_err(io_err("cannot read the current directory"))?;
        let cwd = std::fs::canonicalize(&cwd).unwrap_or(cwd);
        let workspace = find_workspace(&cwd).unwrap_or_else(|| cwd.clone());
        let cache_dir = cli.cache_dir.as_ref().map(|c| cwd.join(c)).unwrap_or_else(|| workspace.join("cache"));
        let ws = Workspace { workspace, cache_dir, link: cli.link, remote_url: None, remote_mode: None };
        Ok(Env { ws, json: cli.json })
    }

    /// Opens the cache with this invocation's link mode, saying what it recovered from a
    /// killed run (stderr: stdout may be JSON), and its index: a damaged one is this
    /// command's error.
    pub fn open_cache(&self) -> Result<Cache, CliError> {
        let cache = self.open_cache_deferred()?;
        cache.open_index()?;
        Ok(cache)
    }

    /// The cache for a command that only reads it (`status`, `log`, `compare`,
    /// `report`): a snapshot of its index, whoever holds it, the lock never taken (see
    /// `cache::snapshot`): such a command never waits for a run, nor makes one fail.
    pub fn open_cache_to_read(&self) -> Result<Cache, CliError> {
        let mut cache = Cache::open_to_read(&self.cache_dir)?;
        cache.objects.mode = self.link;
        if let Some(holder) = cache.snapshot_of() {
            hangar_util::errln!("hangar: a run holds the cache ({holder}): reading its index as of now");
        }
        cache.open_index()?;
        Ok(cache)
    }

    /// [`Env::open_cache`] with the index left to open when the run first reads it: a run
    /// whose memo decides every job never does.
    pub fn open_cache_deferred(&self) -> Result<Cache, CliError> {
        let mut cache = Cache::open(&self.cache_dir)?;
        cache.hold_workspace(&self.workspace)?;
        cache.objects.mode = self.link;
        if let Some(line) = cache.recovery.describe() {
            hangar_util::errln!("{line}");
        }
        Ok(cache)
    }

    /// This command's `--remote`/`--remote-mode` (and their variables).
    pub fn with_remote(mut self, r: &RemoteArgs) -> Env {
        self.ws.remote_url = r.remote.clone().filter(|u| !u.is_empty());
        self.ws.remote_mode = r.remote_mode;
        self
    }

    fn open_remote(cfg: &RemoteConfig) -> Result<Arc<Remote>, CliError> {
        Ok(Arc::new(Remote::open(cfg).map_err(|e| CliError::from_hinted("remote", &e))?))
    }

    /// The remote, required (`push`, `pull`, `gc --remote`: explicit, so whatever the
    /// configured mode). `gc --remote` without a URL takes HANGAR_REMOTE's, as the
    /// other commands' `--remote` does.
    pub fn require_remote(&self) -> Result<Arc<Remote>, CliError> {
        let url = self.remote_url.clone().or_else(|| std::env::var("HANGAR_REMOTE").ok().filter(|u| !u.is_empty()));
        let Some(cfg) = self.ws.remote_config(url.as_deref())? else {
            return Err(CliError::usage("no remote cache is configured").with_hint(
                "pass --remote s3://bucket/prefix (or file:///folder), set HANGAR_REMOTE, or write `remote: { url: ... }` into .hangar.yaml",
            ));
        };
        Env::open_remote(&cfg)
    }

    /// Loads and validates the pipeline file `path` (relative to the workspace).
    pub fn load(&self, path: &Path) -> Result<Pipeline, CliError> {
        self.load_with(path, &[])
    }

    /// [`Env::load`] with `params` overridden (`hangar run --set`).
    pub fn load_with(&self, path: &Path, overrides: &[Override]) -> Result<Pipeline, CliError> {
        let registry = hangar_stages::shared_registry();
        let file = self.locate(path);
        Ok(pipeline::load_with(&file, &self.workspace, registry.as_ref(), overrides)?)
    }

    /// Where a path the user gave lies: relative to the current folder when it is there (as
    /// a shell would read it), else relative to the workspace (the default pipeline from a
    /// subfolder); shown as given when the current folder is the workspace.
    pub fn locate(&self, path: &Path) -> PathBuf {
        let cwd = std::env::current_dir().unwrap_or_else(|_| self.workspace.clone());
        let cwd = std::fs::canonicalize(&cwd).unwrap_or(cwd);
        if path.is_absolute() || cwd == self.workspace || cwd.join(path).exists() {
            return if cwd == self.workspace { path.to_path_buf() } else { cwd.join(path) };
        }
        self.workspace.join(path)
    }

    /// A path the user gave for something a command writes: relative to the current folder.
    pub fn here(&self, path: &Path) -> PathBuf {
        std::env::current_dir().unwrap_or_else(|_| self.workspace.clone()).join(path)
    }

    /// Domain checks of a loaded pipeline before anything runs (`stages::variants::preflight`:
    /// aircraft files and spec entries that do not match): warnings on stderr, errors exit 2.
    pub fn preflight(&self, p: &Pipeline) -> Result<(), CliError> {
        let found = hangar_stages::variants::preflight(p, &self.workspace);
        for w in &found.warnings {
            hangar_util::errln!("warning: {w}");
        }
        if found.errors.is_empty() {
            return Ok(());
        }
        let detail = serde_json::json!({ "errors": found.errors, "warnings": found.warnings });
        Err(CliError { detail: Some(detail), ..CliError::new("pipeline", found.errors.join("\n")) })
    }
}
