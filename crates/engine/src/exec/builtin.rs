//! Built-in stage kinds: the trait a kind implements and the registry the CLI fills.
//!
//! The engine knows kinds only through this trait; the domain's kinds live in `stages`.

use crate::pipeline::KindCatalog;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// What a built-in kind's run sees.
pub struct BuiltinCtx<'a> {
    pub job: &'a str,
    pub workspace: &'a Path,
    /// The rendered `with:` arguments.
    pub with: &'a serde_json::Value,
    /// Input files, workspace-relative.
    pub deps: &'a [String],
    /// (declared out, staging path to write it to).
    pub outs: Vec<(String, PathBuf)>,
    /// A log the kind may write progress to (the job's stdout log).
    pub log: &'a mut dyn std::io::Write,
    /// The job's environment variables (with `PATH`/`VIRTUAL_ENV` of its managed Python
    /// environment, if any), for subprocesses the kind starts.
    pub env: &'a [(String, String)],
    /// The job's time limit: a kind that starts a subprocess kills it when this passes.
    pub timeout: Option<std::time::Duration>,
}

#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BuiltinError(pub String);

impl From<std::io::Error> for BuiltinError {
    fn from(e: std::io::Error) -> Self {
        BuiltinError(e.to_string())
    }
}

pub trait Builtin: Send + Sync {
    fn name(&self) -> &'static str;
    /// Part of every job key of this kind: bump it when outputs would change.
    fn version(&self) -> &'static str;
    fn run(&self, ctx: &mut BuiltinCtx) -> Result<(), BuiltinError>;
    /// The bytes of the file argument `arg` (workspace-relative, at `abs`) that a job's
    /// output depends on, for a kind that reads only part of a shared file (one aircraft's
    /// entry of a spec listing many). The job key hashes these instead of the whole file,
    /// so editing another entry does not re-run the job. They must cover everything `run`
    /// reads from the file. `None` (the default, also when the file cannot be parsed): the
    /// whole file counts.
    fn input_part(&self, _with: &serde_json::Value, _arg: &str, _abs: &Path) -> Option<Vec<u8>> {
        None
    }
}

#[derive(Default, Clone)]
pub struct Registry {
    kinds: BTreeMap<&'static str, Arc<dyn Builtin>>,
}

impl Registry {
    pub fn register(&mut self, kind: Arc<dyn Builtin>) {
        self.kinds.insert(kind.name(), kind);
    }

    pub fn get(&self, name: &str) -> Option<&Arc<dyn Builtin>> {
        self.kinds.get(name)
    }
}

impl KindCatalog for Registry {
    fn has_kind(&self, name: &str) -> bool {
        self.kinds.contains_key(name)
    }

    fn kind_names(&self) -> Vec<String> {
        self.kinds.keys().map(|s| s.to_string()).collect()
    }
}
