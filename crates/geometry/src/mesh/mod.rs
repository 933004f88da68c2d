//! Triangle meshes: the labelled mesh type, OBJ output, and the checks every closed
//! component must pass (no boundary edges, no degenerate faces, positive volume).

use std::collections::HashMap;
use std::io::{self, Write};

pub type Vec3 = [f64; 3];

/// A triangle mesh whose faces belong to named groups (one per geom or part).
#[derive(Debug, Clone, Default)]
pub struct TriMesh {
    pub positions: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
    /// Per triangle: index into `groups`.
    pub face_group: Vec<u32>,
    pub groups: Vec<String>,
}

/// Axis-aligned bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub min: Vec3,
    pub max: Vec3,
}

impl Bounds {
    pub fn empty() -> Bounds {
        Bounds { min: [f64::INFINITY; 3], max: [f64::NEG_INFINITY; 3] }
    }
    pub fn add(&mut self, p: Vec3) {
        for k in 0..3 {
            self.min[k] = self.min[k].min(p[k]);
            self.max[k] = self.max[k].max(p[k]);
        }
    }
    pub fn union(&mut self, o: &Bounds) {
        if o.is_empty() {
            return;
        }
        self.add(o.min);
        self.add(o.max);
    }
    pub fn is_empty(&self) -> bool {
        self.min[0] > self.max[0]
    }
    pub fn size(&self) -> Vec3 {
        if self.is_empty() {
            return [0.0; 3];
        }
        [self.max[0] - self.min[0], self.max[1] - self.min[1], self.max[2] - self.min[2]]
    }
    pub fn largest(&self) -> f64 {
        let s = self.size();
        s[0].max(s[1]).max(s[2])
    }
}

/// What [`TriMesh::check`] finds.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct MeshReport {
    pub faces: usize,
    pub vertices: usize,
    pub boundary_edges: usize,
    pub non_manifold_edges: usize,
    pub degenerate_faces: usize,
    pub signed_volume: f64,
}

pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}

impl TriMesh {
    /// The index of group `name`, added if new.
    pub fn group(&mut self, name: &str) -> u32 {
        if let Some(i) = self.groups.iter().position(|g| g == name) {
            return i as u32;
        }
        self.groups.push(name.to_string());
        (self.groups.len() - 1) as u32
    }

    /// Appends `other`, mapping its groups by name.
    pub fn append(&mut self, other: &TriMesh) {
        let base = self.positions.len() as u32;
        let map: Vec<u32> = other.groups.iter().map(|g| self.group(g)).collect();
        self.positions.extend_from_slice(&other.positions);
        self.triangles.extend(other.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
        self.face_group.extend(other.face_group.iter().map(|&g| map[g as usize]));
    }

    pub fn bounds(&self) -> Bounds {
        let mut b = Bounds::empty();
        for t in &self.triangles {
            for &v in t {
                b.add(self.positions[v as usize]);
            }
        }
        b
    }

    /// Puts the mesh in one order that depends on its geometry alone: vertices sorted by
    /// position (x, y, z; ties by their old index), each face rotated to start at its lowest
    /// vertex (orientation kept), faces sorted by their vertices (their groups follow), the
    /// groups sorted by name. MeshLab's remesh of the same input rotates a few faces' vertex
    /// lists differently from run to run, and the order would reach a network's edge order
    /// and its training; the groups' order otherwise follows the input file's.
    pub fn canonical_order(&mut self) {
        if self.face_group.len() == self.triangles.len() {
            let mut names: Vec<u32> = (0..self.groups.len() as u32).collect();
            names.sort_by(|&a, &b| self.groups[a as usize].cmp(&self.groups[b as usize]).then(a.cmp(&b)));
            let mut new_group = vec![0u32; names.len()];
            for (new, &old) in names.iter().enumerate() {
                new_group[old as usize] = new as u32;
            }
            self.groups = names.iter().map(|&old| self.groups[old as usize].clone()).collect();
            for g in &mut self.face_group {
                *g = new_group[*g as usize];
            }
        }
        let mut by_pos: Vec<u32> = (0..self.positions.len() as u32).collect();
        by_pos.sort_by(|&a, &b| {
            let (pa, pb) = (self.positions[a as usize], self.positions[b as usize]);
            pa[0].total_cmp(&pb[0]).then(pa[1].total_cmp(&pb[1])).then(pa[2].total_cmp(&pb[2])).then(a.cmp(&b))
        });
        let mut new_index = vec![0u32; by_pos.len()];
        for (new, &old) in by_pos.iter().enumerate() {
            new_index[old as usize] = new as u32;
        }
        self.positions = by_pos.iter().map(|&old| self.positions[old as usize]).collect();
        let rotated: Vec<[u32; 3]> = self
            .triangles
            .iter()
            .map(|t| {
                let t = t.map(|v| new_index[v as usize]);
                let first = (0..3).min_by_key(|&k| t[k]).unwrap_or(0);
                [t[first], t[(first + 1) % 3], t[(first + 2) % 3]]
            })
            .collect();
        let mut order: Vec<usize> = (0..rotated.len()).collect();
        order.sort_by_key(|&f| (rotated[f], self.face_group.get(f).copied(), f));
        self.triangles = order.iter().map(|&f| rotated[f]).collect();
        if self.face_group.len() == rotated.len() {
            self.face_group = order.iter().map(|&f| self.face_group[f]).collect();
        }
    }

    /// Merges vertices closer than `tol` (welding the seams of separately sampled patches).
    pub fn weld(&mut self, tol: f64) {
        let inv = 1.0 / tol.max(1e-300);
        let key = |p: &Vec3| [(p[0] * inv).round() as i64, (p[1] * inv).round() as i64, (p[2] * inv).round() as i64];
        let mut cells: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
        let mut remap = vec![0u32; self.positions.len()];
        let mut kept: Vec<Vec3> = Vec::new();
        for (i, p) in self.positions.iter().enumerate() {
            let k = key(p);
            let mut found = None;
            'search: for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(list) = cells.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                            for &j in list {
                                if norm(sub(kept[j as usize], *p)) <= tol {
                                    found = Some(j);
                                    break 'search;
                                }
                            }
                        }
                    }
                }
            }
            remap[i] = match found {
                Some(j) => j,
                None => {
                    kept.push(*p);
                    let j = (kept.len() - 1) as u32;
                    cells.entry(k).or_default().push(j);
                    j
                }
            };
        }
        self.positions = kept;
        let mut tris = Vec::with_capacity(self.triangles.len());
        let mut groups = Vec::with_capacity(self.triangles.len());
        for (t, &g) in self.triangles.iter().zip(&self.face_group) {
            let nt = [remap[t[0] as usize], remap[t[1] as usize], remap[t[2] as usize]];
            // Triangles collapsed by welding (a pole row) carry no area: drop them.
            if nt[0] != nt[1] && nt[1] != nt[2] && nt[0] != nt[2] {
                tris.push(nt);
                groups.push(g);
            }
        }
        self.triangles = tris;
        self.face_group = groups;
    }

    /// Topology and orientation checks.
    pub fn check(&self) -> MeshReport {
        let mut edges: HashMap<(u32, u32), (u32, u32)> = HashMap::new(); // undirected -> (count, directed a<b count)
        let mut degenerate = 0;
        let mut vol = 0.0;
        let scale = self.bounds().largest().max(1e-300);
        for t in &self.triangles {
            let [a, b, c] = t.map(|v| self.positions[v as usize]);
            let area2 = norm(cross(sub(b, a), sub(c, a)));
            if area2 <= 1e-12 * scale * scale {
                degenerate += 1;
            }
            vol += dot(a, cross(b, c)) / 6.0;
            for (u, v) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                let e = edges.entry((u.min(v), u.max(v))).or_insert((0, 0));
                e.0 += 1;
                if u < v {
                    e.1 += 1;
                }
            }
        }
        let mut boundary = 0;
        let mut non_manifold = 0;
        for (count, forward) in edges.values() {
            match count {
                1 => boundary += 1,
                // Two faces that traverse the edge in the same direction: inconsistent winding.
                2 if *forward != 1 => non_manifold += 1,
                2 => {}
                _ => non_manifold += 1,
            }
        }
        MeshReport {
            faces: self.triangles.len(),
            vertices: self.positions.len(),
            boundary_edges: boundary,
            non_manifold_edges: non_manifold,
            degenerate_faces: degenerate,
            signed_volume: vol,
        }
    }

    /// The first vertex with a non-finite coordinate, if any.
    pub fn first_non_finite(&self) -> Option<(usize, Vec3)> {
        self.positions.iter().position(|p| !p.iter().all(|c| c.is_finite())).map(|i| (i, self.positions[i]))
    }

    /// Writes Wavefront OBJ with one `g` per group (faces grouped in group order). A
    /// non-finite coordinate is an `InvalidData` error before anything is written: no
    /// file with `NaN` vertices is ever produced.
    pub fn write_obj(&self, w: &mut dyn Write) -> io::Result<()> {
        if let Some((i, p)) = self.first_non_finite() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "vertex {} is not finite ({} {} {}); refusing to write the mesh (check the parameters that place it)",
                    i + 1,
                    p[0],
                    p[1],
                    p[2]
                ),
            ));
        }
        let mut w = io::BufWriter::new(w);
        writeln!(w, "# written by hangar")?;
        for p in &self.positions {
            writeln!(w, "v {} {} {}", p[0], p[1], p[2])?;
        }
        for (gi, g) in self.groups.iter().enumerate() {
            writeln!(w, "g {}", obj_name(g))?;
            for (t, &fg) in self.triangles.iter().zip(&self.face_group) {
                if fg as usize == gi {
                    writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
                }
            }
        }
        w.flush()
    }
}

/// OBJ group names end at whitespace: spaces become `_`.
pub fn obj_name(s: &str) -> String {
    let t: String = s.trim().chars().map(|c| if c.is_whitespace() { '_' } else { c }).collect();
    if t.is_empty() {
        "unnamed".into()
    } else {
        t
    }
}

/// An OBJ file tobj could not read.
#[derive(Debug, thiserror::Error)]
#[error("{path}: cannot read OBJ: {source}")]
pub struct ObjError {
    pub path: String,
    pub source: tobj::LoadError,
}

/// Reads an OBJ with tobj: each `g`/`o` group becomes a group, polygons are triangulated.
pub fn read_obj(path: &std::path::Path) -> Result<TriMesh, ObjError> {
    let opts = tobj::LoadOptions { triangulate: true, single_index: true, ..Default::default() };
    let (models, _) =
        tobj::load_obj(path, &opts).map_err(|source| ObjError { path: path.display().to_string(), source })?;
    let mut m = TriMesh::default();
    for model in models {
        let g = m.group(if model.name.is_empty() { "unnamed" } else { &model.name });
        let base = m.positions.len() as u32;
        let mesh = &model.mesh;
        for p in mesh.positions.chunks_exact(3) {
            m.positions.push([p[0], p[1], p[2]]);
        }
        for t in mesh.indices.chunks_exact(3) {
            m.triangles.push([base + t[0], base + t[1], base + t[2]]);
            m.face_group.push(g);
        }
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two cubes' worth of triangles in one order, and the same mesh with its vertices
    /// permuted, its faces shuffled and some rotated: the same bytes once put in order.
    #[test]
    fn canonical_order_depends_on_the_geometry_alone() {
        let mut a = TriMesh::default();
        let g = a.group("wing");
        let h = a.group("fuselage");
        let _ = a.group("engine"); // a group no face has keeps its place among the names
        a.positions = (0..8).map(|i| [(i & 1) as f64, ((i >> 1) & 1) as f64, (i >> 2) as f64]).collect();
        a.triangles = vec![[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1]];
        a.face_group = vec![g, g, h, h, g, h];
        let perm = [5u32, 2, 7, 0, 3, 6, 1, 4]; // old vertex i is new vertex perm[i]
        let mut b = a.clone();
        for (old, &new) in perm.iter().enumerate() {
            b.positions[new as usize] = a.positions[old];
        }
        let faces = [3usize, 0, 5, 1, 4, 2];
        b.triangles = faces.iter().map(|&f| a.triangles[f].map(|v| perm[v as usize])).collect();
        // The groups named in another order too.
        b.groups = vec!["engine".into(), "fuselage".into(), "wing".into()];
        let regroup = |g: u32| [2u32, 1, 0][g as usize];
        b.face_group = faces.iter().map(|&f| regroup(a.face_group[f])).collect();
        b.triangles[1].rotate_left(1);
        b.triangles[4].rotate_left(2);
        let put_in_order = |m: &TriMesh| {
            let mut m = m.clone();
            m.canonical_order();
            m
        };
        let bytes = |m: &TriMesh| {
            let mut out = Vec::new();
            m.write_obj(&mut out).unwrap();
            out
        };
        let (ca, cb) = (put_in_order(&a), put_in_order(&b));
        assert_eq!(bytes(&ca), bytes(&cb));
        // The same faces (by their corners' positions, in orientation order up to rotation)
        // in the same groups.
        let faces = |m: &TriMesh| {
            let mut v: Vec<(Vec<[i64; 3]>, String)> = m
                .triangles
                .iter()
                .zip(&m.face_group)
                .map(|(t, &g)| {
                    let c: Vec<[i64; 3]> = t.iter().map(|&i| m.positions[i as usize].map(|x| x as i64)).collect();
                    let first = (0..3).min_by_key(|&k| c[k]).unwrap();
                    ((0..3).map(|k| c[(first + k) % 3]).collect(), m.groups[g as usize].clone())
                })
                .collect();
            v.sort();
            v
        };
        assert_eq!(faces(&ca), faces(&a));
        assert_eq!(ca.check().signed_volume, a.check().signed_volume);
    }

    #[test]
    fn a_non_finite_vertex_is_never_written() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut m = tetra();
            m.positions[2][1] = bad;
            let mut out = Vec::new();
            let e = m.write_obj(&mut out).unwrap_err();
            assert_eq!(e.kind(), io::ErrorKind::InvalidData);
            assert!(e.to_string().contains("vertex 3 is not finite"), "{e}");
            assert!(out.is_empty(), "nothing written");
        }
        let mut out = Vec::new();
        tetra().write_obj(&mut out).unwrap();
        assert!(!out.is_empty());
    }

    fn tetra() -> TriMesh {
        TriMesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            triangles: vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]],
            face_group: vec![0; 4],
            groups: vec!["t".into()],
        }
    }

    #[test]
    fn closed_tetra_passes_checks() {
        let r = tetra().check();
        assert_eq!((r.boundary_edges, r.non_manifold_edges, r.degenerate_faces), (0, 0, 0));
        assert!((r.signed_volume - 1.0 / 6.0).abs() < 1e-12);
        let mut open = tetra();
        open.triangles.pop();
        open.face_group.pop();
        assert_eq!(open.check().boundary_edges, 3);
        let mut flipped = tetra();
        flipped.triangles[0] = [0, 1, 2];
        assert!(flipped.check().non_manifold_edges > 0);
    }

    #[test]
    fn weld_merges_seams() {
        let mut m = tetra();
        m.positions.push([1.0 + 1e-9, 0.0, 0.0]);
        m.triangles[1] = [0, 4, 3];
        m.weld(1e-6);
        assert_eq!(m.positions.len(), 4);
        assert_eq!(m.check().boundary_edges, 0);
    }
}
