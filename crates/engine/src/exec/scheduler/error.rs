//! Why one job cannot be keyed or prepared: the job fails with this message, the run goes
//! on (or stops, without `--keep-going`). Messages are shown as a job's failure reason.

use std::io;

#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error("cannot read input `{path}`: {source}")]
    Input { path: String, source: io::Error },
    #[error("cannot read `{path}`: {source}")]
    Folder { path: String, source: io::Error },
    #[error("`{path}` vanished from `{job}`")]
    Vanished { path: String, job: String },
    #[error("dep `{path}` of `{job}` does not exist")]
    MissingDep { path: String, job: String },
    /// A built-in argument naming what a job makes that this job does not depend on: it
    /// could run first, and its key would not follow the file.
    #[error("{0}")]
    UndeclaredProducer(Box<UndeclaredProducer>),
    #[error("{0}")]
    Glob(#[from] glob::PatternError),
    #[error("no param `{0}`")]
    NoParam(String),
    #[error("unknown built-in kind `{0}`")]
    UnknownKind(String),
    /// A template that does not render for this job (the renderer's message).
    #[error("{0}")]
    Render(#[from] crate::pipeline::template::TemplateError),
    /// The interpreter of a managed Python environment (its message says what to do).
    #[error("{0}")]
    Python(#[from] crate::exec::envs::EnvError),
    #[error("cannot read `{path}`: {source}")]
    Requirements { path: String, source: io::Error },
    #[error("{0}")]
    BadHash(#[from] blake3::HexError),
}

/// What [`JobError::UndeclaredProducer`] names.
#[derive(Debug, thiserror::Error)]
#[error(
    "`{job}` reads `{path}` (`with.{field}`), which stage `{stage}` makes (job `{producer}`), but `{stage}` is not among its deps: add `{stage}` to `deps:` of stage `{job_stage}`"
)]
pub struct UndeclaredProducer {
    pub job: String,
    pub job_stage: String,
    pub path: String,
    pub field: String,
    pub producer: String,
    pub stage: String,
}
