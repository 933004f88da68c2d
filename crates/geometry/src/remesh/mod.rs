//! After isotropic remeshing (pymeshlab, `stages/remesh.py`): part labels carried back to
//! the new faces by nearest input face, and the quality figures of a remeshed mesh.
//! Domain code: plain functions over `TriMesh`.

use crate::mesh::{cross, dot, norm, sub, TriMesh, Vec3};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use serde::Serialize;
use std::num::NonZeroUsize;

/// Candidate input faces (by centroid) examined per output face.
const CANDIDATES: usize = 12;

fn centroid(m: &TriMesh, t: &[u32; 3]) -> Vec3 {
    let [a, b, c] = t.map(|v| m.positions[v as usize]);
    [(a[0] + b[0] + c[0]) / 3.0, (a[1] + b[1] + c[1]) / 3.0, (a[2] + b[2] + c[2]) / 3.0]
}

/// Squared distance from `p` to triangle (a, b, c).
pub fn point_triangle_dist2(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> f64 {
    // Ericson, "Real-Time Collision Detection", closest point on a triangle.
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(p, a));
    let (d1, d2) = (dot(ab, ap), dot(ac, ap));
    let at = |q: Vec3| dot(sub(p, q), sub(p, q));
    if d1 <= 0.0 && d2 <= 0.0 {
        return at(a);
    }
    let bp = sub(p, b);
    let (d3, d4) = (dot(ab, bp), dot(ac, bp));
    if d3 >= 0.0 && d4 <= d3 {
        return at(b);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return at([a[0] + v * ab[0], a[1] + v * ab[1], a[2] + v * ab[2]]);
    }
    let cp = sub(p, c);
    let (d5, d6) = (dot(ab, cp), dot(ac, cp));
    if d6 >= 0.0 && d5 <= d6 {
        return at(c);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return at([a[0] + w * ac[0], a[1] + w * ac[1], a[2] + w * ac[2]]);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return at([b[0] + w * (c[0] - b[0]), b[1] + w * (c[1] - b[1]), b[2] + w * (c[2] - b[2])]);
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    at([a[0] + ab[0] * v + ac[0] * w, a[1] + ab[1] * v + ac[1] * w, a[2] + ab[2] * v + ac[2] * w])
}

/// Gives every face of `out` the group of the nearest face of `labelled` (nearest by
/// point-to-triangle distance among the faces with the nearest centroids); `out` takes
/// `labelled`'s group names.
pub fn transfer_labels(labelled: &TriMesh, out: &mut TriMesh) {
    out.groups = labelled.groups.clone();
    let centroids: Vec<[f64; 3]> = labelled.triangles.iter().map(|t| centroid(labelled, t)).collect();
    let Ok(tree) = ImmutableKdTree::<f64, 3>::new_from_slice(&centroids) else {
        out.face_group = vec![0; out.triangles.len()];
        return;
    };
    let k = NonZeroUsize::new(CANDIDATES.min(centroids.len()).max(1)).expect("at least one");
    let queries: Vec<[f64; 3]> = out.triangles.iter().map(|t| centroid(out, t)).collect();
    out.face_group = queries
        .iter()
        .map(|c| {
            let near = tree.query(c).nearest_n::<SquaredEuclidean<f64>>(k).execute();
            near.iter()
                .map(|nn| {
                    let f = nn.item as usize;
                    let [a, b, cc] = labelled.triangles[f].map(|v| labelled.positions[v as usize]);
                    (point_triangle_dist2(*c, a, b, cc), f)
                })
                .min_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)))
                .map(|(_, f)| labelled.face_group[f])
                .unwrap_or(0)
        })
        .collect();
}

/// What `quality.json` holds for one remeshed mesh.
#[derive(Debug, Clone, Serialize)]
pub struct Quality {
    pub faces: usize,
    pub vertices: usize,
    pub target_edge: f64,
    /// Mean and standard deviation of edge length, relative to the target.
    pub edge_mean_rel: f64,
    pub edge_std_rel: f64,
    pub min_angle_deg: f64,
    pub mean_min_angle_deg: f64,
    pub boundary_edges: usize,
    pub non_manifold_edges: usize,
    pub faces_per_part: Vec<(String, usize)>,
}

pub fn quality(m: &TriMesh, target_edge: f64) -> Quality {
    // Ordered, so the sums below run in one order and the file is byte-reproducible.
    let mut edges = std::collections::BTreeSet::new();
    let mut min_angle = f64::INFINITY;
    let mut sum_min = 0.0;
    for t in &m.triangles {
        for (u, v) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
            edges.insert((u.min(v), u.max(v)));
        }
        let p = t.map(|v| m.positions[v as usize]);
        let mut tri_min = f64::INFINITY;
        for k in 0..3 {
            let (a, b, c) = (p[k], p[(k + 1) % 3], p[(k + 2) % 3]);
            let (u, v) = (sub(b, a), sub(c, a));
            let ang = norm(cross(u, v)).atan2(dot(u, v)).to_degrees();
            tri_min = tri_min.min(ang);
        }
        min_angle = min_angle.min(tri_min);
        sum_min += tri_min;
    }
    let lens: Vec<f64> =
        edges.iter().map(|&(a, b)| norm(sub(m.positions[a as usize], m.positions[b as usize]))).collect();
    let n = lens.len().max(1) as f64;
    let mean = lens.iter().sum::<f64>() / n;
    let var = lens.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / n;
    let r = m.check();
    let t = target_edge.max(1e-300);
    Quality {
        faces: m.triangles.len(),
        vertices: m.positions.len(),
        target_edge,
        edge_mean_rel: mean / t,
        edge_std_rel: var.sqrt() / t,
        min_angle_deg: if min_angle.is_finite() { min_angle } else { 0.0 },
        mean_min_angle_deg: sum_min / m.triangles.len().max(1) as f64,
        boundary_edges: r.boundary_edges,
        non_manifold_edges: r.non_manifold_edges,
        faces_per_part: m
            .groups
            .iter()
            .enumerate()
            .map(|(gi, g)| (g.clone(), m.face_group.iter().filter(|&&f| f as usize == gi).count()))
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_triangle_distance_regions() {
        let (a, b, c) = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        assert!((point_triangle_dist2([0.2, 0.2, 1.0], a, b, c) - 1.0).abs() < 1e-12);
        assert!((point_triangle_dist2([-1.0, -1.0, 0.0], a, b, c) - 2.0).abs() < 1e-12);
        assert!((point_triangle_dist2([0.5, -1.0, 0.0], a, b, c) - 1.0).abs() < 1e-12);
        assert!((point_triangle_dist2([1.0, 1.0, 0.0], a, b, c) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn labels_follow_the_nearest_face() {
        let src = TriMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [5.0, 0.0, 0.0],
                [6.0, 0.0, 0.0],
                [5.0, 1.0, 0.0],
            ],
            triangles: vec![[0, 1, 2], [3, 4, 5]],
            face_group: vec![0, 1],
            groups: vec!["a".into(), "b".into()],
        };
        let mut out = TriMesh {
            positions: vec![
                [0.1, 0.1, 0.01],
                [0.3, 0.1, 0.0],
                [0.1, 0.3, 0.0],
                [5.1, 0.1, 0.0],
                [5.3, 0.1, 0.0],
                [5.1, 0.3, 0.0],
            ],
            triangles: vec![[0, 1, 2], [3, 4, 5]],
            face_group: vec![],
            groups: vec![],
        };
        transfer_labels(&src, &mut out);
        assert_eq!(out.face_group, vec![0, 1]);
        assert_eq!(out.groups, src.groups);
        let q = quality(&out, 0.2);
        assert_eq!(q.faces, 2);
        assert!(q.min_angle_deg > 44.0 && q.min_angle_deg < 46.0);
    }
}
