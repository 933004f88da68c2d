//! Aircraft geometry: the OpenVSP parameter tree and its readers (`geom`), triangle meshes
//! (`mesh`), parametric variants with labelled meshes and CAD surfaces (`variants`), a
//! software rasteriser (`render`) and label transfer after remeshing (`remesh`).
//!
//! This crate knows nothing about pipelines, jobs or the cache; it depends on
//! `hangar-util` only.

// Geometry code indexes coordinates by axis (`p[k]` for k in 0..3): clearer than iterators.
#![allow(clippy::needless_range_loop)]

pub mod geom;
pub mod mesh;
pub mod remesh;
pub mod render;
pub mod variants;
