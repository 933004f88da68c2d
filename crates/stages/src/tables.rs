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
//! Models are in the paper's order, `pointnet2`, `pointmlp`, `gcn`, `gat`, `gat-noaug`, then
//! any other label alphabetically; seeds
//! ascending. A spread is the sample standard deviation (n - 1 in the denominator), 0 for a
//! single seed. Output bytes depend only on the input files' contents.

use crate::evaluate::{Counts, Evaluation, UnitCounts};
use crate::{err, StageError};
use hangar_engine::exec::builtin::{BuiltinCtx, TypedBuiltin};
use hangar_seg::train::{Checkpoint, Metrics};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

pub struct Tables;

/// `tables` takes no arguments.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TablesArgs {}

/// Labels with a place of their own in the tables, in this order.
const KNOWN: [&str; 5] = ["pointnet2", "pointmlp", "gcn", "gat", "gat-noaug"];

/// The name a model label has in the paper's tables.
pub fn display_name(label: &str) -> String {
    match label {
        "gat" => "the model".into(),
        "gat-noaug" => "the model without augmentation".into(),
        "gcn" => "naive GCN".into(),
        "pointnet2" => "PointNet++".into(),
        "pointmlp" => "PointMLP".into(),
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
    /// Table 2 with each CAD surface as the unit.
    pub table2: Vec<Table2Row>,
    /// Table 2 in the paper's unit: each aircraft part of each test mesh's CAD model
    /// ([`crate::evaluate::UnitCounts`]); empty when the evaluations have no part counts.
    #[serde(default)]
    pub table2_parts: Vec<Table2Row>,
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
    /// The prediction sets on the test faces over seeds; `None` without calibration.
    #[serde(default)]
    pub sets: Option<SetFigures>,
    /// The same figures of the evaluations' compared calibrations, one per method.
    #[serde(default)]
    pub sets_compared: Vec<SetFigures>,
}

/// What a model's prediction sets are like on the test faces, over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetFigures {
    /// The calibration method (`aps`, `aps_randomized`, `raps`, ...).
    pub method: String,
    pub mean_set_size: MeanStd,
    /// The share of faces whose set holds one class.
    pub singleton_share: MeanStd,
    pub coverage: MeanStd,
    /// The lowest coverage of one test mesh.
    pub min_mesh_coverage: MeanStd,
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

/// Table 2: one model's CAD surface (or part) classification with one kind of voting,
/// over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table2Row {
    pub model: String,
    /// `the model`, `the model + conformal` or `the model + conformal (strict vote)`.
    pub name: String,
    /// `top1`, `conformal` (the paper's vote rule) or `conformal_strict`.
    pub voting: String,
    /// The counts of the best-trained seed (the highest best validation accuracy, ties to
    /// the lower seed: the paper's protocol); `None` unless every seed's training is among
    /// the inputs.
    #[serde(default)]
    pub best: Option<SeedCounts>,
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
    /// The strict vote rule's figures.
    #[serde(default)]
    pub conformal_strict_surface_accuracy_mean: Option<f64>,
    #[serde(default)]
    pub conformal_strict_under_refined_max: Option<u32>,
    /// Per aircraft part, by the paper's rule.
    #[serde(default)]
    pub part_accuracy_mean: Option<f64>,
    #[serde(default)]
    pub conformal_part_accuracy_mean: Option<f64>,
    #[serde(default)]
    pub conformal_part_under_refined_max: Option<u32>,
    #[serde(default)]
    pub mean_set_size_mean: Option<f64>,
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
fn read<T: serde::de::DeserializeOwned>(workspace: &Path, rel: &str) -> Result<T, StageError> {
    let bytes = std::fs::read(workspace.join(rel)).map_err(StageError::file(Path::new(rel)))?;
    serde_json::from_slice(&bytes).map_err(StageError::json(Path::new(rel)))
}

fn file_name_is(rel: &str, name: &str) -> bool {
    Path::new(rel).file_name().is_some_and(|n| n == name)
}

/// Every training run among `deps`, by (label, seed).
fn trainings(workspace: &Path, deps: &[&str]) -> Result<BTreeMap<(String, u64), SeedTraining>, StageError> {
    let all: BTreeSet<&str> = deps.iter().copied().collect();
    let mut out: BTreeMap<(String, u64), SeedTraining> = BTreeMap::new();
    for rel in deps.iter().copied().filter(|d| file_name_is(d, "metrics.json")) {
        let config = Path::new(rel).with_file_name("config.json").to_string_lossy().into_owned();
        if !all.contains(config.as_str()) {
            continue;
        }
        let m: Metrics = read(workspace, rel)?;
        let c: Checkpoint = read(workspace, &config)?;
        let kind = c.model.kind.name();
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
fn evaluations(workspace: &Path, deps: &[&str]) -> Result<Vec<(String, Vec<Eval>)>, StageError> {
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
) -> Result<Table1Row, StageError> {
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
    let sets = set_figures(evals);
    let sets_compared = compared_figures(label, evals)?;
    Ok(Table1Row {
        model: label.to_string(),
        name: display_name(label),
        seeds: per_seed.iter().map(|s| s.seed).collect(),
        mean: faces.mean,
        std: faces.std,
        coverage,
        target_coverage,
        validation: val.and_then(|v| mean_std(&v)),
        sets,
        sets_compared,
        per_seed,
    })
}

/// The prediction sets' figures over seeds; `None` unless every seed is calibrated.
fn set_figures(evals: &[Eval]) -> Option<SetFigures> {
    let conf: Option<Vec<_>> = evals.iter().map(|e| e.file.faces.conformal.as_ref()).collect();
    figures_over(conf?)
}

/// The compared calibrations' figures over seeds, the `i`-th of every seed together; an
/// error when the seeds compare different methods.
fn compared_figures(label: &str, evals: &[Eval]) -> Result<Vec<SetFigures>, StageError> {
    let Some(first) = evals.first() else { return Ok(vec![]) };
    let n = first.file.faces.compared.len();
    (0..n)
        .map(|i| {
            let of_seeds: Option<Vec<_>> = evals.iter().map(|e| e.file.faces.compared.get(i)).collect();
            let of_seeds = of_seeds.filter(|c| c.iter().all(|c| c.method == first.file.faces.compared[i].method));
            of_seeds.and_then(figures_over).ok_or_else(|| {
                err(format!("model `{label}`: its seeds' evaluations compare different calibrations ({})", first.path))
            })
        })
        .collect()
}

fn figures_over(conf: Vec<&crate::evaluate::ConformalResults>) -> Option<SetFigures> {
    let conf = Some(conf).filter(|c| !c.is_empty())?;
    let over = |f: &dyn Fn(&crate::evaluate::ConformalResults) -> f64| {
        mean_std(&conf.iter().map(|c| f(c)).collect::<Vec<_>>()).unwrap_or(MeanStd { mean: 0.0, std: 0.0 })
    };
    Some(SetFigures {
        method: conf[0].method.as_str().to_string(),
        mean_set_size: over(&|c| c.mean_set_size),
        singleton_share: over(&|c| c.singleton_share),
        coverage: over(&|c| c.coverage),
        min_mesh_coverage: over(&|c| c.per_mesh_coverage.min),
    })
}

fn table2_row(label: &str, voting: &str, per_seed: Vec<SeedCounts>, best_seed: Option<u64>) -> Table2Row {
    let stat = |f: &dyn Fn(&SeedCounts) -> u32| {
        let v: Vec<f64> = per_seed.iter().map(|s| f64::from(f(s))).collect();
        mean_std(&v).unwrap_or(MeanStd { mean: 0.0, std: 0.0 })
    };
    let acc: Vec<f64> = per_seed.iter().filter_map(|s| s.accuracy).collect();
    let name = match voting {
        "conformal" => format!("{} + conformal", display_name(label)),
        "conformal_strict" => format!("{} + conformal (strict vote)", display_name(label)),
        _ => display_name(label),
    };
    Table2Row {
        model: label.to_string(),
        name,
        voting: voting.to_string(),
        best: best_seed.and_then(|b| per_seed.iter().find(|s| s.seed == b).cloned()),
        incorrect: stat(&|s| s.incorrect),
        under_refined: stat(&|s| s.under_refined),
        over_refined: stat(&|s| s.over_refined),
        accuracy: mean_std(&acc),
        max_under_refined: per_seed.iter().map(|s| s.under_refined).max().unwrap_or(0),
        per_seed,
    }
}

/// The best-trained seed of a model: the highest best validation accuracy, ties to the
/// lower seed; `None` unless every seed's training is known.
fn best_seed(row: &Table1Row) -> Option<u64> {
    let trained: Option<Vec<(u64, f64)>> =
        row.per_seed.iter().map(|s| s.training.as_ref().map(|t| (s.seed, t.best_val_acc))).collect();
    trained?
        .into_iter()
        .fold(None, |best: Option<(u64, f64)>, (seed, acc)| match best {
            Some((_, b)) if b >= acc => best,
            _ => Some((seed, acc)),
        })
        .map(|(seed, _)| seed)
}

/// Which counts of an evaluation a Table 2 reads (per surface, or per part).
type CountsOf = fn(&Evaluation) -> Option<UnitCounts>;

fn surface_counts(e: &Evaluation) -> Option<UnitCounts> {
    Some(e.surfaces.per_surface())
}

fn part_counts(e: &Evaluation) -> Option<UnitCounts> {
    e.surfaces.parts.clone()
}

/// A model's Table 2 rows (top-1, then each conformal voting every seed has), from the
/// counts `of` reads; none when a seed lacks them.
fn table2_rows(label: &str, evals: &[Eval], of: CountsOf, best: Option<u64>) -> Result<Vec<Table2Row>, StageError> {
    let Some(counts) = evals.iter().map(|e| of(&e.file)).collect::<Option<Vec<_>>>() else { return Ok(vec![]) };
    let top: Vec<SeedCounts> =
        counts.iter().zip(evals).map(|(c, e)| seed_counts(&c.without_conformal, e.seed)).collect();
    let mut rows = vec![table2_row(label, "top1", top, best)];
    type Pick = fn(&UnitCounts) -> Option<Counts>;
    let kinds: [(&str, Pick); 2] =
        [("conformal", |c| c.with_conformal), ("conformal_strict", |c| c.with_conformal_strict)];
    for (voting, pick) in kinds {
        let with: Vec<usize> = (0..evals.len()).filter(|&i| pick(&counts[i]).is_some()).collect();
        let Some(&first) = with.first() else { continue };
        if let Some(e) = evals.iter().zip(&counts).find(|(_, c)| pick(c).is_none()).map(|(e, _)| e) {
            return Err(err(format!(
                "{}: no conformal surface votes, but {} (model `{label}`) has them: calibrate every seed or none",
                e.path, evals[first].path
            )));
        }
        let per_seed = counts.iter().zip(evals).filter_map(|(c, e)| pick(c).map(|c| seed_counts(&c, e.seed))).collect();
        rows.push(table2_row(label, voting, per_seed, best));
    }
    Ok(rows)
}

/// The tables from the input files (workspace-relative) under `workspace`.
pub fn build(workspace: &Path, deps: &[String]) -> Result<TablesDoc, StageError> {
    let mut sorted: Vec<&str> = deps.iter().map(String::as_str).collect();
    sorted.sort_unstable();
    sorted.dedup();
    let trained = trainings(workspace, &sorted)?;
    let groups = evaluations(workspace, &sorted)?;
    let mut doc = TablesDoc { table1: vec![], table2: vec![], table2_parts: vec![], summary: BTreeMap::new() };
    for (label, evals) in &groups {
        let t1 = table1_row(label, evals, &trained)?;
        let best = best_seed(&t1);
        let t2 = table2_rows(label, evals, surface_counts, best)?;
        let parts = table2_rows(label, evals, part_counts, best)?;
        doc.summary.insert(label.clone(), summary(&t1, &t2, &parts));
        doc.table1.push(t1);
        doc.table2.extend(t2);
        doc.table2_parts.extend(parts);
    }
    Ok(doc)
}

/// A model's headline numbers from its rows.
fn summary(t1: &Table1Row, t2: &[Table2Row], parts: &[Table2Row]) -> Summary {
    let voting = |rows: &'_ [Table2Row], v: &str| rows.iter().find(|r| r.voting == v).cloned();
    let (conf, strict) = (voting(t2, "conformal"), voting(t2, "conformal_strict"));
    let (part_top, part_conf) = (voting(parts, "top1"), voting(parts, "conformal"));
    let acc = |r: &Option<Table2Row>| r.as_ref().and_then(|r| r.accuracy.map(|a| a.mean));
    Summary {
        seeds: t1.seeds.len(),
        face_accuracy_mean: t1.mean,
        face_accuracy_std: t1.std,
        coverage_mean: t1.coverage.map(|c| c.mean),
        surface_accuracy_mean: t2[0].accuracy.map(|a| a.mean),
        under_refined_max: t2[0].max_under_refined,
        conformal_surface_accuracy_mean: acc(&conf),
        conformal_under_refined_max: conf.as_ref().map(|r| r.max_under_refined),
        conformal_strict_surface_accuracy_mean: acc(&strict),
        conformal_strict_under_refined_max: strict.as_ref().map(|r| r.max_under_refined),
        part_accuracy_mean: acc(&part_top),
        conformal_part_accuracy_mean: acc(&part_conf),
        conformal_part_under_refined_max: part_conf.as_ref().map(|r| r.max_under_refined),
        mean_set_size_mean: t1.sets.as_ref().map(|s| s.mean_set_size.mean),
    }
}

pub use markdown::{count_pm, markdown, pct_pm};

impl TypedBuiltin for Tables {
    type Args = TablesArgs;
    type Error = StageError;

    fn name(&self) -> &'static str {
        "tables"
    }

    fn version(&self) -> &'static str {
        // 2: the paper's model order, with PointNet++ and PointMLP.
        "2"
    }

    fn run(&self, _args: TablesArgs, ctx: &mut BuiltinCtx) -> Result<(), StageError> {
        let doc = build(ctx.workspace, ctx.deps)?;
        let [(_, out)] = ctx.outs.as_slice() else {
            return Err(err("`tables` writes one directory out, e.g. outs: [\"build/tables/\"]"));
        };
        std::fs::create_dir_all(out)?;
        let mut json = serde_json::to_vec_pretty(&doc)?;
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

#[path = "tables_md.rs"]
mod markdown;

#[cfg(test)]
#[path = "tables_tests.rs"]
mod tests;
