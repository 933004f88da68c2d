//! The one error type of pipeline loading and planning: always a file, a position, a field.

use super::locate::Pos;
use std::path::PathBuf;

/// A user-facing error in a pipeline file.
#[derive(Debug, Clone, thiserror::Error, serde::Serialize)]
#[error("{}", self.render())]
pub struct PipelineError {
    pub file: PathBuf,
    #[serde(flatten)]
    pub pos: Option<Pos>,
    /// The field path, e.g. `stages.train.deps[1]`; empty for the whole file.
    pub field: String,
    pub message: String,
    /// What to do about it, when there is something obvious.
    pub help: Option<String>,
}

impl PipelineError {
    fn render(&self) -> String {
        let mut s = self.file.display().to_string();
        if let Some(p) = self.pos {
            s.push_str(&format!(":{}:{}", p.line, p.column));
        }
        if !self.field.is_empty() {
            s.push_str(&format!(": `{}`", self.field));
        }
        s.push_str(": ");
        s.push_str(&self.message);
        s
    }
}

impl hangar_util::hint::Hint for PipelineError {
    fn hint(&self) -> Option<String> {
        self.help.clone()
    }
}

pub use hangar_util::suggest::did_you_mean;

/// A built-in kind's `with:` arguments that do not fit its argument type. The loader
/// places it at `stages.<stage>.with.<field>`; a job that fails on it shows its `Display`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}", self.render())]
pub struct ArgError {
    /// The built-in kind.
    pub kind: String,
    /// The argument path inside `with`: `epochs`, `holdout[1]`; empty for `with` itself.
    pub field: String,
    pub problem: ArgProblem,
    pub message: String,
    pub help: Option<String>,
}

/// What is wrong with the arguments.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ArgProblem {
    /// `field` is not an argument of the kind.
    Unknown,
    /// The kind needs this argument and `with` does not give it.
    Missing(String),
    /// `field`'s value has the wrong type or form.
    Invalid,
}

impl ArgError {
    fn render(&self) -> String {
        let mut s = format!("`{}`: ", self.kind);
        if !self.field.is_empty() {
            s.push_str(&format!("`with.{}`: ", self.field));
        }
        s.push_str(&self.message);
        if let Some(h) = &self.help {
            s.push_str(&format!(" ({h})"));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn suggests_close_names_only() {
        assert_eq!(super::did_you_mean("depz", ["deps", "outs", "run"]).as_deref(), Some("deps"));
        assert_eq!(super::did_you_mean("zzz", ["deps", "outs"]), None);
    }
}
