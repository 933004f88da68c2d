//! Timing of training on a fixed synthetic set of meshes, for `hangar bench train` and the
//! PyTorch Geometric comparison in `benches/`.
//!
//! The synthetic mesh ([`synthetic_mesh`]) is a closed, triangulated, gently deformed
//! cylinder (nodes on `rows x cols` rings, two caps) in the unit box, with faces labelled
//! by region (fuselage in the middle, wings, stabilizer and engine bands), so the same
//! graph can be written as OBJ for the Python side.

use super::data::Graph;
use super::model::{ModelConfig, ModelKind};
use super::rng::Rng;
use super::train::{train_with, TrainConfig, TrainEvent};
use super::Result;
use candle_core::Device;
use hangar_geometry::mesh::TriMesh;
use serde::{Deserialize, Serialize};

/// A labelled closed tube of about `vertices` nodes (seeded wobble).
pub fn synthetic_mesh(vertices: usize, seed: u64) -> TriMesh {
    let cols = ((vertices as f64 / 4.0).sqrt().round() as usize).max(4);
    let rows = (vertices.saturating_sub(2) / cols).max(2);
    let mut rng = Rng::stream(seed, 7);
    let wobble: Vec<f64> = (0..6).map(|_| rng.range(-0.05, 0.05)).collect();
    let mut m = TriMesh::default();
    for c in hangar_util::part::Part::NAMES {
        m.group(c);
    }
    let tau = std::f64::consts::TAU;
    for r in 0..rows {
        let x = r as f64 / (rows - 1) as f64;
        for c in 0..cols {
            let a = tau * c as f64 / cols as f64;
            let rad = 0.15 * (1.0 + wobble[0] * (3.0 * a).sin() + wobble[1] * (tau * x).cos());
            m.positions.push([x, 0.5 + rad * a.cos() * (1.0 + wobble[2]), 0.5 + rad * a.sin()]);
        }
    }
    let tip0 = m.positions.len() as u32;
    m.positions.push([0.0, 0.5, 0.5]);
    m.positions.push([1.0, 0.5, 0.5]);
    let label = |x: f64, a: f64| -> u32 {
        if x > 0.85 {
            1
        } else if (0.3..0.6).contains(&x) && (a.cos().abs() > 0.8) {
            3
        } else if (0.2..0.3).contains(&x) {
            2
        } else {
            0
        }
    };
    let id = |r: usize, c: usize| (r * cols + c % cols) as u32;
    for r in 0..rows - 1 {
        let x = (r as f64 + 0.5) / (rows - 1) as f64;
        for c in 0..cols {
            let a = tau * (c as f64 + 0.5) / cols as f64;
            let l = label(x, a);
            m.triangles.push([id(r, c), id(r + 1, c), id(r + 1, c + 1)]);
            m.triangles.push([id(r, c), id(r + 1, c + 1), id(r, c + 1)]);
            m.face_group.extend([l, l]);
        }
    }
    for c in 0..cols {
        m.triangles.push([tip0, id(0, c), id(0, c + 1)]);
        m.triangles.push([tip0 + 1, id(rows - 1, c + 1), id(rows - 1, c)]);
        m.face_group.extend([0, 1]);
    }
    m
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchReport {
    pub preset: String,
    pub kind: ModelKind,
    pub meshes: usize,
    pub vertices_per_mesh: usize,
    pub directed_edges_per_mesh: usize,
    pub faces_per_mesh: usize,
    pub parameters: usize,
    pub epochs: usize,
    pub face_budget: usize,
    /// `cpu` or `cuda`.
    pub device: String,
    /// Wall seconds of each epoch (training steps only: no validation set).
    pub seconds_per_epoch: Vec<f64>,
    pub median_seconds_per_epoch: f64,
    /// The process's peak resident memory after the run (VmHWM), MiB; 0 where unknown.
    /// Host memory only: on `cuda` the tensors live in GPU memory, which this does not count.
    pub peak_rss_mib: f64,
    /// The network trained (what `benches/point_twins.py bench --config` builds its twin from).
    pub config: ModelConfig,
}

/// The process's peak resident set size (Linux `VmHWM`), MiB.
pub fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse::<f64>().ok()))
        })
        .map(|kb| kb / 1024.0)
        .unwrap_or(0.0)
}

/// Trains `preset`/`kind` for `epochs` epochs on `meshes` synthetic meshes of about
/// `vertices` nodes each on `device` (augmentation on, the paper's optimiser), and times each epoch;
/// `on` sees the training's progress ([`TrainEvent`]).
#[allow(clippy::too_many_arguments)]
pub fn bench_train(
    preset: &str,
    kind: ModelKind,
    meshes: usize,
    vertices: usize,
    epochs: usize,
    face_budget: usize,
    device: &Device,
    log: &mut (dyn std::io::Write + Send),
    on: &mut (dyn FnMut(TrainEvent) + Send),
) -> Result<BenchReport> {
    let mc = ModelConfig::preset(preset, kind)?;
    let set: Vec<Graph> = (0..meshes)
        .map(|i| Graph::from_mesh(&synthetic_mesh(vertices, i as u64), &format!("synthetic-v{i:03}")))
        .collect();
    let tc = TrainConfig { epochs, face_budget, seed: 1, ..TrainConfig::default() };
    let t = train_with(&mc, &tc, &set, &[], device, log, on)?;
    let mut secs: Vec<f64> = t.metrics.epochs.iter().map(|e| e.seconds).collect();
    let per = secs.clone();
    secs.sort_by(f64::total_cmp);
    Ok(BenchReport {
        preset: preset.into(),
        kind,
        meshes,
        vertices_per_mesh: set.first().map(|g| g.nodes()).unwrap_or(0),
        directed_edges_per_mesh: set.first().map(|g| g.src.len()).unwrap_or(0),
        faces_per_mesh: set.first().map(|g| g.faces.len()).unwrap_or(0),
        parameters: t.metrics.parameters,
        epochs,
        face_budget,
        device: super::device::name(device).into(),
        seconds_per_epoch: per,
        median_seconds_per_epoch: secs.get(secs.len() / 2).copied().unwrap_or(0.0),
        peak_rss_mib: peak_rss_mib(),
        config: mc,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn synthetic_mesh_is_closed_and_labelled() {
        let m = synthetic_mesh(400, 0);
        let r = m.check();
        assert_eq!((r.boundary_edges, r.non_manifold_edges), (0, 0));
        let g = Graph::from_mesh(&m, "s.obj");
        assert!((300..=500).contains(&g.nodes()));
        for c in 0..4 {
            assert!(g.labels.contains(&c), "class {c} missing");
        }
    }
}
