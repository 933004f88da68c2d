//! The scheduled augmentation layer (training only): rotation, vertex noise, mirroring,
//! free-form deformation and scaling, each with a control parameter ramped up from 0 to
//! its target by `xi(T) = xi_target (1 + cos(T pi / tau - pi)) / 2` at epoch `T` of `tau`.
//!
//! Conventions (where the paper leaves freedom): rotations, mirrors and scaling are about
//! the centre of the mesh's bounding box; rotation angles ~ U(0, xi1) about x, then y, then
//! z; noise ~ U(0, xi2) per coordinate (as the paper states); each of the three mirror
//! planes (YZ, XZ, XY: flip x, y, z) applies with probability xi3; the FFD lattice is 4x4x4
//! Bernstein control points spanning the bounding box, each displaced by U(-xi4, xi4) in
//! *lattice units* (one unit = the spacing of the control points, a third of the box);
//! scaling is by `1 - s`, s ~ U(-xi5, xi5). Faces and labels are never touched.

use super::rng::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct Aug {
    /// xi1: maximum rotation angle, radians.
    pub rotation: f64,
    /// xi2: maximum per-coordinate noise.
    pub noise: f64,
    /// xi3: probability of each mirror.
    pub mirror: f64,
    /// xi4: maximum FFD control-point displacement (lattice units).
    pub ffd: f64,
    /// xi5: maximum relative scale change.
    pub scale: f64,
}

impl Aug {
    /// The paper's targets.
    pub const PAPER: Aug = Aug { rotation: PI / 6.0, noise: 0.001, mirror: 0.2, ffd: 0.4, scale: 0.15 };
    pub const NONE: Aug = Aug { rotation: 0.0, noise: 0.0, mirror: 0.0, ffd: 0.0, scale: 0.0 };

    /// The parameters at epoch `t` of `tau`.
    pub fn at(&self, t: usize, tau: usize) -> Aug {
        let f = schedule(t, tau);
        Aug {
            rotation: self.rotation * f,
            noise: self.noise * f,
            mirror: self.mirror * f,
            ffd: self.ffd * f,
            scale: self.scale * f,
        }
    }
}

/// `(1 + cos(t pi / tau - pi)) / 2`: 0 at epoch 0, 1 at epoch tau.
pub fn schedule(t: usize, tau: usize) -> f64 {
    if tau == 0 {
        return 1.0;
    }
    (1.0 + (t as f64 * PI / tau as f64 - PI).cos()) / 2.0
}

type P = [f64; 3];

fn bounds(pos: &[P]) -> (P, P) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in pos {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (lo, hi)
}

fn centre(pos: &[P]) -> P {
    let (lo, hi) = bounds(pos);
    [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, (lo[2] + hi[2]) / 2.0]
}

/// Rotation by `angles` (about x, then y, then z) about the bounding-box centre.
pub fn rotate(pos: &mut [P], angles: P) {
    let c = centre(pos);
    let (sx, cx) = angles[0].sin_cos();
    let (sy, cy) = angles[1].sin_cos();
    let (sz, cz) = angles[2].sin_cos();
    for p in pos.iter_mut() {
        let (x, y, z) = (p[0] - c[0], p[1] - c[1], p[2] - c[2]);
        let (y, z) = (cx * y - sx * z, sx * y + cx * z);
        let (x, z) = (cy * x + sy * z, -sy * x + cy * z);
        let (x, y) = (cz * x - sz * y, sz * x + cz * y);
        *p = [x + c[0], y + c[1], z + c[2]];
    }
}

/// Mirrors coordinate `k` for each `flip[k]`, about the bounding-box centre.
pub fn mirror(pos: &mut [P], flip: [bool; 3]) {
    let c = centre(pos);
    for p in pos.iter_mut() {
        for k in 0..3 {
            if flip[k] {
                p[k] = 2.0 * c[k] - p[k];
            }
        }
    }
}

/// Uniform scaling by `factor` about the bounding-box centre.
pub fn scale(pos: &mut [P], factor: f64) {
    let c = centre(pos);
    for p in pos.iter_mut() {
        for k in 0..3 {
            p[k] = c[k] + factor * (p[k] - c[k]);
        }
    }
}

fn bernstein3(t: f64) -> [f64; 4] {
    let u = 1.0 - t;
    [u * u * u, 3.0 * t * u * u, 3.0 * t * t * u, t * t * t]
}

/// Free-form deformation with a 4x4x4 Bernstein lattice over the bounding box;
/// `disp[(i * 4 + j) * 4 + k]` is the displacement of control point (i, j, k) in lattice
/// units. All-zero displacements leave every point where it is.
pub fn ffd(pos: &mut [P], disp: &[P; 64]) {
    let (lo, hi) = bounds(pos);
    let ext: P = std::array::from_fn(|k| if hi[k] > lo[k] { hi[k] - lo[k] } else { 1.0 });
    for p in pos.iter_mut() {
        let b: [[f64; 4]; 3] = std::array::from_fn(|k| bernstein3((p[k] - lo[k]) / ext[k]));
        let mut d = [0.0; 3];
        for i in 0..4 {
            for j in 0..4 {
                for k in 0..4 {
                    let w = b[0][i] * b[1][j] * b[2][k];
                    let c = &disp[(i * 4 + j) * 4 + k];
                    for a in 0..3 {
                        d[a] += w * c[a];
                    }
                }
            }
        }
        for a in 0..3 {
            p[a] += d[a] * ext[a] / 3.0;
        }
    }
}

/// One random draw of every augmentation with parameters `xi`, applied in the order
/// rotation, FFD, mirroring, scaling, noise.
pub fn augment(pos: &[[f32; 3]], xi: &Aug, rng: &mut Rng) -> Vec<[f32; 3]> {
    let mut p: Vec<P> = pos.iter().map(|q| [q[0] as f64, q[1] as f64, q[2] as f64]).collect();
    if p.is_empty() {
        return vec![];
    }
    if xi.rotation > 0.0 {
        let a = [rng.range(0.0, xi.rotation), rng.range(0.0, xi.rotation), rng.range(0.0, xi.rotation)];
        rotate(&mut p, a);
    }
    if xi.ffd > 0.0 {
        let d: [P; 64] = std::array::from_fn(|_| std::array::from_fn(|_| rng.range(-xi.ffd, xi.ffd)));
        ffd(&mut p, &d);
    }
    if xi.mirror > 0.0 {
        let f: [bool; 3] = std::array::from_fn(|_| rng.uniform() < xi.mirror);
        mirror(&mut p, f);
    }
    if xi.scale > 0.0 {
        scale(&mut p, 1.0 - rng.range(-xi.scale, xi.scale));
    }
    if xi.noise > 0.0 {
        for q in p.iter_mut() {
            for k in 0..3 {
                q[k] += rng.range(0.0, xi.noise);
            }
        }
    }
    p.iter().map(|q| [q[0] as f32, q[1] as f32, q[2] as f32]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud() -> Vec<P> {
        let mut r = Rng::new(4);
        (0..50).map(|_| [r.uniform(), r.range(0.2, 0.7), r.range(0.4, 0.5)]).collect()
    }

    fn close(a: &[P], b: &[P], tol: f64) -> bool {
        a.iter().zip(b).all(|(p, q)| (0..3).all(|k| (p[k] - q[k]).abs() < tol))
    }

    #[test]
    fn schedule_ramps_from_zero_to_target() {
        assert_eq!(schedule(0, 200), 0.0);
        assert!((schedule(200, 200) - 1.0).abs() < 1e-15);
        assert!((schedule(100, 200) - 0.5).abs() < 1e-12);
        assert!((1..=200).all(|t| schedule(t, 200) >= schedule(t - 1, 200)));
        assert_eq!(Aug::PAPER.at(0, 10), Aug::NONE);
        let end = Aug::PAPER.at(10, 10);
        assert!((end.rotation - PI / 6.0).abs() < 1e-12 && (end.ffd - 0.4).abs() < 1e-12);
        assert!((end.noise - 0.001).abs() < 1e-15 && (end.mirror - 0.2).abs() < 1e-12);
        assert!((end.scale - 0.15).abs() < 1e-12);
    }

    #[test]
    fn ffd_with_zero_displacement_is_identity() {
        let a = cloud();
        let mut b = a.clone();
        ffd(&mut b, &[[0.0; 3]; 64]);
        assert!(close(&a, &b, 1e-12));
        // A uniform displacement of every control point is a translation.
        ffd(&mut b, &[[0.3, 0.0, 0.0]; 64]);
        let dx = 0.3 * (1.0 - 0.0) / 3.0;
        assert!(a.iter().zip(&b).all(|(p, q)| (q[0] - p[0] - dx).abs() < 0.02 && (q[1] - p[1]).abs() < 1e-12));
    }

    #[test]
    fn mirroring_keeps_labels_and_is_an_involution() {
        let a = cloud();
        let mut b = a.clone();
        mirror(&mut b, [true, false, true]);
        assert!(!close(&a, &b, 1e-9));
        mirror(&mut b, [true, false, true]);
        assert!(close(&a, &b, 1e-12));
        // Through the layer on a labelled graph: only positions change.
        let g = crate::layers::tests::octa();
        let xi = Aug { mirror: 1.0, ..Aug::NONE };
        let p = augment(&g.pos, &xi, &mut Rng::new(1));
        assert_eq!(p.len(), g.pos.len());
        // The octahedron is symmetric: every mirrored vertex lands on a vertex.
        assert!(p.iter().all(|q| g.pos.iter().any(|o| (0..3).all(|k| (o[k] - q[k]).abs() < 1e-6))));
        assert_eq!(p[0], [-1.0, 0.0, 0.0]);
    }

    #[test]
    fn rotation_and_scaling_behave() {
        let a = cloud();
        let mut b = a.clone();
        rotate(&mut b, [0.3, -0.2, 0.5]);
        // Distances between points are kept.
        let d = |p: &P, q: &P| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
        assert!((d(&a[0], &a[1]) - d(&b[0], &b[1])).abs() < 1e-12);
        let mut c = a.clone();
        scale(&mut c, 0.5);
        assert!((d(&c[0], &c[1]) - 0.5 * d(&a[0], &a[1])).abs() < 1e-12);
        let none = augment(&[[0.1, 0.2, 0.3], [0.5, 0.5, 0.5]], &Aug::NONE, &mut Rng::new(0));
        assert_eq!(none, vec![[0.1, 0.2, 0.3], [0.5, 0.5, 0.5]]);
    }
}
