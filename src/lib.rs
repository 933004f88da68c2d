//! Hangar: a dataflow workflow orchestrator for expert-guided CFD meshing of aircraft.
//!
//! The engine (`pipeline`, `jobs`, `fingerprint`, `cache`, `exec`) knows nothing of
//! aircraft; `stages` holds the built-in stage kinds and is the only bridge to the domain;
//! `cli` sits on top. See ARCHITECTURE.md.

pub mod cache;
pub mod cli;
pub mod exec;
pub mod fingerprint;
pub mod jobs;
pub mod pipeline;
pub mod stages;
