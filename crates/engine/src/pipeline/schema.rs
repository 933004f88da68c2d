//! The pipeline file as written: serde structs that reject unknown keys.
//!
//! Loosely typed fields (`foreach`, `timeout`, `with`) stay `serde_yaml::Value` here and are
//! checked in `load`, where errors can name their position.

use indexmap::IndexMap;
use serde::Deserialize;
use serde_yaml::Value;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPipeline {
    #[serde(default)]
    pub name: Option<String>,
    /// For the file's reader; accepted and not used (a stage's description is).
    #[serde(default)]
    #[allow(dead_code)]
    pub description: Option<String>,
    /// A tree of values that stages read as `${params.a.b}`.
    #[serde(default)]
    pub params: Option<Value>,
    #[serde(default)]
    pub inputs: IndexMap<String, RawInput>,
    pub stages: IndexMap<String, RawStage>,
    /// JSON files whose numbers a run records (`hangar log`, `hangar report`).
    #[serde(default)]
    pub metrics: Vec<String>,
}

/// A named item set: exactly one of `glob`, `files`, `values`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawInput {
    #[serde(default)]
    pub glob: Option<OneOrMany>,
    #[serde(default)]
    pub files: Option<Vec<String>>,
    #[serde(default)]
    pub values: Option<Vec<Value>>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub enum OneOrMany {
    One(String),
    Many(Vec<String>),
}

impl OneOrMany {
    pub fn to_vec(&self) -> Vec<String> {
        match self {
            OneOrMany::One(s) => vec![s.clone()],
            OneOrMany::Many(v) => v.clone(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawStage {
    #[serde(default)]
    pub description: Option<String>,
    /// A shell command (run with `sh -c` in the workspace root).
    #[serde(default)]
    pub run: Option<String>,
    /// A built-in stage kind.
    #[serde(default)]
    pub uses: Option<String>,
    /// Arguments of the built-in kind.
    #[serde(default)]
    pub with: Option<Value>,
    /// `foreach: <input set | stage>` or `foreach: { stage: NAME, glob: PATTERN }`.
    #[serde(default)]
    pub foreach: Option<Value>,
    #[serde(default)]
    pub matrix: IndexMap<String, Vec<Value>>,
    #[serde(default)]
    pub deps: Vec<String>,
    #[serde(default)]
    pub outs: Vec<String>,
    #[serde(default)]
    pub params: Vec<String>,
    #[serde(default)]
    pub env: Option<RawEnv>,
    #[serde(default)]
    pub resources: Option<RawResources>,
    #[serde(default)]
    pub retries: u32,
    /// Seconds, or a duration such as `90s`, `5m`, `2h`.
    #[serde(default)]
    pub timeout: Option<Value>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawEnv {
    /// Environment variables set for the job (values may interpolate).
    #[serde(default)]
    pub vars: IndexMap<String, String>,
    /// A pinned requirements file: the job runs in a managed venv made from it.
    #[serde(default)]
    pub python: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawResources {
    #[serde(default)]
    pub cpus: Option<u32>,
    /// Megabytes, or a size such as `512M`, `4G`.
    #[serde(default)]
    pub mem: Option<Value>,
    #[serde(default)]
    pub gpus: Option<u32>,
}

/// Every key the schema accepts at a given depth, for "did you mean".
pub fn known_fields(path: &str) -> &'static [&'static str] {
    let depth = path.split('.').count();
    if path.is_empty() {
        &["name", "description", "params", "inputs", "stages", "metrics"]
    } else if path.starts_with("inputs") && depth == 2 {
        &["glob", "files", "values"]
    } else if path.starts_with("stages") && depth == 2 {
        &[
            "description",
            "run",
            "uses",
            "with",
            "foreach",
            "matrix",
            "deps",
            "outs",
            "params",
            "env",
            "resources",
            "retries",
            "timeout",
        ]
    } else if path.ends_with(".env") {
        &["vars", "python"]
    } else if path.ends_with(".resources") {
        &["cpus", "mem", "gpus"]
    } else {
        &[]
    }
}
