//! What a node (mesh vertex) feeds the network: its position, and optionally the
//! orientation of the surface around it.
//!
//! - [`Features::Xyz`], the paper's input: x, y, z in the unit box.
//! - [`Features::XyzNormal`]: the same plus the six distinct entries of `n n^T` for the
//!   vertex's area-weighted unit normal `n` (`nx², ny², nz², nx ny, nx nz, ny nz`). The outer
//!   product does not depend on the normal's sign, so inconsistently wound meshes and the
//!   augmentation's mirrors give the same features, and it rotates with the mesh. It tells a
//!   wing's skin (normal mostly vertical) from the fuselage's side at the same place, which a
//!   4-hop graph network sees only poorly from positions on fine meshes.
//!
//! Features are computed from the positions a step uses, so augmented meshes get the normals
//! of their deformed surface.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum Features {
    /// x, y, z (the paper).
    #[default]
    Xyz,
    /// x, y, z and the normal's outer product (9 features).
    #[serde(rename = "xyz+normal")]
    XyzNormal,
}

impl Features {
    pub fn parse(s: &str) -> Option<Features> {
        match s {
            "xyz" => Some(Features::Xyz),
            "xyz+normal" => Some(Features::XyzNormal),
            _ => None,
        }
    }

    /// Features per node.
    pub fn dim(self) -> usize {
        match self {
            Features::Xyz => 3,
            Features::XyzNormal => 9,
        }
    }

    /// Row-major `[nodes, dim]` features of a mesh with positions `pos` and faces `faces`.
    pub fn compute(self, pos: &[[f32; 3]], faces: &[[u32; 3]]) -> Vec<f32> {
        match self {
            Features::Xyz => pos.iter().flatten().copied().collect(),
            Features::XyzNormal => {
                let n = vertex_normals(pos, faces);
                let mut out = Vec::with_capacity(pos.len() * 9);
                for (p, n) in pos.iter().zip(&n) {
                    out.extend_from_slice(p);
                    out.extend_from_slice(&[
                        n[0] * n[0],
                        n[1] * n[1],
                        n[2] * n[2],
                        n[0] * n[1],
                        n[0] * n[2],
                        n[1] * n[2],
                    ]);
                }
                out
            }
        }
    }
}

/// Per vertex, the sum of its faces' (area-weighted) normals, normalised; zero for a vertex
/// on no face of positive area. Accumulated in f64 in face order, so it is deterministic.
pub fn vertex_normals(pos: &[[f32; 3]], faces: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let mut acc = vec![[0f64; 3]; pos.len()];
    let p = |i: u32| pos[i as usize].map(f64::from);
    for f in faces {
        if f.iter().any(|&v| v as usize >= pos.len()) {
            continue;
        }
        let (a, b, c) = (p(f[0]), p(f[1]), p(f[2]));
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let cross = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
        for &k in f {
            for d in 0..3 {
                acc[k as usize][d] += cross[d];
            }
        }
    }
    acc.iter()
        .map(|n| {
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len > 0.0 {
                [(n[0] / len) as f32, (n[1] / len) as f32, (n[2] / len) as f32]
            } else {
                [0.0; 3]
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flat_square_has_vertical_normals_whatever_its_winding() {
        let pos = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]];
        let up = vertex_normals(&pos, &[[0, 1, 2], [0, 2, 3]]);
        assert!(up.iter().all(|n| *n == [0.0, 0.0, 1.0]));
        let a = Features::XyzNormal.compute(&pos, &[[0, 1, 2], [0, 2, 3]]);
        let b = Features::XyzNormal.compute(&pos, &[[0, 2, 1], [0, 3, 2]]);
        assert_eq!(a, b);
        assert_eq!(a.len(), 4 * 9);
        assert_eq!(&a[9..18], &[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
        assert_eq!(Features::Xyz.compute(&pos, &[]), pos.iter().flatten().copied().collect::<Vec<_>>());
    }

    #[test]
    fn names_round_trip() {
        for f in [Features::Xyz, Features::XyzNormal] {
            let s = serde_json::to_string(&f).unwrap();
            assert_eq!(Features::parse(s.trim_matches('"')), Some(f));
        }
        // Checkpoints written before the field existed read as the paper's input.
        assert_eq!(Features::default(), Features::Xyz);
    }
}
