//! The `train` and `predict` kinds on a small labelled data set made from the bundled
//! aircraft (the one crates/seg/tests/training.rs trains on): they write their files, the
//! loaded checkpoint predicts what was written, and `device: cuda` in a CPU build is a
//! clear error.

use candle_core::Device;
use hangar_engine::exec::builtin::{Builtin, BuiltinCtx};
use hangar_seg::data;
use std::path::Path;

#[path = "../../seg/tests/support/dataset.rs"]
mod dataset;
use dataset::workspace;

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

/// Every model kind's checkpoint goes through `predict` the same way (the point models
/// score vertices; what `predict` writes per face does not show it).
#[test]
fn train_and_predict_kinds_write_their_files() {
    for model in ["gcn", "pointnet2", "pointmlp"] {
        train_then_predict(model);
    }
}

fn train_then_predict(model: &str) {
    let reg = hangar_stages::registry();
    let (ws, all) = workspace();
    let ws = ws.path();
    let log = run_kind(
        reg.get("train").unwrap().as_ref(),
        serde_json::json!({"holdout": ["canard"], "preset": "small", "epochs": 2, "lr": 3e-3, "seed": 4,
                           "model": model, "calibration_fraction": 0.34, "cache": "build/cache"}),
        all,
        &format!("build/model-{model}/"),
    );
    assert!(log.contains("best validation accuracy"), "{log}");
    let dir = ws.join(format!("build/model-{model}"));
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
        serde_json::json!({"checkpoint": format!("build/model-{model}"), "split": "test"}),
        &[],
        &format!("build/predict-{model}/"),
    );
    let out = ws.join(format!("build/predict-{model}"));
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
        let pred = hangar_geometry::mesh::read_obj(&out.join(format!("{stem}.pred.obj"))).unwrap();
        assert_eq!(pred.triangles.len(), g.faces.len());
        assert!(pred.groups.iter().all(|n| hangar_seg::class_of_group(n) >= 0));
    }
    let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["meshes"].as_array().unwrap().len(), 2);

    // The loaded checkpoint predicts what the trained model did: the same probabilities.
    let p = hangar_seg::predict::Predictor::load(&dir, &Device::Cpu).unwrap();
    let g = data::load_graph(&ws.join(&split.test[0]), None).unwrap();
    let again = p.probs(&g).unwrap();
    let stem = g.stem();
    let first = std::fs::read_to_string(out.join(format!("{stem}.probs.csv"))).unwrap();
    let a: f64 = first.lines().next().unwrap().split(',').next().unwrap().parse().unwrap();
    assert!((a - again[0][0] as f64).abs() < 1e-5, "{model}");
    let config: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["model"]["kind"], model);
}

/// `device: cuda` in a CPU build stops the job before any work, saying how to get a cuda build.
/// (This crate has no `cuda` feature of its own: a build whose hangar-seg has it, as
/// `scripts/cuda.sh` makes, accepts the device, and there is nothing to check.)
#[test]
fn cuda_device_in_a_cpu_build_is_a_clear_error() {
    if hangar_seg::device::NAMES.contains(&"cuda") {
        eprintln!("hangar-seg is built with `cuda`: skipped");
        return;
    }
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
    let e = hangar_stages::registry().get("train").unwrap().run(&mut ctx).unwrap_err().to_string();
    assert!(e.contains("`with.device`") && e.contains("scripts/cuda.sh build"), "{e}");
    assert!(!ws.path().join("build").exists());
}
