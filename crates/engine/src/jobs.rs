//! Jobs: one stage x one item x one matrix combination. Expansion of stages into jobs,
//! rendering of their templates, and how their paths are checked.

use crate::pipeline::template::{
    lookup_path, render_value, scalar_text, Mode, Rendered, Template, TemplateError, VarRef,
};
use crate::pipeline::{check_rel_path, InputSet, Pipeline, Stage};
use serde_yaml::Value;
use std::path::Path;

/// What a job of a fan-out stage is about.
#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    /// A stage without `foreach`.
    Unit,
    /// A workspace file (from a glob or file list, or produced by an upstream job).
    File(String),
    /// A value from an input set's `values`.
    Value(Value),
}

impl Item {
    /// The label of the item in the job id.
    pub fn label(&self) -> Option<String> {
        match self {
            Item::Unit => None,
            Item::File(p) => Some(p.clone()),
            Item::Value(v) => Some(match v {
                Value::Mapping(m) => m
                    .get(Value::String("name".into()))
                    .and_then(|n| scalar_text(n).ok())
                    .unwrap_or_else(|| serde_json::to_string(v).unwrap_or_default()),
                other => scalar_text(other).unwrap_or_default(),
            }),
        }
    }
}

/// One combination of matrix axis values.
pub(crate) type Combo = Vec<(String, Value)>;

/// The id of a job: `stage`, or `stage[item,axis=value]`.
// Written into one string: made for every job of a plan and of a memo's check (10^5).
pub(crate) fn job_id(stage: &str, item: &Item, combo: &Combo) -> String {
    let file = match item {
        Item::File(p) => p.len(),
        _ => 0,
    };
    let mut id = String::with_capacity(stage.len() + file + 2 + 16 * combo.len());
    id.push_str(stage);
    let mut labels = 0;
    let mut label = |id: &mut String, text: &str| {
        id.push(if labels == 0 { '[' } else { ',' });
        id.push_str(text);
        labels += 1;
    };
    match item {
        Item::Unit => {}
        Item::File(p) => label(&mut id, p),
        Item::Value(_) => label(&mut id, &item.label().unwrap_or_default()),
    }
    for (k, v) in combo {
        label(&mut id, &format!("{k}={}", scalar_text(v).unwrap_or_default()));
    }
    if labels > 0 {
        id.push(']');
    }
    id
}

/// The cartesian product of a stage's matrix axes (one empty combo without a matrix).
pub(crate) fn combos(stage: &Stage) -> Vec<Combo> {
    let mut out: Vec<Combo> = vec![vec![]];
    for (axis, values) in &stage.matrix {
        out = out
            .into_iter()
            .flat_map(|c| {
                values.iter().map(move |v| {
                    let mut c = c.clone();
                    c.push((axis.clone(), v.clone()));
                    c
                })
            })
            .collect();
    }
    out
}

/// The items of input set `name`, resolved against the workspace.
pub fn input_items(
    p: &Pipeline,
    name: &str,
    workspace: &Path,
) -> Result<Vec<Item>, crate::pipeline::error::PipelineError> {
    let set = &p.inputs[name];
    match set {
        InputSet::Glob(pats) => {
            let mut files = Vec::new();
            let mut types = FileTypes::default();
            for (i, pat) in pats.iter().enumerate() {
                let full = workspace.join(pat);
                let bad = |e: glob::PatternError| p.error(format!("inputs.{name}.glob[{i}]"), format!("bad glob: {e}"));
                // Relative to the workspace as written (`../shared/...` stays so), or
                // absolute for an absolute pattern.
                let mut keep = |entry: &Path| {
                    let shown = entry.strip_prefix(workspace).unwrap_or(entry);
                    files.push(shown.to_string_lossy().into_owned());
                };
                match last_level_glob(&full) {
                    Some((dir, last)) => {
                        let last = glob::Pattern::new(last).map_err(bad)?;
                        // The folder as shown once, each match's path made from it and its
                        // name (the path `keep` would show): one allocation a match.
                        let shown = dir.strip_prefix(workspace).unwrap_or(dir).to_string_lossy();
                        for name in matching_files(dir, &last) {
                            files.push(if shown.is_empty() {
                                name
                            } else {
                                let sep = if shown.ends_with('/') { "" } else { "/" };
                                [shown.as_ref(), sep, &name].concat()
                            });
                        }
                    }
                    None => {
                        for entry in glob::glob(&full.to_string_lossy()).map_err(bad)?.flatten() {
                            if types.is_file(&entry) {
                                keep(&entry);
                            }
                        }
                    }
                }
            }
            files.sort_unstable();
            files.dedup();
            Ok(files.into_iter().map(Item::File).collect())
        }
        InputSet::Files(files) => files
            .iter()
            .enumerate()
            .map(|(i, f)| {
                if workspace.join(f).is_file() {
                    Ok(Item::File(f.clone()))
                } else {
                    Err(p.error(format!("inputs.{name}.files[{i}]"), format!("file `{f}` does not exist")))
                }
            })
            .collect(),
        InputSet::Values(vals) => Ok(vals.iter().cloned().map(Item::Value).collect()),
    }
}

/// Whether paths are regular files (links followed), from one listing per folder: the
/// types a directory listing gives cost no `stat` per match (10^5 glob matches were 10^5
/// `stat` calls on every run).
#[derive(Default)]
struct FileTypes {
    /// Folder -> entry name -> regular file (`None`: a link, resolved when asked).
    dirs: std::collections::HashMap<std::path::PathBuf, std::collections::HashMap<std::ffi::OsString, Option<bool>>>,
}

impl FileTypes {
    fn is_file(&mut self, path: &Path) -> bool {
        let (Some(dir), Some(name)) = (path.parent(), path.file_name()) else { return path.is_file() };
        if !self.dirs.contains_key(dir) {
            let entries = std::fs::read_dir(dir).into_iter().flatten().flatten();
            let listing = entries
                .map(|e| {
                    let ft = e.file_type().ok();
                    (e.file_name(), ft.filter(|t| !t.is_symlink()).map(|t| t.is_file()))
                })
                .collect();
            self.dirs.insert(dir.to_path_buf(), listing);
        }
        match self.dirs[dir].get(name) {
            Some(Some(file)) => *file,
            _ => path.is_file(),
        }
    }
}

/// `pattern` as a folder without wildcards and a last component with them, when that is
/// where all its wildcards are (`data/*.txt`, the usual input set): such a glob is one
/// listing matched by name, not the glob crate's walk (a `PathBuf` and a sort key for each
/// of 10^5 entries). `**` and anything else go to the glob crate.
fn last_level_glob(pattern: &Path) -> Option<(&Path, &str)> {
    let wild = |s: &str| s.contains(['*', '?', '[', ']']);
    let last = pattern.file_name()?.to_str()?;
    let dir = pattern.parent()?;
    let literal_dir = dir.to_str().is_some_and(|d| !wild(d));
    let trailing_slash = pattern.to_str().is_some_and(|p| p.ends_with('/'));
    (literal_dir && wild(last) && !last.contains("**") && !trailing_slash).then_some((dir, last))
}

/// The names of the regular files (links followed) in `dir` that `last` matches as the
/// glob crate matches a last component (its default options; names that are not UTF-8
/// never match): the listing's types, a `stat` only for a link.
fn matching_files(dir: &Path, last: &glob::Pattern) -> Vec<String> {
    let entries = std::fs::read_dir(dir).into_iter().flatten().flatten();
    entries
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            if !last.matches_with(&name, glob::MatchOptions::new()) {
                return None;
            }
            let file = match e.file_type() {
                Ok(t) if !t.is_symlink() => t.is_file(),
                _ => dir.join(&name).is_file(),
            };
            file.then_some(name)
        })
        .collect()
}

/// Variables available while rendering one job's templates.
pub struct Vars<'a> {
    pub pipeline: &'a Pipeline,
    pub stage: &'a Stage,
    pub job_id: &'a str,
    pub item: &'a Item,
    pub combo: &'a Combo,
    /// Rendered outs: declared paths for the job key, staging paths for execution.
    pub outs: &'a [String],
    pub deps: &'a [String],
    pub deps_file: &'a str,
}

fn file_part(path: &str, part: &str) -> Option<String> {
    let p = Path::new(path);
    let s = |o: Option<&std::ffi::OsStr>| o.map(|x| x.to_string_lossy().into_owned()).unwrap_or_default();
    Some(match part {
        "path" => path.to_string(),
        "name" => s(p.file_name()),
        "stem" => {
            // `a.tar.gz` -> `a`: the name up to its first dot (a leading dot belongs to it).
            let name = s(p.file_name());
            match name[1.min(name.len())..].find('.') {
                Some(i) => name[..i + 1].to_string(),
                None => name,
            }
        }
        "ext" => s(p.extension()),
        "dir" => {
            p.parent().map(|d| d.to_string_lossy().into_owned()).filter(|d| !d.is_empty()).unwrap_or_else(|| ".".into())
        }
        _ => return None,
    })
}

impl Vars<'_> {
    pub fn lookup(&self, v: &VarRef) -> Result<Rendered, TemplateError> {
        let word = |s: String| Ok(Rendered::Word(s));
        let value = |why| TemplateError::Value { reference: v.clone(), why };
        match v.root.as_str() {
            "params" => {
                let val =
                    lookup_path(&self.pipeline.params, &v.path).ok_or_else(|| TemplateError::NoParam(v.clone()))?;
                render_value(val).map_err(value)
            }
            "item" | "in" => match (self.item, v.path.as_slice()) {
                (Item::File(p), []) => word(p.clone()),
                (Item::File(p), [part]) if v.root == "item" => {
                    file_part(p, part).map(Rendered::Word).ok_or_else(|| TemplateError::NoFilePart(v.clone()))
                }
                (Item::Value(val), path) if v.root == "item" => {
                    let x = lookup_path(val, path).ok_or_else(|| TemplateError::NoItemKey(v.clone()))?;
                    render_value(x).map_err(value)
                }
                _ => Err(TemplateError::NotForItem(v.clone())),
            },
            "matrix" => {
                let axis = v.path.first().map(String::as_str).unwrap_or_default();
                let val = self
                    .combo
                    .iter()
                    .find(|(k, _)| k == axis)
                    .map(|(_, x)| x)
                    .ok_or_else(|| TemplateError::NoAxis(axis.to_string()))?;
                scalar_text(val).map(Rendered::Word).map_err(value)
            }
            "stage" => word(self.stage.name.clone()),
            "job" => word(self.job_id.to_string()),
            "out" => self.outs.first().cloned().map(Rendered::Word).ok_or(TemplateError::NoOut),
            "outs" => match v.index {
                None => Ok(Rendered::List(self.outs.to_vec())),
                Some(i) => self
                    .outs
                    .get(i)
                    .cloned()
                    .map(Rendered::Word)
                    .ok_or_else(|| TemplateError::JobOutsIndex { reference: v.clone(), outs: self.outs.len() }),
            },
            "deps" => Ok(Rendered::List(self.deps.to_vec())),
            "deps_file" => word(self.deps_file.to_string()),
            other => Err(TemplateError::UnknownVariable(other.to_string())),
        }
    }

    pub fn render(&self, t: &Template, mode: Mode) -> Result<String, TemplateError> {
        t.render(mode, &mut |v| self.lookup(v))
    }

    /// Renders a path template and checks that it stays inside the workspace (outs).
    pub fn render_path(&self, t: &Template) -> Result<String, TemplateError> {
        let s = self.render(t, Mode::Plain)?;
        check_rel_path(&s)?;
        Ok(normalize(&s))
    }

    /// Renders a path a job reads (deps): it may lie outside the workspace.
    pub fn render_read_path(&self, t: &Template) -> Result<String, TemplateError> {
        let s = self.render(t, Mode::Plain)?;
        crate::pipeline::check_read_path(&s)?;
        Ok(if s.starts_with('/') { format!("/{}", normalize(&s)) } else { normalize(&s) })
    }

    /// Renders every string of a built-in's `with:` tree (a string that is exactly one
    /// list-valued reference becomes a list).
    pub fn render_with(&self, v: &Value) -> Result<serde_json::Value, TemplateError> {
        use serde_json::Value as J;
        Ok(match v {
            Value::String(s) => {
                let t = Template::parse(s)?;
                match t.parts.as_slice() {
                    [crate::pipeline::template::Part::Var(r)] => match self.lookup(r)? {
                        Rendered::Word(w) => J::String(w),
                        Rendered::List(ws) => J::Array(ws.into_iter().map(J::String).collect()),
                    },
                    _ => J::String(self.render(&t, Mode::Plain)?),
                }
            }
            Value::Sequence(items) => J::Array(items.iter().map(|x| self.render_with(x)).collect::<Result<_, _>>()?),
            Value::Mapping(m) => {
                let mut o = serde_json::Map::new();
                for (k, x) in m {
                    o.insert(scalar_text(k).unwrap_or_default(), self.render_with(x)?);
                }
                J::Object(o)
            }
            other => serde_json::to_value(other)?,
        })
    }
}

/// `a//b/./c/` -> `a/b/c/` (a trailing slash, marking a directory, is kept).
pub fn normalize(p: &str) -> String {
    let dir = p.ends_with('/');
    let mut s = p.split('/').filter(|c| !c.is_empty() && *c != ".").collect::<Vec<_>>().join("/");
    if dir && !s.is_empty() {
        s.push('/');
    }
    s
}

/// Files a shell command names literally (scripts it runs, data it reads): hashed into the
/// job key so that editing `stages/remesh.py` re-runs its stage.
pub(crate) fn referenced_files(t: &Template, workspace: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for part in &t.parts {
        if let crate::pipeline::template::Part::Lit(s) = part {
            for tok in s.split(|c: char| c.is_whitespace() || "|;&<>()`'\"=".contains(c)) {
                let tok = tok.trim();
                if tok.is_empty() || tok.starts_with('-') || tok.starts_with('$') || check_rel_path(tok).is_err() {
                    continue;
                }
                if workspace.join(tok).is_file() {
                    out.push(normalize(tok));
                }
            }
        }
    }
    out.sort();
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_parts_and_ids() {
        assert_eq!(file_part("data/a.tar.gz", "stem").unwrap(), "a");
        assert_eq!(file_part("data/.hidden", "stem").unwrap(), ".hidden");
        assert_eq!(file_part("a.obj", "dir").unwrap(), ".");
        assert_eq!(file_part("x/a.obj", "ext").unwrap(), "obj");
        let combo = vec![("k".to_string(), Value::from(3))];
        assert_eq!(job_id("s", &Item::File("a.txt".into()), &combo), "s[a.txt,k=3]");
        assert_eq!(job_id("s", &Item::Unit, &vec![]), "s");
        assert_eq!(job_id("s", &Item::Unit, &combo), "s[k=3]");
        assert_eq!(job_id("s", &Item::File("d/a.txt".into()), &vec![]), "s[d/a.txt]");
        let two = vec![("k".to_string(), Value::from(3)), ("m".to_string(), Value::from("x y"))];
        assert_eq!(job_id("s", &Item::Value(Value::from(0.5)), &two), "s[0.5,k=3,m=x y]");
        let named: Value = serde_yaml::from_str("{name: wing, span: 3}").unwrap();
        assert_eq!(job_id("s", &Item::Value(named), &vec![]), "s[wing]");
        assert_eq!(normalize("./a//b/"), "a/b/");
    }
}
