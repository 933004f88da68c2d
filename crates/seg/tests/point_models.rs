//! The two point segmenters (PointNet++ and PointMLP): output shapes, equivariance under a
//! relabelling of the vertices, face scores as vertex sums, and a tiny training run on the
//! bundled aircraft that lowers the loss and beats the majority class. (Their gradients
//! reach every variable: training.rs; their PyTorch twins: point_twins.rs.)

use candle_core::{DType, Device};
use hangar_seg::data::{self, Graph};
use hangar_seg::layers::{node_features, FacesT, GraphT, Mode};
use hangar_seg::model::{Model, ModelConfig, ModelKind};
use hangar_seg::params::Params;
use hangar_seg::rng::Rng;
use hangar_seg::train::{train, TrainConfig};

#[path = "support/dataset.rs"]
mod dataset;
use dataset::workspace;

const POINT_KINDS: [ModelKind; 2] = [ModelKind::PointNet2, ModelKind::PointMlp];

fn graph(i: usize) -> Graph {
    let (ws, list) = workspace();
    data::load_graph(&ws.path().join(&list[i]), None).unwrap()
}

/// Vertex scores `[N, classes]` and face scores `[F, classes]` of `g` in eval mode.
fn scores(model: &Model, mc: &ModelConfig, g: &Graph) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let x = node_features(mc.features, &g.pos, &g.faces, DType::F32, &Device::Cpu).unwrap();
    let gt = GraphT::new(g, DType::F32, &Device::Cpu).unwrap();
    let ft = FacesT::new(g, None, &Device::Cpu).unwrap();
    let (faces, mats) = model.forward(&x, &g.pos, &gt, &ft, &mut Mode::eval()).unwrap();
    assert!(mats.is_empty(), "point models have no T-Nets to regularise");
    let vertices = model.vertex_scores(&x, &g.pos, &mut Mode::eval()).expect("a point model").unwrap();
    (vertices.to_vec2().unwrap(), faces.to_vec2().unwrap())
}

fn built(kind: ModelKind, preset: &str, seed: u64) -> (Model, ModelConfig, Params) {
    let mc = ModelConfig::preset(preset, kind).unwrap();
    let mut p = Params::new(seed, DType::F32, Device::Cpu);
    let m = Model::new(&mut p, &mc).unwrap();
    (m, mc, p)
}

#[test]
fn shapes_and_face_scores_are_vertex_sums() {
    let g = graph(0);
    for kind in POINT_KINDS {
        for preset in ["small", "cpu"] {
            let (model, mc, _p) = built(kind, preset, 1);
            let (v, f) = scores(&model, &mc, &g);
            assert_eq!((v.len(), v[0].len()), (g.nodes(), 4), "{kind:?}/{preset}");
            assert_eq!((f.len(), f[0].len()), (g.faces.len(), 4));
            for (face, row) in g.faces.iter().zip(&f) {
                for c in 0..4 {
                    let sum: f32 = face.iter().map(|&i| v[i as usize][c]).sum();
                    assert!((sum - row[c]).abs() < 1e-4, "{kind:?}: face score {} vs vertex sum {sum}", row[c]);
                }
            }
            assert!(v.iter().flatten().all(|s| s.is_finite()));
        }
    }
}

#[test]
fn relabelling_the_vertices_relabels_the_outputs() {
    // Jittered: an aircraft is mirror-symmetric, and exact distance ties are broken by index.
    let mut g = graph(1);
    let mut rng = Rng::new(6);
    for p in g.pos.iter_mut() {
        for c in p.iter_mut() {
            *c += rng.range(-1e-3, 1e-3) as f32;
        }
    }
    let mut perm: Vec<usize> = (0..g.nodes()).collect();
    Rng::new(5).shuffle(&mut perm);
    // Vertex i of the moved mesh is vertex perm[i] of the original.
    let mut inverse = vec![0u32; perm.len()];
    for (i, &o) in perm.iter().enumerate() {
        inverse[o] = i as u32;
    }
    let mut moved = g.clone();
    moved.pos = perm.iter().map(|&o| g.pos[o]).collect();
    moved.faces = g.faces.iter().map(|f| f.map(|v| inverse[v as usize])).collect();
    moved.src = g.src.iter().map(|&v| inverse[v as usize]).collect();
    moved.dst = g.dst.iter().map(|&v| inverse[v as usize]).collect();
    for kind in POINT_KINDS {
        let (model, mc, _p) = built(kind, "small", 2);
        let (a, fa) = scores(&model, &mc, &g);
        let (b, fb) = scores(&model, &mc, &moved);
        let worst = perm
            .iter()
            .enumerate()
            .flat_map(|(i, &o)| (0..4).map(move |c| (i, o, c)))
            .map(|(i, o, c)| (a[o][c] - b[i][c]).abs())
            .fold(0f32, f32::max);
        // f32 rounding differs with the summation order (PointMLP's `small` moves by ~1e-4);
        // a relabelling that changed what the network sees moves scores by ~1.
        assert!(worst < 1e-3, "{kind:?}: vertex scores move by {worst} when the vertices are relabelled");
        // The faces kept their order, so their scores stay put.
        let wf = fa.iter().flatten().zip(fb.iter().flatten()).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(wf < 1e-3, "{kind:?}: face scores move by {wf}");
    }
}

#[test]
fn a_short_training_lowers_the_loss_and_beats_the_majority() {
    let (ws, all) = workspace();
    let split = data::split(all, &["turboprop".into()], 0.5, 0).unwrap();
    let load = |l: &[String]| -> Vec<Graph> {
        l.iter().map(|p| data::load_graph(&ws.path().join(p), None).unwrap()).collect()
    };
    let (tr, va) = (load(&split.train), load(&split.val));
    for kind in POINT_KINDS {
        let mc = ModelConfig::preset("small", kind).unwrap();
        let tc =
            TrainConfig { epochs: 6, lr: 3e-3, lr_decays: 1, seed: 0, face_budget: 1500, ..TrainConfig::default() };
        let mut log = Vec::new();
        let m = train(&mc, &tc, &tr, &va, &Device::Cpu, &mut log).unwrap().metrics;
        eprintln!("{kind:?}:\n{}", String::from_utf8_lossy(&log));
        let (first, last) = (&m.epochs[0], &m.epochs[m.epochs.len() - 1]);
        assert!(last.train_loss < first.train_loss * 0.8, "{kind:?}: loss {} -> {}", first.train_loss, last.train_loss);
        assert!(m.best_val_acc > m.majority_val_acc, "{kind:?}: {} vs majority {}", m.best_val_acc, m.majority_val_acc);
    }
}

#[test]
fn checkpoints_round_trip_their_point_layers() {
    for kind in POINT_KINDS {
        let mc = ModelConfig::preset("cpu", kind).unwrap();
        let json = serde_json::to_string(&mc).unwrap();
        assert!(json.contains(kind.name()), "{json}");
        let back: ModelConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, mc);
        // A config that names the kind but lost its layers is refused, not guessed.
        let mut broken = mc.clone();
        broken.pointnet2 = None;
        broken.pointmlp = None;
        let mut p = Params::new(0, DType::F32, Device::Cpu);
        let e = Model::new(&mut p, &broken).err().expect("refused");
        assert!(e.to_string().contains(kind.name()), "{e}");
    }
    // The other kinds' config.json is unchanged by the new fields.
    let gat = serde_json::to_string(&ModelConfig::preset("cpu", ModelKind::Gat).unwrap()).unwrap();
    assert!(!gat.contains("pointnet2") && !gat.contains("pointmlp"), "{gat}");
}
