//! `uses: evaluate`: the paper's tables for one model's test predictions.
//! `with: { predictions: DIR, cadmap: DIR, calibration: FILE?, model: NAME, seed: N? }`
//! ([`EvaluateArgs`]) -> `evaluation.json` ([`Evaluation`], read by `tables`) and
//! `evaluation.md`: face-level top-1 accuracy (per mesh and over the
//! test set), the confusion matrix, coverage and mean set size of the prediction sets (over
//! all test faces, and per test mesh: mean, minimum, meshes below 1 - alpha), and
//! the surface-level counts (incorrect, under-refined, over-refined, accuracy) with and
//! without conformal voting, in the layout of the paper's Table 2. A CAD surface is left
//! out of those counts (and counted in `surfaces.left_out`) when the vote of its faces'
//! true labels (cadmap's `truth`) is not its own part: no faces of its part are nearest it,
//! as for a wing's root cap inside the fuselage, so the mesh cannot show what it is.
//!
//! `evaluation.json` also names its run: `"model"` (the label, default `model`), `"seed"`
//! (the training seed given as `with.seed`, a whole number or its text, e.g.
//! `"${matrix.seed}"`; `null` when absent) and `"test_meshes"` (the stems evaluated, in
//! order). The `tables` kind groups evaluations by model and seed from these.

use super::cadmap::SurfacesFile;
use super::predictions::{labelled_rows, read_dir, top1_sets, MeshPrediction};
use crate::artefacts::{nullable, read_json, write_json};
use crate::{err, StageError};
/// The surface counts of an [`Evaluation`]: the domain's tally, written as it is.
pub use hangar_cad::cad::RefinementCounts as Counts;
use hangar_cad::cad::{tally, RefinementCounts};
use hangar_cad::conformal::Method;
use hangar_engine::exec::builtin::{args, BuiltinCtx, TypedBuiltin};
use hangar_util::part::Part;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

pub struct Evaluate;

/// `with:` of `evaluate`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluateArgs {
    /// A `predict` stage's folder of the test meshes (workspace-relative).
    pub predictions: String,
    /// A `cadmap` stage's folder of those meshes.
    pub cadmap: String,
    /// A `calibrate` stage's `calibration.json`: coverage and conformal voting.
    #[serde(default)]
    pub calibration: Option<String>,
    /// The label of the run in the tables; default `model`.
    #[serde(default)]
    pub model: Option<String>,
    /// The training seed (a whole number or its text, e.g. `"${matrix.seed}"`).
    #[serde(default, deserialize_with = "args::opt")]
    pub seed: Option<u64>,
}

/// `evaluation.json` (read by `tables`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Evaluation {
    /// The run's label (`with.model`).
    pub model: String,
    /// The training seed; `null` when not given.
    #[serde(deserialize_with = "nullable")]
    pub seed: Option<u64>,
    /// The stems evaluated, in order.
    pub test_meshes: Vec<String>,
    pub faces: FaceResults,
    pub surfaces: SurfaceResults,
}

/// Face-level results of an [`Evaluation`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaceResults {
    /// Top-1 accuracy over every labelled test face.
    pub accuracy: f64,
    pub per_mesh: Vec<MeshAccuracy>,
    /// `confusion[true][predicted]`, classes as in `classes`.
    pub confusion: Vec<Vec<u64>>,
    pub classes: Vec<String>,
    /// `null` without a calibration.
    #[serde(deserialize_with = "nullable")]
    pub conformal: Option<ConformalResults>,
}

/// One test mesh's face accuracy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshAccuracy {
    pub mesh: String,
    /// Its labelled faces.
    pub faces: u64,
    pub accuracy: f64,
}

/// The prediction sets' coverage on the test faces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConformalResults {
    pub alpha: f64,
    pub method: Method,
    pub coverage: f64,
    pub mean_set_size: f64,
    pub per_mesh_coverage: MeshCoverage,
}

/// Coverage per test mesh: its faces are not exchangeable with another mesh's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshCoverage {
    pub mean: f64,
    /// The lowest (at most 1).
    pub min: f64,
    /// Meshes below 1 - alpha.
    pub below_target: usize,
}

/// Surface-level results of an [`Evaluation`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceResults {
    pub without_conformal: Counts,
    /// `null` without a calibration.
    #[serde(deserialize_with = "nullable")]
    pub with_conformal: Option<Counts>,
    /// Surfaces counted.
    pub evaluated: usize,
    /// Surfaces whose own part's faces are not nearest them.
    pub left_out: u64,
}

fn part_index(name: &str) -> Option<usize> {
    Part::NAMES.iter().position(|p| *p == name)
}

fn row(name: &str, c: &RefinementCounts) -> String {
    format!(
        "| {name} | {} | {} | {} | {} |",
        c.incorrect(),
        c.under_refined,
        c.over_refined,
        c.accuracy().map(|a| format!("{:.2}", a * 100.0)).unwrap_or_else(|| "-".into())
    )
}

impl TypedBuiltin for Evaluate {
    type Args = EvaluateArgs;
    type Error = StageError;

    fn name(&self) -> &'static str {
        "evaluate"
    }

    fn version(&self) -> &'static str {
        // 2: `seed` and `test_meshes` in evaluation.json. 3: per-mesh coverage. 4: surfaces
        // whose own part's faces are not nearest them are left out. 5: per-mesh coverage
        // from the evaluated sets (randomised sets used to be redrawn per mesh).
        "5"
    }

    fn run(&self, args: EvaluateArgs, ctx: &mut BuiltinCtx) -> Result<(), StageError> {
        let preds = read_dir(&ctx.workspace.join(&args.predictions))?;
        let cadmap = ctx.workspace.join(&args.cadmap);
        let model = args.model.unwrap_or_else(|| "model".into());
        let seed = args.seed;
        let (confusion, per_mesh) = face_counts(&preds, ctx)?;
        let total: u64 = confusion.iter().flatten().sum();
        let correct: u64 = (0..Part::NAMES.len()).map(|i| confusion[i][i]).sum();
        let accuracy = correct as f64 / total.max(1) as f64;
        let (probs, labels) = labelled_rows(&preds);
        let conformal = match &args.calibration {
            None => None,
            Some(c) => {
                let cal: hangar_cad::conformal::Calibration = read_json(&ctx.workspace.join(c))?;
                Some(conformal_results(&cal, &preds, &probs, &labels)?)
            }
        };
        let doc = Evaluation {
            model,
            seed,
            test_meshes: preds.iter().map(|p| p.stem.clone()).collect(),
            faces: FaceResults {
                accuracy,
                per_mesh,
                confusion,
                classes: Part::NAMES.iter().map(|p| p.to_string()).collect(),
                conformal,
            },
            surfaces: surface_results(&preds, &cadmap)?,
        };
        let [(_, out)] = ctx.outs.as_slice() else { return Err(err("`evaluate` writes one directory out")) };
        std::fs::create_dir_all(out)?;
        write_json(&out.join("evaluation.json"), &doc)?;
        std::fs::write(out.join("evaluation.md"), markdown(&doc))?;
        writeln!(ctx.log, "{}: face accuracy {:.3}, {} surfaces", ctx.job, accuracy, doc.surfaces.evaluated)?;
        Ok(())
    }
}

/// The confusion matrix over every labelled test face (`confusion[true][predicted]`) and
/// each mesh's top-1 accuracy.
fn face_counts(preds: &[MeshPrediction], ctx: &BuiltinCtx) -> Result<(Vec<Vec<u64>>, Vec<MeshAccuracy>), StageError> {
    let mut confusion = vec![vec![0u64; Part::NAMES.len()]; Part::NAMES.len()];
    let mut per_mesh = Vec::new();
    for p in preds {
        ctx.cancel.check()?;
        let sets = top1_sets(&p.probs);
        let (mut ok, mut n) = (0u64, 0u64);
        for (s, &l) in sets.iter().zip(&p.labels) {
            if l < 0 {
                continue;
            }
            let pred = s.iter().position(|&b| b).unwrap_or(0);
            confusion[l as usize][pred] += 1;
            n += 1;
            ok += u64::from(pred == l as usize);
        }
        per_mesh.push(MeshAccuracy { mesh: p.stem.clone(), faces: n, accuracy: ok as f64 / n.max(1) as f64 });
    }
    Ok((confusion, per_mesh))
}

/// Coverage and mean set size of `cal`'s prediction sets over the labelled test faces
/// (`probs`, `labels`: [`labelled_rows`] of `preds`), over all of them and per mesh.
fn conformal_results(
    cal: &hangar_cad::conformal::Calibration,
    preds: &[MeshPrediction],
    probs: &[Vec<f64>],
    labels: &[usize],
) -> Result<ConformalResults, StageError> {
    let sets = hangar_cad::conformal::prediction_sets(cal, probs)?;
    // Each test mesh's own coverage: its faces are not exchangeable with another
    // mesh's, so the face-level figure can hide meshes far below 1 - alpha. The
    // rows of `sets` are the meshes' labelled faces, mesh after mesh.
    let mut mesh_cov = Vec::new();
    let mut start = 0;
    for p in preds {
        let n = p.probs.iter().zip(&p.labels).filter(|(_, &l)| l >= 0).count();
        if n > 0 {
            let (s, l) = (&sets[start..start + n], &labels[start..start + n]);
            mesh_cov.push(hangar_cad::conformal::coverage(s, l)?);
        }
        start += n;
    }
    let n = mesh_cov.len().max(1) as f64;
    Ok(ConformalResults {
        alpha: cal.alpha,
        method: cal.method,
        coverage: hangar_cad::conformal::coverage(&sets, labels)?,
        mean_set_size: hangar_cad::conformal::mean_set_size(&sets)?,
        per_mesh_coverage: MeshCoverage {
            mean: mesh_cov.iter().sum::<f64>() / n,
            min: mesh_cov.iter().copied().fold(f64::INFINITY, f64::min).min(1.0),
            below_target: mesh_cov.iter().filter(|&&c| c < 1.0 - cal.alpha).count(),
        },
    })
}

/// The surface-level counts from each mesh's `cadmap` surfaces, top-1 and (when the
/// cadmap voted with prediction sets) conformal.
fn surface_results(preds: &[MeshPrediction], cadmap: &Path) -> Result<SurfaceResults, StageError> {
    let (mut top_labels, mut conf_labels, mut truth) = (Vec::new(), Vec::new(), Vec::new());
    let mut ranks: Vec<u32> = Vec::new();
    let mut has_conformal = false;
    // Surfaces whose nearest faces are not of their own part (a root cap inside the
    // fuselage): no segmenter can label them from the mesh, so they are left out.
    let mut left_out = 0u64;
    for p in preds {
        let doc: SurfacesFile = read_json(&cadmap.join(format!("{}.surfaces.json", p.stem)))?;
        ranks = doc.refinement_rank;
        for s in doc.surfaces {
            let Some(t) = part_index(&s.true_part) else { continue };
            if s.truth.label.as_deref().and_then(part_index) != Some(t) {
                left_out += 1;
                continue;
            }
            truth.push(t);
            top_labels.push(s.top1.label.as_deref().and_then(part_index));
            has_conformal |= s.conformal.is_some();
            conf_labels.push(s.conformal.as_ref().and_then(|c| c.label.as_deref()).and_then(part_index));
        }
    }
    let top = tally(&top_labels, &truth, &ranks)?;
    let conf = if has_conformal { Some(tally(&conf_labels, &truth, &ranks)?) } else { None };
    Ok(SurfaceResults { without_conformal: top, with_conformal: conf, evaluated: truth.len(), left_out })
}

/// `evaluation.md`: the headline figures and the surface counts in Table 2's layout.
fn markdown(doc: &Evaluation) -> String {
    let (model, s) = (&doc.model, &doc.surfaces);
    let seed_note = doc.seed.map(|s| format!(", seed {s}")).unwrap_or_default();
    let mut md = format!(
        "# Evaluation: {model}{seed_note}\n\nFace-level top-1 accuracy over {} test meshes: {:.2} %\n\n",
        doc.test_meshes.len(),
        doc.faces.accuracy * 100.0
    );
    let _ = writeln!(
        md,
        "CAD surfaces: {} evaluated, {} left out (no faces of their own part nearest them, e.g. root caps inside the fuselage)\n",
        s.evaluated, s.left_out
    );
    md.push_str("| model | incorrect | under-refined | over-refined | accuracy % |\n|---|---|---|---|---|\n");
    md.push_str(&row(model, &s.without_conformal));
    md.push('\n');
    if let Some(c) = &s.with_conformal {
        md.push_str(&row(&format!("{model} + conformal"), c));
        md.push('\n');
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;
    use hangar_engine::exec::builtin::{parse_args, ArgError};
    use serde_json::json;

    fn seed(with: serde_json::Value) -> Result<Option<u64>, ArgError> {
        let mut w = json!({"predictions": "p", "cadmap": "c"});
        w.as_object_mut().unwrap().extend(with.as_object().unwrap().clone());
        parse_args::<EvaluateArgs>("evaluate", &w).map(|a| a.seed)
    }

    #[test]
    fn a_seed_is_a_whole_number_or_its_text() {
        assert_eq!(seed(json!({})).unwrap(), None);
        assert_eq!(seed(json!({"seed": null})).unwrap(), None);
        assert_eq!(seed(json!({"seed": 3})).unwrap(), Some(3));
        assert_eq!(seed(json!({"seed": " 12 "})).unwrap(), Some(12));
        for bad in [json!(-1), json!(1.5), json!("one"), json!([1])] {
            let e = seed(json!({ "seed": bad })).unwrap_err().to_string();
            assert!(e.contains("`with.seed`"), "{e}");
        }
    }
}
