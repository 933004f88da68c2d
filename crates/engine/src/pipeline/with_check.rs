//! A built-in stage's `with:` checked against its kind's arguments when the pipeline loads,
//! so a misspelt or mistyped argument stops the run before any stage runs, at its
//! `file:line:column`.
//!
//! What the loader can render is checked rendered: `${params...}`, `${stage}`, and
//! `${matrix...}` (once per combination of the stage's matrix). An argument whose value
//! refers to anything a job alone knows (`${item}`, `${in}`, `${deps}`, `${out}`, ...) is
//! left to the job: when the kind refuses it, the check drops that argument and asks
//! again, and a refusal only for an argument so dropped being absent counts as a pass.
//! The key of such an argument is still checked (an unknown key is an error whatever its
//! value). The job checks the fully rendered `with` once more, with the same messages.

use super::error::{ArgError, ArgProblem, PipelineError};
use super::template::{self, lookup_path, Part, Rendered, Template, TemplateError, VarRef};
use super::{KindCatalog, StageCtx};
use indexmap::IndexMap;
use serde_json::Value as J;
use serde_yaml::Value;

/// Matrix combinations checked at most; past that the jobs check their own.
const MAX_COMBOS: usize = 4096;

/// Roots the loader renders; every other root is known per job only.
const LOAD_ROOTS: [&str; 3] = ["params", "matrix", "stage"];

pub(super) fn check(
    sc: &StageCtx,
    kinds: &dyn KindCatalog,
    kind: &str,
    with: &Value,
    matrix: &IndexMap<String, Vec<Value>>,
) -> Result<(), PipelineError> {
    for combo in combos(matrix) {
        let env = LoadEnv { params: sc.params, combo: &combo, stage: sc.name };
        let (mut rendered, deferred) = match with {
            Value::Mapping(m) => {
                let mut obj = serde_json::Map::new();
                let mut deferred = Vec::new();
                for (k, v) in m {
                    let key = template::scalar_text(k).unwrap_or_default();
                    match env.value(v) {
                        Some(x) => {
                            obj.insert(key, x);
                        }
                        // A placeholder the kind may refuse; it is dropped when it does.
                        None => {
                            obj.insert(key.clone(), J::Null);
                            deferred.push(key);
                        }
                    }
                }
                (J::Object(obj), deferred)
            }
            other => match env.value(other) {
                Some(x) => (x, vec![]),
                None => return Ok(()),
            },
        };
        let mut dropped: Vec<String> = Vec::new();
        while let Err(e) = kinds.check_with(kind, &rendered) {
            if matches!(&e.problem, ArgProblem::Missing(k) if dropped.contains(k)) {
                break;
            }
            let top = e.field.split(['.', '[']).next().unwrap_or_default().to_string();
            if e.problem != ArgProblem::Unknown && deferred.contains(&top) && !dropped.contains(&top) {
                if let J::Object(o) = &mut rendered {
                    o.remove(&top);
                }
                dropped.push(top);
                continue;
            }
            return Err(located(sc, e, &combo));
        }
    }
    Ok(())
}

/// The kind's error at its place in the file: an unknown key at the key, a bad value at
/// the value, a missing argument at `with`.
fn located(sc: &StageCtx, e: ArgError, combo: &[(String, Value)]) -> PipelineError {
    let with = sc.f("with");
    let field = if e.field.is_empty() { with.clone() } else { format!("{with}.{}", e.field) };
    let pos = match e.problem {
        ArgProblem::Unknown => sc.ctx.locator.find(&field),
        ArgProblem::Invalid => sc.ctx.locator.find_value(&field),
        ArgProblem::Missing(_) => sc.ctx.locator.find(&with),
    };
    let mut message = e.message;
    if !combo.is_empty() {
        let at: Vec<String> =
            combo.iter().map(|(k, v)| format!("{k}: {}", template::scalar_text(v).unwrap_or_default())).collect();
        message.push_str(&format!(" (matrix {})", at.join(", ")));
    }
    PipelineError { file: sc.ctx.file.to_path_buf(), pos, field, message, help: e.help }
}

/// Every combination of the matrix's values, axes in order (one empty one without a matrix).
fn combos(matrix: &IndexMap<String, Vec<Value>>) -> Vec<Vec<(String, Value)>> {
    let mut out: Vec<Vec<(String, Value)>> = vec![vec![]];
    for (axis, values) in matrix {
        let mut next = Vec::new();
        'fill: for c in &out {
            for v in values {
                if next.len() >= MAX_COMBOS {
                    break 'fill;
                }
                let mut c = c.clone();
                c.push((axis.clone(), v.clone()));
                next.push(c);
            }
        }
        out = next;
    }
    out
}

/// What the loader knows of a job: params, one matrix combination, the stage's name.
struct LoadEnv<'a> {
    params: &'a Value,
    combo: &'a [(String, Value)],
    stage: &'a str,
}

impl LoadEnv<'_> {
    fn lookup(&self, r: &VarRef) -> Result<Rendered, TemplateError> {
        let value = |why| TemplateError::Value { reference: r.clone(), why };
        match r.root.as_str() {
            "params" => template::render_value(
                lookup_path(self.params, &r.path).ok_or_else(|| TemplateError::NoParam(r.clone()))?,
            )
            .map_err(value),
            "matrix" => {
                let axis = r.path.first().map(String::as_str).unwrap_or_default();
                let (_, v) = self
                    .combo
                    .iter()
                    .find(|(k, _)| k == axis)
                    .ok_or_else(|| TemplateError::NoAxis(axis.to_string()))?;
                template::scalar_text(v).map(Rendered::Word).map_err(value)
            }
            "stage" => Ok(Rendered::Word(self.stage.to_string())),
            _ => Err(TemplateError::PerJob(r.clone())),
        }
    }

    /// `v` as a job renders it (`jobs::Vars::render_with`), or `None` when it needs what
    /// only a job knows (or does not render: the job reports that).
    fn value(&self, v: &Value) -> Option<J> {
        Some(match v {
            Value::String(s) => {
                let t = Template::parse(s).ok()?;
                if t.vars().any(|r| !LOAD_ROOTS.contains(&r.root.as_str())) {
                    return None;
                }
                match t.parts.as_slice() {
                    [Part::Var(r)] => match self.lookup(r).ok()? {
                        Rendered::Word(w) => J::String(w),
                        Rendered::List(ws) => J::Array(ws.into_iter().map(J::String).collect()),
                    },
                    _ => J::String(t.render(template::Mode::Plain, &mut |r| self.lookup(r)).ok()?),
                }
            }
            Value::Sequence(items) => J::Array(items.iter().map(|x| self.value(x)).collect::<Option<_>>()?),
            Value::Mapping(m) => {
                let mut o = serde_json::Map::new();
                for (k, x) in m {
                    o.insert(template::scalar_text(k).unwrap_or_default(), self.value(x)?);
                }
                J::Object(o)
            }
            other => serde_json::to_value(other).ok()?,
        })
    }
}
