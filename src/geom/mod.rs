//! The aircraft geometry kernel: the parameter tree of a model, the `.vsp3` reader,
//! cross-section curves, placement, lofting and tessellation. Knows no pipeline.

pub mod build;
pub mod curves;
pub mod model;
pub mod vsp3;
pub mod xform;
pub mod xml;
