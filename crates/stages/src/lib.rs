//! The built-in stage kinds: thin adapters from a job to plain functions. This is the
//! bridge between the engine (which knows only the `Builtin` trait) and the domain.

// Mesh code indexes coordinates by axis (`p[k]` for k in 0..3): clearer than iterators.
#![allow(clippy::needless_range_loop)]

mod cadmap;
mod calibrate;
mod concat;
mod evaluate;
mod predict;
mod predictions;
mod remesh;
mod rules;
pub mod tables;
mod train;
pub mod variants;

use hangar_engine::exec::builtin::Registry;
use std::sync::Arc;

/// Every built-in kind Hangar ships.
pub fn registry() -> Registry {
    let mut r = Registry::default();
    r.register(Arc::new(concat::Concat));
    r.register(Arc::new(variants::Variants));
    r.register(Arc::new(remesh::Remesh));
    r.register(Arc::new(rules::Rules));
    r.register(Arc::new(train::Train));
    r.register(Arc::new(predict::Predict));
    r.register(Arc::new(calibrate::Calibrate));
    r.register(Arc::new(cadmap::Cadmap));
    r.register(Arc::new(evaluate::Evaluate));
    r.register(Arc::new(tables::Tables));
    r
}
