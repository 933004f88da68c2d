//! Loading: YAML text, files and folders to validated [`RuleSet`]s and a [`RuleDb`].
//! Everything that can be checked without a flow condition is checked here (names, ranges,
//! refinement order, expressions and the names they use, cycles between settings), and
//! every error carries `file:line` (and a column where the text can be found).

use super::evaluate::setting_order;
use super::types::{ConditionRange, Key, Part, PartRule, Range, RuleDb, RuleSet, Setting, SurfaceCells, VolumeCells};
use crate::rules::atmosphere::{MAX_ALTITUDE_M, MIN_ALTITUDE_M};
use crate::rules::expr::{self, Expr, ExprError};
use crate::rules::flow;
use crate::rules::RulesError;
use indexmap::IndexMap;
use serde::Deserialize;
use std::fmt;
use std::path::{Path, PathBuf};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRuleSet {
    name: String,
    #[serde(default)]
    description: Option<String>,
    solver: String,
    model: String,
    #[serde(default)]
    simulation: Option<String>,
    condition: RawCondition,
    #[serde(default)]
    vars: IndexMap<String, RawValue>,
    refinement_order: Vec<String>,
    parts: IndexMap<String, RawPart>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCondition {
    mach: [f64; 2],
    altitude_m: [f64; 2],
    #[serde(default)]
    reynolds: Option<[f64; 2]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPart {
    edge_length: RawValue,
    surface_cells: SurfaceCells,
    volume_cells: VolumeCells,
    initial_wall_spacing: RawValue,
    growth_rate: RawValue,
    collision_buffer: RawValue,
}

/// A YAML number or an expression string.
#[derive(Debug)]
struct RawValue(String);

impl<'de> Deserialize<'de> for RawValue {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = RawValue;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number or an expression string")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<RawValue, E> {
                // YAML reads `1e400` as infinity and `.nan` as NaN: neither is a setting.
                if !v.is_finite() {
                    return Err(E::custom(format!("{v} is not a finite number; give a finite value")));
                }
                Ok(RawValue(format!("{v:?}")))
            }
            fn visit_i64<E>(self, v: i64) -> Result<RawValue, E> {
                Ok(RawValue(v.to_string()))
            }
            fn visit_u64<E>(self, v: u64) -> Result<RawValue, E> {
                Ok(RawValue(v.to_string()))
            }
            fn visit_str<E>(self, v: &str) -> Result<RawValue, E> {
                Ok(RawValue(v.to_string()))
            }
        }
        d.deserialize_any(V)
    }
}

/// Builds the error for something found wrong at a key of the file.
struct Locator<'a> {
    src: &'a str,
    file: &'a str,
    /// Where each key of the file is (the locator every YAML reader shares).
    keys: hangar_util::locate::Locator,
}

impl Locator<'_> {
    /// The 1-based line of the key at `path`, or of its nearest ancestor found.
    fn line(&self, path: &[&str]) -> Option<usize> {
        self.keys.find(&path.join(".")).map(|p| p.line)
    }

    fn invalid(&self, path: &[&str], message: String) -> RulesError {
        RulesError::Invalid { file: self.file.to_string(), line: self.line(path), column: None, message }
    }
}

/// Parses the YAML text of one rule set; `file` names it in errors.
pub fn parse_rule_set(src: &str, file: &str) -> Result<RuleSet, RulesError> {
    hangar_util::text::check_yaml(src, hangar_util::text::MAX_YAML_DEPTH).map_err(|d| RulesError::Invalid {
        file: file.to_string(),
        line: Some(d.line),
        column: Some(d.column),
        message: d.to_string(),
    })?;
    let raw: RawRuleSet = hangar_util::yaml::from_str(src).map_err(|e| yaml_error(e, file))?;
    let loc = Locator { src, file, keys: hangar_util::locate::Locator::new(src) };

    for (what, v) in [("name", &raw.name), ("solver", &raw.solver), ("model", &raw.model)] {
        if v.trim().is_empty() {
            return Err(loc.invalid(&[what], format!("`{what}` must not be empty")));
        }
    }
    let condition = condition(&raw.condition, &loc)?;
    let refinement_order = refinement_order(&raw.refinement_order, &loc)?;
    let Vars { compiled: vars, known } = vars(&raw.vars, &loc)?;
    let mut parts = IndexMap::new();
    for (name, rp) in &raw.parts {
        let (part, rule) = part_rule(name, rp, &known, &loc)?;
        parts.insert(part, rule);
    }
    let missing: Vec<String> = Part::ALL.iter().filter(|p| !parts.contains_key(*p)).map(|p| format!("`{p}`")).collect();
    if !missing.is_empty() {
        return Err(loc.invalid(
            &["parts"],
            format!("`parts` lacks {}: every rule set states all four parts", missing.join(", ")),
        ));
    }
    // Keep parts in refinement order, so output lists the finest first.
    parts.sort_by_key(|p, _| refinement_order.iter().position(|q| q == p));

    Ok(RuleSet {
        name: raw.name,
        description: raw.description,
        solver: raw.solver,
        model: raw.model,
        simulation: raw.simulation,
        file: file.to_string(),
        condition,
        vars,
        refinement_order,
        parts,
        order_line: loc.line(&["refinement_order"]),
    })
}

/// A rule set's `vars:`, compiled, and every name a part's settings may use.
struct Vars {
    compiled: Vec<(String, Setting)>,
    /// The flow variables, then the vars in order.
    known: Vec<String>,
}

/// The `vars:` compiled in order, each using only flow variables and the vars before it.
fn vars(raw: &IndexMap<String, RawValue>, loc: &Locator) -> Result<Vars, RulesError> {
    let builtins = flow::VARIABLE_NAMES;
    let keys = Key::ALL.map(Key::name);
    let mut known: Vec<String> = builtins.iter().map(|s| s.to_string()).collect();
    let mut vars = vec![];
    for (name, value) in raw {
        let path = ["vars", name.as_str()];
        if !is_identifier(name) {
            return Err(loc.invalid(&path, format!("`{name}` is not a valid name (letters, digits, `_`)")));
        }
        if builtins.contains(&name.as_str()) || keys.contains(&name.as_str()) {
            return Err(loc.invalid(&path, format!("`{name}` is a built-in name; choose another")));
        }
        let setting = compile(&value.0, &path, loc)?;
        check_names(&setting, &known, &path, loc)?;
        known.push(name.clone());
        vars.push((name.clone(), setting));
    }
    Ok(Vars { compiled: vars, known })
}

/// One entry of `parts:`: its name parsed, its settings compiled (each may use `known`
/// and the part's other settings) and put in an order that evaluates them.
fn part_rule(name: &str, rp: &RawPart, known: &[String], loc: &Locator) -> Result<(Part, PartRule), RulesError> {
    let keys = Key::ALL.map(Key::name);
    let part = Part::parse(name).map_err(|m| loc.invalid(&["parts", name], m.to_string()))?;
    let compile_key = |k: Key, rv: &RawValue| -> Result<Setting, RulesError> {
        let path = ["parts", name, k.name()];
        let s = compile(&rv.0, &path, loc)?;
        // A setting may use the part's other settings, but not itself.
        let mut names = known.to_vec();
        names.extend(keys.iter().filter(|n| **n != k.name()).map(|n| n.to_string()));
        check_names(&s, &names, &path, loc)?;
        Ok(s)
    };
    let settings = [
        compile_key(Key::EdgeLength, &rp.edge_length)?,
        compile_key(Key::InitialWallSpacing, &rp.initial_wall_spacing)?,
        compile_key(Key::GrowthRate, &rp.growth_rate)?,
        compile_key(Key::CollisionBuffer, &rp.collision_buffer)?,
    ];
    let eval_order = setting_order(&settings).map_err(|cycle| {
        let stuck: Vec<&str> = cycle.iter().map(|k| k.name()).collect();
        loc.invalid(&["parts", name, stuck[0]], format!("settings {} use each other in a cycle", stuck.join(", ")))
    })?;
    Ok((part, PartRule { surface_cells: rp.surface_cells, volume_cells: rp.volume_cells, settings, eval_order }))
}

fn yaml_error(e: hangar_util::yaml::YamlError, file: &str) -> RulesError {
    let mut msg = e.message.clone();
    if let Some(s) = e.suggestion() {
        msg = format!("{msg} (did you mean `{s}`?)");
    }
    let message = if e.path.is_empty() || e.path == "." { msg } else { format!("`{}`: {msg}", e.path) };
    RulesError::Invalid { file: file.to_string(), line: e.line, column: e.column, message }
}

fn condition(raw: &RawCondition, loc: &Locator) -> Result<ConditionRange, RulesError> {
    let range = |v: [f64; 2], key: &str, lo_limit: f64, hi_limit: f64| -> Result<Range, RulesError> {
        let [lo, hi] = v;
        let path = ["condition", key];
        if !(lo.is_finite() && hi.is_finite()) || lo > hi {
            return Err(loc.invalid(&path, format!("`{key}` must be [low, high] with low <= high, got [{lo}, {hi}]")));
        }
        if lo < lo_limit || hi > hi_limit {
            return Err(
                loc.invalid(&path, format!("`{key}` range [{lo}, {hi}] must lie within [{lo_limit}, {hi_limit}]"))
            );
        }
        Ok(Range { lo, hi })
    };
    let mach = range(raw.mach, "mach", f64::MIN_POSITIVE, f64::MAX)?;
    let altitude_m = range(raw.altitude_m, "altitude_m", MIN_ALTITUDE_M, MAX_ALTITUDE_M)?;
    let reynolds = raw.reynolds.map(|r| range(r, "reynolds", f64::MIN_POSITIVE, f64::MAX)).transpose()?;
    Ok(ConditionRange { mach, altitude_m, reynolds })
}

fn refinement_order(raw: &[String], loc: &Locator) -> Result<Vec<Part>, RulesError> {
    let path = ["refinement_order"];
    let mut order = vec![];
    for name in raw {
        let p = Part::parse(name).map_err(|m| loc.invalid(&path, format!("`refinement_order`: {m}")))?;
        if order.contains(&p) {
            return Err(loc.invalid(&path, format!("`refinement_order` names `{p}` twice")));
        }
        order.push(p);
    }
    let missing: Vec<&str> = Part::ALL.iter().filter(|p| !order.contains(p)).map(|p| p.name()).collect();
    if !missing.is_empty() {
        return Err(loc.invalid(
            &path,
            format!("`refinement_order` must rank all four parts, finest first; missing: {}", missing.join(", ")),
        ));
    }
    Ok(order)
}

fn is_identifier(s: &str) -> bool {
    let mut cs = s.chars();
    cs.next().is_some_and(|c| c.is_alphabetic() || c == '_') && cs.all(|c| c.is_alphanumeric() || c == '_')
}

/// Where an expression error points in the file: the line of its key and, when the text
/// sits on that line, the column of the offending character.
fn expr_error(s: &Setting, path: &[&str], loc: &Locator, error: ExprError) -> RulesError {
    RulesError::Expr {
        file: Some(loc.file.to_string()),
        line: s.line,
        column: s.column.map(|c| c + error.column - 1),
        key: path.join("."),
        text: s.text.clone(),
        error: Box::new(error),
    }
}

fn compile(text: &str, path: &[&str], loc: &Locator) -> Result<Setting, RulesError> {
    let line = loc.line(path);
    let column = line.and_then(|l| {
        let src_line = loc.src.lines().nth(l - 1)?;
        let key_end = src_line.find(':')?;
        let at = src_line[key_end..].find(text)? + key_end;
        Some(src_line[..at].chars().count() + 1)
    });
    let mut s = Setting { text: text.to_string(), expr: Expr::Num(0.0), line, column };
    match expr::parse(text) {
        Ok(e) => {
            s.expr = e;
            Ok(s)
        }
        Err(e) => Err(expr_error(&s, path, loc, e)),
    }
}

/// Every name an expression uses must be known when the file is loaded, not only when
/// some condition happens to evaluate it.
fn check_names(s: &Setting, known: &[String], path: &[&str], loc: &Locator) -> Result<(), RulesError> {
    for (name, column) in s.expr.variables() {
        if !known.contains(&name) {
            let suggestion = hangar_util::suggest::did_you_mean(&name, known.iter().map(String::as_str));
            let error = ExprError { column, kind: expr::ExprErrorKind::UnknownVariable { name, suggestion } };
            return Err(expr_error(s, path, loc, error));
        }
    }
    Ok(())
}

/// Reads and parses one rule-set file.
pub fn load_rule_set(path: &Path) -> Result<RuleSet, RulesError> {
    let file = path.display().to_string();
    let src = hangar_util::text::read_text(path).map_err(|e| match e {
        hangar_util::text::ReadError::Io(source) => RulesError::Io { path: file.clone(), source },
        hangar_util::text::ReadError::NotUtf8(b) => RulesError::Invalid {
            file: file.clone(),
            line: Some(b.line),
            column: Some(b.column),
            message: b.to_string(),
        },
    })?;
    parse_rule_set(&src, &file)
}

/// Files and folders to rule-set files: a folder stands for its `*.yaml` / `*.yml` files,
/// sorted by name.
pub fn expand_paths(paths: &[PathBuf]) -> Result<Vec<PathBuf>, RulesError> {
    let mut out = vec![];
    for p in paths {
        if p.is_dir() {
            let rd = std::fs::read_dir(p).map_err(|e| RulesError::Io { path: p.display().to_string(), source: e })?;
            let mut files: Vec<PathBuf> = rd
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.is_file() && f.extension().is_some_and(|x| x == "yaml" || x == "yml"))
                .collect();
            files.sort();
            if files.is_empty() {
                return Err(RulesError::Invalid {
                    file: p.display().to_string(),
                    line: None,
                    column: None,
                    message: "the folder holds no rule files (*.yaml)".into(),
                });
            }
            out.extend(files);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

impl RuleDb {
    /// Loads files and folders of rule sets (see [`expand_paths`]).
    pub fn load(paths: &[PathBuf]) -> Result<RuleDb, RulesError> {
        let sets = expand_paths(paths)?.iter().map(|p| load_rule_set(p)).collect::<Result<Vec<_>, _>>()?;
        RuleDb::from_sets(sets)
    }

    /// The sets as a database; two sets of one name are an error naming both files.
    pub fn from_sets(sets: Vec<RuleSet>) -> Result<RuleDb, RulesError> {
        for (i, s) in sets.iter().enumerate() {
            if let Some(other) = sets[..i].iter().find(|o| o.name == s.name) {
                return Err(RulesError::Invalid {
                    file: s.file.clone(),
                    line: None,
                    column: None,
                    message: format!("rule set name `{}` is already used by {}", s.name, other.file),
                });
            }
        }
        Ok(RuleDb { sets })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_located_in_block_and_flow_style() {
        let src = "a: 1\nparts:\n  # c\n  wing:\n    x: 1\n  fuselage: { x: 2 }\nb:\n  wing:\n";
        let loc = Locator { src, file: "f", keys: hangar_util::locate::Locator::new(src) };
        assert_eq!(loc.line(&["parts"]), Some(2));
        assert_eq!(loc.line(&["parts", "wing", "x"]), Some(5));
        assert_eq!(loc.line(&["parts", "fuselage", "x"]), Some(6));
        assert_eq!(loc.line(&["b", "wing"]), Some(8));
        assert_eq!(loc.line(&["parts", "engine"]), Some(2));
        assert_eq!(loc.line(&["nope"]), None);
        let quoted = "\"mach\": 1\n";
        assert_eq!(
            Locator { src: quoted, file: "f", keys: hangar_util::locate::Locator::new(quoted) }.line(&["mach"]),
            Some(1)
        );
    }

    #[test]
    fn a_cycle_is_reported_at_its_first_setting() {
        let src = include_str!("../../../../../examples/rules/fun3d-des.yaml")
            .replacen("growth_rate: 1.1\n", "growth_rate: collision_buffer / 2\n", 1)
            .replacen("collision_buffer: 2.0\n", "collision_buffer: growth_rate * 2\n", 1);
        let e = parse_rule_set(&src, "x.yaml").unwrap_err().to_string();
        assert_eq!(e, "x.yaml:39: settings growth_rate, collision_buffer use each other in a cycle");
    }
}
