//! [`CliError`]: an error as the user sees it: a kind (`--json`'s `error.kind`), a message,
//! what to do next (the `help:` line; `--json`'s `error.hint`), optional structured
//! detail, and the exit code it ends with. Errors of the crates below say their hint
//! through [`hangar_util::hint::Hint`]; [`CliError::from_hinted`] carries it over.

use hangar_util::hint::Hint;
use std::fmt;

/// An error rendered for the user, with its exit code.
#[derive(Debug)]
pub struct CliError {
    pub code: i32,
    pub kind: &'static str,
    pub message: String,
    pub hint: Option<String>,
    pub detail: Option<serde_json::Value>,
}

impl CliError {
    /// Exit 2 with `kind` and `message`, no detail.
    pub fn new(kind: &'static str, message: impl Into<String>) -> CliError {
        CliError { code: 2, kind, message: message.into(), hint: None, detail: None }
    }

    /// `e` as `kind`, with the hint it carries.
    pub fn from_hinted<E: std::fmt::Display + Hint + ?Sized>(kind: &'static str, e: &E) -> CliError {
        CliError { hint: e.hint(), ..CliError::new(kind, e.to_string()) }
    }

    /// The same error, saying what to do next.
    pub fn with_hint(mut self, hint: impl Into<String>) -> CliError {
        self.hint = Some(hint.into());
        self
    }

    /// Bad flags or arguments (exit 2).
    pub fn usage(message: impl Into<String>) -> CliError {
        CliError::new("usage", message)
    }

    /// Prints the error: one JSON object on stdout with `--json`, else `error: …` on stderr.
    pub fn print(&self, json: bool) {
        if json {
            let mut obj = serde_json::json!({ "error": { "kind": self.kind, "message": self.message } });
            if let Some(h) = &self.hint {
                obj["error"]["hint"] = h.as_str().into();
            }
            if let Some(d) = &self.detail {
                obj["error"]["detail"] = d.clone();
            }
            outln!("{obj}");
        } else {
            hangar_util::errln!("error: {self}");
        }
    }
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&hangar_util::hint::render(&self.message, self.hint.as_deref()))
    }
}

impl std::error::Error for CliError {}

impl From<hangar_engine::pipeline::error::PipelineError> for CliError {
    fn from(e: hangar_engine::pipeline::error::PipelineError) -> Self {
        CliError { detail: serde_json::to_value(&e).ok(), ..CliError::from_hinted("pipeline", &e) }
    }
}

impl From<hangar_engine::cache::CacheError> for CliError {
    fn from(e: hangar_engine::cache::CacheError) -> Self {
        let kind = match e {
            hangar_engine::cache::CacheError::Locked { .. } => "cache_locked",
            hangar_engine::cache::CacheError::WorkspaceLocked { .. } => "workspace_locked",
            _ => "cache",
        };
        CliError::from_hinted(kind, &e)
    }
}

impl From<crate::ops::OpsError> for CliError {
    fn from(e: crate::ops::OpsError) -> Self {
        use crate::ops::OpsError;
        match e {
            OpsError::Pipeline(e) => e.into(),
            OpsError::Cache(e) => e.into(),
            OpsError::Config(e) => CliError::from_hinted("config", &e),
            OpsError::Remote(e) => CliError::from_hinted("remote", &e),
            e @ OpsError::RemoteStopped(_) => CliError::from_hinted("remote", &e),
            e @ OpsError::Slurm(_) => CliError::from_hinted("slurm", &e),
            e @ OpsError::Index { .. } => CliError::from_hinted("cache_index", &e),
            e @ OpsError::Usage { .. } => CliError::from_hinted("usage", &e),
            e @ OpsError::Io { .. } => CliError::from_hinted("io", &e),
            e @ OpsError::NoRun { .. } => CliError::from_hinted("no_run", &e),
            e @ OpsError::IndexRead(_) => CliError::from_hinted("cache_index", &e),
            OpsError::RunGone { message, hint, run_id, missing, jobs } => CliError {
                hint: Some(hint),
                detail: Some(serde_json::json!({ "run_id": run_id, "missing": missing, "jobs": jobs })),
                ..CliError::new("checkout", message)
            },
            e @ OpsError::Bench(_) => CliError { code: 1, ..CliError::from_hinted("bench", &e) },
            OpsError::Report(e) => {
                use crate::report::ReportError;
                let kind = match e {
                    ReportError::NoRun { .. } | ReportError::UnknownRun { .. } => "no_run",
                    ReportError::OutputDir(_) => "output_dir",
                    _ => "report",
                };
                CliError::from_hinted(kind, &e)
            }
        }
    }
}

/// An I/O failure while doing `context` (exit 2).
pub fn io_err(context: &str) -> impl Fn(std::io::Error) -> CliError + '_ {
    move |e| CliError::new("io", format!("{context}: {e}"))
}
