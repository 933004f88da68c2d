//! From a model's parameter tree to triangles: each geom's surface built in its local frame
//! (sections lofted as vsp3-subset.md §4-5 describe), placed by its model matrix and
//! mirrored by its planar symmetry, sampled at a configurable density.

use super::curves::{Evaluator, Role};
use super::model::{curve_type, Container, Geom, Model};
use super::xform::{rotate_about, symmetry_copies, Mat4};
use crate::mesh::{Bounds, TriMesh, Vec3};
use std::f64::consts::PI;

/// Sampling density.
#[derive(Debug, Clone, Copy)]
pub struct Tess {
    /// Points around every section (a multiple of 8, so t = 0, 0.5, ..., 3.5 are samples).
    pub around: usize,
    /// Rows per lofted body segment.
    pub per_segment: usize,
    /// Rows per (ruled) wing panel.
    pub per_panel: usize,
}

impl Tess {
    pub fn density(d: f64) -> Tess {
        let d = if d.is_finite() { d.clamp(0.1, 20.0) } else { 1.0 };
        let around = (((48.0 * d) / 8.0).round().max(1.0) as usize) * 8;
        Tess {
            around,
            per_segment: ((10.0 * d).round() as usize).max(2),
            per_panel: ((4.0 * d).round() as usize).max(1),
        }
    }
    fn ts(&self) -> Vec<f64> {
        (0..self.around).map(|j| 4.0 * j as f64 / self.around as f64).collect()
    }
}

impl Default for Tess {
    fn default() -> Self {
        Tess::density(1.0)
    }
}

/// One geom, tessellated in world coordinates (symmetric copies included).
#[derive(Debug, Clone)]
pub struct GeomMesh {
    pub geom: usize,
    /// The OBJ group: the geom's name, with its id when the name is not unique.
    pub group: String,
    pub mesh: TriMesh,
    /// Bounds of the lofting control net (what OpenVSP stores for bodies); the surface
    /// bounds for other types.
    pub control_bounds: Bounds,
    /// Whether each component is meant to be a closed solid (disks are not).
    pub closed: bool,
    /// The CAD view of the same surfaces, world coordinates: one patch per lofted segment
    /// (upper and lower per wing panel), plus caps; every symmetric copy.
    pub patches: Vec<Patch>,
}

/// A four-sided surface patch as a grid of points (rows x columns, closed curves have
/// their first column repeated at the end; a cap has a degenerate first row).
#[derive(Debug, Clone)]
pub struct Patch {
    /// e.g. `segment 2`, `panel 0 upper`, `cap end`, with ` (copy 1)` for mirrored copies.
    pub name: String,
    pub grid: Vec<Vec<Vec3>>,
}

#[derive(Debug, Default)]
pub struct Built {
    pub geoms: Vec<GeomMesh>,
    pub warnings: Vec<String>,
}

impl Built {
    /// All geoms in one mesh, one group per geom.
    pub fn mesh(&self) -> TriMesh {
        let mut m = TriMesh::default();
        for g in &self.geoms {
            m.append(&g.mesh);
        }
        m
    }
}

/// A lofted grid in a local frame: `rows[i][j]`, closed in j; caps close the first and
/// last rows when they are not already a point.
struct Grid {
    rows: Vec<Vec<Vec3>>,
    cap_start: bool,
    cap_end: bool,
    /// The rows close on themselves (a ring, e.g. a duct): the last row joins the first.
    closed_rows: bool,
    /// CAD patches over this grid: (name, first row, last row) ...
    segments: Vec<(String, usize, usize)>,
    /// ... each split at this column into lower [0, s] and upper [s, n] halves (airfoils).
    split_at: Option<usize>,
}

impl Grid {
    fn patches(&self, m: &Mat4, copy: usize, tol: f64, out: &mut Vec<Patch>) {
        let n = self.rows.first().map(|r| r.len()).unwrap_or(0);
        if n < 2 {
            return;
        }
        let suffix = if copy == 0 { String::new() } else { format!(" (copy {copy})") };
        let row = |i: usize| -> &Vec<Vec3> { &self.rows[i % self.rows.len()] };
        let cols: Vec<(String, Vec<usize>)> = match self.split_at {
            Some(s) if s > 0 && s < n => vec![("lower".into(), (0..=s).collect()), ("upper".into(), (s..=n).collect())],
            _ => vec![(String::new(), (0..=n).collect())],
        };
        for (name, a, b) in &self.segments {
            for (half, cs) in &cols {
                let grid: Vec<Vec<Vec3>> =
                    (*a..=*b).map(|i| cs.iter().map(|&j| m.apply(row(i)[j % n])).collect()).collect();
                let label = if half.is_empty() { format!("{name}{suffix}") } else { format!("{name} {half}{suffix}") };
                out.push(Patch { name: label, grid });
            }
        }
        let mut cap = |i: usize, label: &str| {
            let r = &self.rows[i];
            if degenerate(r, tol) {
                return;
            }
            let mut c = [0.0; 3];
            for p in r {
                for k in 0..3 {
                    c[k] += p[k] / n as f64;
                }
            }
            let ring: Vec<Vec3> = (0..=n).map(|j| m.apply(r[j % n])).collect();
            out.push(Patch { name: format!("{label}{suffix}"), grid: vec![vec![m.apply(c); n + 1], ring] });
        };
        if !self.closed_rows {
            if self.cap_start {
                cap(0, "cap start");
            }
            if self.cap_end {
                cap(self.rows.len() - 1, "cap end");
            }
        }
    }
}

fn degenerate(row: &[Vec3], tol: f64) -> bool {
    row.iter().all(|p| crate::mesh::norm(crate::mesh::sub(*p, row[0])) <= tol)
}

impl Grid {
    /// Appends the grid's triangles. Topology comes from the grid, never from welding
    /// by position (a body whose top and bottom lines touch must not be merged there):
    /// consecutive rows are joined, a row collapsed to a point becomes one pole vertex.
    fn triangulate(&self, m: &mut TriMesh, g: u32, tol: f64) {
        let n = self.rows.first().map(|r| r.len()).unwrap_or(0);
        if n < 2 {
            return;
        }
        let mut row_base = Vec::with_capacity(self.rows.len());
        let mut pole = Vec::with_capacity(self.rows.len());
        for r in &self.rows {
            row_base.push(m.positions.len() as u32);
            let is_pole = degenerate(r, tol);
            pole.push(is_pole);
            if is_pole {
                m.positions.push(r[0]);
            } else {
                m.positions.extend_from_slice(r);
            }
        }
        let idx = |i: usize, j: usize| if pole[i] { row_base[i] } else { row_base[i] + (j % n) as u32 };
        let push = |m: &mut TriMesh, t: [u32; 3]| {
            if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
                m.triangles.push(t);
                m.face_group.push(g);
            }
        };
        let nrows = self.rows.len();
        let pairs = if self.closed_rows { nrows } else { nrows - 1 };
        for i in 0..pairs {
            let i2 = (i + 1) % nrows;
            for j in 0..n {
                let (a, b, c, d) = (idx(i, j), idx(i, j + 1), idx(i2, j + 1), idx(i2, j));
                push(m, [a, b, c]);
                push(m, [a, c, d]);
            }
        }
        let mut cap = |i: usize, reverse: bool| {
            let row = &self.rows[i];
            if degenerate(row, tol) {
                return;
            }
            let mut c = [0.0; 3];
            for p in row {
                for k in 0..3 {
                    c[k] += p[k] / n as f64;
                }
            }
            m.positions.push(c);
            let ci = (m.positions.len() - 1) as u32;
            for j in 0..n {
                let (a, b) = (idx(i, j), idx(i, j + 1));
                m.triangles.push(if reverse { [ci, b, a] } else { [ci, a, b] });
                m.face_group.push(g);
            }
        };
        // Quads run along row i forward and along row i+1 backward: the start cap must
        // run its row backward, the end cap forward.
        if self.cap_start && !self.closed_rows {
            cap(0, true);
        }
        if self.cap_end && !self.closed_rows {
            cap(nrows - 1, false);
        }
    }
}

/// A geom's surfaces in its local frame, with the control-net bounds (local).
struct Local {
    grids: Vec<Grid>,
    /// Local bounds of the net (sets the welding tolerance).
    control: Bounds,
    /// Control points off the surface (Hermite inner points of bodies).
    control_extra: Vec<Vec3>,
    closed: bool,
}

fn pc(c: &Container, group: &str, name: &str, d: f64) -> f64 {
    c.or(group, name, d)
}

/// Builds every geom of `model`.
pub fn build(model: &Model, tess: &Tess) -> Built {
    let mut out = Built::default();
    let n = model.geoms.len();
    let index_of = |id: &str| model.geoms.iter().position(|g| g.id == id);
    // Model and attach matrices, parents first.
    let mut model_m: Vec<Option<Mat4>> = vec![None; n];
    let mut attach_m: Vec<Mat4> = vec![Mat4::identity(); n];
    let mut visiting = vec![false; n];
    fn resolve(
        i: usize,
        model: &Model,
        index_of: &dyn Fn(&str) -> Option<usize>,
        mm: &mut Vec<Option<Mat4>>,
        am: &mut Vec<Mat4>,
        visiting: &mut Vec<bool>,
        warnings: &mut Vec<String>,
    ) -> Mat4 {
        if let Some(m) = mm[i] {
            return m;
        }
        let g = &model.geoms[i];
        let p = &g.params;
        let mut a = Mat4::identity();
        let tf = pc(p, "Attach", "Trans_Attach_Flag", 0.0).round() as i32;
        let rf = pc(p, "Attach", "Rots_Attach_Flag", 0.0).round() as i32;
        if let Some(pi) = g.parent.as_deref().and_then(index_of) {
            if (tf != 0 || rf != 0) && !visiting[i] {
                if tf > 1 || rf > 1 {
                    warnings.push(format!(
                        "{}: surface attachment (flag {}) is placed as component attachment",
                        g.name,
                        tf.max(rf)
                    ));
                }
                visiting[i] = true;
                let mp = resolve(pi, model, index_of, mm, am, visiting, warnings);
                visiting[i] = false;
                let t = if tf != 0 { Mat4::translate(mp.translation()) } else { Mat4::identity() };
                let r = if rf != 0 { mp.rotation_only() } else { Mat4::identity() };
                a = t.mul(&r);
            }
        }
        let c = pivot(g);
        let m = if pc(p, "XForm", "Abs_Or_Relitive_flag", 1.0).round() as i32 == 0 {
            let loc = [
                pc(p, "XForm", "X_Location", 0.0),
                pc(p, "XForm", "Y_Location", 0.0),
                pc(p, "XForm", "Z_Location", 0.0),
            ];
            Mat4::translate(loc).mul(&rotate_about(
                c,
                pc(p, "XForm", "X_Rotation", 0.0),
                pc(p, "XForm", "Y_Rotation", 0.0),
                pc(p, "XForm", "Z_Rotation", 0.0),
            ))
        } else {
            let loc = [
                pc(p, "XForm", "X_Rel_Location", 0.0),
                pc(p, "XForm", "Y_Rel_Location", 0.0),
                pc(p, "XForm", "Z_Rel_Location", 0.0),
            ];
            a.mul(&Mat4::translate(loc)).mul(&rotate_about(
                c,
                pc(p, "XForm", "X_Rel_Rotation", 0.0),
                pc(p, "XForm", "Y_Rel_Rotation", 0.0),
                pc(p, "XForm", "Z_Rel_Rotation", 0.0),
            ))
        };
        am[i] = a;
        mm[i] = Some(m);
        m
    }
    for i in 0..n {
        resolve(i, model, &index_of, &mut model_m, &mut attach_m, &mut visiting, &mut out.warnings);
    }
    let name_count = |name: &str| model.geoms.iter().filter(|g| g.name == name).count();
    for (i, g) in model.geoms.iter().enumerate() {
        let label = format!("{} `{}` ({})", model.name, g.name, g.id);
        let local = match local_surfaces(g, tess, &mut out.warnings, &label) {
            Some(l) => l,
            None => continue,
        };
        // Symmetry frame: the ancestor `Sym_Ancestor - 1` generations up (0 = global).
        let anc = pc(&g.params, "Sym", "Sym_Ancestor", 1.0).round() as i32;
        let s = if anc <= 0 {
            Mat4::identity()
        } else {
            let mut k = i;
            for _ in 0..(anc - 1) {
                match model.geoms[k].parent.as_deref().and_then(index_of) {
                    Some(pi) => k = pi,
                    None => break,
                }
            }
            if pc(&g.params, "Sym", "Sym_Ancestor_Origin_Flag", 1.0) > 0.5 {
                attach_m[k]
            } else {
                model_m[k].unwrap_or_else(Mat4::identity)
            }
        };
        let flag = pc(&g.params, "Sym", "Sym_Planar_Flag", 0.0).round() as i32;
        if pc(&g.params, "Sym", "Sym_Axial_Flag", 0.0).round() as i32 != 0 {
            out.warnings.push(format!("{label}: axial symmetry is not supported; copies skipped"));
        }
        let copies = symmetry_copies(model_m[i].unwrap_or_else(Mat4::identity), flag, s);
        let group =
            if name_count(&g.name) > 1 { format!("{} ({})", g.name.trim(), g.id) } else { g.name.trim().to_string() };
        let mut mesh = TriMesh::default();
        let gi = mesh.group(&group);
        let mut control = Bounds::empty();
        let size = local.control.largest().max(1e-9);
        let mut patches = Vec::new();
        for (ci, m) in copies.iter().enumerate() {
            for grid in &local.grids {
                grid.patches(m, ci, size * 1e-9, &mut patches);
            }
        }
        for m in &copies {
            let mut part = TriMesh::default();
            part.group(&group);
            for grid in &local.grids {
                grid.triangulate(&mut part, gi, size * 1e-9);
            }
            for p in part.positions.iter_mut() {
                *p = m.apply(*p);
            }
            if local.closed && part.check().signed_volume < 0.0 {
                for t in part.triangles.iter_mut() {
                    t.swap(1, 2);
                }
            }
            mesh.append(&part);
        }
        // Control-net bounds: transform the local control points of every copy.
        for m in &copies {
            for p in local_control_points(&local) {
                control.add(m.apply(p));
            }
        }
        out.geoms.push(GeomMesh { geom: i, group, mesh, control_bounds: control, closed: local.closed, patches });
    }
    out
}

fn local_control_points(l: &Local) -> impl Iterator<Item = Vec3> + '_ {
    l.grids.iter().flat_map(|g| g.rows.iter().flatten().copied()).chain(l.control_extra.iter().copied())
}

/// The rotation pivot `C` of a geom (§2.2).
fn pivot(g: &Geom) -> Vec3 {
    let origin = pc(&g.params, "XForm", "Origin", 0.0);
    match g.type_name.as_str() {
        "Fuselage" | "Pod" => [pc(&g.params, "Design", "Length", 1.0) * origin, 0.0, 0.0],
        "Wing" => {
            let rc = g.xsecs.get(1).map(|x| x.params.or("XSec", "Root_Chord", 1.0)).unwrap_or(1.0);
            [rc * origin, 0.0, 0.0]
        }
        "Custom" if g.custom_module.as_deref() == Some("Cone") => {
            [pc(&g.params, "Design", "Height", 1.0) * origin, 0.0, 0.0]
        }
        _ => [0.0; 3],
    }
}

fn local_surfaces(g: &Geom, tess: &Tess, warnings: &mut Vec<String>, label: &str) -> Option<Local> {
    let scale = pc(&g.params, "XForm", "Scale", 1.0);
    if (scale - pc(&g.params, "XForm", "Last_Scale", 1.0)).abs() > 1e-12 {
        warnings.push(format!("{label}: XForm Scale differs from Last_Scale; the pending resize is ignored"));
    }
    match g.type_name.as_str() {
        "Fuselage" => Some(body(g, tess, false, warnings, label)),
        "Stack" => Some(body(g, tess, true, warnings, label)),
        "Wing" => Some(wing(g, tess, warnings, label)),
        "Pod" => Some(pod(g, tess)),
        "Blank" => None,
        "Custom" => match g.custom_module.as_deref() {
            Some("Disk") => Some(disk(g, tess)),
            Some("Cone") => Some(cone(g, tess)),
            Some("Duct") => Some(duct(g, tess)),
            other => {
                warnings.push(format!("{label}: custom script `{}` is not supported; skipped", other.unwrap_or("?")));
                None
            }
        },
        other => {
            warnings.push(format!("{label}: geom type `{other}` is not supported; skipped"));
            None
        }
    }
}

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
fn body(g: &Geom, tess: &Tess, stack: bool, warnings: &mut Vec<String>, label: &str) -> Local {
    let ts = tess.ts();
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
                acc = acc
                    .mul(&Mat4::translate(d))
                    .mul(&Mat4::rx(pc(x, "XSec", "XRotate", 0.0)))
                    .mul(&Mat4::ry(pc(x, "XSec", "YRotate", 0.0)))
                    .mul(&Mat4::rz(pc(x, "XSec", "ZRotate", 0.0)));
            }
            mats.push(acc);
            deltas.push(d);
        } else {
            let mut xl = pc(x, "XSec", "XLocPercent", 0.0);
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
            prev_x = xl;
            mats.push(section_matrix_fuse(x, length, xl));
            deltas.push([
                xl * length,
                pc(x, "XSec", "YLocPercent", 0.0) * length,
                pc(x, "XSec", "ZLocPercent", 0.0) * length,
            ]);
        }
    }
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
    // Scales s_i (§5.1).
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
    let scales: Vec<f64> = (0..nx)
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
        .collect();
    // Tangent of rib i on side `lr` ("L" incoming, "R" outgoing) at t, or None when unset.
    let tangent = |i: usize, lr: &str, t: f64| -> Option<Vec3> {
        let x = &g.xsecs[i].params;
        let set = side_values(x, lr, "AngleSet", 1.0);
        if set.iter().all(|s| *s < 0.5) {
            return None;
        }
        let ang = side_interp(side_values(x, lr, "Angle", 0.0), t).to_radians();
        let strength = side_interp(side_values(x, lr, "Strength", 1.0), t);
        let r = mats[i].rotation_only();
        let ph = r.apply_dir([1.0, 0.0, 0.0]);
        let w = r.apply_dir([0.0, 1.0, 0.0]);
        let u = r.apply_dir([0.0, 0.0, 1.0]);
        let (s, c) = (PI * t / 2.0).sin_cos();
        let rh = [c * w[0] - s * u[0], c * w[1] - s * u[1], c * w[2] - s * u[2]];
        let k = strength * scales[i];
        let (sa, ca) = ang.sin_cos();
        Some([k * (ca * ph[0] + sa * rh[0]), k * (ca * ph[1] + sa * rh[1]), k * (ca * ph[2] + sa * rh[2])])
    };
    let mut rows: Vec<Vec<Vec3>> = Vec::new();
    let mut control = Bounds::empty();
    let mut ctrl_pts = Vec::new();
    for i in 0..nx.saturating_sub(1) {
        let out_side = if i == 0 { "L" } else { "R" };
        let mut seg: Vec<[Vec3; 4]> = Vec::with_capacity(ts.len());
        for (j, &t) in ts.iter().enumerate() {
            let (p0, p3) = (sections[i][j], sections[i + 1][j]);
            let t0 = tangent(i, out_side, t);
            let t1 = tangent(i + 1, "L", t);
            let third = |p: Vec3, d: Vec3, sgn: f64, f: f64| {
                [p[0] + sgn * d[0] * f, p[1] + sgn * d[1] * f, p[2] + sgn * d[2] * f]
            };
            let (b1, b2) = match (t0, t1) {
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
            };
            for q in [p0, b1, b2, p3] {
                control.add(q);
            }
            ctrl_pts.push(b1);
            ctrl_pts.push(b2);
            seg.push([p0, b1, b2, p3]);
        }
        let nrow = tess.per_segment;
        for k in 0..nrow {
            let u = k as f64 / nrow as f64;
            rows.push(seg.iter().map(|b| cubic3(b, u)).collect());
        }
    }
    if let Some(last) = sections.last() {
        rows.push(last.clone());
        for p in last {
            control.add(*p);
        }
    }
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
        }],
        control,
        control_extra: ctrl_pts,
        closed: true,
    }
}

fn lerp3(a: Vec3, b: Vec3, f: f64) -> Vec3 {
    [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, a[2] + (b[2] - a[2]) * f]
}

fn cubic3(b: &[Vec3; 4], u: f64) -> Vec3 {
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

/// Wing: airfoils chained along the span (§4.3.3-4.3.4), ruled between, flat caps.
fn wing(g: &Geom, tess: &Tess, warnings: &mut Vec<String>, label: &str) -> Local {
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
    let tip_cap = pc(&g.params, "EndCap", "CapUMaxOption", 1.0).round() as i32;
    if tip_cap == 2 || tip_cap == 3 {
        warnings.push(format!("{label}: {} tip cap drawn flat", if tip_cap == 2 { "ROUND" } else { "EDGE" }));
    }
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
    let control = bounds_of(&rows);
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
        }],
        control,
        control_extra: vec![],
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
fn pod(g: &Geom, tess: &Tess) -> Local {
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
        }],
        control,
        control_extra: vec![],
        closed: true,
    }
}

fn disk(g: &Geom, tess: &Tess) -> Local {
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
        }],
        control,
        control_extra: vec![],
        closed: false,
    }
}

fn cone(g: &Geom, tess: &Tess) -> Local {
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
        }],
        control,
        control_extra: vec![],
        closed: true,
    }
}

/// Duct: a 4-digit airfoil swept around an elliptic ring in the y-z plane (§4.6).
fn duct(g: &Geom, tess: &Tess) -> Local {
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
        }],
        control,
        control_extra: vec![],
        closed: true,
    }
}
