//! The face segmenter on a small labelled data set made from the bundled aircraft: every
//! variable trains, a few epochs of the `small` preset beat the majority class on a held-out
//! base aircraft, runs are reproducible, and the `train` / `predict` kinds write their files.

use candle_core::{DType, Device};
use hangar::exec::builtin::{Builtin, BuiltinCtx};
use hangar::geom::build::Tess;
use hangar::seg::data::{self, Graph};
use hangar::seg::features::Features;
use hangar::seg::layers::{positions, FacesT, GraphT, Mode};
use hangar::seg::model::{Model, ModelConfig, ModelKind};
use hangar::seg::params::Params;
use hangar::seg::rng::Rng;
use hangar::seg::train::{step_loss, train, train_with, LossSpec, Prepared, TrainConfig, TrainEvent};
use hangar::variants::{self, spec};
use std::path::Path;
use std::sync::OnceLock;

const AIRCRAFT: [&str; 4] = ["airliner", "fighter", "turboprop", "canard"];

/// `count + 1` low-density variants of every bundled aircraft, written once per test run
/// into a temporary workspace: `build/variants/<a>/<a>-vNNN.obj`.
fn workspace() -> &'static (tempfile::TempDir, Vec<String>) {
    static WS: OnceLock<(tempfile::TempDir, Vec<String>)> = OnceLock::new();
    WS.get_or_init(|| {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let ws = tempfile::tempdir().unwrap();
        let entries = spec::read(&root.join("examples/specs/aircraft.yaml")).unwrap();
        let mut rel = Vec::new();
        for a in AIRCRAFT {
            let path = root.join(format!("examples/aircraft/{a}.yaml"));
            let entry = spec::for_aircraft(&entries, &path).unwrap();
            let dir = ws.path().join(format!("build/variants/{a}"));
            let written = variants::run(&path, entry, 2, 3, &Tess::density(0.25), &dir).unwrap();
            rel.extend(written.iter().map(|w| format!("build/variants/{a}/{}", w.mesh)));
        }
        (ws, rel)
    })
}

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
    for kind in [ModelKind::Gat, ModelKind::Gcn] {
        let mc = ModelConfig::preset("small", kind).unwrap();
        let mut p = Params::new(1, DType::F32, Device::Cpu);
        let model = Model::new(&mut p, &mc).unwrap();
        let gt = GraphT::new(g, DType::F32, &Device::Cpu).unwrap();
        let faces: Vec<usize> = (0..g.faces.len()).step_by(3).collect();
        let ft = FacesT::new(g, Some(&faces), &Device::Cpu).unwrap();
        let x = positions(&g.pos, DType::F32, &Device::Cpu).unwrap();
        let mut mode = Mode { train: true, rng: Rng::new(2) };
        let (logits, mats) = model.forward(&x, &gt, &ft, &mut mode).unwrap();
        let targets: Vec<u32> = faces.iter().map(|&f| g.labels[f] as u32).collect();
        let targets = candle_core::Tensor::new(targets, &Device::Cpu).unwrap();
        let mut loss = candle_nn::loss::cross_entropy(&logits, &targets).unwrap();
        for a in &mats {
            loss = (loss + hangar::seg::layers::tnet_regulariser(a).unwrap()).unwrap();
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

fn small_run(epochs: usize, seed: u64) -> hangar::seg::train::Metrics {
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
    let strip = |m: &hangar::seg::train::Metrics| {
        m.epochs.iter().map(|e| (e.train_loss, e.train_acc, e.val_loss, e.val_acc)).collect::<Vec<_>>()
    };
    let a = strip(&small_run(2, 0));
    assert_eq!(a, strip(&small_run(2, 0)));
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

fn run_kind(kind: &dyn Builtin, with: serde_json::Value, deps: &[String], out: &str) -> String {
    let ws = workspace().0.path();
    let mut log = Vec::new();
    let mut ctx = BuiltinCtx {
        job: kind.name(),
        workspace: ws,
        with: &with,
        deps,
        outs: vec![(out.to_string(), ws.join(out))],
        log: &mut log,
        env: &[],
        timeout: None,
        cancel: Default::default(),
    };
    kind.run(&mut ctx).unwrap_or_else(|e| panic!("{}: {e}", kind.name()));
    String::from_utf8_lossy(&log).into_owned()
}

#[test]
fn train_and_predict_kinds_write_their_files() {
    let reg = hangar::stages::registry();
    let (ws, all) = workspace();
    let ws = ws.path();
    let log = run_kind(
        reg.get("train").unwrap().as_ref(),
        serde_json::json!({"holdout": ["canard"], "preset": "small", "epochs": 2, "lr": 3e-3, "seed": 4,
                           "model": "gcn", "calibration_fraction": 0.34, "cache": "build/cache"}),
        all,
        "build/model/",
    );
    assert!(log.contains("best validation accuracy"), "{log}");
    let dir = ws.join("build/model");
    for f in ["model.safetensors", "config.json", "metrics.json", "split.json"] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let split: data::Split = serde_json::from_slice(&std::fs::read(dir.join("split.json")).unwrap()).unwrap();
    assert_eq!((split.train.len(), split.val.len(), split.test.len()), (9, 1, 2));
    assert!(split.val.iter().chain(&split.test).all(|p| p.contains("canard-v")));
    let metrics: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(metrics["epochs"].as_array().unwrap().len(), 2);
    assert_eq!(std::fs::read_dir(ws.join("build/cache")).unwrap().count(), 10);

    run_kind(
        reg.get("predict").unwrap().as_ref(),
        serde_json::json!({"checkpoint": "build/model", "split": "test"}),
        &[],
        "build/predict/",
    );
    let out = ws.join("build/predict");
    for mesh in &split.test {
        let stem = Path::new(mesh).file_stem().unwrap().to_string_lossy().into_owned();
        let g = data::load_graph(&ws.join(mesh), None).unwrap();
        let probs = std::fs::read_to_string(out.join(format!("{stem}.probs.csv"))).unwrap();
        let rows: Vec<Vec<f64>> =
            probs.lines().map(|l| l.split(',').map(|c| c.parse::<f64>().unwrap()).collect()).collect();
        assert_eq!(rows.len(), g.faces.len());
        for r in &rows {
            assert_eq!(r.len(), 4);
            assert!((r.iter().sum::<f64>() - 1.0).abs() < 1e-4 && r.iter().all(|p| *p >= 0.0));
        }
        let labels = std::fs::read_to_string(out.join(format!("{stem}.labels.csv"))).unwrap();
        let labels: Vec<i64> = labels.lines().map(|l| l.parse().unwrap()).collect();
        assert_eq!(labels, g.labels);
        let pred = hangar::mesh::read_obj(&out.join(format!("{stem}.pred.obj"))).unwrap();
        assert_eq!(pred.triangles.len(), g.faces.len());
        assert!(pred.groups.iter().all(|n| hangar::seg::class_of_group(n) >= 0));
    }
    let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["meshes"].as_array().unwrap().len(), 2);

    // The loaded checkpoint predicts what the trained model did: the same probabilities.
    let p = hangar::seg::predict::Predictor::load(&dir, &Device::Cpu).unwrap();
    let g = data::load_graph(&ws.join(&split.test[0]), None).unwrap();
    let again = p.probs(&g).unwrap();
    let stem = g.stem();
    let first = std::fs::read_to_string(out.join(format!("{stem}.probs.csv"))).unwrap();
    let a: f64 = first.lines().next().unwrap().split(',').next().unwrap().parse().unwrap();
    assert!((a - again[0][0] as f64).abs() < 1e-5);
}

/// Rough timing of `bench_train` (debug build): `cargo test --test seg bench -- --ignored --nocapture`.
#[test]
#[ignore]
fn bench_small_preset() {
    let r = hangar::seg::bench::bench_train(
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

/// `device: cuda` in a CPU build stops the job before any work, saying how to get a cuda build.
#[cfg(not(feature = "cuda"))]
#[test]
fn cuda_device_in_a_cpu_build_is_a_clear_error() {
    let ws = tempfile::tempdir().unwrap();
    let with = serde_json::json!({"holdout": ["canard"], "device": "cuda"});
    let mut log = Vec::new();
    let mut ctx = BuiltinCtx {
        job: "train",
        workspace: ws.path(),
        with: &with,
        deps: &[],
        outs: vec![("build/model/".into(), ws.path().join("build/model"))],
        log: &mut log,
        env: &[],
        timeout: None,
        cancel: Default::default(),
    };
    let e = hangar::stages::registry().get("train").unwrap().run(&mut ctx).unwrap_err().to_string();
    assert!(e.contains("`with.device`") && e.contains("scripts/cuda.sh build"), "{e}");
    assert!(!ws.path().join("build").exists());
}
