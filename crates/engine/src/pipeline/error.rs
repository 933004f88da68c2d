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
        if let Some(h) = &self.help {
            s.push_str("\n  help: ");
            s.push_str(h);
        }
        s
    }
}

pub use hangar_util::suggest::did_you_mean;

#[cfg(test)]
mod tests {
    #[test]
    fn suggests_close_names_only() {
        assert_eq!(super::did_you_mean("depz", ["deps", "outs", "run"]).as_deref(), Some("deps"));
        assert_eq!(super::did_you_mean("zzz", ["deps", "outs"]), None);
    }
}
