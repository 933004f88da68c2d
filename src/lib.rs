//! Hangar: a dataflow workflow orchestrator for expert-guided CFD meshing of aircraft.
//!
//! This crate is the binary's library: the operations the commands perform (`ops`), the
//! command line that parses, calls them and renders (`cli`), and the static report
//! (`report`). The layers below are crates of the workspace (see ARCHITECTURE.md); they
//! are re-exported under their old module names so tests, benches and examples reach
//! every layer through one `hangar::` path.

pub mod cli;
pub mod ops;
pub mod report;

pub use hangar_cad::{cad, conformal, rules};
pub use hangar_engine::{cache, exec, fingerprint, jobs, pipeline};
pub use hangar_geometry::{geom, mesh, remesh, render, variants};
pub use hangar_seg as seg;
pub use hangar_stages as stages;
pub use hangar_util::{atomic, part, rng, suggest, text};
