//! The rules database: YAML rule sets, each keyed by solver, turbulence model and a range
//! of flow conditions, with per-part mesh settings that may be expressions of the flow
//! condition (see [`super::expr`]). Loading checks everything that can be checked without
//! a condition and reports `file:line`; evaluating gives concrete [`MeshSettings`].
//!
//! - [`types`]: the rule-set model and the evaluated [`MeshSettings`].
//! - [`load`]: YAML and files to validated rule sets, errors located in the file.
//! - [`select`]: the rule set for a flow condition, solver and model.
//! - [`evaluate`]: a rule set at a flow condition, and the order of a part's settings.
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

pub mod evaluate;
pub mod load;
pub mod select;
pub mod types;

pub use load::{expand_paths, load_rule_set, parse_rule_set};
pub use select::{Query, Selection};
pub use types::{
    ConditionRange, Key, MeshSettings, Part, PartRule, PartSettings, Range, RuleDb, RuleSet, RuleSetInfo, Setting,
    SurfaceCells, VolumeCells,
};
