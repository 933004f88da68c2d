//! Expert meshing rules: a database of rule sets (per solver, turbulence model and range of
//! flow conditions) whose per-part settings may be equations of the flow condition, the
//! standard atmosphere and flat-plate skin friction they are evaluated with, and emitters
//! that turn the settings for a list of labelled CAD surfaces into files for meshing tools
//! (settings JSON/CSV, a Pointwise Glyph script, a Gmsh `.geo` script).
//!
//! - [`expr`]: the safe expression language of settings.
//! - [`atmosphere`]: ISA temperature, pressure, density, viscosity, speed of sound.
//! - [`flow`]: a flow condition and its derived quantities (Re, Cf, wall spacing for a y+).
//! - [`db`]: rule-set files, validation with `file:line`, selection, evaluation.
//! - [`mod@emit`]: the labelled-surface input and the emitted files.

pub mod atmosphere;
pub mod db;
pub mod emit;
pub mod expr;
pub mod flow;

pub use atmosphere::Atmosphere;
pub use db::{
    load_rule_set, parse_rule_set, Key, MeshSettings, Part, PartSettings, Query, RuleDb, RuleSet, Selection,
    SurfaceCells, VolumeCells,
};
pub use emit::{emit, EmittedFiles, LabelledCad, SurfaceLabel};
pub use flow::{Derived, FlowCondition};

use expr::ExprError;

/// Why rules could not be loaded, selected, evaluated or emitted.
#[derive(Debug, thiserror::Error)]
pub enum RulesError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// A rule file that is malformed or inconsistent.
    #[error("{}{message}", at(Some(.file), *.line, *.column))]
    Invalid { file: String, line: Option<usize>, column: Option<usize>, message: String },
    /// An expression that does not parse or evaluate; `error.column` is within `text`.
    #[error("{}`{key}`: {error} of `{text}`", at(.file.as_ref(), *.line, *.column))]
    Expr {
        file: Option<String>,
        line: Option<usize>,
        column: Option<usize>,
        key: String,
        text: String,
        // Boxed: keeps every `Result<_, RulesError>` small.
        error: Box<ExprError>,
    },
    /// A flow condition that cannot be evaluated (e.g. altitude outside the ISA model).
    #[error("{0}")]
    Condition(String),
    /// No rule set for the query; `nearest` names the closest sets, nearest first.
    #[error("{message}")]
    NoRuleSet { message: String, nearest: Vec<String> },
    /// Bad labelled-surface input.
    #[error("{0}")]
    Labels(String),
}

/// `file:line:column: ` with whatever parts are known.
fn at(file: Option<&String>, line: Option<usize>, column: Option<usize>) -> String {
    let Some(file) = file else { return String::new() };
    match (line, column) {
        (Some(l), Some(c)) => format!("{file}:{l}:{c}: "),
        (Some(l), None) => format!("{file}:{l}: "),
        _ => format!("{file}: "),
    }
}
