//! The face segmenter on a small labelled data set made from the bundled aircraft: every
//! variable trains, a few epochs of the `small` preset beat the majority class on a held-out
//! base aircraft, runs are reproducible, and training reports its steps. (The `train` and
//! `predict` kinds over the same data set: crates/stages/tests/seg_kinds.rs.)

use candle_core::{DType, Device};
use hangar_seg::data::{self, Graph};
use hangar_seg::features::Features;
use hangar_seg::layers::{positions, FacesT, GraphT, Mode};
use hangar_seg::model::{Model, ModelConfig, ModelKind};
use hangar_seg::params::Params;
use hangar_seg::rng::Rng;
use hangar_seg::train::{step_loss, train, train_with, LossSpec, Prepared, TrainConfig, TrainEvent};

#[path = "support/dataset.rs"]
mod dataset;
use dataset::workspace;

fn graphs(list: &[String]) -> Vec<Graph> {
    let ws = workspace().0.path();
    list.iter().map(|p| data::load_graph(&ws.join(p), None).unwrap()).collect()
}

#[test]
fn data_set_is_small_and_labelled() {
    let all = graphs(&workspace().1);
    assert_eq!(all.len(), 12);
    for g in &all {
        assert!(g.faces.len() < 4000, "{}: {} faces", g.path, g.faces.len());
        assert_eq!(g.labelled_faces(), g.faces.len());
        eprintln!("{}: {} nodes, {} faces", g.stem(), g.nodes(), g.faces.len());
    }
}

#[test]
fn every_trainable_variable_receives_a_gradient() {
    let g = &graphs(&workspace().1[..1])[0];
    for kind in [ModelKind::Gat, ModelKind::Gcn, ModelKind::PointNet2, ModelKind::PointMlp] {
        let mc = ModelConfig::preset("small", kind).unwrap();
        let mut p = Params::new(1, DType::F32, Device::Cpu);
        let model = Model::new(&mut p, &mc).unwrap();
        let gt = GraphT::new(g, DType::F32, &Device::Cpu).unwrap();
        let faces: Vec<usize> = (0..g.faces.len()).step_by(3).collect();
        let ft = FacesT::new(g, Some(&faces), &Device::Cpu).unwrap();
        let x = positions(&g.pos, DType::F32, &Device::Cpu).unwrap();
        let mut mode = Mode { train: true, rng: Rng::new(2) };
        let (logits, mats) = model.forward(&x, &g.pos, &gt, &ft, &mut mode).unwrap();
        let targets: Vec<u32> = faces.iter().map(|&f| g.labels[f] as u32).collect();
        let targets = candle_core::Tensor::new(targets, &Device::Cpu).unwrap();
        let mut loss = candle_nn::loss::cross_entropy(&logits, &targets).unwrap();
        for a in &mats {
            loss = (loss + hangar_seg::layers::tnet_regulariser(a).unwrap()).unwrap();
        }
        let grads = loss.backward().unwrap();
        assert!(p.vars.len() > 10);
        for (name, v) in &p.vars {
            let gr = grads.get(v).unwrap_or_else(|| panic!("{kind:?}: `{name}` has no gradient"));
            let m = gr.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(m > 0.0 && m.is_finite(), "{kind:?}: `{name}` gradient max |g| = {m}");
        }
    }
}

fn small_run(epochs: usize, seed: u64) -> hangar_seg::train::Metrics {
    let (_, all) = workspace();
    let split = data::split(all, &["turboprop".into()], 0.5, seed).unwrap();
    let (tr, va) = (graphs(&split.train), graphs(&split.val));
    let mc = ModelConfig::preset("small", ModelKind::Gat).unwrap();
    let tc = TrainConfig { epochs, lr: 3e-3, lr_decays: 2, seed, face_budget: 1500, ..TrainConfig::default() };
    let mut log = Vec::new();
    let t = train(&mc, &tc, &tr, &va, &Device::Cpu, &mut log).unwrap();
    eprintln!("{}", String::from_utf8_lossy(&log));
    t.metrics
}

#[test]
fn small_preset_learns_beyond_the_majority_class_and_reproducibly() {
    // Trained on airliner, fighter and canard variants; validated on held-out turboprops.
    let m = small_run(8, 0);
    eprintln!("best {:.4} at epoch {}, majority {:.4}", m.best_val_acc, m.best_epoch, m.majority_val_acc);
    assert!(m.best_val_acc > m.majority_val_acc + 0.2, "{m:?}");
    // Same seed, same metrics (timings aside); another seed, other metrics.
    let strip = |m: &hangar_seg::train::Metrics| {
        m.epochs.iter().map(|e| (e.train_loss, e.train_acc, e.val_loss, e.val_acc)).collect::<Vec<_>>()
    };
    let a = strip(&small_run(2, 0));
    assert_eq!(a, strip(&small_run(2, 0)));
    // Training runs on a worker of rayon's pool: the same on a pool of one thread, called
    // from inside it.
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    assert_eq!(a, strip(&one.install(|| small_run(2, 0))));
    assert_ne!(a, strip(&small_run(2, 1)));
}

#[test]
fn class_weights_of_one_are_plain_cross_entropy_and_other_weights_change_the_loss() {
    let all = graphs(&workspace().1[..1]);
    let mut mc = ModelConfig::preset("small", ModelKind::Gat).unwrap();
    mc.features = Features::XyzNormal;
    let mut params = Params::new(3, DType::F32, Device::Cpu);
    let model = Model::new(&mut params, &mc).unwrap();
    let p = Prepared::new(&all[0], DType::F32, &Device::Cpu).unwrap();
    let faces = &p.labelled[..p.labelled.len().min(2000)];
    let classes: std::collections::BTreeSet<i64> = faces.iter().map(|&f| all[0].labels[f]).collect();
    assert!(classes.len() >= 2, "the faces hold several classes: {classes:?}");
    let loss = |w: Option<&candle_core::Tensor>| {
        let spec = LossSpec { features: mc.features, gamma: 0.1, class_weights: w };
        let (l, _) =
            step_loss(&model, &p, &all[0].pos, faces, &spec, &mut Mode::eval(), DType::F32, &Device::Cpu).unwrap();
        l.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
    };
    let plain = loss(None);
    let ones = candle_core::Tensor::new(&[1f32; 4], &Device::Cpu).unwrap();
    assert!((loss(Some(&ones)) - plain).abs() <= 1e-5 * plain.abs().max(1.0), "weights of 1: {plain}");
    let skewed = candle_core::Tensor::new(&[1f32, 20.0, 20.0, 0.05], &Device::Cpu).unwrap();
    assert!((loss(Some(&skewed)) - plain).abs() > 1e-4, "other weights, other loss");
}

#[test]
fn training_reports_each_step_and_epoch() {
    let all = graphs(&workspace().1[..3]);
    let mc = ModelConfig::preset("small", ModelKind::Gat).unwrap();
    let tc = TrainConfig { epochs: 2, lr: 3e-3, face_budget: 300, augment: None, ..TrainConfig::default() };
    let mut events = Vec::new();
    let t = train_with(&mc, &tc, &all[..2], &all[2..], &Device::Cpu, &mut std::io::sink(), &mut |e| {
        events.push(match e {
            TrainEvent::Step { epoch, epochs, step, steps, loss, acc } => {
                assert!(loss.is_finite() && (0.0..=1.0).contains(&acc));
                format!("{epoch}/{epochs} {step}/{steps}")
            }
            TrainEvent::Epoch(m) => format!("epoch {} {}", m.epoch, m.val_acc),
        })
    })
    .unwrap();
    let m = &t.metrics.epochs;
    let want = vec![
        "0/2 1/2".to_string(),
        "0/2 2/2".into(),
        format!("epoch 0 {}", m[0].val_acc),
        "1/2 1/2".into(),
        "1/2 2/2".into(),
        format!("epoch 1 {}", m[1].val_acc),
    ];
    assert_eq!(events, want);
}

/// Rough timing of `bench_train` (debug build): `cargo test -p hangar-seg --test training bench -- --ignored --nocapture`.
#[test]
#[ignore]
fn bench_small_preset() {
    let r = hangar_seg::bench::bench_train(
        "small",
        ModelKind::Gat,
        2,
        20_000,
        2,
        20_000,
        &candle_core::Device::Cpu,
        &mut std::io::sink(),
        &mut |_| {},
    )
    .unwrap();
    eprintln!("{}", serde_json::to_string(&r).unwrap());
}
