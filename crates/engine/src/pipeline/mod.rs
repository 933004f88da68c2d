//! The pipeline file: schema, validation with file:line:column errors, templates, stage graph.
//!
//! `load` turns YAML into a [`Pipeline`] whose every reference has been checked: stage names,
//! input sets, `${...}` variables, built-in kinds and their `with:` arguments (see
//! `with_check`), workspace-relative paths. Expansion into jobs happens later, in `plan`.

pub mod dag;
pub mod error;
pub mod overrides;
pub use hangar_util::locate;
mod outs_check;
pub(crate) mod schema;
mod shell_lex;
mod stage_check;
use stage_check::{stage, StageCtx};
pub mod template;
mod with_check;

use error::{did_you_mean, PipelineError};
use indexmap::IndexMap;
use locate::Locator;
use schema::{RawPipeline, RawStage};
use serde_yaml::Value;
use std::path::{Component, Path, PathBuf};
use std::time::Duration;
use template::{lookup_path, Template, TemplateError, VarRef};

/// A validated pipeline.
#[derive(Debug, Clone)]
pub struct Pipeline {
    /// The file as the user named it (for messages).
    pub file: PathBuf,
    /// Identity of the pipeline in the cache: its path relative to the workspace.
    pub id: String,
    pub name: String,
    pub params: Value,
    pub inputs: IndexMap<String, InputSet>,
    pub stages: Vec<Stage>,
    /// Workspace files (JSON) whose numeric fields each run records, e.g. final accuracy.
    pub metrics: Vec<String>,
    pub locator: Locator,
}

#[derive(Debug, Clone)]
pub enum InputSet {
    /// Files matching these patterns, sorted; each file is one item.
    Glob(Vec<String>),
    /// These files, in order; each is one item.
    Files(Vec<String>),
    /// These values (scalars or maps), in order.
    Values(Vec<Value>),
}

#[derive(Debug, Clone)]
pub struct Stage {
    pub name: String,
    pub index: usize,
    pub description: Option<String>,
    pub action: Action,
    pub foreach: Option<Foreach>,
    pub matrix: Vec<(String, Vec<Value>)>,
    pub deps: Vec<Dep>,
    pub outs: Vec<Template>,
    /// Dotted param paths the stage reads (declared and referenced), sorted, unique.
    pub params: Vec<String>,
    pub env: Vec<(String, Template)>,
    /// Requirements file of the managed Python environment the job runs in.
    pub python_env: Option<String>,
    pub resources: Resources,
    pub retries: u32,
    pub timeout: Option<Duration>,
}

#[derive(Debug, Clone)]
pub enum Action {
    Shell(Template),
    Builtin { kind: String, with: Value },
}

#[derive(Debug, Clone, PartialEq)]
pub enum Foreach {
    Input(String),
    /// One job per output file of the named stage (optionally filtered), known at run time.
    Stage {
        stage: String,
        glob: Option<String>,
    },
}

#[derive(Debug, Clone)]
pub enum Dep {
    /// All outputs of a stage.
    Stage(String),
    /// A file, directory or glob in the workspace (possibly produced by another stage).
    Path(Template),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Resources {
    pub cpus: u32,
    pub mem_mb: u64,
    pub gpus: u32,
}

impl Default for Resources {
    fn default() -> Self {
        Resources { cpus: 1, mem_mb: 0, gpus: 0 }
    }
}

/// Roots a template may reference, by where it appears.
const PATH_ROOTS: &[&str] = &["params", "item", "matrix", "stage"];
const CMD_ROOTS: &[&str] = &["params", "item", "matrix", "stage", "job", "in", "out", "outs", "deps", "deps_file"];

/// What a loaded pipeline may refer to outside itself: the built-in kinds on offer.
pub trait KindCatalog {
    fn has_kind(&self, name: &str) -> bool;
    fn kind_names(&self) -> Vec<String>;
    /// Checks `with` (what the loader could render of it) against kind `kind`'s arguments;
    /// the default takes anything.
    fn check_with(&self, _kind: &str, _with: &serde_json::Value) -> Result<(), error::ArgError> {
        Ok(())
    }
}

struct Ctx<'a> {
    file: &'a Path,
    locator: &'a Locator,
}

impl Ctx<'_> {
    /// `message` is a text or a typed error (its `Display` is the message).
    fn err(&self, field: impl Into<String>, message: impl std::fmt::Display) -> PipelineError {
        let field = field.into();
        PipelineError {
            file: self.file.to_path_buf(),
            pos: self.locator.find(&field),
            field,
            message: message.to_string(),
            help: None,
        }
    }
}

trait WithHelp {
    fn help(self, help: Option<String>) -> Self;
}

impl WithHelp for PipelineError {
    fn help(mut self, help: Option<String>) -> Self {
        self.help = help;
        self
    }
}

/// Reads and validates the pipeline at `path` (relative to the current directory),
/// whose paths are relative to `workspace`.
pub fn load(path: &Path, workspace: &Path, kinds: &dyn KindCatalog) -> Result<Pipeline, PipelineError> {
    load_with(path, workspace, kinds, &[])
}

/// [`load`] with `params` overridden (`hangar run --set`), each override checked against
/// the file's param of that key before the stages are validated.
pub fn load_with(
    path: &Path,
    workspace: &Path,
    kinds: &dyn KindCatalog,
    overrides: &[overrides::Override],
) -> Result<Pipeline, PipelineError> {
    let source = hangar_util::text::read_text(path).map_err(|e| match e {
        hangar_util::text::ReadError::Io(e) => PipelineError {
            file: path.to_path_buf(),
            pos: None,
            field: String::new(),
            message: format!("cannot read the pipeline file: {e}"),
            help: (e.kind() == std::io::ErrorKind::NotFound).then(|| {
                "pass the pipeline file as the first argument, e.g. `hangar run pipelines/default.yaml`".into()
            }),
        },
        hangar_util::text::ReadError::NotUtf8(b) => PipelineError {
            file: path.to_path_buf(),
            pos: Some(locate::Pos { line: b.line, column: b.column }),
            field: String::new(),
            message: b.to_string(),
            help: None,
        },
    })?;
    let id = pipeline_id(path, workspace);
    parse_with(&source, path, id, kinds, overrides)
}

fn pipeline_id(path: &Path, workspace: &Path) -> String {
    let abs = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    let ws = std::fs::canonicalize(workspace).unwrap_or_else(|_| workspace.to_path_buf());
    abs.strip_prefix(&ws).unwrap_or(&abs).to_string_lossy().into_owned()
}

/// Validates pipeline `source`; `file` is used in messages only.
pub fn parse(source: &str, file: &Path, id: String, kinds: &dyn KindCatalog) -> Result<Pipeline, PipelineError> {
    parse_with(source, file, id, kinds, &[])
}

/// [`parse`] with `params` overridden.
pub(crate) fn parse_with(
    source: &str,
    file: &Path,
    id: String,
    kinds: &dyn KindCatalog,
    overrides: &[overrides::Override],
) -> Result<Pipeline, PipelineError> {
    // Before any parser that recurses or walks paths per level (serde_yaml's loader took
    // 90 s to refuse 100,000 nested `[`): a cheap, located refusal.
    hangar_util::text::check_yaml_depth(source, hangar_util::text::MAX_YAML_DEPTH).map_err(|d| PipelineError {
        file: file.to_path_buf(),
        pos: Some(locate::Pos { line: d.line, column: d.column }),
        field: String::new(),
        message: d.to_string(),
        help: None,
    })?;
    let locator = Locator::new(source);
    let ctx = Ctx { file, locator: &locator };
    check_duplicates(&ctx)?;
    let raw: RawPipeline = deserialize(source, &ctx)?;
    let params = overridden_params(raw.params, overrides, &ctx)?;
    let mut inputs = IndexMap::new();
    for (name, inp) in raw.inputs {
        let set = input_set(&ctx, &params, format!("inputs.{name}"), inp)?;
        inputs.insert(name, set);
    }

    let stage_names: Vec<String> = raw.stages.keys().cloned().collect();
    let mut stages = Vec::new();
    for (index, (name, rs)) in raw.stages.into_iter().enumerate() {
        stages.push(stage(&ctx, &params, &inputs, &stage_names, kinds, index, name, rs)?);
    }
    let name = raw.name.unwrap_or_else(|| {
        file.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "pipeline".into())
    });
    for (i, m) in raw.metrics.iter().enumerate() {
        check_rel_path(m).map_err(|msg| ctx.err(format!("metrics[{i}]"), msg))?;
    }
    outs_check::check(&ctx, &id, &inputs, &stages)?;
    let p = Pipeline { file: file.to_path_buf(), id, name, params, inputs, stages, metrics: raw.metrics, locator };
    dag::StageGraph::new(&p, &[])?;
    Ok(p)
}

/// serde keeps the last of two equal keys without a word (a second stage `a` replaced
/// the first): every duplicate key is an error at its second place.
fn check_duplicates(ctx: &Ctx) -> Result<(), PipelineError> {
    let Some(d) = ctx.locator.duplicates.first() else { return Ok(()) };
    let (what, help) = if d.path.starts_with("stages.") && d.path.matches('.').count() == 1 {
        ("stage", "stage names must be unique: rename one of them")
    } else {
        ("key", "remove one of them")
    };
    Err(PipelineError {
        file: ctx.file.to_path_buf(),
        pos: Some(d.again),
        field: d.path.clone(),
        message: format!(
            "{what} `{}` is defined twice (first at line {}); the second would silently replace the first",
            d.path.rsplit('.').next().unwrap_or(&d.path),
            d.first.line
        ),
        help: Some(help.into()),
    })
}

/// The file's `params:` (a map, empty when absent) with `overrides` applied in order,
/// each error placed at the param it names.
fn overridden_params(
    params: Option<Value>,
    overrides: &[overrides::Override],
    ctx: &Ctx,
) -> Result<Value, PipelineError> {
    let mut params = params.unwrap_or(Value::Mapping(Default::default()));
    if !matches!(params, Value::Mapping(_)) {
        return Err(ctx.err("params", "`params` must be a map of values"));
    }
    for o in overrides {
        overrides::apply(&mut params, o).map_err(|e| {
            let field = format!("params.{}", o.key);
            PipelineError {
                file: ctx.file.to_path_buf(),
                pos: ctx.locator.find(&field),
                field,
                message: e.to_string(),
                help: hangar_util::hint::Hint::hint(&e),
            }
        })?;
    }
    Ok(params)
}

/// One input set (at `field`) checked: exactly one of `glob`, `files`, `values`; paths
/// rendered against `params` and confined to what a job may read, globs parsed.
fn input_set(ctx: &Ctx, params: &Value, field: String, inp: schema::RawInput) -> Result<InputSet, PipelineError> {
    // Input paths may name params (`${params.data}/*.vsp3`): rendered here, once.
    let render = |v: Vec<String>, what: &str| -> Result<Vec<String>, PipelineError> {
        v.into_iter()
            .enumerate()
            .map(|(i, p)| {
                let f = format!("{field}.{what}[{i}]");
                let t = Template::parse(&p).map_err(|m| ctx.err(&f, m))?;
                t.render(template::Mode::Plain, &mut |r| match (r.root.as_str(), lookup_path(params, &r.path)) {
                    // The value's own words, without the reference (as it always read).
                    ("params", Some(v)) => template::render_value(v).map_err(TemplateError::Scalar),
                    _ => Err(TemplateError::ParamsOnly(r.clone())),
                })
                .map_err(|m| ctx.err(&f, m))
            })
            .collect()
    };
    Ok(match (inp.glob, inp.files, inp.values) {
        (Some(g), None, None) => {
            let pats = render(g.to_vec(), "glob")?;
            for (i, p) in pats.iter().enumerate() {
                check_read_path(p).map_err(|m| ctx.err(format!("{field}.glob[{i}]"), m))?;
                glob::Pattern::new(p).map_err(|e| ctx.err(format!("{field}.glob"), format!("bad glob `{p}`: {e}")))?;
            }
            InputSet::Glob(pats)
        }
        (None, Some(f), None) => {
            let f = render(f, "files")?;
            for (i, p) in f.iter().enumerate() {
                check_read_path(p).map_err(|m| ctx.err(format!("{field}.files[{i}]"), m))?;
            }
            InputSet::Files(f)
        }
        (None, None, Some(v)) => InputSet::Values(v),
        _ => return Err(ctx.err(field, "an input set needs exactly one of `glob`, `files`, `values`")),
    })
}

fn deserialize(source: &str, ctx: &Ctx) -> Result<RawPipeline, PipelineError> {
    let de = serde_yaml::Deserializer::from_str(source);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let field = path_string(e.path());
        let inner = e.into_inner();
        let mut msg = inner.to_string();
        // serde_yaml appends " at line L column C"; the position is shown in front instead.
        if let Some(i) = msg.find(" at line ") {
            msg.truncate(i);
        }
        let pos = inner.location().map(|l| locate::Pos { line: l.line(), column: l.column() });
        // serde_yaml puts the path in front of its message; the field is shown already.
        if let Some((head, tail)) = msg.split_once(": ") {
            if !head.contains(' ') {
                msg = tail.to_string();
            }
        }
        msg = shorten_quoted(&msg, 60);
        for (internal, shown) in [
            ("struct RawStage", "a stage (a map with `run:` or `uses:`)"),
            ("struct RawInput", "an input set (a map with `glob:`, `files:` or `values:`)"),
            ("struct RawPipeline", "a pipeline (a map with `stages:`)"),
            ("struct RawEnv", "a map with `vars:`"),
            ("struct RawResources", "a map with `cpus:`, `mem:`, `gpus:`"),
        ] {
            msg = msg.replace(internal, shown);
        }
        let mut help = None;
        if let Some(rest) = msg.strip_prefix("unknown field `") {
            let word = rest.split('`').next().unwrap_or_default();
            let parent = field.rsplit_once('.').map(|(p, _)| p).unwrap_or("");
            let parent = if field == word { "" } else { parent };
            help = did_you_mean(word, schema::known_fields(parent).iter().copied())
                .map(|s| format!("did you mean `{s}`?"));
            msg = format!("unknown field `{word}`");
        }
        PipelineError {
            file: ctx.file.to_path_buf(),
            pos: pos.or_else(|| ctx.locator.find(&field)),
            field,
            message: msg,
            help,
        }
    })
}

/// `invalid type: string "…"` with the quoted value cut to `max` characters: a text file
/// given as a pipeline was dumped whole into the error.
fn shorten_quoted(msg: &str, max: usize) -> String {
    let Some(start) = msg.find("string \"").map(|i| i + "string \"".len()) else { return msg.to_string() };
    let Some(len) = msg[start..].rfind("\", expected") else { return msg.to_string() };
    let value = &msg[start..start + len];
    if value.chars().count() <= max {
        return msg.to_string();
    }
    let cut: String = value.chars().take(max).collect();
    format!("{}{cut}…{}", &msg[..start], &msg[start + len..])
}

fn path_string(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut s = String::new();
    for seg in path.iter() {
        match seg {
            Segment::Seq { index } => s.push_str(&format!("[{index}]")),
            Segment::Map { key } | Segment::Enum { variant: key } => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(key);
            }
            Segment::Unknown => {}
        }
    }
    s
}

/// Why a path is refused: what [`check_read_path`] and [`check_rel_path`] find.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PathError {
    #[error("empty path")]
    Empty,
    #[error("`{0}` is absolute; paths must be relative to the workspace")]
    Absolute(String),
    #[error("`{0}` leaves the workspace (`..` is not allowed)")]
    LeavesWorkspace(String),
}

/// A path a job only reads (inputs, deps): anywhere, e.g. a shared data folder beside the
/// workspace; only outs must stay inside it.
pub(crate) fn check_read_path(p: &str) -> Result<(), PathError> {
    if p.trim().is_empty() {
        Err(PathError::Empty)
    } else {
        Ok(())
    }
}

/// A workspace-relative path: not absolute, no `..`, not empty.
pub(crate) fn check_rel_path(p: &str) -> Result<(), PathError> {
    if p.trim().is_empty() {
        return Err(PathError::Empty);
    }
    let path = Path::new(p);
    if path.is_absolute() {
        return Err(PathError::Absolute(p.to_string()));
    }
    if path.components().any(|c| matches!(c, Component::ParentDir)) {
        return Err(PathError::LeavesWorkspace(p.to_string()));
    }
    Ok(())
}

impl Pipeline {
    /// The pipeline with only the stages `keep` marks, re-indexed; `keep` must be closed
    /// upward (every kept stage's upstream stages kept), as deps name stages.
    pub fn subset(&self, keep: &[bool]) -> Pipeline {
        let mut p = self.clone();
        p.stages = self.stages.iter().filter(|s| keep.get(s.index).copied().unwrap_or(false)).cloned().collect();
        for (i, s) in p.stages.iter_mut().enumerate() {
            s.index = i;
        }
        p
    }

    pub fn stage(&self, name: &str) -> Option<&Stage> {
        self.stages.iter().find(|s| s.name == name)
    }

    /// The stages that write `path` (workspace-relative): one of their outs, references
    /// read as any name, is the path, a folder holding it, or lies inside folder `path`.
    /// What `hangar run PATH` builds, as make and Snakemake take a file as a target.
    pub fn stages_writing(&self, path: &str) -> Vec<&str> {
        self.stages
            .iter()
            .filter(|s| s.outs.iter().any(|o| outs_check::writes(o, path)))
            .map(|s| s.name.as_str())
            .collect()
    }

    /// An error located at `field` of this pipeline's file.
    pub fn error(&self, field: impl Into<String>, message: impl std::fmt::Display) -> PipelineError {
        Ctx { file: &self.file, locator: &self.locator }.err(field, message)
    }
}
