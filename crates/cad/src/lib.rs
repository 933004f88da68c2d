//! From face probabilities to meshing rules: conformal calibration and prediction sets
//! (`conformal`), nearest-CAD-surface voting and refinement classes (`cad`), and the
//! expert rule language, flow physics and emitters (`rules`).
//!
//! This crate knows nothing about pipelines, jobs or the cache, nor about networks: it
//! reads probabilities and labels as plain arrays. It depends on `hangar-util` only.

#![allow(clippy::needless_range_loop)]

pub mod cad;
pub mod conformal;
pub mod rules;
