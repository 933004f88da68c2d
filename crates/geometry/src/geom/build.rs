//! From a model's parameter tree to triangles: each geom's surface built in its local frame
//! (sections lofted as vsp3-subset.md §4-5 describe), placed by its model matrix and
//! mirrored by its planar symmetry, sampled at a configurable density.

use super::model::{Container, Geom, Model};
use super::shapes::{body, cone, disk, duct, pod, wing};
use super::xform::{rotate_about, symmetry_copies, Mat4};
use crate::mesh::{Bounds, TriMesh, Vec3};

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
    pub(super) fn ts(&self) -> Vec<f64> {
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
pub(super) struct Grid {
    pub(super) rows: Vec<Vec<Vec3>>,
    pub(super) cap_start: bool,
    pub(super) cap_end: bool,
    /// The rows close on themselves (a ring, e.g. a duct): the last row joins the first.
    pub(super) closed_rows: bool,
    /// CAD patches over this grid: (name, first row, last row) ...
    pub(super) segments: Vec<(String, usize, usize)>,
    /// ... each split at this column into lower [0, s] and upper [s, n] halves (airfoils).
    pub(super) split_at: Option<usize>,
    /// A folded end cap beyond the last row instead of a flat one (a wing's ROUND or EDGE
    /// tip, `tip_cap`): rings out from the last row, the last one an apex where column j
    /// meets column n - j; a ring point on its last-row point is that vertex.
    pub(super) tip: Vec<Vec<Vec3>>,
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
        if !self.tip.is_empty() {
            let last = self.rows.len() - 1;
            let half = n / 2;
            for (name, cs) in [("lower", (0..=half).collect::<Vec<_>>()), ("upper", (half..=n).collect())] {
                let grid: Vec<Vec<Vec3>> = std::iter::once(&self.rows[last])
                    .chain(&self.tip)
                    .map(|r| cs.iter().map(|&j| m.apply(r[j % n])).collect())
                    .collect();
                out.push(Patch { name: format!("tip cap {name}{suffix}"), grid });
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
            if self.cap_end && self.tip.is_empty() {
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
        if !self.tip.is_empty() {
            self.triangulate_tip(m, g, tol, &|j| idx(nrows - 1, j));
        } else if self.cap_end && !self.closed_rows {
            cap(nrows - 1, false);
        }
    }

    /// The folded cap's triangles: its rings joined as rows are, from the last row out;
    /// a ring point on the last row's point is that vertex (the cap closes onto the
    /// section at its edges), and at the apex column n - j is column j's vertex.
    fn triangulate_tip(&self, m: &mut TriMesh, g: u32, tol: f64, last: &dyn Fn(usize) -> u32) {
        let n = self.rows[self.rows.len() - 1].len();
        let base = &self.rows[self.rows.len() - 1];
        let mut ids: Vec<Vec<u32>> = vec![(0..n).map(last).collect()];
        for (k, ring) in self.tip.iter().enumerate() {
            let apex = k + 1 == self.tip.len();
            let mut row = Vec::with_capacity(n);
            for j in 0..n {
                let id = if crate::mesh::norm(crate::mesh::sub(ring[j], base[j])) <= tol {
                    last(j)
                } else if apex && j > n / 2 {
                    row[n - j]
                } else {
                    m.positions.push(ring[j]);
                    (m.positions.len() - 1) as u32
                };
                row.push(id);
            }
            ids.push(row);
        }
        for k in 0..self.tip.len() {
            for j in 0..n {
                let (a, b, c, d) = (ids[k][j], ids[k][(j + 1) % n], ids[k + 1][(j + 1) % n], ids[k + 1][j]);
                for t in [[a, b, c], [a, c, d]] {
                    if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
                        m.triangles.push(t);
                        m.face_group.push(g);
                    }
                }
            }
        }
    }
}

/// A geom's surfaces in its local frame, with the control-net bounds (local).
pub(super) struct Local {
    pub(super) grids: Vec<Grid>,
    /// Local bounds of the net (sets the welding tolerance).
    pub(super) control: Bounds,
    /// Control points off the surface (Hermite inner points of bodies).
    pub(super) control_extra: Vec<Vec3>,
    pub(super) closed: bool,
}

pub(super) fn pc(c: &Container, group: &str, name: &str, d: f64) -> f64 {
    c.or(group, name, d)
}

/// Builds every geom of `model`.
pub fn build(model: &Model, tess: &Tess) -> Built {
    let mut out = Built::default();
    let frames = Frames::resolve_all(model, &mut out.warnings);
    let name_count = |name: &str| model.geoms.iter().filter(|g| g.name == name).count();
    for (i, g) in model.geoms.iter().enumerate() {
        let label = format!("{} `{}` ({})", model.name, g.name, g.id);
        let local = match local_surfaces(g, tess, &mut out.warnings, &label) {
            Some(l) => l,
            None => continue,
        };
        let s = frames.symmetry_frame(i);
        let flag = pc(&g.params, "Sym", "Sym_Planar_Flag", 0.0).round() as i32;
        if pc(&g.params, "Sym", "Sym_Axial_Flag", 0.0).round() as i32 != 0 {
            out.warnings.push(format!("{label}: axial symmetry is not supported; copies skipped"));
        }
        let copies = symmetry_copies(frames.model_m[i].unwrap_or_else(Mat4::identity), flag, s);
        let group =
            if name_count(&g.name) > 1 { format!("{} ({})", g.name.trim(), g.id) } else { g.name.trim().to_string() };
        out.geoms.push(place_copies(i, group, &local, &copies));
    }
    out
}

/// One geom's local surfaces placed by each of its symmetry copies' matrices: the CAD
/// patches, the triangles (each closed copy turned outward) and the control-net bounds.
fn place_copies(i: usize, group: String, local: &Local, copies: &[Mat4]) -> GeomMesh {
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
    for m in copies {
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
    for m in copies {
        for p in local_control_points(local) {
            control.add(m.apply(p));
        }
    }
    GeomMesh { geom: i, group, mesh, control_bounds: control, closed: local.closed, patches }
}

/// Every geom's model and attach matrices, resolved parents first (a parent's matrix
/// is resolved on demand, `visiting` breaking attachment cycles).
struct Frames<'a> {
    model: &'a Model,
    model_m: Vec<Option<Mat4>>,
    attach_m: Vec<Mat4>,
    visiting: Vec<bool>,
}

impl<'a> Frames<'a> {
    /// Resolves every geom's matrices, in geom order.
    fn resolve_all(model: &'a Model, warnings: &mut Vec<String>) -> Frames<'a> {
        let n = model.geoms.len();
        let mut frames =
            Frames { model, model_m: vec![None; n], attach_m: vec![Mat4::identity(); n], visiting: vec![false; n] };
        for i in 0..n {
            frames.resolve(i, warnings);
        }
        frames
    }

    /// The index of geom i's parent, if it has one the model holds.
    fn parent(&self, i: usize) -> Option<usize> {
        self.model.geoms[i].parent.as_deref().and_then(|id| self.model.geoms.iter().position(|g| g.id == id))
    }

    /// Geom i's model matrix, resolving (and recording) its parent's first when it is attached.
    fn resolve(&mut self, i: usize, warnings: &mut Vec<String>) -> Mat4 {
        if let Some(m) = self.model_m[i] {
            return m;
        }
        // Copied out of `self`, so `g` outlives the recursive `&mut self` call.
        let model = self.model;
        let g = &model.geoms[i];
        let p = &g.params;
        let mut a = Mat4::identity();
        let tf = pc(p, "Attach", "Trans_Attach_Flag", 0.0).round() as i32;
        let rf = pc(p, "Attach", "Rots_Attach_Flag", 0.0).round() as i32;
        if let Some(pi) = self.parent(i) {
            if (tf != 0 || rf != 0) && !self.visiting[i] {
                if tf > 1 || rf > 1 {
                    warnings.push(format!(
                        "{}: surface attachment (flag {}) is placed as component attachment",
                        g.name,
                        tf.max(rf)
                    ));
                }
                self.visiting[i] = true;
                let mp = self.resolve(pi, warnings);
                self.visiting[i] = false;
                let t = if tf != 0 { Mat4::translate(mp.translation()) } else { Mat4::identity() };
                let r = if rf != 0 { mp.rotation_only() } else { Mat4::identity() };
                a = t.mul(&r);
            }
        }
        let m = placement(g, &a);
        self.attach_m[i] = a;
        self.model_m[i] = Some(m);
        m
    }

    /// Geom i's symmetry frame: the ancestor `Sym_Ancestor - 1` generations up (0 = global),
    /// its attach matrix or its model matrix as the origin flag says.
    fn symmetry_frame(&self, i: usize) -> Mat4 {
        let g = &self.model.geoms[i];
        let anc = pc(&g.params, "Sym", "Sym_Ancestor", 1.0).round() as i32;
        if anc <= 0 {
            return Mat4::identity();
        }
        let mut k = i;
        for _ in 0..(anc - 1) {
            match self.parent(k) {
                Some(pi) => k = pi,
                None => break,
            }
        }
        if pc(&g.params, "Sym", "Sym_Ancestor_Origin_Flag", 1.0) > 0.5 {
            self.attach_m[k]
        } else {
            self.model_m[k].unwrap_or_else(Mat4::identity)
        }
    }
}

/// A geom's model matrix from its XForm: absolute location and rotation, or relative
/// ones after its attach matrix `a`; rotations about its pivot.
fn placement(g: &Geom, a: &Mat4) -> Mat4 {
    let p = &g.params;
    let c = pivot(g);
    if pc(p, "XForm", "Abs_Or_Relitive_flag", 1.0).round() as i32 == 0 {
        let loc =
            [pc(p, "XForm", "X_Location", 0.0), pc(p, "XForm", "Y_Location", 0.0), pc(p, "XForm", "Z_Location", 0.0)];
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
    }
}

fn local_control_points(l: &Local) -> impl Iterator<Item = Vec3> + '_ {
    l.grids.iter().flat_map(|g| g.rows.iter().chain(&g.tip).flatten().copied()).chain(l.control_extra.iter().copied())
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
