//! `uses: tables`: the paper's Table 1 (held-out face accuracy) and Table 2 (CAD surface
//! classification) over every evaluated (model, seed), as mean ± standard deviation over
//! the seeds.
//!
//! ```yaml
//! tables:
//!   uses: tables
//!   deps: [evaluate, train]
//!   outs: [build/tables/]
//! ```
//!
//! No arguments. Among its input files it reads every `evaluation.json`
//! ([`crate::artefacts::Evaluation`], an `evaluate` job's, which must carry a `seed`: give
//! the evaluate stage `seed: "${matrix.seed}"`) and every training `metrics.json`
//! ([`hangar_seg::train::Metrics`]) that has a sibling `config.json`
//! ([`hangar_seg::train::Checkpoint`]) among the inputs (a `train` job's); a file missing a
//! field is an error naming it. Evaluations are grouped by their `model` label; a training run joins the
//! group whose label is its config's model kind (`gat`, `gcn`), with `-noaug` appended when
//! it trained without augmentation, and whose seed is its training seed.
//!
//! Writes into its single directory out:
//! - `tables.json` ([`TablesDoc`]): `table1` one row per model, `table2` two rows per model
//!   (top-1 voting, then conformal voting when the evaluations have it), `summary` the
//!   headline numbers per model label (what a pipeline's `metrics:` records). Accuracies
//!   and coverages are fractions in [0, 1]; counts are those of the evaluation files
//!   (already summed over each seed's held-out CAD models).
//! - `tables.md`: both tables laid out as in the paper (percentages), the APS coverage per
//!   model, and every per-seed number.
//!
//! Models are ordered `gat`, `gat-noaug`, `gcn`, then any other label alphabetically; seeds
//! ascending. A spread is the sample standard deviation (n - 1 in the denominator), 0 for a
//! single seed. Output bytes depend only on the input files' contents.

use crate::err;
use crate::evaluate::{Counts, Evaluation};
use hangar_engine::exec::builtin::{BuiltinCtx, BuiltinError, TypedBuiltin};
use hangar_seg::model::ModelKind;
use hangar_seg::train::{Checkpoint, Metrics};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;

pub struct Tables;

/// `tables` takes no arguments.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TablesArgs {}

/// Labels with a place of their own in the tables, in this order.
const KNOWN: [&str; 3] = ["gat", "gat-noaug", "gcn"];

/// The name a model label has in the paper's tables.
pub fn display_name(label: &str) -> String {
    match label {
        "gat" => "the model".into(),
        "gat-noaug" => "the model without augmentation".into(),
        "gcn" => "naive GCN".into(),
        other => other.into(),
    }
}

/// Table order: the known labels first, then the others alphabetically.
fn order_key(label: &str) -> (usize, &str) {
    (KNOWN.iter().position(|k| *k == label).unwrap_or(KNOWN.len()), label)
}

/// A mean and the sample standard deviation over seeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    pub mean: f64,
    /// Sample standard deviation (n - 1); 0 for one value.
    pub std: f64,
}

/// Mean and sample standard deviation, summed in the given order; `None` for no values.
pub fn mean_std(values: &[f64]) -> Option<MeanStd> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let std = if values.len() < 2 {
        0.0
    } else {
        (values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0)).sqrt()
    };
    Some(MeanStd { mean, std })
}

/// `tables.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TablesDoc {
    pub table1: Vec<Table1Row>,
    pub table2: Vec<Table2Row>,
    /// Per model label: the headline numbers, flat (for a pipeline's `metrics:`).
    pub summary: BTreeMap<String, Summary>,
}

/// Table 1: one model's held-out face accuracy over its seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table1Row {
    /// The evaluations' `model` label.
    pub model: String,
    /// Its name in the paper (`the model`, `naive GCN`, ...).
    pub name: String,
    pub seeds: Vec<u64>,
    pub per_seed: Vec<SeedFaces>,
    /// Top-1 face accuracy on the test meshes, mean over seeds.
    pub mean: f64,
    /// Its sample standard deviation (n - 1; 0 for one seed).
    pub std: f64,
    /// APS empirical coverage on the test faces over seeds; `None` without calibration.
    pub coverage: Option<MeanStd>,
    /// 1 - alpha of the calibration; `None` without calibration.
    pub target_coverage: Option<f64>,
    /// Best validation (calibration-set) face accuracy of the training runs; `None` unless
    /// every seed's training run is among the inputs.
    pub validation: Option<MeanStd>,
}

/// One seed of a Table 1 row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedFaces {
    pub seed: u64,
    pub face_accuracy: f64,
    pub coverage: Option<f64>,
    /// The lowest coverage of one test mesh (evaluations that record it).
    #[serde(default)]
    pub min_mesh_coverage: Option<f64>,
    /// The evaluated test mesh stems.
    pub test_meshes: Vec<String>,
    /// The evaluation file (workspace-relative).
    pub evaluation: String,
    pub training: Option<SeedTraining>,
}

/// The training run of one (model, seed), from its `metrics.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedTraining {
    /// The metrics file (workspace-relative).
    pub metrics: String,
    pub epochs: usize,
    /// 0-based, as in `metrics.json`.
    pub best_epoch: usize,
    pub best_val_acc: f64,
}

/// Table 2: one model's CAD surface classification with one kind of voting, over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table2Row {
    pub model: String,
    /// `the model` or `the model + conformal`.
    pub name: String,
    /// `top1` or `conformal`.
    pub voting: String,
    pub per_seed: Vec<SeedCounts>,
    pub incorrect: MeanStd,
    pub under_refined: MeanStd,
    pub over_refined: MeanStd,
    /// `None` when no seed has a labelled surface.
    pub accuracy: Option<MeanStd>,
    /// The most under-refined surfaces of any seed (the conformal claim: 0).
    pub max_under_refined: u32,
}

/// One seed's counts, as its evaluation file holds them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedCounts {
    pub seed: u64,
    pub surfaces: u32,
    /// Under-refined + over-refined + wrong at the same level.
    pub incorrect: u32,
    pub under_refined: u32,
    pub over_refined: u32,
    /// Correct / labelled surfaces; `None` when none is labelled.
    pub accuracy: Option<f64>,
}

/// Headline numbers of one model label.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub seeds: usize,
    pub face_accuracy_mean: f64,
    pub face_accuracy_std: f64,
    pub coverage_mean: Option<f64>,
    pub surface_accuracy_mean: Option<f64>,
    pub under_refined_max: u32,
    pub conformal_surface_accuracy_mean: Option<f64>,
    pub conformal_under_refined_max: Option<u32>,
}

/// One seed's row of Table 2 from its evaluation's counts.
fn seed_counts(c: &Counts, seed: u64) -> SeedCounts {
    SeedCounts {
        seed,
        surfaces: c.surfaces,
        incorrect: c.incorrect(),
        under_refined: c.under_refined,
        over_refined: c.over_refined,
        accuracy: c.accuracy(),
    }
}

/// One evaluation file, read.
struct Eval {
    path: String,
    seed: u64,
    file: Evaluation,
}

/// The file `rel` of the workspace, as the type its writer owns; errors name it as the
/// pipeline does (workspace-relative).
fn read<T: serde::de::DeserializeOwned>(workspace: &Path, rel: &str) -> Result<T, BuiltinError> {
    let bytes = std::fs::read(workspace.join(rel)).map_err(|e| err(format!("{rel}: {e}")))?;
    serde_json::from_slice(&bytes).map_err(|e| err(format!("{rel}: {e}")))
}

fn file_name_is(rel: &str, name: &str) -> bool {
    Path::new(rel).file_name().is_some_and(|n| n == name)
}

/// Every training run among `deps`, by (label, seed).
fn trainings(workspace: &Path, deps: &[&str]) -> Result<BTreeMap<(String, u64), SeedTraining>, BuiltinError> {
    let all: BTreeSet<&str> = deps.iter().copied().collect();
    let mut out: BTreeMap<(String, u64), SeedTraining> = BTreeMap::new();
    for rel in deps.iter().copied().filter(|d| file_name_is(d, "metrics.json")) {
        let config = Path::new(rel).with_file_name("config.json").to_string_lossy().into_owned();
        if !all.contains(config.as_str()) {
            continue;
        }
        let m: Metrics = read(workspace, rel)?;
        let c: Checkpoint = read(workspace, &config)?;
        let kind = match c.model.kind {
            ModelKind::Gat => "gat",
            ModelKind::Gcn => "gcn",
        };
        let label = if c.train.augment.is_some() { kind.to_string() } else { format!("{kind}-noaug") };
        let t = SeedTraining {
            metrics: rel.to_string(),
            epochs: m.epochs.len(),
            best_epoch: m.best_epoch,
            best_val_acc: m.best_val_acc,
        };
        if let Some(prev) = out.get(&(label.clone(), c.train.seed)) {
            return Err(err(format!(
                "{} and {rel}: both train model `{label}` with seed {}",
                prev.metrics, c.train.seed
            )));
        }
        out.insert((label, c.train.seed), t);
    }
    Ok(out)
}

/// Every evaluation among `deps`, grouped by model label in table order, seeds ascending.
fn evaluations(workspace: &Path, deps: &[&str]) -> Result<Vec<(String, Vec<Eval>)>, BuiltinError> {
    let mut groups: BTreeMap<String, BTreeMap<u64, Eval>> = BTreeMap::new();
    for rel in deps.iter().copied().filter(|d| file_name_is(d, "evaluation.json")) {
        let file: Evaluation = read(workspace, rel)?;
        let seed = file.seed.ok_or_else(|| {
            err(format!("{rel}: no `seed` (give its evaluate stage `seed:`, e.g. `seed: \"${{matrix.seed}}\"`)"))
        })?;
        let group = groups.entry(file.model.clone()).or_default();
        if let Some(prev) = group.get(&seed) {
            return Err(err(format!("{} and {rel}: both evaluate model `{}` with seed {seed}", prev.path, file.model)));
        }
        group.insert(seed, Eval { path: rel.to_string(), seed, file });
    }
    if groups.is_empty() {
        return Err(err("`tables` found no `evaluation.json` among its inputs (give it `deps: [<evaluate stage>]`)"));
    }
    let mut out: Vec<(String, Vec<Eval>)> = groups.into_iter().map(|(k, v)| (k, v.into_values().collect())).collect();
    out.sort_by(|a, b| order_key(&a.0).cmp(&order_key(&b.0)));
    Ok(out)
}

fn table1_row(
    label: &str,
    evals: &[Eval],
    trained: &BTreeMap<(String, u64), SeedTraining>,
) -> Result<Table1Row, BuiltinError> {
    let per_seed: Vec<SeedFaces> = evals
        .iter()
        .map(|e| SeedFaces {
            seed: e.seed,
            face_accuracy: e.file.faces.accuracy,
            coverage: e.file.faces.conformal.as_ref().map(|c| c.coverage),
            min_mesh_coverage: e.file.faces.conformal.as_ref().map(|c| c.per_mesh_coverage.min),
            test_meshes: e.file.test_meshes.clone(),
            evaluation: e.path.clone(),
            training: trained.get(&(label.to_string(), e.seed)).cloned(),
        })
        .collect();
    let acc: Vec<f64> = per_seed.iter().map(|s| s.face_accuracy).collect();
    let faces = mean_std(&acc).unwrap_or(MeanStd { mean: 0.0, std: 0.0 });
    // Coverage: from every seed or from none.
    let calibrated: Vec<&Eval> = evals.iter().filter(|e| e.file.faces.conformal.is_some()).collect();
    let (coverage, target_coverage) = if calibrated.is_empty() {
        (None, None)
    } else {
        if let Some(e) = evals.iter().find(|e| e.file.faces.conformal.is_none()) {
            return Err(err(format!(
                "{}: no conformal results, but {} (model `{label}`) has them: calibrate every seed or none",
                e.path, calibrated[0].path
            )));
        }
        let alpha = calibrated[0].file.faces.conformal.as_ref().map_or(0.0, |c| c.alpha);
        if let Some(e) = calibrated.iter().find(|e| e.file.faces.conformal.as_ref().is_some_and(|c| c.alpha != alpha)) {
            return Err(err(format!(
                "{} and {}: model `{label}` calibrated with different alphas",
                calibrated[0].path, e.path
            )));
        }
        let cov: Vec<f64> = per_seed.iter().filter_map(|s| s.coverage).collect();
        (mean_std(&cov), Some(1.0 - alpha))
    };
    let val: Option<Vec<f64>> = per_seed.iter().map(|s| s.training.as_ref().map(|t| t.best_val_acc)).collect();
    Ok(Table1Row {
        model: label.to_string(),
        name: display_name(label),
        seeds: per_seed.iter().map(|s| s.seed).collect(),
        mean: faces.mean,
        std: faces.std,
        coverage,
        target_coverage,
        validation: val.and_then(|v| mean_std(&v)),
        per_seed,
    })
}

fn table2_row(label: &str, voting: &str, per_seed: Vec<SeedCounts>) -> Table2Row {
    let stat = |f: &dyn Fn(&SeedCounts) -> u32| {
        let v: Vec<f64> = per_seed.iter().map(|s| f64::from(f(s))).collect();
        mean_std(&v).unwrap_or(MeanStd { mean: 0.0, std: 0.0 })
    };
    let acc: Vec<f64> = per_seed.iter().filter_map(|s| s.accuracy).collect();
    let name = if voting == "conformal" { format!("{} + conformal", display_name(label)) } else { display_name(label) };
    Table2Row {
        model: label.to_string(),
        name,
        voting: voting.to_string(),
        incorrect: stat(&|s| s.incorrect),
        under_refined: stat(&|s| s.under_refined),
        over_refined: stat(&|s| s.over_refined),
        accuracy: mean_std(&acc),
        max_under_refined: per_seed.iter().map(|s| s.under_refined).max().unwrap_or(0),
        per_seed,
    }
}

fn table2_rows(label: &str, evals: &[Eval]) -> Result<Vec<Table2Row>, BuiltinError> {
    let top: Vec<SeedCounts> = evals.iter().map(|e| seed_counts(&e.file.surfaces.without_conformal, e.seed)).collect();
    let mut rows = vec![table2_row(label, "top1", top)];
    let with: Vec<&Eval> = evals.iter().filter(|e| e.file.surfaces.with_conformal.is_some()).collect();
    if let Some(first) = with.first() {
        if let Some(e) = evals.iter().find(|e| e.file.surfaces.with_conformal.is_none()) {
            return Err(err(format!(
                "{}: no conformal surface votes, but {} (model `{label}`) has them: calibrate every seed or none",
                e.path, first.path
            )));
        }
        let conf: Vec<SeedCounts> =
            evals.iter().filter_map(|e| e.file.surfaces.with_conformal.map(|c| seed_counts(&c, e.seed))).collect();
        rows.push(table2_row(label, "conformal", conf));
    }
    Ok(rows)
}

/// The tables from the input files (workspace-relative) under `workspace`.
pub fn build(workspace: &Path, deps: &[String]) -> Result<TablesDoc, BuiltinError> {
    let mut sorted: Vec<&str> = deps.iter().map(String::as_str).collect();
    sorted.sort_unstable();
    sorted.dedup();
    let trained = trainings(workspace, &sorted)?;
    let groups = evaluations(workspace, &sorted)?;
    let mut doc = TablesDoc { table1: vec![], table2: vec![], summary: BTreeMap::new() };
    for (label, evals) in &groups {
        let t1 = table1_row(label, evals, &trained)?;
        let t2 = table2_rows(label, evals)?;
        let conf = t2.iter().find(|r| r.voting == "conformal");
        doc.summary.insert(
            label.clone(),
            Summary {
                seeds: evals.len(),
                face_accuracy_mean: t1.mean,
                face_accuracy_std: t1.std,
                coverage_mean: t1.coverage.map(|c| c.mean),
                surface_accuracy_mean: t2[0].accuracy.map(|a| a.mean),
                under_refined_max: t2[0].max_under_refined,
                conformal_surface_accuracy_mean: conf.and_then(|r| r.accuracy.map(|a| a.mean)),
                conformal_under_refined_max: conf.map(|r| r.max_under_refined),
            },
        );
        doc.table1.push(t1);
        doc.table2.extend(t2);
    }
    Ok(doc)
}

/// `96.65 ± 0.12` from fractions.
pub fn pct_pm(m: &MeanStd) -> String {
    format!("{:.2} ± {:.2}", m.mean * 100.0, m.std * 100.0)
}

/// `7.0 ± 1.0` from counts.
pub fn count_pm(m: &MeanStd) -> String {
    format!("{:.1} ± {:.1}", m.mean, m.std)
}

fn pct(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{:.2}", v * 100.0))
}

/// `tables.md`.
pub fn markdown(doc: &TablesDoc) -> String {
    let mut s = String::from("# Tables\n\n");
    let runs: usize = doc.table1.iter().map(|r| r.seeds.len()).sum();
    let _ = writeln!(
        s,
        "From {runs} evaluations of {} models. Values are mean ± sample standard deviation (n - 1; 0 for one seed) over seeds.\n",
        doc.table1.len()
    );
    s.push_str("## Table 1: held-out face accuracy\n\n| model | held-out face accuracy % |\n|---|---|\n");
    for r in &doc.table1 {
        let _ = writeln!(s, "| {} | {} |", r.name, pct_pm(&MeanStd { mean: r.mean, std: r.std }));
    }
    s.push_str("\nTop-1 face accuracy on the test meshes of the held-out base aircraft.\n\n");
    s.push_str("## Table 2: CAD surface classification on the held-out data\n\n");
    s.push_str("| model | incorrect | under-refined | over-refined | accuracy % |\n|---|---|---|---|---|\n");
    for r in &doc.table2 {
        let acc = r.accuracy.as_ref().map_or_else(|| "-".into(), pct_pm);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {acc} |",
            r.name,
            count_pm(&r.incorrect),
            count_pm(&r.under_refined),
            count_pm(&r.over_refined)
        );
    }
    s.push_str("\nCounts per seed are summed over the CAD models of its test meshes. Most under-refined surfaces of any seed: ");
    let most: Vec<String> = doc.table2.iter().map(|r| format!("{} {}", r.name, r.max_under_refined)).collect();
    s.push_str(&most.join(", "));
    s.push_str(".\n\n## APS coverage on the test faces\n\n");
    for r in &doc.table1 {
        match (&r.coverage, r.target_coverage) {
            (Some(c), Some(t)) => {
                let _ = writeln!(s, "- {}: APS coverage {:.3} ± {:.3} (target {t:.3})", r.name, c.mean, c.std);
            }
            _ => {
                let _ = writeln!(s, "- {}: not calibrated", r.name);
            }
        }
    }
    s.push_str("\n## Per seed\n\n");
    s.push_str(
        "| model | seed | test meshes | held-out face accuracy % | APS coverage | lowest coverage of a mesh | best validation accuracy % (epoch) |\n",
    );
    s.push_str("|---|---|---|---|---|---|---|\n");
    for r in &doc.table1 {
        for p in &r.per_seed {
            let cov = p.coverage.map_or_else(|| "-".into(), |c| format!("{c:.3}"));
            let low = p.min_mesh_coverage.map_or_else(|| "-".into(), |c| format!("{c:.3}"));
            let val = p.training.as_ref().map_or_else(
                || "-".into(),
                |t| format!("{:.2} ({} of {})", t.best_val_acc * 100.0, t.best_epoch + 1, t.epochs),
            );
            let _ = writeln!(
                s,
                "| {} | {} | {} | {:.2} | {cov} | {low} | {val} |",
                r.name,
                p.seed,
                p.test_meshes.len(),
                p.face_accuracy * 100.0
            );
        }
    }
    s.push_str(
        "\n| model | seed | incorrect | under-refined | over-refined | accuracy % |\n|---|---|---|---|---|---|\n",
    );
    for r in &doc.table2 {
        for p in &r.per_seed {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} |",
                r.name,
                p.seed,
                p.incorrect,
                p.under_refined,
                p.over_refined,
                pct(p.accuracy)
            );
        }
    }
    s
}

impl TypedBuiltin for Tables {
    type Args = TablesArgs;

    fn name(&self) -> &'static str {
        "tables"
    }

    fn version(&self) -> &'static str {
        "1"
    }

    fn run(&self, _args: TablesArgs, ctx: &mut BuiltinCtx) -> Result<(), BuiltinError> {
        let doc = build(ctx.workspace, ctx.deps)?;
        let [(_, out)] = ctx.outs.as_slice() else {
            return Err(err("`tables` writes one directory out, e.g. outs: [\"build/tables/\"]"));
        };
        std::fs::create_dir_all(out)?;
        let mut json = serde_json::to_vec_pretty(&doc).map_err(|e| err(e.to_string()))?;
        json.push(b'\n');
        std::fs::write(out.join("tables.json"), json)?;
        std::fs::write(out.join("tables.md"), markdown(&doc))?;
        for r in &doc.table1 {
            writeln!(
                ctx.log,
                "{}: {} ({}), seeds {:?}: face accuracy {:.4} ± {:.4}",
                ctx.job, r.name, r.model, r.seeds, r.mean, r.std
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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
        /// Runs the built-in; (tables.json, tables.md).
        fn run(&self) -> Result<(Vec<u8>, String), BuiltinError> {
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
            Ok((
                std::fs::read(out.join("tables.json")).unwrap(),
                std::fs::read_to_string(out.join("tables.md")).unwrap(),
            ))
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
        assert!(md.contains("| the model | 5.0 ± 1.0 | 1.0 ± 1.0 | 3.0 ± 0.0 |"), "{md}");
        assert!(md.contains("| the model + conformal | 6.0 ± 0.0 | 0.0 ± 0.0 | 6.0 ± 0.0 | 93.62 ± 0.00 |"), "{md}");
        assert!(md.contains("- the model: APS coverage 0.950 ± 0.010 (target 0.950)"), "{md}");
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
        for (model, seed) in
            [("zeta", 1), ("gcn", 2), ("alpha", 1), ("gcn", 1), ("gat-noaug", 1), ("gat", 2), ("gat", 1)]
        {
            f.put(
                &format!("ev/{model}-{seed}/evaluation.json"),
                &eval(model, Some(seed), 0.5 + seed as f64 / 10.0, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]),
            );
        }
        f.put_text("ev/gat-1/evaluation.md", "not read");
        let doc = f.doc();
        let models: Vec<&str> = doc.table1.iter().map(|r| r.model.as_str()).collect();
        assert_eq!(models, ["gat", "gat-noaug", "gcn", "alpha", "zeta"]);
        let names: Vec<&str> = doc.table1.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["the model", "the model without augmentation", "naive GCN", "alpha", "zeta"]);
        assert_eq!(doc.table1[0].seeds, [1, 2]);
        assert_eq!(doc.table1[2].seeds, [1, 2]);
        assert!(close(doc.table1[2].mean, 0.65));
        let rows: Vec<(&str, &str)> = doc.table2.iter().map(|r| (r.model.as_str(), r.voting.as_str())).collect();
        assert_eq!(
            rows[..4],
            [("gat", "top1"), ("gat", "conformal"), ("gat-noaug", "top1"), ("gat-noaug", "conformal")]
        );
        assert_eq!(doc.summary.keys().collect::<Vec<_>>(), ["alpha", "gat", "gat-noaug", "gcn", "zeta"]);
    }

    #[test]
    fn training_runs_join_their_model_and_seed() {
        let mut f = Fixture::new();
        for (dir, augment, seed, best) in
            [("m-gat-s1", true, 1, 0.8), ("m-gat-s2", true, 2, 0.9), ("m-noaug-s1", false, 1, 0.7)]
        {
            let d = hangar_seg::train::TrainConfig::default();
            let train = hangar_seg::train::TrainConfig {
                seed,
                augment: augment.then_some(hangar_seg::augment::Aug::PAPER),
                ..d
            };
            let config = Checkpoint {
                model: hangar_seg::model::ModelConfig::preset("small", ModelKind::Gat).unwrap(),
                train,
                classes: vec![],
                best_epoch: 1,
                best_val_acc: best,
            };
            f.put(&format!("{dir}/config.json"), &serde_json::to_value(&config).unwrap());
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
                epochs: (0..3).map(epoch).collect(),
                best_epoch: 1,
                best_val_acc: best,
                majority_val_acc: 0.4,
                parameters: 10,
            };
            f.put(&format!("{dir}/metrics.json"), &serde_json::to_value(&metrics).unwrap());
        }
        // A metrics.json without a config.json beside it is not a training run.
        f.put_text("other/metrics.json", "{ not read");
        for (model, seed) in [("gat", 1), ("gat", 2), ("gat-noaug", 1), ("gat-noaug", 2)] {
            f.put(
                &format!("e-{model}-{seed}/evaluation.json"),
                &eval(model, Some(seed), 0.9, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]),
            );
        }
        let doc = f.doc();
        let v = doc.table1[0].validation.unwrap();
        assert!(close(v.mean, 0.85), "{v:?}");
        let t = doc.table1[0].per_seed[1].training.as_ref().unwrap();
        assert_eq!((t.metrics.as_str(), t.epochs, t.best_epoch), ("m-gat-s2/metrics.json", 3, 1));
        assert!(doc.table1[1].per_seed[0].training.is_some(), "gat without augmentation, seed 1");
        assert_eq!(doc.table1[1].validation, None, "seed 2 of gat-noaug has no training run among the inputs");
        assert!(f.run().unwrap().1.contains("| the model | 2 | 2 | 90.00 | 0.900 | 0.900 | 90.00 (2 of 3) |"));
    }

    #[test]
    fn errors_name_the_file() {
        let mut f = Fixture::new();
        f.put_text("a/metrics.json", "{}");
        let e = f.run().unwrap_err().0;
        assert!(e.contains("no `evaluation.json`"), "{e}");

        let mut f = Fixture::new();
        f.put_text("b/evaluation.json", "{ broken");
        let e = f.run().unwrap_err().0;
        assert!(e.starts_with("b/evaluation.json: "), "{e}");

        let mut f = Fixture::new();
        f.put("c/evaluation.json", &eval("gat", None, 0.9, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]));
        let e = f.run().unwrap_err().0;
        assert!(e.starts_with("c/evaluation.json: no `seed`"), "{e}");

        let mut f = Fixture::new();
        f.put("d1/evaluation.json", &eval("gat", Some(1), 0.9, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]));
        f.put("d2/evaluation.json", &eval("gat", Some(1), 0.8, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]));
        let e = f.run().unwrap_err().0;
        assert!(e.contains("d1/evaluation.json and d2/evaluation.json") && e.contains("seed 1"), "{e}");

        let mut f = Fixture::new();
        f.put("e1/evaluation.json", &eval("gat", Some(1), 0.9, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]));
        let mut bare = eval("gat", Some(2), 0.9, 0.9, [5, 0, 0, 0], [5, 0, 0, 0]);
        bare["faces"]["conformal"] = json!(null);
        f.put("e2/evaluation.json", &bare);
        let e = f.run().unwrap_err().0;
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
        assert!(md.contains("- the model: not calibrated"), "{md}");
    }
}
