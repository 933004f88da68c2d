//! Timing of face-to-surface assignment: kd-tree vs brute force on synthetic CAD-like data
//! (points sampled on random planar patches, face centroids just off them). Brute force on
//! every face would take minutes, so it is timed on a subsample and scaled.

use super::{assign_brute_force, CadError, NearestSurface, SurfacePoints};
use serde::Serialize;
use std::time::Instant;

/// Brute force is timed on about this many distance evaluations (~0.1 s in release).
const BRUTE_WORK: usize = 100_000_000;

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub faces: usize,
    pub points: usize,
    pub surfaces: usize,
    /// kd-tree construction.
    pub build_s: f64,
    /// All face queries.
    pub query_s: f64,
    /// build + query.
    pub kd_s: f64,
    /// Faces brute force actually ran on.
    pub brute_faces: usize,
    /// Brute force time scaled from `brute_faces` to all faces.
    pub brute_s_estimated: f64,
    pub speedup: f64,
    /// Whether the kd-tree and brute force agree on every subsampled face.
    pub agree: bool,
}

/// Synthetic data's view of the crate's SplitMix64 ([`hangar_util::rng`]): uniform in [0, 1).
struct Rng(hangar_util::rng::SplitMix64);

impl Rng {
    fn f64(&mut self) -> f64 {
        hangar_util::rng::unit_half_open(self.0.next_u64())
    }

    fn vec(&mut self, scale: f64) -> [f64; 3] {
        [(self.f64() - 0.5) * scale, (self.f64() - 0.5) * scale, (self.f64() - 0.5) * scale]
    }
}

fn add(a: [f64; 3], b: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2]]
}

/// A patch: origin and two edge vectors, in the unit box.
type Patch = ([f64; 3], [f64; 3], [f64; 3]);

fn patches(n: usize, rng: &mut Rng) -> Vec<Patch> {
    (0..n).map(|_| (add(rng.vec(0.8), [0.5; 3], 1.0), rng.vec(0.4), rng.vec(0.4))).collect()
}

fn on_patch(p: &Patch, rng: &mut Rng) -> [f64; 3] {
    add(add(p.0, p.1, rng.f64()), p.2, rng.f64())
}

/// Times `assign` with `faces` centroids against `points` sampled points (the target case:
/// 100k faces, 1M points, kd-tree under 1 s on 2 cores in release).
pub fn bench_assign(faces: usize, points: usize, seed: u64) -> Result<BenchReport, CadError> {
    let mut rng = Rng(hangar_util::rng::SplitMix64::new(seed));
    let n_surfaces = (points / 5000).clamp(1, 200);
    let ps = patches(n_surfaces, &mut rng);
    let samples = (0..points).map(|k| (k % n_surfaces, on_patch(&ps[k % n_surfaces], &mut rng))).collect();
    let surfaces = SurfacePoints::new(n_surfaces, samples)?;
    let centroids: Vec<[f64; 3]> = (0..faces)
        .map(|_| {
            let j = (rng.f64() * n_surfaces as f64) as usize % n_surfaces;
            add(on_patch(&ps[j], &mut rng), rng.vec(1.0), 0.004)
        })
        .collect();

    let t0 = Instant::now();
    let index = NearestSurface::new(&surfaces)?;
    let t1 = Instant::now();
    let kd = index.assign(&centroids)?;
    let t2 = Instant::now();
    let (build_s, query_s) = ((t1 - t0).as_secs_f64(), (t2 - t1).as_secs_f64());

    let brute_faces = BRUTE_WORK.div_ceil(points.max(1)).clamp(1, faces.max(1)).min(faces);
    let t3 = Instant::now();
    let brute = assign_brute_force(&centroids[..brute_faces], &surfaces)?;
    let brute_sample_s = t3.elapsed().as_secs_f64();
    let brute_s_estimated = if brute_faces == 0 { 0.0 } else { brute_sample_s * faces as f64 / brute_faces as f64 };
    let kd_s = build_s + query_s;
    Ok(BenchReport {
        faces,
        points,
        surfaces: n_surfaces,
        build_s,
        query_s,
        kd_s,
        brute_faces,
        brute_s_estimated,
        speedup: brute_s_estimated / kd_s.max(1e-12),
        agree: brute[..] == kd[..brute_faces],
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn small_bench_runs_and_agrees() {
        let r = super::bench_assign(2000, 20_000, 1).unwrap();
        assert!(r.agree && r.brute_faces == 2000 && r.kd_s > 0.0);
        assert!(super::bench_assign(10, 0, 1).is_err());
        let r = super::bench_assign(0, 100, 1).unwrap();
        assert_eq!((r.faces, r.brute_faces), (0, 0));
    }
}
