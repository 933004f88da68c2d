//! `uses: evaluate`: the paper's tables for one model's test predictions.
//! `with: { predictions: DIR, cadmap: DIR, calibration: FILE?, compare_calibrations:
//! [FILE...]?, model: NAME, seed: N? }`
//! ([`EvaluateArgs`]) -> `evaluation.json` ([`Evaluation`], read by `tables`) and
//! `evaluation.md`: face-level top-1 accuracy (per mesh and over the
//! test set), the confusion matrix, coverage, mean set size and singleton share of the
//! prediction sets (over all test faces, and per test mesh: mean, minimum, meshes below
//! 1 - alpha), and the counts (incorrect, under-refined, over-refined, accuracy) without
//! conformal voting and with it by the paper's and the strict rule, in the layout of the
//! paper's Table 2: per CAD surface, and per aircraft part ([`UnitCounts`], the paper's
//! unit). A CAD surface is left
//! out of those counts (and counted in `surfaces.left_out`) when the vote of its faces'
//! true labels (cadmap's `truth`) is not its own part: no faces of its part are nearest it,
//! as for a wing's root cap inside the fuselage, so the mesh cannot show what it is.
//!
//! `evaluation.json` also names its run: `"model"` (the label, default `model`), `"seed"`
//! (the training seed given as `with.seed`, a whole number or its text, e.g.
//! `"${matrix.seed}"`; `null` when absent) and `"test_meshes"` (the stems evaluated, in
//! order). The `tables` kind groups evaluations by model and seed from these.

use super::cadmap::{SurfacesFile, Vote};
use super::predictions::{labelled_rows, read_dir, top1_sets, MeshPrediction};
use crate::artefacts::{nullable, read_json, write_json};
use crate::{err, StageError};
/// The surface counts of an [`Evaluation`]: the domain's tally, written as it is.
pub use hangar_cad::cad::RefinementCounts as Counts;
use hangar_cad::cad::{decide, tally, RefinementCounts, VoteRule};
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
    /// More calibrations (other set constructions) whose sets are measured on the same
    /// test faces, beside `calibration`'s: one file or a list.
    #[serde(default, deserialize_with = "args::list")]
    pub compare_calibrations: Vec<String>,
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
    /// The sets of `with.compare_calibrations`, in their order.
    #[serde(default)]
    pub compared: Vec<ConformalResults>,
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
    /// The share of test faces whose set holds exactly one class.
    #[serde(default)]
    pub singleton_share: f64,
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

/// Surface-level results of an [`Evaluation`]: per CAD surface, and per aircraft part
/// (the paper's unit) in `parts`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceResults {
    pub without_conformal: Counts,
    /// Conformal voting by the paper's rule; `null` without a calibration.
    #[serde(deserialize_with = "nullable")]
    pub with_conformal: Option<Counts>,
    /// Conformal voting by the strict rule; `null` without a calibration.
    #[serde(default, deserialize_with = "nullable")]
    pub with_conformal_strict: Option<Counts>,
    /// Surfaces counted.
    pub evaluated: usize,
    /// Surfaces whose own part's faces are not nearest them.
    pub left_out: u64,
    /// The same counts with each part of each test mesh's CAD model as the unit.
    #[serde(default, deserialize_with = "nullable")]
    pub parts: Option<UnitCounts>,
}

/// The counts of one unit of Table 2 (CAD surfaces, or aircraft parts) without conformal
/// voting and with it by each rule. As `parts`, the paper's unit: "misclassified aircraft
/// parts (the CAD surfaces of each part of the CAD file)". A part is one geometry
/// component of a test mesh's CAD model; its class is the vote of the faces nearest any of
/// its surfaces (their votes summed, decided by the same rule), its truth the part the
/// generator labelled it. Surfaces left out of the surface counts (no faces of their own
/// part nearest them: root caps inside the fuselage) are left out of their part's vote
/// too; a part with no surface left is counted in `left_out`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnitCounts {
    pub without_conformal: Counts,
    #[serde(deserialize_with = "nullable")]
    pub with_conformal: Option<Counts>,
    #[serde(deserialize_with = "nullable")]
    pub with_conformal_strict: Option<Counts>,
    /// Units counted.
    pub evaluated: usize,
    /// Units that could not be counted.
    pub left_out: u64,
}

impl SurfaceResults {
    /// The per-surface counts in the shape of `parts` (`evaluation.json` keeps them flat).
    pub fn per_surface(&self) -> UnitCounts {
        UnitCounts {
            without_conformal: self.without_conformal,
            with_conformal: self.with_conformal,
            with_conformal_strict: self.with_conformal_strict,
            evaluated: self.evaluated,
            left_out: self.left_out,
        }
    }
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
        // from the evaluated sets (randomised sets used to be redrawn per mesh). 6: the
        // paper's vote rule and the strict one, the counts per part, the singleton share.
        // 7: a set holds its top class unless the calibration keeps empty sets.
        "7"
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
        let compared = args
            .compare_calibrations
            .iter()
            .map(|c| {
                let cal: hangar_cad::conformal::Calibration = read_json(&ctx.workspace.join(c))?;
                conformal_results(&cal, &preds, &probs, &labels)
            })
            .collect::<Result<Vec<_>, StageError>>()?;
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
                compared,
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
        singleton_share: sets.iter().filter(|s| s.iter().filter(|&&b| b).count() == 1).count() as f64
            / sets.len().max(1) as f64,
        per_mesh_coverage: MeshCoverage {
            mean: mesh_cov.iter().sum::<f64>() / n,
            min: mesh_cov.iter().copied().fold(f64::INFINITY, f64::min).min(1.0),
            below_target: mesh_cov.iter().filter(|&&c| c < 1.0 - cal.alpha).count(),
        },
    })
}

/// The labels of the counted units (surfaces or parts) by each kind of voting, and their
/// true classes.
#[derive(Default)]
struct Labels {
    truth: Vec<usize>,
    top1: Vec<Option<usize>>,
    conformal: Vec<Option<usize>>,
    strict: Vec<Option<usize>>,
}

impl Labels {
    /// The counts of these units, `left_out` the ones not among them.
    fn unit_counts(&self, ranks: &[u32], has_conformal: bool, left_out: u64) -> Result<UnitCounts, StageError> {
        let conformal = |labels: &[Option<usize>]| -> Result<Option<Counts>, StageError> {
            Ok(if has_conformal { Some(tally(labels, &self.truth, ranks)?) } else { None })
        };
        Ok(UnitCounts {
            without_conformal: tally(&self.top1, &self.truth, ranks)?,
            with_conformal: conformal(&self.conformal)?,
            with_conformal_strict: conformal(&self.strict)?,
            evaluated: self.truth.len(),
            left_out,
        })
    }
}

/// One part's summed votes (per class) of each kind of voting, over its counted surfaces.
struct PartVotes {
    truth: usize,
    faces: u32,
    top1: Vec<u32>,
    conformal: Vec<u32>,
    strict: Vec<u32>,
}

impl PartVotes {
    fn new(truth: usize) -> Self {
        PartVotes { truth, faces: 0, top1: vec![], conformal: vec![], strict: vec![] }
    }
}

fn add_votes(sum: &mut Vec<u32>, vote: Option<&Vote>) {
    if let Some(v) = vote {
        sum.resize(sum.len().max(v.votes.len()), 0);
        for (s, x) in sum.iter_mut().zip(&v.votes) {
            *s += x;
        }
    }
}

fn label_of(v: Option<&Vote>) -> Option<usize> {
    v.and_then(|v| v.label.as_deref()).and_then(part_index)
}

/// The surface-level and part-level counts from each mesh's `cadmap` surfaces, top-1 and
/// (when the cadmap voted with prediction sets) conformal by both rules.
fn surface_results(preds: &[MeshPrediction], cadmap: &Path) -> Result<SurfaceResults, StageError> {
    let mut c = Counter::default();
    for p in preds {
        let doc: SurfacesFile = read_json(&cadmap.join(format!("{}.surfaces.json", p.stem)))?;
        c.add_mesh(doc);
    }
    c.finish()
}

/// What [`surface_results`] gathers, mesh after mesh.
#[derive(Default)]
struct Counter {
    surfaces: Labels,
    parts: Labels,
    ranks: Vec<u32>,
    has_conformal: bool,
    /// Surfaces whose nearest faces are not of their own part (a root cap inside the
    /// fuselage): no segmenter can label them from the mesh, so they are left out.
    left_out: u64,
    parts_left_out: u64,
}

impl Counter {
    fn add_mesh(&mut self, doc: SurfacesFile) {
        self.ranks = doc.refinement_rank;
        // Parts by (geometry component, part), in the order they first appear; `None`
        // while none of their surfaces is counted.
        let mut by_part: Vec<((String, usize), Option<PartVotes>)> = Vec::new();
        for s in doc.surfaces {
            let Some(t) = part_index(&s.true_part) else { continue };
            let slot = match by_part.iter().position(|(k, _)| k.0 == s.geom && k.1 == t) {
                Some(i) => i,
                None => {
                    by_part.push(((s.geom.clone(), t), None));
                    by_part.len() - 1
                }
            };
            if s.truth.label.as_deref().and_then(part_index) != Some(t) {
                self.left_out += 1;
                continue;
            }
            self.surfaces.truth.push(t);
            self.surfaces.top1.push(label_of(Some(&s.top1)));
            self.has_conformal |= s.conformal.is_some();
            self.surfaces.conformal.push(label_of(s.conformal.as_ref()));
            self.surfaces.strict.push(label_of(s.conformal_strict.as_ref()));
            let part = by_part[slot].1.get_or_insert_with(|| PartVotes::new(t));
            part.faces += s.top1.faces;
            add_votes(&mut part.top1, Some(&s.top1));
            add_votes(&mut part.conformal, s.conformal.as_ref());
            add_votes(&mut part.strict, s.conformal_strict.as_ref());
        }
        for (_, part) in by_part {
            match part {
                Some(v) => self.add_part(&v),
                None => self.parts_left_out += 1,
            }
        }
    }

    fn add_part(&mut self, v: &PartVotes) {
        let ranks = &self.ranks;
        let elect = |votes: &[u32], rule| {
            let full: Vec<u32> = (0..ranks.len()).map(|c| votes.get(c).copied().unwrap_or(0)).collect();
            decide(&full, v.faces, ranks, rule).0
        };
        self.parts.truth.push(v.truth);
        self.parts.top1.push(elect(&v.top1, VoteRule::Paper));
        self.parts.conformal.push(elect(&v.conformal, VoteRule::Paper));
        self.parts.strict.push(elect(&v.strict, VoteRule::Strict));
    }

    fn finish(self) -> Result<SurfaceResults, StageError> {
        let u = self.surfaces.unit_counts(&self.ranks, self.has_conformal, self.left_out)?;
        Ok(SurfaceResults {
            without_conformal: u.without_conformal,
            with_conformal: u.with_conformal,
            with_conformal_strict: u.with_conformal_strict,
            evaluated: u.evaluated,
            left_out: u.left_out,
            parts: Some(self.parts.unit_counts(&self.ranks, self.has_conformal, self.parts_left_out)?),
        })
    }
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
    md.push_str(&counts_table(model, &s.per_surface()));
    if let Some(p) = &s.parts {
        let _ = writeln!(
            md,
            "\nAircraft parts (each geometry component of a test mesh's CAD model, voted by the faces nearest its counted surfaces): {} evaluated, {} left out\n",
            p.evaluated, p.left_out
        );
        md.push_str(&counts_table(model, p));
    }
    md
}

/// Table 2's layout: top-1 voting, then conformal voting by the paper's and the strict rule.
fn counts_table(model: &str, u: &UnitCounts) -> String {
    let mut md =
        String::from("| model | incorrect | under-refined | over-refined | accuracy % |\n|---|---|---|---|---|\n");
    md.push_str(&row(model, &u.without_conformal));
    md.push('\n');
    for (name, c) in [("conformal", &u.with_conformal), ("conformal, strict vote", &u.with_conformal_strict)] {
        if let Some(c) = c {
            md.push_str(&row(&format!("{model} + {name}"), c));
            md.push('\n');
        }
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
