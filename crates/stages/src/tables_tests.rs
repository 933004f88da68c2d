//! Tests of `tables`, beside it.

use super::*;
use hangar_seg::model::ModelKind;
use serde_json::json;

/// An evaluation file as `evaluate` writes it.
fn eval(model: &str, seed: Option<u64>, acc: f64, cov: f64, top: [u32; 4], conf: [u32; 4]) -> serde_json::Value {
    // [correct, under, over, wrong at the same level]
    let counts = |c: [u32; 4]| {
        json!({"surfaces": c.iter().sum::<u32>(), "correct": c[0], "under_refined": c[1],
               "over_refined": c[2], "wrong_same_level": c[3], "unlabelled": 0})
    };
    json!({
        "model": model, "seed": seed, "test_meshes": ["fl42-v001-r1.0", "fl42-v002"],
        "faces": {"accuracy": acc, "per_mesh": [], "confusion": [], "classes": [],
                  "conformal": {"alpha": 0.05, "method": "aps", "coverage": cov, "mean_set_size": 1.2,
                                "per_mesh_coverage": {"mean": cov, "min": cov, "below_target": 0}}},
        "surfaces": {"without_conformal": counts(top), "with_conformal": counts(conf),
                     "evaluated": top.iter().sum::<u32>(), "left_out": 0},
    })
}

struct Fixture {
    dir: tempfile::TempDir,
    deps: Vec<String>,
}

impl Fixture {
    fn new() -> Fixture {
        Fixture { dir: tempfile::tempdir().unwrap(), deps: vec![] }
    }
    fn put(&mut self, rel: &str, v: &serde_json::Value) {
        self.put_text(rel, &v.to_string());
    }
    fn put_text(&mut self, rel: &str, text: &str) {
        let p = self.dir.path().join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, text).unwrap();
        self.deps.push(rel.to_string());
    }
    /// A training run's config.json and metrics.json in `dir`: `kind`, augmented or not,
    /// `seed`, its best validation accuracy and `epochs` epochs.
    fn put_training(&mut self, dir: &str, kind: ModelKind, augment: bool, seed: u64, best: f64, epochs: usize) {
        let d = hangar_seg::train::TrainConfig::default();
        let train =
            hangar_seg::train::TrainConfig { seed, augment: augment.then_some(hangar_seg::augment::Aug::PAPER), ..d };
        let config = Checkpoint {
            model: hangar_seg::model::ModelConfig::preset("small", kind).unwrap(),
            train,
            classes: vec![],
            best_epoch: epochs.saturating_sub(2),
            best_val_acc: best,
        };
        self.put(&format!("{dir}/config.json"), &serde_json::to_value(&config).unwrap());
        let epoch = |epoch| hangar_seg::train::EpochMetrics {
            epoch,
            lr: 0.1,
            train_loss: 1.0,
            train_acc: 0.5,
            val_loss: 1.0,
            val_acc: 0.5,
            seconds: 0.0,
        };
        let metrics = Metrics {
            epochs: (0..epochs).map(epoch).collect(),
            best_epoch: epochs.saturating_sub(2),
            best_val_acc: best,
            majority_val_acc: 0.4,
            parameters: 10,
        };
        self.put(&format!("{dir}/metrics.json"), &serde_json::to_value(&metrics).unwrap());
    }

    /// Runs the built-in; (tables.json, tables.md).
    fn run(&self) -> Result<(Vec<u8>, String), hangar_engine::exec::builtin::BuiltinError> {
        let out = self.dir.path().join("out");
        let mut log = Vec::new();
        let mut ctx = BuiltinCtx {
            job: "tables",
            workspace: self.dir.path(),
            with: &serde_json::Value::Null,
            deps: &self.deps,
            outs: vec![("build/tables/".into(), out.clone())],
            log: &mut log,
            env: &[],
            timeout: None,
            cancel: Default::default(),
        };
        hangar_engine::exec::builtin::Builtin::run(&hangar_engine::exec::builtin::Typed(Tables), &mut ctx)?;
        Ok((std::fs::read(out.join("tables.json")).unwrap(), std::fs::read_to_string(out.join("tables.md")).unwrap()))
    }
    fn doc(&self) -> TablesDoc {
        serde_json::from_slice(&self.run().unwrap().0).unwrap()
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

#[test]
fn mean_and_sample_std_over_three_seeds() {
    let mut f = Fixture::new();
    for (seed, acc, cov, under) in [(1, 0.90, 0.94, 2), (2, 0.92, 0.95, 0), (3, 0.97, 0.96, 1)] {
        f.put(
            &format!("build/evaluation-gat-s{seed}/evaluation.json"),
            &eval("gat", Some(seed), acc, cov, [90, under, 3, 1], [88, 0, 6, 0]),
        );
    }
    let doc = f.doc();
    let [t1] = doc.table1.as_slice() else { panic!("{doc:?}") };
    assert_eq!((t1.model.as_str(), t1.name.as_str()), ("gat", "the model"));
    assert_eq!(t1.seeds, [1, 2, 3]);
    assert!(close(t1.mean, 0.93), "{}", t1.mean);
    // (0.03² + 0.01² + 0.04²) / 2 = 0.0013
    assert!(close(t1.std, 0.0013f64.sqrt()), "{}", t1.std);
    let cov = t1.coverage.unwrap();
    assert!(close(cov.mean, 0.95) && close(cov.std, 0.01), "{cov:?}");
    assert!(close(t1.target_coverage.unwrap(), 0.95));
    assert_eq!(t1.per_seed[1].test_meshes, ["fl42-v001-r1.0", "fl42-v002"]);
    assert_eq!(t1.per_seed[2].evaluation, "build/evaluation-gat-s3/evaluation.json");

    let [top, conf] = doc.table2.as_slice() else { panic!("{doc:?}") };
    assert_eq!((top.name.as_str(), conf.name.as_str()), ("the model", "the model + conformal"));
    assert_eq!(top.per_seed.iter().map(|s| s.under_refined).collect::<Vec<_>>(), [2, 0, 1]);
    assert_eq!(top.per_seed[0].incorrect, 6, "under + over + wrong at the same level");
    assert!(close(top.under_refined.mean, 1.0) && close(top.under_refined.std, 1.0), "{:?}", top.under_refined);
    assert!(close(top.incorrect.mean, 5.0), "{:?}", top.incorrect);
    assert_eq!(top.max_under_refined, 2);
    assert_eq!(conf.max_under_refined, 0);
    assert!(close(conf.accuracy.unwrap().mean, 88.0 / 94.0) && close(conf.accuracy.unwrap().std, 0.0));
    assert_eq!(doc.summary["gat"].conformal_under_refined_max, Some(0));

    let (json, md) = f.run().unwrap();
    assert!(md.contains("| the model | 93.00 ± 3.61 |"), "{md}");
    // No training runs among the inputs: no best-trained seed, the means beside.
    assert!(md.contains("| the model | - | - | - | - | 5.0 ± 1.0, 1.0 ± 1.0, 3.0 ± 0.0, "), "{md}");
    assert!(
        md.contains("| the model + conformal | - | - | - | - | 6.0 ± 0.0, 0.0 ± 0.0, 6.0 ± 0.0, 93.62 ± 0.00 |"),
        "{md}"
    );
    assert!(
        md.contains("| the model | aps (voted with) | 0.950 | 0.950 ± 0.010 | 0.950 ± 0.010 | 1.20 ± 0.00 |"),
        "{md}"
    );
    assert!(!md.contains("misclassified aircraft parts"), "no part counts in these evaluations: {md}");
    assert!(md.contains("| the model | 2 | 2 | 92.00 | 0.950 | 0.950 |"), "{md}");
    assert_eq!(f.run().unwrap(), (json, md), "byte-identical for the same inputs");
}

#[test]
fn one_seed_has_no_spread() {
    assert_eq!(mean_std(&[0.5]), Some(MeanStd { mean: 0.5, std: 0.0 }));
    assert_eq!(mean_std(&[]), None);
    let mut f = Fixture::new();
    f.put("e/evaluation.json", &eval("gcn", Some(4), 0.8, 0.9, [10, 1, 1, 0], [8, 0, 4, 0]));
    let doc = f.doc();
    assert_eq!(doc.table1[0].std, 0.0);
    assert_eq!(doc.table2[0].incorrect, MeanStd { mean: 2.0, std: 0.0 });
    assert_eq!(doc.table1[0].name, "naive GCN");
    assert_eq!(doc.table2[1].name, "naive GCN + conformal");
}

#[test]
fn evaluations_are_grouped_by_model_in_the_papers_order() {
    let mut f = Fixture::new();
    for (model, seed) in [
        ("zeta", 1),
        ("gcn", 2),
        ("alpha", 1),
        ("gcn", 1),
        ("gat-noaug", 1),
        ("gat", 2),
        ("pointmlp", 1),
        ("gat", 1),
        ("pointnet2", 1),
    ] {
        f.put(
            &format!("ev/{model}-{seed}/evaluation.json"),
            &eval(model, Some(seed), 0.5 + seed as f64 / 10.0, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]),
        );
    }
    f.put_text("ev/gat-1/evaluation.md", "not read");
    let doc = f.doc();
    let models: Vec<&str> = doc.table1.iter().map(|r| r.model.as_str()).collect();
    assert_eq!(models, ["pointnet2", "pointmlp", "gcn", "gat", "gat-noaug", "alpha", "zeta"]);
    let names: Vec<&str> = doc.table1.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(
        names,
        ["PointNet++", "PointMLP", "naive GCN", "the model", "the model without augmentation", "alpha", "zeta"]
    );
    assert_eq!(doc.table1[3].seeds, [1, 2]);
    assert_eq!(doc.table1[2].seeds, [1, 2]);
    assert!(close(doc.table1[2].mean, 0.65));
    let rows: Vec<(&str, &str)> = doc.table2.iter().map(|r| (r.model.as_str(), r.voting.as_str())).collect();
    assert_eq!(
        rows[..4],
        [("pointnet2", "top1"), ("pointnet2", "conformal"), ("pointmlp", "top1"), ("pointmlp", "conformal")]
    );
    assert_eq!(
        doc.summary.keys().collect::<Vec<_>>(),
        ["alpha", "gat", "gat-noaug", "gcn", "pointmlp", "pointnet2", "zeta"]
    );
}

#[test]
fn training_runs_join_their_model_and_seed() {
    let mut f = Fixture::new();
    for (dir, augment, seed, best) in
        [("m-gat-s1", true, 1, 0.8), ("m-gat-s2", true, 2, 0.9), ("m-noaug-s1", false, 1, 0.7)]
    {
        f.put_training(dir, ModelKind::Gat, augment, seed, best, 3);
    }
    f.put_training("m-pn2-s1", ModelKind::PointNet2, true, 1, 0.6, 3);
    // A metrics.json without a config.json beside it is not a training run.
    f.put_text("other/metrics.json", "{ not read");
    for (model, seed) in [("gat", 1), ("gat", 2), ("gat-noaug", 1), ("gat-noaug", 2), ("pointnet2", 1)] {
        f.put(
            &format!("e-{model}-{seed}/evaluation.json"),
            &eval(model, Some(seed), 0.9, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]),
        );
    }
    let doc = f.doc();
    let row = |m: &str| doc.table1.iter().find(|r| r.model == m).unwrap();
    let v = row("gat").validation.unwrap();
    assert!(close(v.mean, 0.85), "{v:?}");
    let t = row("gat").per_seed[1].training.as_ref().unwrap();
    assert_eq!((t.metrics.as_str(), t.epochs, t.best_epoch), ("m-gat-s2/metrics.json", 3, 1));
    assert!(row("gat-noaug").per_seed[0].training.is_some(), "gat without augmentation, seed 1");
    assert_eq!(row("gat-noaug").validation, None, "seed 2 of gat-noaug has no training run among the inputs");
    // A point model's run joins its row by its kind's name, first in the paper's order.
    assert_eq!(doc.table1[0].model, "pointnet2");
    assert!(close(row("pointnet2").validation.unwrap().mean, 0.6));
    assert!(f.run().unwrap().1.contains("| the model | 2 | 2 | 90.00 | 0.900 | 0.900 | 90.00 (2 of 3) |"));
}

#[test]
fn errors_name_the_file() {
    let mut f = Fixture::new();
    f.put_text("a/metrics.json", "{}");
    let e = f.run().unwrap_err().to_string();
    assert!(e.contains("no `evaluation.json`"), "{e}");

    let mut f = Fixture::new();
    f.put_text("b/evaluation.json", "{ broken");
    let e = f.run().unwrap_err().to_string();
    assert!(e.starts_with("b/evaluation.json: "), "{e}");

    let mut f = Fixture::new();
    f.put("c/evaluation.json", &eval("gat", None, 0.9, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]));
    let e = f.run().unwrap_err().to_string();
    assert!(e.starts_with("c/evaluation.json: no `seed`"), "{e}");

    let mut f = Fixture::new();
    f.put("d1/evaluation.json", &eval("gat", Some(1), 0.9, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]));
    f.put("d2/evaluation.json", &eval("gat", Some(1), 0.8, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]));
    let e = f.run().unwrap_err().to_string();
    assert!(e.contains("d1/evaluation.json and d2/evaluation.json") && e.contains("seed 1"), "{e}");

    let mut f = Fixture::new();
    f.put("e1/evaluation.json", &eval("gat", Some(1), 0.9, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]));
    let mut bare = eval("gat", Some(2), 0.9, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]);
    bare["faces"]["conformal"] = json!(null);
    f.put("e2/evaluation.json", &bare);
    let e = f.run().unwrap_err().to_string();
    assert!(e.starts_with("e2/evaluation.json: no conformal results"), "{e}");
}

#[test]
fn without_calibration_there_is_no_conformal_row() {
    let mut f = Fixture::new();
    let mut v = eval("gat", Some(1), 0.9, 0.9, [5, 1, 0, 0], [5, 0, 0, 0]);
    v["faces"]["conformal"] = json!(null);
    v["surfaces"]["with_conformal"] = json!(null);
    f.put("e/evaluation.json", &v);
    let (json, md) = f.run().unwrap();
    let doc: TablesDoc = serde_json::from_slice(&json).unwrap();
    assert_eq!(doc.table2.len(), 1);
    assert_eq!((doc.table1[0].coverage, doc.table1[0].target_coverage), (None, None));
    assert!(md.contains("| the model | not calibrated |"), "{md}");
    assert_eq!(doc.table1[0].sets, None);
}

#[test]
fn the_best_trained_seed_the_strict_vote_and_the_parts_have_rows_of_their_own() {
    let mut f = Fixture::new();
    for (seed, best) in [(1, 0.8), (2, 0.9), (3, 0.85)] {
        f.put_training(&format!("m{seed}"), ModelKind::Gat, true, seed, best, 0);
        let mut v = eval("gat", Some(seed), 0.9, 0.96, [90, seed as u32, 3, 1], [88, 0, 6, 0]);
        let counts = |c: [u32; 4]| {
            json!({"surfaces": c.iter().sum::<u32>(), "correct": c[0], "under_refined": c[1],
                   "over_refined": c[2], "wrong_same_level": c[3], "unlabelled": 0})
        };
        v["surfaces"]["with_conformal_strict"] = counts([80, 0, 14, 0]);
        v["surfaces"]["parts"] = json!({"without_conformal": counts([20, seed as u32, 0, 0]),
            "with_conformal": counts([19, 0, 2, 0]), "with_conformal_strict": counts([15, 0, 6, 0]),
            "evaluated": 21, "left_out": 0});
        v["faces"]["conformal"]["singleton_share"] = json!(0.5 + 0.1 * seed as f64);
        f.put(&format!("e{seed}/evaluation.json"), &v);
    }
    let doc = f.doc();
    let votings = |rows: &[Table2Row]| rows.iter().map(|r| r.voting.clone()).collect::<Vec<_>>();
    assert_eq!(votings(&doc.table2), ["top1", "conformal", "conformal_strict"]);
    assert_eq!(votings(&doc.table2_parts), ["top1", "conformal", "conformal_strict"]);
    // Seed 2 trained best (validation 0.9): its counts stand for the model.
    for r in doc.table2.iter().chain(&doc.table2_parts) {
        assert_eq!(r.best.as_ref().map(|b| b.seed), Some(2), "{}", r.name);
    }
    assert_eq!(doc.table2_parts[0].best.as_ref().unwrap().under_refined, 2);
    assert_eq!(doc.table2[2].name, "the model + conformal (strict vote)");
    assert_eq!(doc.table2[2].over_refined.mean, 14.0);
    let sets = doc.table1[0].sets.as_ref().unwrap();
    assert!(close(sets.singleton_share.mean, 0.7) && close(sets.singleton_share.std, 0.1), "{sets:?}");
    let s = &doc.summary["gat"];
    assert_eq!((s.conformal_strict_under_refined_max, s.conformal_part_under_refined_max), (Some(0), Some(0)));
    let md = f.run().unwrap().1;
    assert!(md.contains("## Table 2: misclassified aircraft parts on the held-out data"), "{md}");
    assert!(md.contains("| the model | 2 | 2 | 0 | 90.91 | 2.0 ± 1.0, 2.0 ± 1.0, 0.0 ± 0.0, "), "{md}");
    assert!(md.contains("| the model + conformal (strict vote) | 14 | 0 | 14 | 85.11 |"), "{md}");
}
