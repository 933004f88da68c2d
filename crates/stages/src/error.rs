//! [`StageError`]: why a built-in kind failed, its cause kept typed. Its `Display` is the
//! job's message, the same text each cause gave when the kinds wrapped it as a string; a
//! domain error shows as it is, a file's error is prefixed with the file.

use hangar_engine::exec::builtin::BuiltinError;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// A kind's own check of its arguments, inputs or outs failed.
    #[error("{0}")]
    Check(String),
    /// Reading or writing `path` failed.
    #[error("{}: {source}", path.display())]
    File {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `path` is not the JSON its reader expects (or a value could not be written as JSON).
    #[error("{}: {source}", path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// An input file `concat` could not open (`dep` is workspace-relative).
    #[error("cannot read `{dep}`: {source}")]
    Input {
        dep: String,
        #[source]
        source: std::io::Error,
    },
    /// A line of a predict folder's `<stem>.labels.csv` that is not a class index.
    #[error("{}:{line}: `{text}` is not a class index", path.display())]
    ClassIndex {
        path: PathBuf,
        /// 1-based, blank lines not counted.
        line: usize,
        text: String,
        #[source]
        source: std::num::ParseIntError,
    },
    /// The remesh script could not be started.
    #[error("cannot start the remesh script: {0}")]
    Spawn(#[source] std::io::Error),
    /// `with.device` names no device of this build.
    #[error("`with.device`: {0}")]
    Device(#[source] hangar_seg::SegError),
    /// Predicting mesh `mesh` (workspace-relative) failed.
    #[error("{mesh}: {source}")]
    Mesh {
        mesh: String,
        #[source]
        source: hangar_seg::SegError,
    },
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Serde(#[from] serde_json::Error),
    #[error(transparent)]
    Seg(#[from] hangar_seg::SegError),
    #[error(transparent)]
    Conformal(#[from] hangar_cad::conformal::ConformalError),
    #[error(transparent)]
    Cad(#[from] hangar_cad::cad::CadError),
    #[error(transparent)]
    Rules(#[from] hangar_cad::rules::RulesError),
    #[error(transparent)]
    Obj(#[from] hangar_geometry::mesh::ObjError),
    #[error(transparent)]
    Spec(#[from] hangar_geometry::variants::spec::SpecError),
    #[error(transparent)]
    Variant(#[from] hangar_geometry::variants::VariantError),
    #[error(transparent)]
    Part(#[from] hangar_util::part::UnknownPart),
    /// The engine's own (a cancelled run: `ctx.cancel.check()?`).
    #[error(transparent)]
    Builtin(#[from] BuiltinError),
}

impl StageError {
    /// Wraps an I/O error with the file it concerns: e.g. `fs::read(p).map_err(StageError::file(p))`.
    pub fn file(path: &Path) -> impl FnOnce(std::io::Error) -> StageError + '_ {
        move |source| StageError::File { path: path.to_path_buf(), source }
    }

    /// Wraps a JSON error with the file it concerns: e.g. `from_slice(b).map_err(StageError::json(p))`.
    pub fn json(path: &Path) -> impl FnOnce(serde_json::Error) -> StageError + '_ {
        move |source| StageError::Json { path: path.to_path_buf(), source }
    }
}

/// A wrapped engine error comes back out as itself (a cancellation stays
/// [`BuiltinError::Cancelled`]); anything else is the job's failure, boxed.
impl From<StageError> for BuiltinError {
    fn from(e: StageError) -> BuiltinError {
        match e {
            StageError::Builtin(b) => b,
            other => BuiltinError::Failed(Box::new(other)),
        }
    }
}

/// A job's failure with `m` as its message: a kind's own check.
pub(crate) fn err(m: impl Into<String>) -> StageError {
    StageError::Check(m.into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cancellation_stays_one_and_messages_are_the_causes() {
        let e: BuiltinError = StageError::from(BuiltinError::Cancelled).into();
        assert!(matches!(e, BuiltinError::Cancelled));
        assert_eq!(e.to_string(), "cancelled: the run is stopping");
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "gone");
        let e: BuiltinError = StageError::file(Path::new("a/b.json"))(io).into();
        assert_eq!(e.to_string(), "a/b.json: gone");
        assert!(matches!(&e, BuiltinError::Failed(b) if matches!(b.downcast_ref(), Some(StageError::File { .. }))));
        assert_eq!(BuiltinError::from(err("`x` writes one out")).to_string(), "`x` writes one out");
    }
}
