//! `${...}` interpolation: parsing templates once, rendering them per job.
//!
//! In a shell command (`Mode::Shell`) no value is ever spliced into the script text: each
//! distinct reference becomes a shell variable, assigned in lines put in front of the
//! script (`HANGAR_REF_0='value'`, single-quoted at the top level, where that quoting is
//! exact for every byte), and the reference itself becomes an expansion of that variable,
//! which the shell does not parse again. Which expansion depends on the quoting around the
//! reference, found by a small lexer over the template's literal parts ([`shell_quoting`]):
//! outside quotes `"${HANGAR_REF_0}"` (a list: one quoted expansion per word), inside
//! double quotes or an unquoted here-document body `${HANGAR_REF_0}`, inside arithmetic
//! `$((...))` `${HANGAR_REF_0}` with an integer value required (bash would evaluate
//! anything else as an expression). Where the shell expands nothing (single quotes,
//! `$'...'`, a quoted here-document, a here-document delimiter) or a backslash would
//! escape the expansion, the reference is refused when the pipeline is loaded. `$${`
//! writes a literal `${`.
//!
//! Errors are [`TemplateError`] (parsing, load-time checks, rendering, and the lookups of
//! whoever resolves the references) and [`ScalarError`] (a value with no text).
//!
//! [`shell_quoting`]: Template::shell_quoting

pub use super::shell_lex::Quoting;
use super::shell_lex::{lex, Atom, Refusal};
use serde_yaml::Value;

/// Why a template does not parse or render. Each message is the whole text the user sees
/// (callers put it under the field it came from).
#[derive(Debug, thiserror::Error)]
pub enum TemplateError {
    /// A `${` without its `}`; `offset` is the byte offset of the `${` in `template`.
    #[error("unterminated `${{` in `{template}` (write `$${{` for a literal `${{`)")]
    Unterminated { template: String, offset: usize },
    /// `${params.x[0]}`: an index on something other than `outs`.
    #[error("`${{{name}}}`: only `${{outs[i]}}` takes an index (an item of a list param is `${{params.list.0}}`)")]
    IndexNotOuts { name: String, offset: usize },
    /// `${outs[x]}`: an index that is not a number.
    #[error("`${{{name}}}` is not a valid reference (an index is `${{outs[0]}}`)")]
    BadIndex { name: String, offset: usize },
    /// A name that is not dotted words (`${a b}`).
    #[error("`${{{name}}}` is not a valid reference")]
    BadReference { name: String, offset: usize },
    /// `${outs[i]}` past the outs a stage declares (checked at load).
    #[error(
        "`${{{}}}` is out of range: the stage declares {outs} out{} (indexes start at 0)",
        reference.dotted(),
        if *outs == 1 { "" } else { "s" }
    )]
    OutsIndex { reference: VarRef, outs: usize },
    /// A list where one word is needed (`Mode::Plain`).
    #[error("`${{{}}}` is a list; it cannot stand in a path", .0.dotted())]
    ListInPath(VarRef),
    /// A reference where the shell cannot expand it (normally refused at load already).
    #[error("{}; {}", .0.message, .0.help)]
    Quoting(ShellRefError),
    #[error("`${{{}}}` holds a NUL byte, which no shell command can carry", .0.dotted())]
    Nul(VarRef),
    #[error(
        "`${{{}}}` stands in arithmetic `$((...))`, so its value must be an integer, not `{value}`",
        reference.dotted()
    )]
    NotInteger { reference: VarRef, value: String },
    // What resolving a reference for a job can find (`jobs::Vars::lookup`).
    #[error("no param `{}`", .0.dotted())]
    NoParam(VarRef),
    /// A value with no text (a map, a nested list), and the bare words of it where the
    /// message names no reference.
    #[error(transparent)]
    Scalar(ScalarError),
    #[error("`${{{}}}` {why}", reference.dotted())]
    Value { reference: VarRef, why: ScalarError },
    #[error("`${{{}}}`: a file item has path, name, stem, ext, dir", .0.dotted())]
    NoFilePart(VarRef),
    #[error("`${{{}}}`: the item has no such key", .0.dotted())]
    NoItemKey(VarRef),
    #[error("`${{{}}}` is not defined for this item", .0.dotted())]
    NotForItem(VarRef),
    #[error("no matrix axis `{0}`")]
    NoAxis(String),
    #[error("`${{out}}` needs at least one entry in `outs`")]
    NoOut,
    /// `${outs[i]}` past the outs a job has.
    #[error("`${{{}}}` is out of range: the job has {outs} outs", reference.dotted())]
    JobOutsIndex { reference: VarRef, outs: usize },
    #[error("unknown variable `{0}`")]
    UnknownVariable(String),
    /// Where only params resolve (input paths, a load-time rendering).
    #[error("`${{{}}}`: inputs may use only defined `${{params...}}`", .0.dotted())]
    ParamsOnly(VarRef),
    /// A value known only to a job, asked for at load time.
    #[error("`${{{}}}` is known only per job", .0.dotted())]
    PerJob(VarRef),
    /// A rendered path that may not be one (empty; for outs: outside the workspace).
    #[error(transparent)]
    Path(#[from] super::PathError),
    /// A non-string value of a `with:` tree that has no JSON form.
    #[error("{0}")]
    Json(#[from] serde_json::Error),
}

/// Why a value has no text: the end of a message that starts with the reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ScalarError {
    #[error("is a map; address one of its keys")]
    Map,
    #[error("is a nested list")]
    NestedList,
}

/// A parsed template string.
#[derive(Debug, Clone)]
pub struct Template {
    pub source: String,
    pub parts: Vec<Part>,
    /// Byte offset in `source` of each `Part::Var`, in order (for located errors).
    offsets: Vec<usize>,
    /// [`Template::shell_quoting`], lexed once: a stage's command is rendered for each of
    /// its jobs (10^5 of them), twice.
    quoting: std::sync::OnceLock<Result<Vec<Quoting>, ShellRefError>>,
}

/// Templates are equal when they say the same (whatever each has lexed so far).
impl PartialEq for Template {
    fn eq(&self, other: &Template) -> bool {
        (&self.source, &self.parts, &self.offsets) == (&other.source, &other.parts, &other.offsets)
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum Part {
    Lit(String),
    Var(VarRef),
}

/// A reference such as `params.remesh.targets`: a root and the path below it, or
/// `outs[1]`: a root and an index (only `outs` takes one).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct VarRef {
    pub root: String,
    pub path: Vec<String>,
    pub index: Option<usize>,
}

impl VarRef {
    pub fn dotted(&self) -> String {
        let mut s = std::iter::once(self.root.as_str())
            .chain(self.path.iter().map(String::as_str))
            .collect::<Vec<_>>()
            .join(".");
        if let Some(i) = self.index {
            s.push_str(&format!("[{i}]"));
        }
        s
    }
}

/// What a variable renders to: one word or a list of words.
#[derive(Debug, Clone, PartialEq)]
pub enum Rendered {
    Word(String),
    List(Vec<String>),
}

/// How rendered values are joined into the text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// A shell command: values assigned to variables in lines before the script, each
    /// reference an expansion of its variable (see the module doc); lists become one word
    /// per value outside quotes, words joined by spaces inside.
    Shell,
    /// Words inserted as they are; lists are an error (a path is one word).
    Plain,
}

impl Template {
    pub fn parse(source: &str) -> Result<Template, TemplateError> {
        let mut parts = Vec::new();
        let mut offsets = Vec::new();
        let mut lit = String::new();
        let mut rest = source;
        while let Some(i) = rest.find('$') {
            lit.push_str(&rest[..i]);
            let after = &rest[i..];
            if let Some(tail) = after.strip_prefix("$${") {
                lit.push_str("${");
                rest = tail;
            } else if let Some(body) = after.strip_prefix("${") {
                let offset = source.len() - after.len();
                let end = body
                    .find('}')
                    .ok_or_else(|| TemplateError::Unterminated { template: source.to_string(), offset })?;
                let name = body[..end].trim();
                let var = parse_ref(name, offset)?;
                if !lit.is_empty() {
                    parts.push(Part::Lit(std::mem::take(&mut lit)));
                }
                offsets.push(offset);
                parts.push(Part::Var(var));
                rest = &body[end + 1..];
            } else {
                lit.push('$');
                rest = &after[1..];
            }
        }
        lit.push_str(rest);
        if !lit.is_empty() {
            parts.push(Part::Lit(lit));
        }
        Ok(Template { source: source.to_string(), parts, offsets, quoting: Default::default() })
    }

    /// Checks every `${outs[i]}` against the number of outs the stage declares.
    pub fn check_outs_index(&self, outs: usize) -> Result<(), TemplateError> {
        match self.vars().find(|v| v.index.is_some_and(|i| i >= outs)) {
            Some(v) => Err(TemplateError::OutsIndex { reference: v.clone(), outs }),
            None => Ok(()),
        }
    }

    pub fn vars(&self) -> impl Iterator<Item = &VarRef> {
        self.parts.iter().filter_map(|p| match p {
            Part::Var(v) => Some(v),
            Part::Lit(_) => None,
        })
    }

    /// Renders with `lookup` resolving each variable.
    pub fn render(
        &self,
        mode: Mode,
        lookup: &mut dyn FnMut(&VarRef) -> Result<Rendered, TemplateError>,
    ) -> Result<String, TemplateError> {
        if mode == Mode::Shell {
            return self.render_shell(lookup);
        }
        let mut out = String::with_capacity(self.source.len() + 32);
        for part in &self.parts {
            match part {
                Part::Lit(s) => out.push_str(s),
                Part::Var(v) => match lookup(v)? {
                    Rendered::Word(w) => out.push_str(&w),
                    Rendered::List(_) => return Err(TemplateError::ListInPath(v.clone())),
                },
            }
        }
        Ok(out)
    }

    /// A shell command: the assignments of the values, then the script with expansions.
    fn render_shell(
        &self,
        lookup: &mut dyn FnMut(&VarRef) -> Result<Rendered, TemplateError>,
    ) -> Result<String, TemplateError> {
        let quoting = match self.quoting.get_or_init(|| self.shell_quoting()) {
            Ok(q) => q,
            Err(e) => return Err(TemplateError::Quoting(e.clone())),
        };
        let mut prelude = String::new();
        let mut script = String::with_capacity(self.source.len() + 32);
        // One variable per distinct reference, numbered in order of first appearance.
        let mut seen: Vec<(&VarRef, Rendered)> = Vec::new();
        let mut k = 0;
        for part in &self.parts {
            let v = match part {
                Part::Lit(s) => {
                    script.push_str(s);
                    continue;
                }
                Part::Var(v) => v,
            };
            let q = quoting[k];
            k += 1;
            let n = match seen.iter().position(|(r, _)| *r == v) {
                Some(n) => n,
                None => {
                    let value = lookup(v)?;
                    let n = seen.len();
                    let words: &[String] = match &value {
                        Rendered::Word(w) => std::slice::from_ref(w),
                        Rendered::List(ws) => ws,
                    };
                    if words.iter().any(|w| w.contains('\0')) {
                        return Err(TemplateError::Nul(v.clone()));
                    }
                    for (i, w) in words.iter().enumerate() {
                        let name = var_name(n, matches!(value, Rendered::List(_)).then_some(i));
                        prelude.push_str(&format!("{name}={} # {}\n", shell_quote(w), v.dotted()));
                    }
                    seen.push((v, value));
                    n
                }
            };
            if q == Quoting::Arith {
                let integer = |w: &String| {
                    let d = w.strip_prefix(['-', '+']).unwrap_or(w);
                    !d.is_empty() && d.chars().all(|c| c.is_ascii_digit())
                };
                let words = match &seen[n].1 {
                    Rendered::Word(w) => vec![w],
                    Rendered::List(ws) => ws.iter().collect(),
                };
                if let Some(bad) = words.into_iter().find(|w| !integer(w)) {
                    return Err(TemplateError::NotInteger { reference: v.clone(), value: bad.clone() });
                }
            }
            let expansions: Vec<String> = match &seen[n].1 {
                Rendered::Word(_) => vec![var_name(n, None)],
                Rendered::List(ws) => (0..ws.len()).map(|i| var_name(n, Some(i))).collect(),
            };
            let shown: Vec<String> = expansions
                .iter()
                .map(|e| match q {
                    Quoting::Bare => format!("\"${{{e}}}\""),
                    Quoting::Double | Quoting::Arith => format!("${{{e}}}"),
                })
                .collect();
            script.push_str(&shown.join(" "));
        }
        prelude.push_str(&script);
        Ok(prelude)
    }

    /// The quoting context of each reference (in the order of [`Template::vars`]) when
    /// the template is a shell command, or why a reference cannot stand where it is.
    pub fn shell_quoting(&self) -> Result<Vec<Quoting>, ShellRefError> {
        let mut atoms = Vec::with_capacity(self.source.len());
        let mut k = 0;
        for part in &self.parts {
            match part {
                Part::Lit(s) => atoms.extend(s.chars().map(Atom::C)),
                Part::Var(_) => {
                    atoms.push(Atom::Hole(k));
                    k += 1;
                }
            }
        }
        let mut out: Vec<Result<Quoting, Refusal>> = vec![Ok(Quoting::Bare); k];
        lex(&atoms, &mut out);
        let vars: Vec<&VarRef> = self.vars().collect();
        let mut res = Vec::with_capacity(k);
        for (i, r) in out.into_iter().enumerate() {
            match r {
                Ok(q) => res.push(q),
                Err(why) => return Err(self.refusal(vars[i], self.offsets[i], why)),
            }
        }
        Ok(res)
    }

    fn refusal(&self, v: &VarRef, offset: usize, why: Refusal) -> ShellRefError {
        let before = &self.source[..offset];
        let line = before.matches('\n').count() + 1;
        let column = before.rsplit('\n').next().unwrap_or("").chars().count() + 1;
        let r = format!("${{{}}}", v.dotted());
        let (what, help) = match why {
            Refusal::Single => (
                "inside single quotes, where the shell expands nothing".to_string(),
                format!("close the quotes around it (`'text '{r}' more'`) or use double quotes (`\"text {r}\"`)"),
            ),
            Refusal::AnsiC => (
                "inside `$'...'`, where the shell expands nothing".to_string(),
                format!("close the quotes around it (`$'a\\tb'{r}`) or use double quotes"),
            ),
            Refusal::QuotedHeredoc(d) => (
                format!("in a here-document with a quoted delimiter (`<<'{d}'`), where the shell expands nothing"),
                format!("write the delimiter unquoted (`<<{d}`; then write `\\$` for a literal `$` in the body)"),
            ),
            Refusal::Delimiter => (
                "in a here-document delimiter".to_string(),
                "write the delimiter as literal text (`<<EOF`)".to_string(),
            ),
            Refusal::Escaped => (
                "right after a backslash, which would escape its expansion".to_string(),
                "remove the backslash (write `$${` for a literal `${`)".to_string(),
            ),
        };
        ShellRefError {
            reference: r.clone(),
            line,
            column,
            message: format!("`{r}` at line {line}, column {column} of the command stands {what}"),
            help,
        }
    }
}

/// The shell variable holding a reference's value (`word` is the word of a list).
fn var_name(n: usize, word: Option<usize>) -> String {
    match word {
        None => format!("HANGAR_REF_{n}"),
        Some(i) => format!("HANGAR_REF_{n}_{i}"),
    }
}

/// The reference named `name` (inside the `${` at byte `offset`).
fn parse_ref(name: &str, offset: usize) -> Result<VarRef, TemplateError> {
    let valid = |s: &str| !s.is_empty() && s.chars().all(|c| c.is_alphanumeric() || c == '_' || c == '-');
    let (head, index) = match name.split_once('[') {
        None => (name, None),
        Some((head, tail)) => {
            let i = tail.strip_suffix(']').and_then(|d| d.trim().parse::<usize>().ok());
            match i {
                Some(i) if head.trim() == "outs" => ("outs", Some(i)),
                Some(_) => return Err(TemplateError::IndexNotOuts { name: name.to_string(), offset }),
                None => return Err(TemplateError::BadIndex { name: name.to_string(), offset }),
            }
        }
    };
    let mut segs = head.split('.').map(str::to_string);
    let root = segs.next().unwrap_or_default();
    let path: Vec<String> = segs.collect();
    if !valid(&root) || !path.iter().all(|s| valid(s)) {
        return Err(TemplateError::BadReference { name: name.to_string(), offset });
    }
    Ok(VarRef { root, path, index })
}

/// A reference standing where the shell cannot expand it as one value.
#[derive(Debug, Clone, PartialEq)]
pub struct ShellRefError {
    /// `${params.x}` as written.
    pub reference: String,
    /// Line and column (1-based, in characters) within the command.
    pub line: usize,
    pub column: usize,
    pub message: String,
    /// What to write instead.
    pub help: String,
}

/// A character POSIX sh gives no meaning to: a word made only of these needs no quotes.
pub(crate) fn shell_safe(c: char) -> bool {
    c.is_ascii_alphanumeric() || "_@%+=:,./-".contains(c)
}

/// Quotes `s` for POSIX sh: left bare when it is made only of safe characters.
pub(crate) fn shell_quote(s: &str) -> String {
    let safe = !s.is_empty() && s.chars().all(shell_safe);
    if safe {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// Renders a YAML value as a template value: scalars as words, sequences of scalars as lists.
pub fn render_value(v: &Value) -> Result<Rendered, ScalarError> {
    match v {
        Value::Sequence(items) => {
            let words: Result<Vec<String>, ScalarError> = items.iter().map(scalar_text).collect();
            Ok(Rendered::List(words?))
        }
        other => scalar_text(other).map(Rendered::Word),
    }
}

/// The text of a scalar value; maps and nested lists are refused.
pub(crate) fn scalar_text(v: &Value) -> Result<String, ScalarError> {
    match v {
        Value::String(s) => Ok(s.clone()),
        Value::Number(n) => Ok(n.to_string()),
        Value::Bool(b) => Ok(b.to_string()),
        Value::Null => Ok(String::new()),
        Value::Tagged(t) => scalar_text(&t.value),
        Value::Mapping(_) => Err(ScalarError::Map),
        Value::Sequence(_) => Err(ScalarError::NestedList),
    }
}

/// Looks `path` up in a YAML tree of maps.
pub fn lookup_path<'a>(root: &'a Value, path: &[String]) -> Option<&'a Value> {
    let mut cur = root;
    for seg in path {
        cur = match cur {
            Value::Mapping(m) => m.get(Value::String(seg.clone()))?,
            Value::Sequence(s) => s.get(seg.parse::<usize>().ok()?)?,
            _ => return None,
        };
    }
    Some(cur)
}

#[cfg(test)]
#[path = "template_tests.rs"]
mod tests;
