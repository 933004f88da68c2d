//! Built-in stage kinds: the trait a kind implements and the registry the CLI fills.
//!
//! The engine knows kinds only through the object-safe [`Builtin`]; the domain's kinds live
//! in `stages`, each written as a [`TypedBuiltin`] whose `with:` arguments are a serde
//! struct, wrapped in [`Typed`]. The same parse of `with` serves the loader's check
//! ([`Builtin::check_with`], before anything runs) and the job (which renders per-job
//! values first), so both give the same messages.

pub mod args;

pub use crate::pipeline::error::{ArgError, ArgProblem};
use crate::pipeline::KindCatalog;
use serde::de::DeserializeOwned;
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
    pub log: &'a mut (dyn std::io::Write + Send),
    /// The job's environment variables (with `PATH`/`VIRTUAL_ENV` of its managed Python
    /// environment, if any), for subprocesses the kind starts.
    pub env: &'a [(String, String)],
    /// The job's time limit: a kind that starts a subprocess kills it when this passes.
    pub timeout: Option<std::time::Duration>,
    /// Set when the run is stopping (^C, SIGTERM): a kind asks it between its steps
    /// (meshes, epochs, batches) and returns [`BuiltinError::Cancelled`], and kills a
    /// subprocess it waits for. The executor gives a kind 2 s to notice.
    pub cancel: Cancel,
}

impl BuiltinCtx<'_> {
    /// What this job reports its steps through (see [`Steps`]).
    pub fn steps(&self) -> Steps {
        // A job id is its stage's name, with `[item]` after it for a fan-out.
        let stage = self.job.split('[').next().unwrap_or(self.job);
        Steps { stage: stage.to_string(), job: self.job.to_string() }
    }
}

/// A job's reports of how far it is (epochs, meshes), for the run's progress display
/// (`progress::report_step`); owned, so a kind can move it into a callback.
#[derive(Debug, Clone)]
pub struct Steps {
    stage: String,
    job: String,
}

impl Steps {
    /// `done` of `total` `unit`s (`epoch`, `mesh`) are done.
    pub fn report(&self, done: usize, total: usize, unit: &str) {
        super::progress::report_step(&self.stage, &self.job, done as u64, total as u64, unit);
    }
}

/// A run's stop request, shared by the executor and every built-in it runs.
#[derive(Debug, Clone, Default)]
pub struct Cancel(Arc<std::sync::atomic::AtomicBool>);

impl Cancel {
    pub fn cancel(&self) {
        self.0.store(true, std::sync::atomic::Ordering::SeqCst);
    }

    pub fn is_cancelled(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::SeqCst)
    }

    /// `Err(BuiltinError::Cancelled)` once the run is stopping: `ctx.cancel.check()?`
    /// between a kind's steps.
    pub fn check(&self) -> Result<(), BuiltinError> {
        if self.is_cancelled() {
            Err(BuiltinError::Cancelled)
        } else {
            Ok(())
        }
    }
}

/// Why a built-in job failed, its cause kept typed; its `Display` is the job's message (in
/// its log and in `hangar run`'s output).
#[derive(Debug, thiserror::Error)]
pub enum BuiltinError {
    /// The kind stopped because the run is stopping ([`Cancel::check`]).
    #[error("cancelled: the run is stopping")]
    Cancelled,
    /// `with:` that does not parse as the kind's arguments.
    #[error(transparent)]
    Args(#[from] ArgError),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// Anything else the kind ran into (the stages crate's own error type, boxed).
    #[error(transparent)]
    Failed(Box<dyn std::error::Error + Send + Sync>),
}

impl BuiltinError {
    /// A failure with `e` as its cause (a message, or any error).
    pub fn failed(e: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> BuiltinError {
        BuiltinError::Failed(e.into())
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
    /// Checks `with` (rendered as far as the caller can) against the kind's arguments,
    /// running nothing. The default takes anything.
    fn check_with(&self, _with: &serde_json::Value) -> Result<(), ArgError> {
        Ok(())
    }
}

/// A built-in kind with typed arguments; register it as `Typed(kind)`.
pub trait TypedBuiltin: Send + Sync {
    /// The `with:` arguments: a struct with `#[serde(deny_unknown_fields)]`, numbers and
    /// booleans read through [`args`] (a rendered template is text).
    type Args: DeserializeOwned;
    /// What `run` fails with; [`Typed`] turns it into the job's [`BuiltinError`].
    type Error: Into<BuiltinError>;
    fn name(&self) -> &'static str;
    /// Part of every job key of this kind: bump it when outputs would change.
    fn version(&self) -> &'static str;
    fn run(&self, args: Self::Args, ctx: &mut BuiltinCtx) -> Result<(), Self::Error>;
    /// As [`Builtin::input_part`], given the parsed arguments (`with` that does not parse
    /// makes the whole file count).
    fn input_part(&self, _args: &Self::Args, _arg: &str, _abs: &Path) -> Option<Vec<u8>> {
        None
    }
}

/// The [`Builtin`] of a [`TypedBuiltin`]: parses `with` into its arguments, then runs it.
pub struct Typed<K>(pub K);

impl<K: TypedBuiltin> Builtin for Typed<K> {
    fn name(&self) -> &'static str {
        self.0.name()
    }

    fn version(&self) -> &'static str {
        self.0.version()
    }

    fn run(&self, ctx: &mut BuiltinCtx) -> Result<(), BuiltinError> {
        let args = parse_args::<K::Args>(self.0.name(), ctx.with)?;
        self.0.run(args, ctx).map_err(Into::into)
    }

    fn input_part(&self, with: &serde_json::Value, arg: &str, abs: &Path) -> Option<Vec<u8>> {
        let args = parse_args::<K::Args>(self.0.name(), with).ok()?;
        self.0.input_part(&args, arg, abs)
    }

    fn check_with(&self, with: &serde_json::Value) -> Result<(), ArgError> {
        parse_args::<K::Args>(self.0.name(), with).map(|_| ())
    }
}

/// `with` as kind `kind`'s arguments `A`; `null` (no `with:`) is no arguments.
pub fn parse_args<A: DeserializeOwned>(kind: &str, with: &serde_json::Value) -> Result<A, ArgError> {
    let empty = serde_json::Value::Object(Default::default());
    let with = if with.is_null() { &empty } else { with };
    serde_path_to_error::deserialize(with).map_err(|e| arg_error(kind, args::field_names::<A>(), e))
}

fn arg_error(kind: &str, names: &[&str], e: serde_path_to_error::Error<serde_json::Error>) -> ArgError {
    use serde_path_to_error::Segment;
    let mut field = String::new();
    for seg in e.path().iter() {
        match seg {
            Segment::Seq { index } => field.push_str(&format!("[{index}]")),
            Segment::Map { key } | Segment::Enum { variant: key } => {
                if !field.is_empty() {
                    field.push('.');
                }
                field.push_str(key);
            }
            Segment::Unknown => {}
        }
    }
    let mut message = e.into_inner().to_string();
    let quoted = |rest: &str| rest.split('`').next().unwrap_or_default().to_string();
    if let Some(rest) = message.strip_prefix("unknown field `") {
        let word = quoted(rest);
        if field.rsplit('.').next() != Some(word.as_str()) {
            field = if field.is_empty() { word.clone() } else { format!("{field}.{word}") };
        }
        let help = crate::pipeline::error::did_you_mean(&word, names.iter().copied())
            .map(|s| format!("did you mean `{s}`?"))
            .unwrap_or_else(|| match names {
                [] => format!("`{kind}` takes no arguments"),
                _ => {
                    format!("`{kind}` takes {}", names.iter().map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", "))
                }
            });
        return ArgError {
            kind: kind.into(),
            field,
            problem: ArgProblem::Unknown,
            message: format!("unknown argument `{word}`"),
            help: Some(help),
        };
    }
    if let Some(rest) = message.strip_prefix("missing field `") {
        let word = quoted(rest);
        return ArgError {
            kind: kind.into(),
            field,
            message: format!("`{kind}` needs the argument `{word}`"),
            problem: ArgProblem::Missing(word),
            help: None,
        };
    }
    // The list helpers name the element in front of their message: `[1] must be ...`.
    if let Some((index, rest)) = message.strip_prefix('[').and_then(|m| m.split_once("] ")) {
        if index.chars().all(|c| c.is_ascii_digit()) {
            field.push_str(&format!("[{index}]"));
            message = rest.to_string();
        }
    }
    if let Some(i) = message.find("expected struct ") {
        message.replace_range(i.., "expected a map of arguments");
    }
    ArgError { kind: kind.into(), field, problem: ArgProblem::Invalid, message, help: None }
}

#[derive(Default, Clone)]
pub struct Registry {
    kinds: BTreeMap<&'static str, Arc<dyn Builtin>>,
}

impl Registry {
    pub fn register(&mut self, kind: Arc<dyn Builtin>) {
        self.kinds.insert(kind.name(), kind);
    }

    /// Registers a kind with typed arguments.
    pub fn register_typed<K: TypedBuiltin + 'static>(&mut self, kind: K) {
        self.register(Arc::new(Typed(kind)));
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

    fn check_with(&self, kind: &str, with: &serde_json::Value) -> Result<(), ArgError> {
        self.kinds.get(kind).map_or(Ok(()), |k| k.check_with(with))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Args {
        #[serde(deserialize_with = "args::list")]
        holdout: Vec<String>,
        #[serde(default, deserialize_with = "args::opt")]
        epochs: Option<usize>,
    }

    fn e(with: serde_json::Value) -> ArgError {
        parse_args::<Args>("k", &with).unwrap_err()
    }

    #[test]
    fn argument_errors_name_the_argument() {
        let u = e(json!({"holdout": "a", "epoch": 2}));
        assert_eq!((u.field.as_str(), &u.problem), ("epoch", &ArgProblem::Unknown));
        assert_eq!(u.help.as_deref(), Some("did you mean `epochs`?"));
        assert_eq!(u.to_string(), "`k`: `with.epoch`: unknown argument `epoch` (did you mean `epochs`?)");
        let u = e(json!({"holdout": "a", "zzz": 2}));
        assert_eq!(u.help.as_deref(), Some("`k` takes `holdout`, `epochs`"));
        let m = e(json!({"epochs": 2}));
        assert_eq!((m.field.as_str(), &m.problem), ("", &ArgProblem::Missing("holdout".into())));
        let i = e(json!({"holdout": ["a", 1]}));
        assert_eq!((i.field.as_str(), &i.problem), ("holdout[1]", &ArgProblem::Invalid));
        assert_eq!(i.message, "must be text, not 1");
        let i = e(json!({"holdout": "a", "epochs": "many"}));
        assert_eq!(i.to_string(), "`k`: `with.epochs`: must be a whole number >= 0, not \"many\"");
        let n = e(json!(3));
        assert!(n.field.is_empty() && n.message.contains("expected a map of arguments"), "{n}");
        // No `with:` at all is no arguments.
        assert_eq!(e(serde_json::Value::Null).problem, ArgProblem::Missing("holdout".into()));
    }
}
