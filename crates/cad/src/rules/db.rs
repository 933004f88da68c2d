//! The rules database: YAML rule sets, each keyed by solver, turbulence model and a range
//! of flow conditions, with per-part mesh settings that may be expressions of the flow
//! condition (see [`super::expr`]). Loading checks everything that can be checked without
//! a condition and reports `file:line`; evaluating gives concrete [`MeshSettings`].
//!
//! ```yaml
//! name: fun3d-des-sea-level
//! solver: fun3d
//! model: des
//! condition: { mach: [0.55, 0.75], altitude_m: [0, 1000] }   # optional: reynolds: [lo, hi]
//! vars: { scale: length_m / 30 }                            # evaluated in order
//! refinement_order: [wing, stabilizer, engine, fuselage]   # finest first
//! parts:
//!   wing:
//!     edge_length: 0.05 * scale          # m; a number or an expression
//!     surface_cells: quad_dominant       # quad_dominant | triangle
//!     volume_cells: hex_dominant         # hex_dominant | tetrahedral
//!     initial_wall_spacing: yplus * nu / u_tau
//!     growth_rate: 1.1
//!     collision_buffer: 2.0
//!   # ... stabilizer, engine, fuselage
//! ```

use super::expr::{self, Expr, ExprError};
use super::flow::{self, Derived, FlowCondition};
use super::RulesError;
use indexmap::IndexMap;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

pub use hangar_util::part::Part;

/// Surface cell type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SurfaceCells {
    QuadDominant,
    Triangle,
}

/// Volume cell type (near-wall layers are grown from the surface cells in both).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VolumeCells {
    HexDominant,
    Tetrahedral,
}

impl SurfaceCells {
    pub fn name(self) -> &'static str {
        match self {
            SurfaceCells::QuadDominant => "quad_dominant",
            SurfaceCells::Triangle => "triangle",
        }
    }
}

impl VolumeCells {
    pub fn name(self) -> &'static str {
        match self {
            VolumeCells::HexDominant => "hex_dominant",
            VolumeCells::Tetrahedral => "tetrahedral",
        }
    }
}

/// The numeric settings of a part, in file and output order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    EdgeLength,
    InitialWallSpacing,
    GrowthRate,
    CollisionBuffer,
}

impl Key {
    pub const ALL: [Key; 4] = [Key::EdgeLength, Key::InitialWallSpacing, Key::GrowthRate, Key::CollisionBuffer];

    pub fn name(self) -> &'static str {
        match self {
            Key::EdgeLength => "edge_length",
            Key::InitialWallSpacing => "initial_wall_spacing",
            Key::GrowthRate => "growth_rate",
            Key::CollisionBuffer => "collision_buffer",
        }
    }

    /// "m", or "1" for dimensionless.
    pub fn unit(self) -> &'static str {
        match self {
            Key::EdgeLength | Key::InitialWallSpacing => "m",
            Key::GrowthRate | Key::CollisionBuffer => "1",
        }
    }
}

/// A closed interval of a flow-condition quantity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Range {
    pub lo: f64,
    pub hi: f64,
}

impl Range {
    pub fn contains(&self, v: f64) -> bool {
        self.lo <= v && v <= self.hi
    }

    /// How far `v` lies outside the interval (0 inside).
    fn gap(&self, v: f64) -> f64 {
        (self.lo - v).max(v - self.hi).max(0.0)
    }
}

/// Where a rule set applies.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConditionRange {
    pub mach: Range,
    pub altitude_m: Range,
    /// Reynolds number on the reference length, if the set restricts it.
    pub reynolds: Option<Range>,
}

impl ConditionRange {
    pub fn contains(&self, flow: &FlowCondition, derived: &Derived) -> bool {
        self.mach.contains(flow.mach)
            && self.altitude_m.contains(flow.altitude_m)
            && self.reynolds.is_none_or(|r| r.contains(derived.reynolds))
    }
}

impl fmt::Display for ConditionRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Mach {}-{}, altitude {}-{} m", self.mach.lo, self.mach.hi, self.altitude_m.lo, self.altitude_m.hi)?;
        if let Some(r) = self.reynolds {
            write!(f, ", Re {:.3e}-{:.3e}", r.lo, r.hi)?;
        }
        Ok(())
    }
}

/// A numeric setting: its expression, its source text and where it was written.
#[derive(Debug, Clone)]
pub struct Setting {
    pub text: String,
    expr: Expr,
    line: Option<usize>,
    /// 1-based column of the text in its line, when it could be found there.
    column: Option<usize>,
}

/// One part's rule.
#[derive(Debug, Clone)]
pub struct PartRule {
    pub surface_cells: SurfaceCells,
    pub volume_cells: VolumeCells,
    /// The numeric settings, in [`Key::ALL`] order.
    settings: [Setting; 4],
    /// Indices into `settings` in an order where each setting comes after those it uses.
    eval_order: Vec<usize>,
}

impl PartRule {
    pub fn setting(&self, key: Key) -> &Setting {
        &self.settings[key as usize]
    }
}

/// A rule set: one simulation type over one range of flow conditions.
#[derive(Debug, Clone)]
pub struct RuleSet {
    pub name: String,
    pub description: Option<String>,
    pub solver: String,
    pub model: String,
    /// Free text, e.g. "second-order time accurate".
    pub simulation: Option<String>,
    /// The file it was loaded from (as given).
    pub file: String,
    pub condition: ConditionRange,
    /// Named intermediate quantities, evaluated in order.
    pub vars: Vec<(String, Setting)>,
    /// Parts from the one needing the finest mesh to the coarsest.
    pub refinement_order: Vec<Part>,
    pub parts: IndexMap<Part, PartRule>,
    /// Line of `refinement_order:` for errors found when evaluating.
    order_line: Option<usize>,
}

/// Concrete settings of one part, in physical scale.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PartSettings {
    /// Surface mesh dimension (target edge length), m.
    pub edge_length: f64,
    pub surface_cells: SurfaceCells,
    pub volume_cells: VolumeCells,
    /// First cell height at the wall, m.
    pub initial_wall_spacing: f64,
    /// Boundary-layer growth rate (dimensionless).
    pub growth_rate: f64,
    /// Collision buffer (dimensionless, in cells).
    pub collision_buffer: f64,
}

impl PartSettings {
    pub fn get(&self, key: Key) -> f64 {
        match key {
            Key::EdgeLength => self.edge_length,
            Key::InitialWallSpacing => self.initial_wall_spacing,
            Key::GrowthRate => self.growth_rate,
            Key::CollisionBuffer => self.collision_buffer,
        }
    }
}

/// Identity of the rule set that produced some settings.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RuleSetInfo {
    pub name: String,
    pub file: String,
    pub solver: String,
    pub model: String,
    pub simulation: Option<String>,
    pub condition: ConditionRange,
}

/// A rule set evaluated at one flow condition.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MeshSettings {
    pub rule_set: RuleSetInfo,
    pub flow: FlowCondition,
    pub derived: Derived,
    /// The rule set's own named quantities at this condition.
    pub vars: IndexMap<String, f64>,
    pub refinement_order: Vec<Part>,
    /// Every part, in refinement order.
    pub parts: IndexMap<Part, PartSettings>,
}

impl MeshSettings {
    pub fn part(&self, p: Part) -> &PartSettings {
        // Evaluation fills all four parts, so a miss is impossible.
        &self.parts[&p]
    }

    /// 0 for the part needing the finest mesh.
    pub fn rank(&self, p: Part) -> usize {
        self.refinement_order.iter().position(|q| *q == p).unwrap_or(Part::ALL.len())
    }
}

// ---------------------------------------------------------------------------------------
// Loading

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

    let builtins = flow::VARIABLE_NAMES;
    let keys = Key::ALL.map(Key::name);
    let mut known: Vec<String> = builtins.iter().map(|s| s.to_string()).collect();
    let mut vars = vec![];
    for (name, value) in &raw.vars {
        let path = ["vars", name.as_str()];
        if !is_identifier(name) {
            return Err(loc.invalid(&path, format!("`{name}` is not a valid name (letters, digits, `_`)")));
        }
        if builtins.contains(&name.as_str()) || keys.contains(&name.as_str()) {
            return Err(loc.invalid(&path, format!("`{name}` is a built-in name; choose another")));
        }
        let setting = compile(&value.0, &path, &loc)?;
        check_names(&setting, &known, &path, &loc)?;
        known.push(name.clone());
        vars.push((name.clone(), setting));
    }

    let mut parts = IndexMap::new();
    for (name, rp) in &raw.parts {
        let part = Part::parse(name).map_err(|m| loc.invalid(&["parts", name], m.to_string()))?;
        let compile_key = |k: Key, rv: &RawValue| -> Result<Setting, RulesError> {
            let path = ["parts", name.as_str(), k.name()];
            let s = compile(&rv.0, &path, &loc)?;
            // A setting may use the part's other settings, but not itself.
            let mut names = known.clone();
            names.extend(keys.iter().filter(|n| **n != k.name()).map(|n| n.to_string()));
            check_names(&s, &names, &path, &loc)?;
            Ok(s)
        };
        let settings = [
            compile_key(Key::EdgeLength, &rp.edge_length)?,
            compile_key(Key::InitialWallSpacing, &rp.initial_wall_spacing)?,
            compile_key(Key::GrowthRate, &rp.growth_rate)?,
            compile_key(Key::CollisionBuffer, &rp.collision_buffer)?,
        ];
        let eval_order = setting_order(&settings, &["parts", name.as_str()], &loc)?;
        parts.insert(
            part,
            PartRule { surface_cells: rp.surface_cells, volume_cells: rp.volume_cells, settings, eval_order },
        );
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
    let altitude_m =
        range(raw.altitude_m, "altitude_m", super::atmosphere::MIN_ALTITUDE_M, super::atmosphere::MAX_ALTITUDE_M)?;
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

/// Orders a part's settings so each comes after the settings it uses; a cycle is an error.
fn setting_order(settings: &[Setting; 4], path: &[&str], loc: &Locator) -> Result<Vec<usize>, RulesError> {
    let uses: Vec<Vec<usize>> = settings
        .iter()
        .map(|s| s.expr.variables().iter().filter_map(|(n, _)| Key::ALL.iter().position(|k| k.name() == n)).collect())
        .collect();
    let mut order = vec![];
    while order.len() < settings.len() {
        let ready = (0..settings.len()).find(|i| !order.contains(i) && uses[*i].iter().all(|u| order.contains(u)));
        match ready {
            Some(i) => order.push(i),
            None => {
                let stuck: Vec<&str> =
                    (0..settings.len()).filter(|i| !order.contains(i)).map(|i| Key::ALL[i].name()).collect();
                let mut p = path.to_vec();
                p.push(stuck[0]);
                return Err(loc.invalid(&p, format!("settings {} use each other in a cycle", stuck.join(", "))));
            }
        }
    }
    Ok(order)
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

/// A flow condition and, optionally, the solver and model it is for.
#[derive(Debug, Clone, PartialEq)]
pub struct Query {
    pub solver: Option<String>,
    pub model: Option<String>,
    pub flow: FlowCondition,
}

/// The rule set chosen for a query.
#[derive(Debug, Clone)]
pub struct Selection<'a> {
    pub set: &'a RuleSet,
    /// Other sets whose range also holds the condition (the chosen one is nearest its centre).
    pub also_matching: Vec<&'a RuleSet>,
}

/// A collection of rule sets with unique names.
#[derive(Debug, Clone, Default)]
pub struct RuleDb {
    pub sets: Vec<RuleSet>,
}

impl RuleDb {
    /// Loads files and folders of rule sets (see [`expand_paths`]).
    pub fn load(paths: &[PathBuf]) -> Result<RuleDb, RulesError> {
        let sets = expand_paths(paths)?.iter().map(|p| load_rule_set(p)).collect::<Result<Vec<_>, _>>()?;
        RuleDb::from_sets(sets)
    }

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

    pub fn get(&self, name: &str) -> Option<&RuleSet> {
        self.sets.iter().find(|s| s.name == name)
    }

    /// The rule set for a query: among the sets of the solver and model (when given) whose
    /// range holds the condition, the one whose range centre is nearest. Outside every
    /// range it is an error naming the nearest sets.
    pub fn select(&self, q: &Query) -> Result<Selection<'_>, RulesError> {
        let derived = q.flow.derive()?;
        let mut candidates: Vec<&RuleSet> = self.sets.iter().collect();
        for (what, wanted, get) in [
            ("solver", &q.solver, (|s: &RuleSet| s.solver.clone()) as fn(&RuleSet) -> String),
            ("model", &q.model, |s: &RuleSet| s.model.clone()),
        ] {
            let Some(w) = wanted else { continue };
            let kept: Vec<&RuleSet> = candidates.iter().copied().filter(|s| get(s).eq_ignore_ascii_case(w)).collect();
            if kept.is_empty() {
                let mut have: Vec<String> = candidates.iter().map(|s| get(s)).collect();
                have.sort();
                have.dedup();
                let hint = hangar_util::suggest::did_you_mean(&w.to_lowercase(), have.iter().map(String::as_str))
                    .map(|h| format!(" (did you mean `{h}`?)"))
                    .unwrap_or_default();
                let scope = if what == "model" {
                    q.solver.as_deref().map(|s| format!(" for solver `{s}`")).unwrap_or_default()
                } else {
                    String::new()
                };
                return Err(RulesError::NoRuleSet {
                    message: format!("no rule set has {what} `{w}`{hint}{scope}; known: {}", have.join(", ")),
                    nearest: vec![],
                });
            }
            candidates = kept;
        }
        let spans = Spans::of(&candidates);
        let mut inside: Vec<(&RuleSet, f64)> = candidates
            .iter()
            .filter(|s| s.condition.contains(&q.flow, &derived))
            .map(|s| (*s, spans.centre_distance(&s.condition, &q.flow, &derived)))
            .collect();
        if inside.is_empty() {
            let mut near: Vec<(&RuleSet, f64)> =
                candidates.iter().map(|s| (*s, spans.gap_distance(&s.condition, &q.flow, &derived))).collect();
            near.sort_by(|a, b| a.1.total_cmp(&b.1));
            let nearest: Vec<String> = near.iter().take(3).map(|(s, _)| s.name.clone()).collect();
            let listed: Vec<String> =
                near.iter().take(3).map(|(s, d)| format!("`{}` ({}; distance {d:.2})", s.name, s.condition)).collect();
            let mut what =
                format!("Mach {}, altitude {} m, Re {:.3e}", q.flow.mach, q.flow.altitude_m, derived.reynolds);
            for (k, v) in [("solver", &q.solver), ("model", &q.model)] {
                if let Some(v) = v {
                    what.push_str(&format!(", {k} `{v}`"));
                }
            }
            return Err(RulesError::NoRuleSet {
                message: format!("no rule set covers {what}; nearest: {}", listed.join(", ")),
                nearest,
            });
        }
        inside.sort_by(|a, b| a.1.total_cmp(&b.1));
        let set = inside[0].0;
        Ok(Selection { set, also_matching: inside[1..].iter().map(|(s, _)| *s).collect() })
    }
}

/// Normalisation for distances in condition space: each axis divided by the span of the
/// candidates' ranges on it (Reynolds number on a log scale, as it spans decades).
struct Spans {
    mach: f64,
    altitude: f64,
    log_re: f64,
}

impl Spans {
    fn of(sets: &[&RuleSet]) -> Spans {
        let span = |f: &dyn Fn(&RuleSet) -> Option<Range>| {
            let rs: Vec<Range> = sets.iter().filter_map(|s| f(s)).collect();
            let lo = rs.iter().map(|r| r.lo).fold(f64::INFINITY, f64::min);
            let hi = rs.iter().map(|r| r.hi).fold(f64::NEG_INFINITY, f64::max);
            if hi > lo {
                hi - lo
            } else {
                1.0
            }
        };
        Spans {
            mach: span(&|s| Some(s.condition.mach)),
            altitude: span(&|s| Some(s.condition.altitude_m)),
            log_re: span(&|s| s.condition.reynolds.map(|r| Range { lo: r.lo.log10(), hi: r.hi.log10() })),
        }
    }

    /// How far the condition lies outside a range (0 inside).
    fn gap_distance(&self, c: &ConditionRange, flow: &FlowCondition, d: &Derived) -> f64 {
        let mut sq =
            (c.mach.gap(flow.mach) / self.mach).powi(2) + (c.altitude_m.gap(flow.altitude_m) / self.altitude).powi(2);
        if let Some(r) = c.reynolds {
            sq += (Range { lo: r.lo.log10(), hi: r.hi.log10() }.gap(d.reynolds.log10()) / self.log_re).powi(2);
        }
        sq.sqrt()
    }

    /// How far the condition lies from a range's centre.
    fn centre_distance(&self, c: &ConditionRange, flow: &FlowCondition, d: &Derived) -> f64 {
        let mid = |r: Range| 0.5 * (r.lo + r.hi);
        let mut sq = ((flow.mach - mid(c.mach)) / self.mach).powi(2)
            + ((flow.altitude_m - mid(c.altitude_m)) / self.altitude).powi(2);
        if let Some(r) = c.reynolds {
            sq += ((d.reynolds.log10() - 0.5 * (r.lo.log10() + r.hi.log10())) / self.log_re).powi(2);
        }
        sq.sqrt()
    }
}

// ---------------------------------------------------------------------------------------
// Evaluation

impl RuleSet {
    pub fn info(&self) -> RuleSetInfo {
        RuleSetInfo {
            name: self.name.clone(),
            file: self.file.clone(),
            solver: self.solver.clone(),
            model: self.model.clone(),
            simulation: self.simulation.clone(),
            condition: self.condition.clone(),
        }
    }

    /// The settings at `flow`. The condition need not lie in the set's range (selection
    /// checks that); settings must come out positive, growth rates at least 1, and edge
    /// lengths must not grow towards the finer end of the refinement order.
    pub fn evaluate(&self, flow: &FlowCondition) -> Result<MeshSettings, RulesError> {
        let derived = flow.derive()?;
        let at = format!(
            "at Mach {}, altitude {} m, length {} m, y+ {}",
            flow.mach, flow.altitude_m, flow.length_m, flow.yplus
        );
        let mut scope = flow::variables(flow, &derived);
        let mut vars = IndexMap::new();
        for (name, s) in &self.vars {
            let v = self.eval(s, &scope, &format!("vars.{name}"))?;
            scope.insert(name.clone(), v);
            vars.insert(name.clone(), v);
        }
        let mut parts = IndexMap::new();
        for (part, rule) in &self.parts {
            let mut local = scope.clone();
            let mut values = [0.0; 4];
            for &i in &rule.eval_order {
                let key = Key::ALL[i];
                let s = &rule.settings[i];
                let path = format!("parts.{part}.{}", key.name());
                let v = self.eval(s, &local, &path)?;
                let (ok, need) = match key {
                    Key::GrowthRate => (v >= 1.0, "at least 1"),
                    _ => (v > 0.0, "positive"),
                };
                if !ok {
                    return Err(RulesError::Invalid {
                        file: self.file.clone(),
                        line: s.line,
                        column: None,
                        message: format!("`{path}` = `{}` gives {v} {at}; it must be {need}", s.text),
                    });
                }
                local.insert(key.name().to_string(), v);
                values[i] = v;
            }
            parts.insert(
                *part,
                PartSettings {
                    edge_length: values[0],
                    surface_cells: rule.surface_cells,
                    volume_cells: rule.volume_cells,
                    initial_wall_spacing: values[1],
                    growth_rate: values[2],
                    collision_buffer: values[3],
                },
            );
        }
        for w in self.refinement_order.windows(2) {
            let (fine, coarse) = (parts[&w[0]].edge_length, parts[&w[1]].edge_length);
            if fine > coarse {
                return Err(RulesError::Invalid {
                    file: self.file.clone(),
                    line: self.order_line,
                    column: None,
                    message: format!(
                        "`refinement_order` ranks `{}` finer than `{}`, but {at} its edge_length {fine} m exceeds {coarse} m",
                        w[0], w[1]
                    ),
                });
            }
        }
        Ok(MeshSettings {
            rule_set: self.info(),
            flow: *flow,
            derived,
            vars,
            refinement_order: self.refinement_order.clone(),
            parts,
        })
    }

    fn eval(&self, s: &Setting, scope: &IndexMap<String, f64>, key: &str) -> Result<f64, RulesError> {
        s.expr.eval(scope).map_err(|error| RulesError::Expr {
            file: Some(self.file.clone()),
            line: s.line,
            column: s.column.map(|c| c + error.column - 1),
            key: key.to_string(),
            text: s.text.clone(),
            error: Box::new(error),
        })
    }

    /// Evaluates the set at the centre and the corners of its Mach-altitude range, for a
    /// 30 m aircraft at y+ 1, so that `check` catches what only evaluation can (division
    /// by zero, non-positive sizes, an inconsistent refinement order).
    pub fn check(&self) -> Result<(), RulesError> {
        let (m, h) = (self.condition.mach, self.condition.altitude_m);
        let mut points = vec![(0.5 * (m.lo + m.hi), 0.5 * (h.lo + h.hi))];
        for mach in [m.lo, m.hi] {
            for alt in [h.lo, h.hi] {
                points.push((mach, alt));
            }
        }
        for (mach, altitude_m) in points {
            self.evaluate(&FlowCondition { mach, altitude_m, length_m: 30.0, yplus: 1.0 })?;
        }
        Ok(())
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
    fn settings_are_evaluated_after_those_they_use() {
        let src = include_str!("../../../../examples/rules/fun3d-des.yaml")
            .replace("growth_rate: 1.1\n", "growth_rate: 1 + collision_buffer / 20\n");
        let set = parse_rule_set(&src, "x.yaml").unwrap();
        let s = set.evaluate(&FlowCondition::paper()).unwrap();
        assert!((s.part(Part::Wing).growth_rate - 1.1).abs() < 1e-12);
    }
}
