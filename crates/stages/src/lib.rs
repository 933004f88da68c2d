//! The built-in stage kinds: thin adapters from a job to plain functions. This is the
//! bridge between the engine (which knows only the `Builtin` trait) and the domain.

// Mesh code indexes coordinates by axis (`p[k]` for k in 0..3): clearer than iterators.
#![allow(clippy::needless_range_loop)]

pub mod artefacts;
mod cadmap;
mod calibrate;
mod concat;
pub mod error;
mod evaluate;
mod predict;
mod predictions;
pub mod remesh;
mod rules;
pub mod tables;
mod train;
pub mod variants;

pub use error::StageError;
use hangar_engine::exec::builtin::Registry;

pub(crate) use error::err;

/// Every built-in kind Hangar ships, built once per process and shared (a run reads it
/// when the pipeline loads, when it plans, and when it runs).
pub fn shared_registry() -> std::sync::Arc<Registry> {
    static SHARED: std::sync::OnceLock<std::sync::Arc<Registry>> = std::sync::OnceLock::new();
    SHARED.get_or_init(|| std::sync::Arc::new(registry())).clone()
}

/// Every built-in kind Hangar ships, as a registry of its own (tests add kinds to it).
pub fn registry() -> Registry {
    let mut r = Registry::default();
    r.register_typed(concat::Concat);
    r.register_typed(variants::Variants);
    r.register_typed(remesh::Remesh);
    r.register_typed(rules::Rules);
    r.register_typed(train::Train);
    r.register_typed(predict::Predict);
    r.register_typed(calibrate::Calibrate);
    r.register_typed(cadmap::Cadmap);
    r.register_typed(evaluate::Evaluate);
    r.register_typed(tables::Tables);
    r
}
