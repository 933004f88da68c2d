//! Each point segmenter against its PyTorch twin (`benches/point_twins.py`): the same
//! weights on the same cloud give the same per-vertex scores within 1e-4. The twin makes its
//! own samples and groups (in torch), so this holds `point_ops` to a second implementation
//! too. Runs where `HANGAR_TORCH_PYTHON` names a Python with torch and safetensors (`.ci/run`
//! provisions one; CI must have it).

use candle_core::{DType, Device, Tensor};
use hangar_seg::features::Features;
use hangar_seg::layers::Mode;
use hangar_seg::model::{Model, ModelConfig, ModelKind};
use hangar_seg::params::Params;
use hangar_seg::rng::Rng;
use std::path::Path;
use std::process::Command;

fn python() -> Option<String> {
    match std::env::var("HANGAR_TORCH_PYTHON") {
        Ok(p) => Some(p),
        Err(_) => {
            assert!(std::env::var_os("CI").is_none(), "CI must provide torch: .ci/run sets HANGAR_TORCH_PYTHON");
            eprintln!("skipped: HANGAR_TORCH_PYTHON is not set (.ci/torch-up.sh makes the venv)");
            None
        }
    }
}

#[path = "support/dataset.rs"]
mod dataset;

/// A bundled aircraft's vertices (jittered by 1e-4: the aircraft is mirror-symmetric, and
/// an exact distance tie may fall either way when the two sides round differently) and their
/// features.
fn cloud(features: Features, seed: u64) -> (Vec<[f32; 3]>, Vec<f32>) {
    let (ws, list) = dataset::workspace();
    let g = hangar_seg::data::load_graph(&ws.path().join(&list[0]), None).unwrap();
    let mut rng = Rng::new(seed);
    let pos: Vec<[f32; 3]> = g.pos.iter().map(|p| p.map(|c| c + rng.range(-1e-4, 1e-4) as f32)).collect();
    (pos.clone(), features.compute(&pos, &g.faces))
}

type Scores = Vec<Vec<f64>>;

/// Candle's and the twin's per-vertex scores, at `dtype`, on the same cloud and weights.
fn scores(kind: ModelKind, preset: &str, features: Features, dtype: DType, py: &str) -> (Scores, Scores) {
    let mut mc = ModelConfig::preset(preset, kind).unwrap();
    mc.features = features;
    let mut p = Params::new(3, dtype, Device::Cpu);
    let model = Model::new(&mut p, &mc).unwrap();
    // Every variable away from its initial constant, so norms' gains and biases count too.
    let mut rng = Rng::new(4);
    for v in p.vars.values() {
        let noise: Vec<f32> = (0..v.elem_count()).map(|_| rng.range(-0.05, 0.05) as f32).collect();
        let noise = Tensor::from_vec(noise, v.shape(), &Device::Cpu).unwrap().to_dtype(dtype).unwrap();
        v.set(&(v.as_tensor() + noise).unwrap()).unwrap();
    }
    let (pos, x) = cloud(features, 5);
    let xt = Tensor::from_vec(x.clone(), (pos.len(), features.dim()), &Device::Cpu).unwrap().to_dtype(dtype).unwrap();
    let ours: Vec<Vec<f64>> = model
        .vertex_scores(&xt, &pos, &mut Mode::eval())
        .expect("a point model")
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .to_vec2()
        .unwrap();

    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("config.json"), serde_json::to_vec(&mc).unwrap()).unwrap();
    p.save(&dir.path().join("model.safetensors")).unwrap();
    let rows: Vec<&[f32]> = x.chunks(features.dim()).collect();
    std::fs::write(
        dir.path().join("input.json"),
        serde_json::json!({ "pos": pos, "x": rows, "dtype": format!("{dtype:?}").to_lowercase() }).to_string(),
    )
    .unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../benches/point_twins.py");
    let out = Command::new(py).arg(&script).arg("check").arg(dir.path()).output().unwrap();
    assert!(out.status.success(), "{kind:?}: the twin failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let twin: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("twin.json")).unwrap()).unwrap();
    let twin: Vec<Vec<f64>> = serde_json::from_value(twin["scores"].clone()).unwrap();
    assert_eq!((twin.len(), twin[0].len()), (ours.len(), ours[0].len()));
    let scale = ours.iter().flatten().fold(0f64, |m, v| m.max(v.abs()));
    assert!(scale > 0.1, "{kind:?}: scores too small to compare ({scale})");
    (ours, twin)
}

fn gap(a: &Scores, b: &Scores) -> f64 {
    a.iter().flatten().zip(b.iter().flatten()).map(|(x, y)| (x - y).abs()).fold(0f64, f64::max)
}

/// In f64 within 1e-9: the same network, variable for variable. In f32 (what trains)
/// within 1e-4, or, where f32 rounding alone moves the scores more than that (PointMLP's
/// `cpu` preset: torch's own f32 is 5e-4 from its f64 on this mesh), candle's f32 no
/// farther from exact than twice torch's.
fn check(kind: ModelKind, preset: &str, features: Features, py: &str) {
    let (c64, t64) = scores(kind, preset, features, DType::F64, py);
    let (c32, t32) = scores(kind, preset, features, DType::F32, py);
    let (g64, g32) = (gap(&c64, &t64), gap(&c32, &t32));
    let (ours, theirs) = (gap(&c32, &c64), gap(&t32, &t64));
    eprintln!(
        "{kind:?}/{preset}/{features:?}: |candle - torch| f64 {g64:.1e}, f32 {g32:.1e}; f32 against f64: candle {ours:.1e}, torch {theirs:.1e}"
    );
    assert!(g64 <= 1e-9, "{kind:?}/{preset}: candle and torch differ by {g64} in f64");
    assert!(
        g32 <= 1e-4 || ours <= 2.0 * theirs,
        "{kind:?}/{preset}: candle and torch differ by {g32} in f32 (rounding: candle {ours}, torch {theirs})"
    );
}

#[test]
fn pointnet2_equals_its_pytorch_twin() {
    let Some(py) = python() else { return };
    check(ModelKind::PointNet2, "cpu", Features::XyzNormal, &py);
    check(ModelKind::PointNet2, "small", Features::Xyz, &py);
}

#[test]
fn pointmlp_equals_its_pytorch_twin() {
    let Some(py) = python() else { return };
    check(ModelKind::PointMlp, "small", Features::XyzNormal, &py);
    check(ModelKind::PointMlp, "cpu", Features::Xyz, &py);
}
