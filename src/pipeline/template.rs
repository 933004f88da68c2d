//! `${...}` interpolation: parsing templates once, rendering them per job.
//!
//! Values rendered into shell commands are shell-quoted one by one, so a param or a file
//! name can never inject shell syntax. `$${` writes a literal `${`.

use serde_yaml::Value;

/// A parsed template string.
#[derive(Debug, Clone, PartialEq)]
pub struct Template {
    pub source: String,
    pub parts: Vec<Part>,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Part {
    Lit(String),
    Var(VarRef),
}

/// A reference such as `params.remesh.targets`: a root and the path below it.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct VarRef {
    pub root: String,
    pub path: Vec<String>,
}

impl VarRef {
    pub fn dotted(&self) -> String {
        std::iter::once(self.root.as_str()).chain(self.path.iter().map(String::as_str)).collect::<Vec<_>>().join(".")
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
    /// Each word shell-quoted, list words separated by spaces.
    Shell,
    /// Words inserted as they are; lists are an error (a path is one word).
    Plain,
}

impl Template {
    pub fn parse(source: &str) -> Result<Template, String> {
        let mut parts = Vec::new();
        let mut lit = String::new();
        let mut rest = source;
        while let Some(i) = rest.find('$') {
            lit.push_str(&rest[..i]);
            let after = &rest[i..];
            if let Some(tail) = after.strip_prefix("$${") {
                lit.push_str("${");
                rest = tail;
            } else if let Some(body) = after.strip_prefix("${") {
                let end = body
                    .find('}')
                    .ok_or_else(|| format!("unterminated `${{` in `{source}` (write `$${{` for a literal `${{`)"))?;
                let name = body[..end].trim();
                let mut segs = name.split('.').map(str::to_string);
                let root = segs.next().unwrap_or_default();
                let path: Vec<String> = segs.collect();
                let valid = |s: &str| !s.is_empty() && s.chars().all(|c| c.is_alphanumeric() || c == '_' || c == '-');
                if !valid(&root) || !path.iter().all(|s| valid(s)) {
                    return Err(format!("`${{{name}}}` is not a valid reference"));
                }
                if !lit.is_empty() {
                    parts.push(Part::Lit(std::mem::take(&mut lit)));
                }
                parts.push(Part::Var(VarRef { root, path }));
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
        Ok(Template { source: source.to_string(), parts })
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
        lookup: &mut dyn FnMut(&VarRef) -> Result<Rendered, String>,
    ) -> Result<String, String> {
        let mut out = String::with_capacity(self.source.len() + 32);
        for part in &self.parts {
            match part {
                Part::Lit(s) => out.push_str(s),
                Part::Var(v) => match (lookup(v)?, mode) {
                    (Rendered::Word(w), Mode::Shell) => out.push_str(&shell_quote(&w)),
                    (Rendered::Word(w), Mode::Plain) => out.push_str(&w),
                    (Rendered::List(ws), Mode::Shell) => {
                        let quoted: Vec<String> = ws.iter().map(|w| shell_quote(w)).collect();
                        out.push_str(&quoted.join(" "))
                    }
                    (Rendered::List(_), Mode::Plain) => {
                        return Err(format!("`${{{}}}` is a list; it cannot stand in a path", v.dotted()))
                    }
                },
            }
        }
        Ok(out)
    }
}

/// Quotes `s` for POSIX sh: left bare when it is made only of safe characters.
pub fn shell_quote(s: &str) -> String {
    let safe = !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "_@%+=:,./-".contains(c));
    if safe {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// Renders a YAML value as a template value: scalars as words, sequences of scalars as lists.
pub fn render_value(v: &Value) -> Result<Rendered, String> {
    match v {
        Value::Sequence(items) => {
            let words: Result<Vec<String>, String> = items.iter().map(scalar_text).collect();
            Ok(Rendered::List(words?))
        }
        other => scalar_text(other).map(Rendered::Word),
    }
}

/// The text of a scalar value; maps and nested lists are refused.
pub fn scalar_text(v: &Value) -> Result<String, String> {
    match v {
        Value::String(s) => Ok(s.clone()),
        Value::Number(n) => Ok(n.to_string()),
        Value::Bool(b) => Ok(b.to_string()),
        Value::Null => Ok(String::new()),
        Value::Tagged(t) => scalar_text(&t.value),
        Value::Mapping(_) => Err("is a map; address one of its keys".into()),
        Value::Sequence(_) => Err("is a nested list".into()),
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
mod tests {
    use super::*;

    fn words(v: &VarRef) -> Result<Rendered, String> {
        match v.root.as_str() {
            "evil" => Ok(Rendered::Word("x; rm -rf / #'$(id)".into())),
            "list" => Ok(Rendered::List(vec!["a b".into(), "c".into()])),
            _ => Err(format!("unknown {}", v.dotted())),
        }
    }

    #[test]
    fn parses_and_escapes() {
        let t = Template::parse("echo $${HOME} ${ evil } $x ${list}").unwrap();
        assert_eq!(t.vars().count(), 2);
        let s = t.render(Mode::Shell, &mut words).unwrap();
        assert_eq!(s, r"echo ${HOME} 'x; rm -rf / #'\''$(id)' $x 'a b' c");
        assert!(Template::parse("${a").is_err());
        assert!(Template::parse("${a b}").is_err());
        assert!(Template::parse("${list}").unwrap().render(Mode::Plain, &mut words).is_err());
    }

    #[test]
    fn quoted_words_round_trip_through_sh() {
        let nasty = "it's; `id` $(id) \"q\" \\ \n*";
        let out = std::process::Command::new("sh")
            .arg("-c")
            .arg(format!("printf %s {}", shell_quote(nasty)))
            .output()
            .unwrap();
        assert_eq!(String::from_utf8(out.stdout).unwrap(), nasty);
    }
}
