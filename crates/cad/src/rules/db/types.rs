//! The rule-set model: the types a loaded rule set is made of (cell types, numeric
//! [`Key`]s, condition ranges, compiled settings, [`RuleSet`], [`RuleDb`]) and the concrete
//! [`MeshSettings`] that evaluating one gives. No parsing, selection or evaluation here.

use crate::rules::expr::Expr;
use crate::rules::flow::{Derived, FlowCondition};
use indexmap::IndexMap;
use serde::{Deserialize, Serialize};
use std::fmt;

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
    pub(super) fn gap(&self, v: f64) -> f64 {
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
    pub(super) expr: Expr,
    pub(super) line: Option<usize>,
    /// 1-based column of the text in its line, when it could be found there.
    pub(super) column: Option<usize>,
}

/// One part's rule.
#[derive(Debug, Clone)]
pub struct PartRule {
    pub surface_cells: SurfaceCells,
    pub volume_cells: VolumeCells,
    /// The numeric settings, in [`Key::ALL`] order.
    pub(super) settings: [Setting; 4],
    /// Indices into `settings` in an order where each setting comes after those it uses.
    pub(super) eval_order: Vec<usize>,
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
    pub(super) order_line: Option<usize>,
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

/// A collection of rule sets with unique names (see [`RuleDb::from_sets`]).
#[derive(Debug, Clone, Default)]
pub struct RuleDb {
    pub sets: Vec<RuleSet>,
}

impl RuleDb {
    pub fn get(&self, name: &str) -> Option<&RuleSet> {
        self.sets.iter().find(|s| s.name == name)
    }
}
