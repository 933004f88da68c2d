//! From mesh faces to CAD surfaces: each face goes to the CAD surface nearest its centroid,
//! faces vote with their predicted classes, and each surface gets one class, conservatively.
//!
//! Domain-pure: plain points, class indices and refinement ranks in, assignments and votes
//! out; no pipeline, file or rules-database knowledge (the caller brings the ranks).
//!
//! Distance from face centroid x_i to surface j is D_ij = min_k ||x_i - x_jk|| over the
//! surface's sampled points x_jk, so the nearest surface is the owner of the nearest sampled
//! point: one nearest-neighbour query per face in a kd-tree (kiddo) of all sampled points.

mod bench;
mod vote;

pub use bench::{bench_assign, BenchReport};
pub use vote::{decide, refinement, tally, vote, Decision, Refinement, RefinementCounts, SurfaceVote, VoteRule};

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// Coordinates beyond this magnitude are refused: squared distances must stay finite.
pub const MAX_COORD: f64 = 1e150;

/// Why CAD mapping input was refused. Indices are 0-based.
#[derive(Debug, thiserror::Error)]
pub enum CadError {
    #[error("no sampled CAD surface points")]
    NoPoints,
    #[error("sampled point {point}: surface {surface} is out of range (there are {n_surfaces} surfaces)")]
    SurfaceOutOfRange { point: usize, surface: usize, n_surfaces: usize },
    #[error("sampled point {point}: coordinates {coords:?} are not finite numbers within ±{MAX_COORD:e}")]
    BadPoint { point: usize, coords: [f64; 3] },
    #[error("face {face}: centroid {coords:?} is not finite numbers within ±{MAX_COORD:e}")]
    BadCentroid { face: usize, coords: [f64; 3] },
    #[error("{points} sampled points are more than the kd-tree indexes (2^32 - 1)")]
    TooManyPoints { points: usize },
    #[error("{assignments} face assignments but {sets} face class sets")]
    LengthMismatch { assignments: usize, sets: usize },
    #[error("face {face}: assigned to surface {surface}, but there are {n_surfaces} surfaces")]
    AssignmentOutOfRange { face: usize, surface: usize, n_surfaces: usize },
    #[error("face {face}: class set has {found} entries, expected {expected} (one per class)")]
    SetWidth { face: usize, expected: usize, found: usize },
    #[error("no classes: the refinement ranks are empty")]
    NoClasses,
    #[error("class {class} is out of range (there are {classes} classes)")]
    ClassOutOfRange { class: usize, classes: usize },
    #[error("{found} true labels for {expected} surfaces")]
    TruthLength { expected: usize, found: usize },
    #[error("{faces} faces or surfaces are more than a count holds (2^32 - 1)")]
    TooManyFaces { faces: usize },
}

fn coords_ok(p: &[f64; 3]) -> bool {
    p.iter().all(|v| v.is_finite() && v.abs() <= MAX_COORD)
}

/// Sampled points of CAD surfaces (e.g. a grid per surface), each tagged with its surface.
/// A surface may have no points; it then never gets faces.
#[derive(Debug, Clone)]
pub struct SurfacePoints {
    surface: Vec<usize>,
    points: Vec<[f64; 3]>,
    n_surfaces: usize,
}

impl SurfacePoints {
    /// `samples` as (surface index, point); surfaces are `0..n_surfaces`.
    pub fn new(n_surfaces: usize, samples: Vec<(usize, [f64; 3])>) -> Result<Self, CadError> {
        if samples.is_empty() {
            return Err(CadError::NoPoints);
        }
        if samples.len() > u32::MAX as usize {
            return Err(CadError::TooManyPoints { points: samples.len() });
        }
        let mut surface = Vec::with_capacity(samples.len());
        let mut points = Vec::with_capacity(samples.len());
        for (k, (s, p)) in samples.into_iter().enumerate() {
            if s >= n_surfaces {
                return Err(CadError::SurfaceOutOfRange { point: k, surface: s, n_surfaces });
            }
            if !coords_ok(&p) {
                return Err(CadError::BadPoint { point: k, coords: p });
            }
            surface.push(s);
            points.push(p);
        }
        Ok(SurfacePoints { surface, points, n_surfaces })
    }

    /// One point list per surface: surface j owns `grids[j]`.
    pub fn from_grids(grids: &[Vec<[f64; 3]>]) -> Result<Self, CadError> {
        let samples = grids.iter().enumerate().flat_map(|(j, g)| g.iter().map(move |&p| (j, p))).collect();
        Self::new(grids.len(), samples)
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    pub fn n_surfaces(&self) -> usize {
        self.n_surfaces
    }

    pub fn points(&self) -> &[[f64; 3]] {
        &self.points
    }

    /// The surface of each point, parallel to [`Self::points`].
    pub fn surfaces(&self) -> &[usize] {
        &self.surface
    }
}

fn check_centroids(centroids: &[[f64; 3]]) -> Result<(), CadError> {
    match centroids.iter().position(|c| !coords_ok(c)) {
        Some(face) => Err(CadError::BadCentroid { face, coords: centroids[face] }),
        None => Ok(()),
    }
}

/// A kd-tree over sampled surface points, built once and queried for many meshes (the same
/// CAD model is meshed at several sizes).
pub struct NearestSurface<'a> {
    tree: ImmutableKdTree<f64, 3>,
    surfaces: &'a SurfacePoints,
}

impl<'a> NearestSurface<'a> {
    pub fn new(surfaces: &'a SurfacePoints) -> Result<Self, CadError> {
        let tree = ImmutableKdTree::new_from_slice(surfaces.points())
            .map_err(|_| CadError::TooManyPoints { points: surfaces.len() })?;
        Ok(NearestSurface { tree, surfaces })
    }

    /// The surface of the sampled point nearest each centroid. Exact ties (equidistant
    /// points, measure zero for real data) go to whichever point the tree finds first, which
    /// may differ from [`assign_brute_force`]'s lower-index rule.
    pub fn assign(&self, centroids: &[[f64; 3]]) -> Result<Vec<usize>, CadError> {
        check_centroids(centroids)?;
        // Batches spread over rayon's pool (kiddo's default): one query per face.
        let found = self.tree.query_batch(centroids).nearest_one::<SquaredEuclidean<f64>>().execute();
        Ok(found.iter().map(|r| self.surfaces.surface[r.item as usize]).collect())
    }
}

/// Each face (by centroid) to the surface owning the nearest sampled point, via a kd-tree.
pub fn assign_nearest(face_centroids: &[[f64; 3]], surfaces: &SurfacePoints) -> Result<Vec<usize>, CadError> {
    NearestSurface::new(surfaces)?.assign(face_centroids)
}

/// The same by exhaustive search (O(faces x points)): the reference. Equal distances: the
/// lower point index wins.
pub fn assign_brute_force(face_centroids: &[[f64; 3]], surfaces: &SurfacePoints) -> Result<Vec<usize>, CadError> {
    check_centroids(face_centroids)?;
    Ok(face_centroids
        .iter()
        .map(|c| {
            let mut best = (f64::INFINITY, 0usize);
            for (k, p) in surfaces.points.iter().enumerate() {
                let d = (c[0] - p[0]).powi(2) + (c[1] - p[1]).powi(2) + (c[2] - p[2]).powi(2);
                if d < best.0 {
                    best = (d, k);
                }
            }
            surfaces.surface[best.1]
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_assignment_and_validation() {
        let s = SurfacePoints::from_grids(&[vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], vec![], vec![[0.0, 5.0, 0.0]]])
            .unwrap();
        assert_eq!((s.len(), s.n_surfaces()), (3, 3));
        let c = [[0.9, 0.1, 0.0], [0.0, 4.0, 1.0], [-3.0, 0.0, 0.0]];
        assert_eq!(assign_nearest(&c, &s).unwrap(), vec![0, 2, 0]);
        assert_eq!(assign_brute_force(&c, &s).unwrap(), vec![0, 2, 0]);
        // Exact tie between point 0 (surface 0) and point 1 (surface 1): lower index wins.
        let t = SurfacePoints::new(2, vec![(1, [1.0, 0.0, 0.0]), (0, [-1.0, 0.0, 0.0])]).unwrap();
        assert_eq!(assign_brute_force(&[[0.0, 0.0, 0.0]], &t).unwrap(), vec![1]);

        assert!(matches!(SurfacePoints::new(2, vec![]), Err(CadError::NoPoints)));
        let e = SurfacePoints::new(2, vec![(0, [0.0; 3]), (2, [0.0; 3])]).unwrap_err();
        assert!(e.to_string().contains("sampled point 1: surface 2"), "{e}");
        let e = SurfacePoints::new(2, vec![(0, [0.0, f64::NAN, 0.0])]).unwrap_err();
        assert!(matches!(e, CadError::BadPoint { point: 0, .. }));
        let e = SurfacePoints::new(1, vec![(0, [f64::MAX, 0.0, 0.0])]).unwrap_err();
        assert!(matches!(e, CadError::BadPoint { point: 0, .. }));
        let e = assign_nearest(&[[0.0; 3], [f64::INFINITY, 0.0, 0.0]], &s).unwrap_err();
        assert!(e.to_string().starts_with("face 1:"), "{e}");
        assert!(assign_brute_force(&[[f64::NAN; 3]], &s).is_err());
        assert_eq!(assign_nearest(&[], &s).unwrap(), Vec::<usize>::new());
    }
}
