//! Each OpenVSP geom type's surfaces in its local frame, as grids of points: bodies
//! (`Fuselage`, `Stack`: sections lofted with their Hermite tangents), wings (sections and
//! their airfoils, tip caps), pods and the custom `Disk`, `Cone` and `Duct` scripts
//! (vsp3-subset.md §4-5). [`super::build`] places and tessellates them.

use super::build::{pc, Grid, Local, Tess};
use super::curves::{Evaluator, Role};
use super::model::{curve_type, Container, Geom};
use super::xform::{rotate_about, Mat4};
use crate::mesh::{Bounds, Vec3};
use std::f64::consts::PI;

fn section_matrix_fuse(x: &Container, length: f64, xloc: f64) -> Mat4 {
    Mat4::translate([
        xloc * length,
        pc(x, "XSec", "YLocPercent", 0.0) * length,
        pc(x, "XSec", "ZLocPercent", 0.0) * length,
    ])
    .mul(&Mat4::rx(pc(x, "XSec", "XRotate", 0.0)))
    .mul(&Mat4::ry(pc(x, "XSec", "YRotate", 0.0)))
    .mul(&Mat4::rz(pc(x, "XSec", "ZRotate", 0.0)))
}

/// Linear periodic interpolation of the four side values (Right t=0, Bottom 1, Left 2,
/// Top 3).
fn side_interp(v: [f64; 4], t: f64) -> f64 {
    let t = t.rem_euclid(4.0);
    let i = t.floor() as usize % 4;
    let f = t - t.floor();
    v[i] + (v[(i + 1) % 4] - v[i]) * f
}

fn side_values(x: &Container, lr: &str, what: &str, default: f64) -> [f64; 4] {
    ["Right", "Bottom", "Left", "Top"].map(|s| pc(x, "XSec", &format!("{s}{lr}{what}"), default))
}

/// Fuselage and Stack: sections placed along the body, skinned with cubic Hermite
/// segments from the stored tangent angles and strengths (§5.1).
pub(super) fn body(g: &Geom, tess: &Tess, stack: bool, warnings: &mut Vec<String>, label: &str) -> Local {
    let ts = tess.ts();
    let nx = g.xsecs.len();
    let (mats, deltas) = section_frames(g, stack, warnings, label);
    let evals: Vec<Evaluator> = g.xsecs.iter().map(|xs| Evaluator::new(&xs.curve, Role::Body)).collect();
    for (i, e) in evals.iter().enumerate() {
        for w in e.warnings() {
            warnings.push(format!("{label}: XSecCurve_{i}: {w}"));
        }
    }
    // Section points P_i(t).
    let sections: Vec<Vec<Vec3>> = (0..nx)
        .map(|i| {
            ts.iter()
                .map(|&t| {
                    let c = evals[i].at(t);
                    mats[i].apply([0.0, c[0], c[1]])
                })
                .collect()
        })
        .collect();
    let scales = section_scales(stack, &deltas, &evals);
    let skin = Skin { g, mats: &mats, scales: &scales };
    let (rows, control, ctrl_pts) = skin.loft(&sections, &ts, tess.per_segment);
    Local {
        grids: vec![Grid {
            rows,
            cap_start: true,
            cap_end: true,
            closed_rows: false,
            segments: (0..nx.saturating_sub(1))
                .map(|k| (format!("segment {k}"), k * tess.per_segment, (k + 1) * tess.per_segment))
                .collect(),
            split_at: None,
            tip: vec![],
        }],
        control,
        control_extra: ctrl_pts,
        closed: true,
    }
}

/// Each body section's placement matrix and its offset (a Stack's delta from the
/// previous section, a Fuselage's position), warning once per section with a Spin.
fn section_frames(g: &Geom, stack: bool, warnings: &mut Vec<String>, label: &str) -> (Vec<Mat4>, Vec<Vec3>) {
    let length = pc(&g.params, "Design", "Length", 1.0);
    let nx = g.xsecs.len();
    let mut mats = Vec::with_capacity(nx);
    let mut deltas: Vec<Vec3> = Vec::with_capacity(nx);
    let mut prev_x = 0.0;
    let monotonic = !stack && pc(&g.params, "Design", "OrderPolicy", 0.0).round() as i32 == 0;
    let mut acc = Mat4::identity();
    for (i, xs) in g.xsecs.iter().enumerate() {
        let x = &xs.params;
        if pc(x, "XSec", "Spin", 0.0).abs() > 1e-12 {
            warnings.push(format!("{label}: XSec_{i} Spin is not supported and is ignored"));
        }
        if stack {
            let d = if i == 0 {
                [0.0; 3]
            } else {
                [pc(x, "XSec", "XDelta", 0.0), pc(x, "XSec", "YDelta", 0.0), pc(x, "XSec", "ZDelta", 0.0)]
            };
            if i > 0 {
                // Chained left to right: each section is relative to the one before.
                acc = acc
                    .mul(&Mat4::translate(d))
                    .mul(&Mat4::rx(pc(x, "XSec", "XRotate", 0.0)))
                    .mul(&Mat4::ry(pc(x, "XSec", "YRotate", 0.0)))
                    .mul(&Mat4::rz(pc(x, "XSec", "ZRotate", 0.0)));
            }
            mats.push(acc);
            deltas.push(d);
        } else {
            let xl = fuse_xloc(g, i, monotonic, prev_x);
            prev_x = xl;
            mats.push(section_matrix_fuse(x, length, xl));
            deltas.push([
                xl * length,
                pc(x, "XSec", "YLocPercent", 0.0) * length,
                pc(x, "XSec", "ZLocPercent", 0.0) * length,
            ]);
        }
    }
    (mats, deltas)
}

/// A Fuselage section's X location (fraction of the length); under the monotonic order
/// policy the ends are pinned to 0 and 1 and inner sections kept between their neighbours.
fn fuse_xloc(g: &Geom, i: usize, monotonic: bool, prev_x: f64) -> f64 {
    let nx = g.xsecs.len();
    let mut xl = pc(&g.xsecs[i].params, "XSec", "XLocPercent", 0.0);
    if monotonic {
        if i == 0 {
            xl = 0.0;
        } else if i == nx - 1 {
            xl = 1.0;
        } else {
            let next = pc(&g.xsecs[i + 1].params, "XSec", "XLocPercent", 1.0);
            xl = xl.max(prev_x).min(next.max(prev_x));
        }
    }
    xl
}

/// Tangent scales s_i (§5.1): the distance to the nearer neighbouring section, at least 1e-4.
fn section_scales(stack: bool, deltas: &[Vec3], evals: &[Evaluator]) -> Vec<f64> {
    let nx = deltas.len();
    let dist = |i: usize, j: usize| -> f64 {
        let d = if stack {
            let later = i.max(j);
            deltas[later]
        } else {
            [deltas[j][0] - deltas[i][0], deltas[j][1] - deltas[i][1], deltas[j][2] - deltas[i][2]]
        };
        let e = (((evals[j].height - evals[i].height) / 2.0).powi(2))
            .max(((evals[j].width - evals[i].width) / 2.0).powi(2));
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + e).sqrt()
    };
    (0..nx)
        .map(|i| {
            let mut m = f64::INFINITY;
            if i > 0 {
                m = m.min(dist(i, i - 1));
            }
            if i + 1 < nx {
                m = m.min(dist(i, i + 1));
            }
            if m.is_finite() {
                m.max(1e-4)
            } else {
                1e-4
            }
        })
        .collect()
}

/// What skinning a body between its sections needs: the geom (for the tangent
/// parameters), each section's matrix and its tangent scale.
struct Skin<'a> {
    g: &'a Geom,
    mats: &'a [Mat4],
    scales: &'a [f64],
}

impl Skin<'_> {
    /// Tangent of rib i on side `lr` ("L" incoming, "R" outgoing) at t, or None when unset.
    fn tangent(&self, i: usize, lr: &str, t: f64) -> Option<Vec3> {
        let x = &self.g.xsecs[i].params;
        let set = side_values(x, lr, "AngleSet", 1.0);
        if set.iter().all(|s| *s < 0.5) {
            return None;
        }
        let ang = side_interp(side_values(x, lr, "Angle", 0.0), t).to_radians();
        let strength = side_interp(side_values(x, lr, "Strength", 1.0), t);
        let r = self.mats[i].rotation_only();
        let ph = r.apply_dir([1.0, 0.0, 0.0]);
        let w = r.apply_dir([0.0, 1.0, 0.0]);
        let u = r.apply_dir([0.0, 0.0, 1.0]);
        let (s, c) = (PI * t / 2.0).sin_cos();
        let rh = [c * w[0] - s * u[0], c * w[1] - s * u[1], c * w[2] - s * u[2]];
        let k = strength * self.scales[i];
        let (sa, ca) = ang.sin_cos();
        Some([k * (ca * ph[0] + sa * rh[0]), k * (ca * ph[1] + sa * rh[1]), k * (ca * ph[2] + sa * rh[2])])
    }

    /// The body's grid rows: each segment between sections sampled `per_segment` times
    /// along its Bézier cubics, then the last section; with the bounds of every control
    /// point and the inner control points themselves.
    fn loft(&self, sections: &[Vec<Vec3>], ts: &[f64], per_segment: usize) -> (Vec<Vec<Vec3>>, Bounds, Vec<Vec3>) {
        let mut rows: Vec<Vec<Vec3>> = Vec::new();
        let mut control = Bounds::empty();
        let mut ctrl_pts = Vec::new();
        for i in 0..sections.len().saturating_sub(1) {
            let out_side = if i == 0 { "L" } else { "R" };
            let mut seg: Vec<[Vec3; 4]> = Vec::with_capacity(ts.len());
            for (j, &t) in ts.iter().enumerate() {
                let (p0, p3) = (sections[i][j], sections[i + 1][j]);
                let (b1, b2) = inner_controls(p0, p3, self.tangent(i, out_side, t), self.tangent(i + 1, "L", t));
                for q in [p0, b1, b2, p3] {
                    control.add(q);
                }
                ctrl_pts.push(b1);
                ctrl_pts.push(b2);
                seg.push([p0, b1, b2, p3]);
            }
            for k in 0..per_segment {
                let u = k as f64 / per_segment as f64;
                rows.push(seg.iter().map(|b| cubic3(b, u)).collect());
            }
        }
        if let Some(last) = sections.last() {
            rows.push(last.clone());
            for p in last {
                control.add(*p);
            }
        }
        (rows, control, ctrl_pts)
    }
}

/// The inner Bézier control points of the cubic from p0 to p3 with end tangents t0, t1
/// (either may be unset).
fn inner_controls(p0: Vec3, p3: Vec3, t0: Option<Vec3>, t1: Option<Vec3>) -> (Vec3, Vec3) {
    match (t0, t1) {
        (Some(a), Some(b)) => (third(p0, a, 1.0, 1.0 / 3.0), third(p3, b, -1.0, 1.0 / 3.0)),
        // One imposed end: quadratic (inner control point P + T/2), as a cubic.
        (Some(a), None) => {
            let q = third(p0, a, 1.0, 0.5);
            (lerp3(p0, q, 2.0 / 3.0), lerp3(p3, q, 2.0 / 3.0))
        }
        (None, Some(b)) => {
            let q = third(p3, b, -1.0, 0.5);
            (lerp3(p0, q, 2.0 / 3.0), lerp3(p3, q, 2.0 / 3.0))
        }
        (None, None) => (lerp3(p0, p3, 1.0 / 3.0), lerp3(p0, p3, 2.0 / 3.0)),
    }
}

/// p + sgn * d * f, component by component.
fn third(p: Vec3, d: Vec3, sgn: f64, f: f64) -> Vec3 {
    [p[0] + sgn * d[0] * f, p[1] + sgn * d[1] * f, p[2] + sgn * d[2] * f]
}

fn lerp3(a: Vec3, b: Vec3, f: f64) -> Vec3 {
    [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, a[2] + (b[2] - a[2]) * f]
}

/// The cubic Bézier with control points `b` at `u`.
pub(super) fn cubic3(b: &[Vec3; 4], u: f64) -> Vec3 {
    let v = 1.0 - u;
    let w = [v * v * v, 3.0 * v * v * u, 3.0 * v * u * u, u * u * u];
    let mut p = [0.0; 3];
    for (k, pt) in b.iter().enumerate() {
        for d in 0..3 {
            p[d] += w[k] * pt[d];
        }
    }
    p
}

/// Wing: airfoils chained along the span (§4.3.3-4.3.4), ruled between, a flat root cap
/// and a flat, ROUND or EDGE tip (`tip_cap`).
pub(super) fn wing(g: &Geom, tess: &Tess, warnings: &mut Vec<String>, label: &str) -> Local {
    let ts = tess.ts();
    let rel_dihedral = pc(&g.params, "WingGeom", "RelativeDihedralFlag", 0.0) > 0.5;
    let rel_twist = pc(&g.params, "WingGeom", "RelativeTwistFlag", 0.0) > 0.5;
    let (mut x, mut y, mut z) = (0.0, 0.0, 0.0);
    let (mut dsum, mut tsum) = (0.0, 0.0);
    let mut airfoils: Vec<Vec<Vec3>> = Vec::new();
    for (i, xs) in g.xsecs.iter().enumerate() {
        let p = &xs.params;
        if i > 0 {
            let b = pc(p, "XSec", "Span", 1.0);
            let (rc, tc) = (pc(p, "XSec", "Root_Chord", 1.0), pc(p, "XSec", "Tip_Chord", 1.0));
            let sweep = pc(p, "XSec", "Sweep", 0.0).to_radians();
            let sloc = pc(p, "XSec", "Sweep_Location", 0.0);
            let d = pc(p, "XSec", "Dihedral", 0.0);
            dsum = if rel_dihedral { dsum + d } else { d };
            x += b * sweep.tan() + sloc * (rc - tc);
            y += b * dsum.to_radians().cos();
            z += b * dsum.to_radians().sin();
            for mode in ["InLEMode", "InTEMode", "OutLEMode", "OutTEMode"] {
                if pc(p, "XSec", mode, 0.0).round() as i32 != 0 {
                    warnings.push(format!("{label}: XSec_{i} {mode} blending is not modelled (straight edges)"));
                    break;
                }
            }
        }
        let chord = pc(p, "XSec", "Tip_Chord", 1.0).max(0.0);
        let tw = pc(p, "XSec", "Twist", 0.0);
        tsum = if rel_twist { tsum + tw } else { tw };
        let f = pc(p, "XSec", "Twist_Location", 0.25);
        let e = Evaluator::new(&xs.curve, Role::Airfoil { chord });
        for w in e.warnings() {
            warnings.push(format!("{label}: XSecCurve_{i}: {w}"));
        }
        let k = [x + f * chord, y, z];
        let rot = rotate_about(k, 0.0, tsum, 0.0);
        airfoils.push(
            ts.iter()
                .map(|&t| {
                    let q = e.at(t);
                    rot.apply([q[0] + x, y, q[1] + z])
                })
                .collect(),
        );
    }
    // ROUND and EDGE tips reach beyond the last section; any other closes it flat.
    let tip = match (super::tip_cap::TipCap::of(&g.params), airfoils.len()) {
        (Some(cap), n) if n >= 2 => Some(cap.build(&airfoils[n - 2], &airfoils[n - 1], tess.around / 16)),
        _ => None,
    };
    let n_airfoils = airfoils.len();
    let mut rows = Vec::new();
    for i in 0..airfoils.len().saturating_sub(1) {
        for k in 0..tess.per_panel {
            let u = k as f64 / tess.per_panel as f64;
            rows.push(airfoils[i].iter().zip(&airfoils[i + 1]).map(|(a, b)| lerp3(*a, *b, u)).collect());
        }
    }
    if let Some(last) = airfoils.last() {
        rows.push(last.clone());
    }
    let (tip, control_extra) = tip.map_or((vec![], vec![]), |c| (c.rings, c.control));
    let mut control = bounds_of(&rows);
    for p in tip.iter().flatten().chain(&control_extra) {
        control.add(*p);
    }
    Local {
        grids: vec![Grid {
            rows,
            cap_start: true,
            cap_end: true,
            closed_rows: false,
            segments: (0..n_airfoils.saturating_sub(1))
                .map(|k| (format!("panel {k}"), k * tess.per_panel, (k + 1) * tess.per_panel))
                .collect(),
            split_at: Some(tess.around / 2),
            tip,
        }],
        control,
        control_extra,
        closed: true,
    }
}

fn ring(x: f64, r: f64, ts: &[f64]) -> Vec<Vec3> {
    ts.iter()
        .map(|&t| {
            let (s, c) = (PI * t / 2.0).sin_cos();
            [x, r * c, -r * s]
        })
        .collect()
}

fn bounds_of(rows: &[Vec<Vec3>]) -> Bounds {
    let mut b = Bounds::empty();
    for p in rows.iter().flatten() {
        b.add(*p);
    }
    b
}

/// Pod: a body of revolution from a two-segment Bézier profile (§4.4).
pub(super) fn pod(g: &Geom, tess: &Tess) -> Local {
    let l = pc(&g.params, "Design", "Length", 1.0);
    let r = l / pc(&g.params, "Design", "FineRatio", 10.0).max(1e-9);
    let segs = [
        [[0.0, 0.0], [0.05 * l, 0.95 * r], [0.2 * l, r], [0.5 * l, r]],
        [[0.5 * l, r], [0.6 * l, r], [0.95 * l, 0.3 * r], [l, 0.0]],
    ];
    let ts = tess.ts();
    let n = tess.per_segment * 2;
    let mut rows = Vec::new();
    for (si, s) in segs.iter().enumerate() {
        for k in 0..n {
            let u = k as f64 / n as f64;
            let v = 1.0 - u;
            let w = [v * v * v, 3.0 * v * v * u, 3.0 * v * u * u, u * u * u];
            let x: f64 = (0..4).map(|i| w[i] * s[i][0]).sum();
            let rr: f64 = (0..4).map(|i| w[i] * s[i][1]).sum();
            rows.push(ring(x, rr, &ts));
        }
        if si == 1 {
            rows.push(ring(l, 0.0, &ts));
        }
    }
    let control = bounds_of(&rows);
    Local {
        grids: vec![Grid {
            rows,
            cap_start: true,
            cap_end: true,
            closed_rows: false,
            segments: vec![("front".into(), 0, n), ("rear".into(), n, 2 * n)],
            split_at: None,
            tip: vec![],
        }],
        control,
        control_extra: vec![],
        closed: true,
    }
}

pub(super) fn disk(g: &Geom, tess: &Tess) -> Local {
    let d = pc(&g.params, "Design", "Diameter", 1.0);
    let ts = tess.ts();
    let rows = vec![ring(0.0, 0.0, &ts), ring(0.0, d / 2.0, &ts)];
    let control = bounds_of(&rows);
    Local {
        grids: vec![Grid {
            rows,
            cap_start: false,
            cap_end: false,
            closed_rows: false,
            segments: vec![("disk".into(), 0, 1)],
            split_at: None,
            tip: vec![],
        }],
        control,
        control_extra: vec![],
        closed: false,
    }
}

pub(super) fn cone(g: &Geom, tess: &Tess) -> Local {
    let d = pc(&g.params, "Design", "Diameter", 1.0);
    let h = pc(&g.params, "Design", "Height", 1.0);
    let ts = tess.ts();
    let rows = vec![ring(0.0, 0.0, &ts), ring(0.0, d / 2.0, &ts), ring(h, 0.0, &ts)];
    let control = bounds_of(&rows);
    Local {
        grids: vec![Grid {
            rows,
            cap_start: false,
            cap_end: false,
            closed_rows: false,
            segments: vec![("base".into(), 0, 1), ("cone".into(), 1, 2)],
            split_at: None,
            tip: vec![],
        }],
        control,
        control_extra: vec![],
        closed: true,
    }
}

/// Duct: a 4-digit airfoil swept around an elliptic ring in the y-z plane (§4.6).
pub(super) fn duct(g: &Geom, tess: &Tess) -> Local {
    let p = &g.params;
    let (w, h) = (pc(p, "Design", "Width", 1.0), pc(p, "Design", "Height", 1.0));
    let chord = pc(p, "Design", "Chord", 1.0);
    let mut c = super::model::Curve { curve_type: curve_type::FOUR_SERIES, ..Default::default() };
    c.params.set("XSecCurve", "ThickChord", pc(p, "Design", "ThickChord", 0.1));
    c.params.set("XSecCurve", "Camber", pc(p, "Design", "Camber", 0.0));
    c.params.set("XSecCurve", "CamberLoc", pc(p, "Design", "CamberLoc", 0.4));
    c.params.set("XSecCurve", "Invert", pc(p, "Design", "InvertFlag", 0.0));
    let e = Evaluator::new(&c, Role::Airfoil { chord });
    let ts = tess.ts();
    let nring = tess.around * 2;
    let rows: Vec<Vec<Vec3>> = (0..nring)
        .map(|k| {
            let phi = 2.0 * PI * k as f64 / nring as f64;
            let s = [0.0, w / 2.0 * phi.cos(), h / 2.0 * phi.sin()];
            let nrm = [0.0, phi.cos() / (w / 2.0).max(1e-12), phi.sin() / (h / 2.0).max(1e-12)];
            let len = (nrm[1] * nrm[1] + nrm[2] * nrm[2]).sqrt().max(1e-300);
            let nrm = [0.0, nrm[1] / len, nrm[2] / len];
            ts.iter()
                .map(|&t| {
                    let q = e.at(t);
                    let xa = q[0] - chord / 2.0;
                    [xa, s[1] + q[1] * nrm[1], s[2] + q[1] * nrm[2]]
                })
                .collect()
        })
        .collect();
    let control = bounds_of(&rows);
    Local {
        grids: vec![Grid {
            rows,
            cap_start: false,
            cap_end: false,
            closed_rows: true,
            segments: vec![("duct".into(), 0, nring)],
            split_at: Some(tess.around / 2),
            tip: vec![],
        }],
        control,
        control_extra: vec![],
        closed: true,
    }
}
