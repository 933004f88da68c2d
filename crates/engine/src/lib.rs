//! Hangar's engine: the pipeline file and its validation (`pipeline`), expansion of stages
//! into jobs (`jobs`), content hashing (`fingerprint`), workspace paths by their shortest
//! name (`near`), the cache (`cache`) and the coordinator with its executors (`exec`).
//!
//! This crate knows nothing about aircraft, meshes or models: built-in stage kinds reach
//! it only through `exec::builtin::Builtin`, registered by the binary. It depends on
//! `hangar-util` and on no domain crate.

pub mod cache;
pub mod exec;
pub mod fingerprint;
pub mod jobs;
pub mod lockfile;
pub mod metrics;
pub(crate) mod near;
pub mod pipeline;
pub mod remote;
