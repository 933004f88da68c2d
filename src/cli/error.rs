//! [`CliError`]: an error as the user sees it: a kind (`--json`'s `error.kind`), a message
//! (with its `help:` line), optional structured detail, and the exit code it ends with.

use std::fmt;

/// An error rendered for the user, with its exit code.
#[derive(Debug)]
pub struct CliError {
    pub code: i32,
    pub kind: &'static str,
    pub message: String,
    pub detail: Option<serde_json::Value>,
}

impl CliError {
    /// Exit 2 with `kind` and `message`, no detail.
    pub fn new(kind: &'static str, message: impl Into<String>) -> CliError {
        CliError { code: 2, kind, message: message.into(), detail: None }
    }

    /// Bad flags or arguments (exit 2).
    pub fn usage(message: impl Into<String>) -> CliError {
        CliError::new("usage", message)
    }

    /// Prints the error: one JSON object on stdout with `--json`, else `error: …` on stderr.
    pub fn print(&self, json: bool) {
        if json {
            let mut obj = serde_json::json!({ "error": { "kind": self.kind, "message": self.message } });
            if let Some(d) = &self.detail {
                obj["error"]["detail"] = d.clone();
            }
            outln!("{obj}");
        } else {
            hangar_util::errln!("error: {}", self.message);
        }
    }
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for CliError {}

impl From<hangar_engine::pipeline::error::PipelineError> for CliError {
    fn from(e: hangar_engine::pipeline::error::PipelineError) -> Self {
        CliError { code: 2, kind: "pipeline", message: e.to_string(), detail: serde_json::to_value(&e).ok() }
    }
}

impl From<hangar_engine::cache::CacheError> for CliError {
    fn from(e: hangar_engine::cache::CacheError) -> Self {
        let kind = match e {
            hangar_engine::cache::CacheError::Locked { .. } => "cache_locked",
            hangar_engine::cache::CacheError::WorkspaceLocked { .. } => "workspace_locked",
            _ => "cache",
        };
        CliError::new(kind, e.to_string())
    }
}

/// An I/O failure while doing `context` (exit 2).
pub fn io_err(context: &str) -> impl Fn(std::io::Error) -> CliError + '_ {
    move |e| CliError::new("io", format!("{context}: {e}"))
}
