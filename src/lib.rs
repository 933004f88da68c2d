//! Hangar: a dataflow workflow orchestrator for expert-guided CFD meshing of aircraft.
//!
//! The engine (`pipeline`, `jobs`, `fingerprint`, `cache`, `exec`) knows nothing of
//! aircraft; `stages` holds the built-in stage kinds and is the only bridge to the domain;
//! `cli` sits on top. See ARCHITECTURE.md.

// Geometry code indexes coordinates by axis (`p[k]` for k in 0..3): clearer than iterators.
#![allow(clippy::needless_range_loop)]

pub mod atomic;
pub mod cache;
pub mod cad;
pub mod cli;
pub mod conformal;
pub mod exec;
pub mod fingerprint;
pub mod geom;
pub mod jobs;
pub mod mesh;
pub mod pipeline;
pub mod remesh;
pub mod render;
pub mod report;
pub mod rng;
pub mod rules;
pub mod seg;
pub mod stages;
pub mod suggest;
pub mod text;
pub mod variants;
