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
pub mod schema;
mod shell_lex;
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
pub fn parse_with(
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
    // serde keeps the last of two equal keys without a word (a second stage `a` replaced
    // the first): every duplicate key is an error at its second place.
    if let Some(d) = locator.duplicates.first() {
        let (what, help) = if d.path.starts_with("stages.") && d.path.matches('.').count() == 1 {
            ("stage", "stage names must be unique: rename one of them")
        } else {
            ("key", "remove one of them")
        };
        return Err(PipelineError {
            file: file.to_path_buf(),
            pos: Some(d.again),
            field: d.path.clone(),
            message: format!(
                "{what} `{}` is defined twice (first at line {}); the second would silently replace the first",
                d.path.rsplit('.').next().unwrap_or(&d.path),
                d.first.line
            ),
            help: Some(help.into()),
        });
    }
    let raw: RawPipeline = deserialize(source, &ctx)?;
    let mut params = raw.params.unwrap_or(Value::Mapping(Default::default()));
    if !matches!(params, Value::Mapping(_)) {
        return Err(ctx.err("params", "`params` must be a map of values"));
    }
    for o in overrides {
        overrides::apply(&mut params, o).map_err(|e| {
            let field = format!("params.{}", o.key);
            PipelineError {
                file: file.to_path_buf(),
                pos: ctx.locator.find(&field),
                field,
                message: e.to_string(),
                help: e.help(),
            }
        })?;
    }

    let mut inputs = IndexMap::new();
    for (name, inp) in raw.inputs {
        let field = format!("inputs.{name}");
        // Input paths may name params (`${params.data}/*.vsp3`): rendered here, once.
        let render = |v: Vec<String>, what: &str| -> Result<Vec<String>, PipelineError> {
            v.into_iter()
                .enumerate()
                .map(|(i, p)| {
                    let f = format!("{field}.{what}[{i}]");
                    let t = Template::parse(&p).map_err(|m| ctx.err(&f, m))?;
                    t.render(template::Mode::Plain, &mut |r| match (r.root.as_str(), lookup_path(&params, &r.path)) {
                        // The value's own words, without the reference (as it always read).
                        ("params", Some(v)) => template::render_value(v).map_err(TemplateError::Scalar),
                        _ => Err(TemplateError::ParamsOnly(r.clone())),
                    })
                    .map_err(|m| ctx.err(&f, m))
                })
                .collect()
        };
        let set = match (inp.glob, inp.files, inp.values) {
            (Some(g), None, None) => {
                let pats = render(g.to_vec(), "glob")?;
                for (i, p) in pats.iter().enumerate() {
                    check_read_path(p).map_err(|m| ctx.err(format!("{field}.glob[{i}]"), m))?;
                    glob::Pattern::new(p)
                        .map_err(|e| ctx.err(format!("{field}.glob"), format!("bad glob `{p}`: {e}")))?;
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
        };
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
pub fn check_read_path(p: &str) -> Result<(), PathError> {
    if p.trim().is_empty() {
        Err(PathError::Empty)
    } else {
        Ok(())
    }
}

/// A workspace-relative path: not absolute, no `..`, not empty.
pub fn check_rel_path(p: &str) -> Result<(), PathError> {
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

/// The names a stage may refer to, and its place in the file: what every part of a
/// stage's validation shares.
struct StageCtx<'a> {
    ctx: &'a Ctx<'a>,
    params: &'a Value,
    inputs: &'a IndexMap<String, InputSet>,
    stage_names: &'a [String],
    name: &'a str,
}

impl StageCtx<'_> {
    /// `stages.<name>.<sub>`.
    fn f(&self, sub: &str) -> String {
        format!("stages.{}.{sub}", self.name)
    }

    fn suggest_stage(&self, w: &str) -> Option<String> {
        did_you_mean(w, self.stage_names.iter().map(String::as_str).chain(self.inputs.keys().map(String::as_str)))
            .map(|s| format!("did you mean `{s}`?"))
    }
}

/// Checks a stage's templates' references and gathers the params they read.
struct Refs<'a> {
    ctx: &'a Ctx<'a>,
    params: &'a Value,
    has_item: bool,
    matrix: &'a IndexMap<String, Vec<Value>>,
    n_outs: usize,
    /// Dotted param paths read.
    reads: Vec<String>,
}

impl Refs<'_> {
    /// Every reference of `t` (at `field`) has one of the `allowed` roots and resolves.
    fn check(&mut self, field: String, t: &Template, allowed: &[&str]) -> Result<(), PipelineError> {
        let ctx = self.ctx;
        for v in t.vars() {
            if !allowed.contains(&v.root.as_str()) {
                let help = did_you_mean(&v.root, allowed.iter().copied()).map(|s| format!("did you mean `${{{s}}}`?"));
                return Err(ctx
                    .err(field, format!("`${{{}}}` cannot be used here (allowed: {})", v.dotted(), allowed.join(", ")))
                    .help(help));
            }
            check_var(ctx, &field, v, self.params, self.has_item, self.matrix, &mut self.reads)?;
        }
        t.check_outs_index(self.n_outs).map_err(|m| ctx.err(field, m))
    }
}

#[allow(clippy::too_many_arguments)]
fn stage(
    ctx: &Ctx,
    params: &Value,
    inputs: &IndexMap<String, InputSet>,
    stage_names: &[String],
    kinds: &dyn KindCatalog,
    index: usize,
    name: String,
    rs: RawStage,
) -> Result<Stage, PipelineError> {
    let valid_name = !name.is_empty() && name.chars().all(|c| c.is_alphanumeric() || c == '_' || c == '-');
    if !valid_name {
        return Err(ctx.err(format!("stages.{name}"), "stage names use letters, digits, `_` and `-`"));
    }
    let sc = StageCtx { ctx, params, inputs, stage_names, name: &name };
    let foreach = stage_foreach(&sc, rs.foreach.as_ref())?;
    check_matrix(&sc, &rs.matrix)?;
    let mut refs =
        Refs { ctx, params, has_item: foreach.is_some(), matrix: &rs.matrix, n_outs: rs.outs.len(), reads: Vec::new() };
    let action = stage_action(&sc, &rs, kinds, &mut refs)?;
    let outs = stage_outs(&sc, &rs.outs, &mut refs)?;
    let deps = stage_deps(&sc, &rs.deps, &mut refs)?;
    let (env, python_env) = stage_env(&sc, rs.env.as_ref(), &mut refs)?;
    let params_read = stage_params(&sc, &rs.params, refs.reads)?;
    let resources = stage_resources(&sc, rs.resources.as_ref())?;
    let timeout = match &rs.timeout {
        None => None,
        Some(v) => Some(parse_duration(v).map_err(|m| ctx.err(sc.f("timeout"), m))?),
    };
    Ok(Stage {
        name,
        index,
        description: rs.description,
        action,
        foreach,
        matrix: rs.matrix.into_iter().collect(),
        deps,
        outs,
        params: params_read,
        env,
        python_env,
        resources,
        retries: rs.retries,
        timeout,
    })
}

/// `foreach: NAME` or `foreach: { stage: NAME, glob: PATTERN }`.
fn stage_foreach(sc: &StageCtx, foreach: Option<&Value>) -> Result<Option<Foreach>, PipelineError> {
    let ctx = sc.ctx;
    let field = sc.f("foreach");
    let suggest = |w: &str| sc.suggest_stage(w);
    let resolve = |target: &str, glob_pat: Option<String>| {
        resolve_foreach(ctx, &field, target, glob_pat, sc.inputs, sc.stage_names, sc.name, &suggest)
    };
    match foreach {
        None => Ok(None),
        Some(Value::String(s)) => Ok(Some(resolve(s, None)?)),
        Some(Value::Mapping(m)) => {
            let mut stage = None;
            let mut glob_pat = None;
            for (k, v) in m {
                match (k.as_str(), v.as_str()) {
                    (Some("stage"), Some(s)) => stage = Some(s.to_string()),
                    (Some("glob"), Some(g)) => {
                        glob::Pattern::new(g)
                            .map_err(|e| ctx.err(sc.f("foreach.glob"), format!("bad glob `{g}`: {e}")))?;
                        glob_pat = Some(g.to_string())
                    }
                    (Some(k), _) => {
                        return Err(ctx
                            .err(sc.f(&format!("foreach.{k}")), format!("unknown or non-string field `{k}`"))
                            .help(did_you_mean(k, ["stage", "glob"]).map(|s| format!("did you mean `{s}`?"))))
                    }
                    _ => return Err(ctx.err(field.clone(), "keys must be strings")),
                }
            }
            let s = stage.ok_or_else(|| ctx.err(field.clone(), "`foreach` as a map needs `stage: NAME`"))?;
            Ok(Some(resolve(&s, glob_pat)?))
        }
        Some(_) => Err(ctx.err(field.clone(), "`foreach` names an input set or a stage")),
    }
}

/// Every matrix axis has a value (a matrix combines with any fan-out).
fn check_matrix(sc: &StageCtx, matrix: &IndexMap<String, Vec<Value>>) -> Result<(), PipelineError> {
    for (k, vals) in matrix {
        if vals.is_empty() {
            return Err(sc.ctx.err(sc.f(&format!("matrix.{k}")), "a matrix axis needs at least one value"));
        }
    }
    Ok(())
}

/// `run:` (a checked shell command) or `uses:` (a known kind, its `with:` checked).
fn stage_action(
    sc: &StageCtx,
    rs: &RawStage,
    kinds: &dyn KindCatalog,
    refs: &mut Refs,
) -> Result<Action, PipelineError> {
    let ctx = sc.ctx;
    let action = match (&rs.run, &rs.uses) {
        (Some(cmd), None) => {
            let t = Template::parse(cmd).map_err(|m| ctx.err(sc.f("run"), m))?;
            refs.check(sc.f("run"), &t, CMD_ROOTS)?;
            t.shell_quoting().map_err(|e| ctx.err(sc.f("run"), e.message).help(Some(e.help)))?;
            Action::Shell(t)
        }
        (None, Some(kind)) => {
            if !kinds.has_kind(kind) {
                let names = kinds.kind_names();
                let help = did_you_mean(kind, names.iter().map(String::as_str))
                    .map(|s| format!("did you mean `{s}`?"))
                    .or_else(|| Some(format!("built-in kinds: {}", names.join(", "))));
                return Err(ctx.err(sc.f("uses"), format!("unknown built-in stage kind `{kind}`")).help(help));
            }
            let with = rs.with.clone().unwrap_or(Value::Mapping(Default::default()));
            let mut strings = Vec::new();
            collect_strings(&with, &sc.f("with"), &mut strings);
            for (field, s) in strings {
                let t = Template::parse(&s).map_err(|m| ctx.err(field.clone(), m))?;
                refs.check(field, &t, CMD_ROOTS)?;
            }
            with_check::check(sc, kinds, kind, &with, refs.matrix)?;
            Action::Builtin { kind: kind.clone(), with }
        }
        (Some(_), Some(_)) => return Err(ctx.err(sc.f("uses"), "a stage has either `run` or `uses`, not both")),
        (None, None) => {
            return Err(ctx
                .err(format!("stages.{}", sc.name), "a stage needs `run: <shell command>` or `uses: <built-in kind>`"))
        }
    };
    if rs.with.is_some() && rs.uses.is_none() {
        return Err(ctx.err(sc.f("with"), "`with` gives arguments to a built-in kind; this stage has no `uses`"));
    }
    Ok(action)
}

/// Outs: templates of workspace-relative paths.
fn stage_outs(sc: &StageCtx, raw: &[String], refs: &mut Refs) -> Result<Vec<Template>, PipelineError> {
    let ctx = sc.ctx;
    let mut outs = Vec::new();
    for (i, o) in raw.iter().enumerate() {
        let field = sc.f(&format!("outs[{i}]"));
        let t = Template::parse(o).map_err(|m| ctx.err(field.clone(), m))?;
        refs.check(field.clone(), &t, PATH_ROOTS)?;
        let literal: String = t
            .parts
            .iter()
            .map(|p| match p {
                template::Part::Lit(s) => s.as_str(),
                template::Part::Var(_) => "x",
            })
            .collect();
        check_rel_path(&literal).map_err(|m| ctx.err(field, m))?;
        outs.push(t);
    }
    Ok(outs)
}

/// Deps: a stage's name, or a path template.
fn stage_deps(sc: &StageCtx, raw: &[String], refs: &mut Refs) -> Result<Vec<Dep>, PipelineError> {
    let (ctx, name) = (sc.ctx, sc.name);
    let mut deps = Vec::new();
    for (i, d) in raw.iter().enumerate() {
        let field = sc.f(&format!("deps[{i}]"));
        if sc.stage_names.iter().any(|s| s == d) {
            if d == name {
                return Err(ctx.err(field, format!("stage `{name}` depends on itself: {name} -> {name}")));
            }
            deps.push(Dep::Stage(d.clone()));
            continue;
        }
        let t = Template::parse(d).map_err(|m| ctx.err(field.clone(), m))?;
        refs.check(field.clone(), &t, PATH_ROOTS)?;
        check_read_path(d).map_err(|m| ctx.err(field, m))?;
        deps.push(Dep::Path(t));
    }
    Ok(deps)
}

/// A job's environment: `env.vars` (templates) and `env.python` (a requirements file).
#[allow(clippy::type_complexity)]
fn stage_env(
    sc: &StageCtx,
    raw: Option<&schema::RawEnv>,
    refs: &mut Refs,
) -> Result<(Vec<(String, Template)>, Option<String>), PipelineError> {
    let ctx = sc.ctx;
    let mut env = Vec::new();
    if let Some(e) = raw {
        for (k, v) in &e.vars {
            let field = sc.f(&format!("env.vars.{k}"));
            let t = Template::parse(v).map_err(|m| ctx.err(field.clone(), m))?;
            refs.check(field, &t, CMD_ROOTS)?;
            env.push((k.clone(), t));
        }
    }
    let python_env = match raw.and_then(|e| e.python.clone()) {
        None => None,
        Some(req) => {
            let field = sc.f("env.python");
            check_rel_path(&req).map_err(|m| ctx.err(field.clone(), m))?;
            Some(req)
        }
    };
    Ok((env, python_env))
}

/// The declared `params:` (each defined) joined to those the templates read; sorted, unique.
fn stage_params(sc: &StageCtx, declared: &[String], mut reads: Vec<String>) -> Result<Vec<String>, PipelineError> {
    for (i, p) in declared.iter().enumerate() {
        let segs: Vec<String> = p.split('.').map(str::to_string).collect();
        if lookup_path(sc.params, &segs).is_none() {
            return Err(sc.ctx.err(
                sc.f(&format!("params[{i}]")),
                format!("stage reads param `{p}`, which `params` does not define"),
            ));
        }
        reads.push(p.clone());
    }
    reads.sort();
    reads.dedup();
    Ok(reads)
}

fn stage_resources(sc: &StageCtx, raw: Option<&schema::RawResources>) -> Result<Resources, PipelineError> {
    let mut resources = Resources::default();
    if let Some(r) = raw {
        if let Some(c) = r.cpus {
            if c == 0 {
                return Err(sc.ctx.err(sc.f("resources.cpus"), "`cpus` must be at least 1"));
            }
            resources.cpus = c;
        }
        if let Some(m) = &r.mem {
            resources.mem_mb = parse_mem(m).map_err(|msg| sc.ctx.err(sc.f("resources.mem"), msg))?;
        }
        resources.gpus = r.gpus.unwrap_or(0);
    }
    Ok(resources)
}

#[allow(clippy::too_many_arguments)]
fn resolve_foreach(
    ctx: &Ctx,
    field: &str,
    target: &str,
    glob_pat: Option<String>,
    inputs: &IndexMap<String, InputSet>,
    stage_names: &[String],
    me: &str,
    suggest: &dyn Fn(&str) -> Option<String>,
) -> Result<Foreach, PipelineError> {
    let is_input = inputs.contains_key(target);
    let is_stage = stage_names.iter().any(|s| s == target);
    match (is_input, is_stage) {
        (true, true) => Err(ctx.err(field, format!("`{target}` is both an input set and a stage; rename one"))),
        (true, false) if glob_pat.is_none() => Ok(Foreach::Input(target.to_string())),
        (true, false) => Err(ctx.err(field, "`glob` filters a stage's outputs; an input set has its own `glob`")),
        (false, true) if target == me => {
            Err(ctx.err(field, format!("stage `{me}` fans out over itself: {me} -> {me}")))
        }
        (false, true) => Ok(Foreach::Stage { stage: target.to_string(), glob: glob_pat }),
        (false, false) => {
            Err(ctx.err(field, format!("`foreach: {target}` names no input set and no stage")).help(suggest(target)))
        }
    }
}

fn check_var(
    ctx: &Ctx,
    field: &str,
    v: &VarRef,
    params: &Value,
    has_item: bool,
    matrix: &IndexMap<String, Vec<Value>>,
    reads: &mut Vec<String>,
) -> Result<(), PipelineError> {
    match v.root.as_str() {
        "params" => {
            if v.path.is_empty() || lookup_path(params, &v.path).is_none() {
                let last = v.path.last().cloned().unwrap_or_default();
                let parent = lookup_path(params, &v.path[..v.path.len().saturating_sub(1)]);
                let keys: Vec<String> = match parent {
                    Some(Value::Mapping(m)) => m.keys().filter_map(|k| k.as_str().map(str::to_string)).collect(),
                    _ => vec![],
                };
                let help = did_you_mean(&last, keys.iter().map(String::as_str)).map(|s| format!("did you mean `{s}`?"));
                return Err(ctx.err(field, format!("`${{{}}}`: no such param", v.dotted())).help(help));
            }
            // A map (or a list of maps) has no text: refuse it here, located, not when a
            // job renders its command.
            if let Some(value) = lookup_path(params, &v.path) {
                if let Err(e) = template::render_value(value) {
                    let keys: Vec<String> = match value {
                        Value::Mapping(m) => m.keys().filter_map(|k| k.as_str().map(str::to_string)).collect(),
                        _ => vec![],
                    };
                    let help = (!keys.is_empty()).then(|| {
                        let dotted = v.dotted();
                        keys.iter().map(|k| format!("`${{{dotted}.{k}}}`")).collect::<Vec<_>>().join(", ")
                    });
                    return Err(ctx
                        .err(field, format!("`${{{}}}` {e}", v.dotted()))
                        .help(help.map(|h| format!("use one of {h}"))));
                }
            }
            reads.push(v.path.join("."));
        }
        "item" | "in" if !has_item => {
            return Err(ctx.err(field, format!("`${{{}}}` is only defined in a stage with `foreach`", v.dotted())))
        }
        "matrix" => {
            let key = v.path.first().filter(|_| v.path.len() == 1);
            if !key.is_some_and(|k| matrix.contains_key(k)) {
                return Err(ctx.err(field, format!("`${{{}}}` names no axis of this stage's `matrix`", v.dotted())));
            }
        }
        _ => {}
    }
    Ok(())
}

fn collect_strings(v: &Value, field: &str, out: &mut Vec<(String, String)>) {
    match v {
        Value::String(s) => out.push((field.to_string(), s.clone())),
        Value::Sequence(items) => {
            for (i, x) in items.iter().enumerate() {
                collect_strings(x, &format!("{field}[{i}]"), out)
            }
        }
        Value::Mapping(m) => {
            for (k, x) in m {
                let key = k.as_str().map(str::to_string).unwrap_or_else(|| format!("{k:?}"));
                collect_strings(x, &format!("{field}.{key}"), out)
            }
        }
        _ => {}
    }
}

/// The longest timeout accepted: a year (Duration::from_secs_f64 panics past its range).
const MAX_TIMEOUT_S: f64 = 366.0 * 86400.0;

fn seconds(n: f64) -> Result<Duration, String> {
    if !(n.is_finite() && n > 0.0) {
        return Err("a timeout must be a positive, finite duration".into());
    }
    if n > MAX_TIMEOUT_S {
        return Err(format!("a timeout of {n} s is more than a year; leave `timeout` out for none"));
    }
    Ok(Duration::from_secs_f64(n))
}

fn parse_duration(v: &Value) -> Result<Duration, String> {
    if let Some(n) = v.as_f64() {
        if n > 0.0 || !n.is_finite() {
            return seconds(n);
        }
    }
    let s = v.as_str().ok_or("a timeout is seconds or a duration like `90s`, `5m`, `2h`")?.trim();
    let (num, unit) = s.split_at(s.find(|c: char| c.is_alphabetic()).unwrap_or(s.len()));
    let n: f64 = num.trim().parse().map_err(|_| format!("`{s}` is not a duration (e.g. `90s`, `5m`, `2h`)"))?;
    let mult = match unit {
        "" | "s" => 1.0,
        "ms" => 0.001,
        "m" | "min" => 60.0,
        "h" => 3600.0,
        _ => return Err(format!("unknown unit `{unit}` in `{s}` (use ms, s, m or h)")),
    };
    if n <= 0.0 {
        return Err("a timeout must be positive".into());
    }
    seconds(n * mult)
}

fn parse_mem(v: &Value) -> Result<u64, String> {
    if let Some(n) = v.as_u64() {
        return Ok(n);
    }
    let s = v.as_str().ok_or("memory is megabytes or a size like `512M`, `4G`")?.trim();
    let (num, unit) = s.split_at(s.find(|c: char| c.is_alphabetic()).unwrap_or(s.len()));
    let n: f64 = num.trim().parse().map_err(|_| format!("`{s}` is not a size (e.g. `512M`, `4G`)"))?;
    let mult = match unit.to_ascii_uppercase().as_str() {
        "" | "M" | "MB" => 1.0,
        "G" | "GB" => 1024.0,
        "K" | "KB" => 1.0 / 1024.0,
        _ => return Err(format!("unknown unit `{unit}` in `{s}` (use K, M or G)")),
    };
    let mb = (n * mult).ceil();
    // `as u64` would turn NaN and negatives into 0 and saturate huge sizes silently.
    if !(mb.is_finite() && mb >= 0.0 && mb < u64::MAX as f64) {
        return Err(format!("`{s}` is not a size Hangar can reserve (e.g. `512M`, `4G`)"));
    }
    Ok(mb as u64)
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
