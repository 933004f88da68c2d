//! `uses: evaluate`: the paper's tables for one model's test predictions.
//! `with: { predictions: DIR, cadmap: DIR, calibration: FILE?, model: NAME, seed: N? }` ->
//! `evaluation.json` and `evaluation.md`: face-level top-1 accuracy (per mesh and over the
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

use super::predictions::{labelled_rows, read_dir, top1_sets};
use hangar_cad::cad::{tally, RefinementCounts};
use hangar_engine::exec::builtin::{Builtin, BuiltinCtx, BuiltinError};
use hangar_geometry::variants::PARTS;
use std::fmt::Write as _;

pub struct Evaluate;

fn err(m: impl Into<String>) -> BuiltinError {
    BuiltinError(m.into())
}

fn part_index(name: &str) -> Option<usize> {
    PARTS.iter().position(|p| *p == name)
}

/// `with.seed`: a whole number >= 0, as a number or its text; `None` when absent or null.
fn seed(w: &serde_json::Value) -> Result<Option<u64>, BuiltinError> {
    let bad = |v: &serde_json::Value| err(format!("`with.seed` must be a whole number >= 0, not {v}"));
    match w.get("seed") {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(serde_json::Value::Number(n)) => n.as_u64().map(Some).ok_or_else(|| bad(&w["seed"])),
        Some(serde_json::Value::String(s)) => s.trim().parse::<u64>().map(Some).map_err(|_| bad(&w["seed"])),
        Some(v) => Err(bad(v)),
    }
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

impl Builtin for Evaluate {
    fn name(&self) -> &'static str {
        "evaluate"
    }

    fn version(&self) -> &'static str {
        // 2: `seed` and `test_meshes` in evaluation.json. 3: per-mesh coverage. 4: surfaces
        // whose own part's faces are not nearest them are left out. 5: per-mesh coverage
        // from the evaluated sets (randomised sets used to be redrawn per mesh).
        "5"
    }

    fn run(&self, ctx: &mut BuiltinCtx) -> Result<(), BuiltinError> {
        let w = ctx.with;
        let text = |k: &str| w.get(k).and_then(|v| v.as_str()).map(str::to_string);
        let preds = read_dir(
            &ctx.workspace.join(text("predictions").ok_or_else(|| err("`evaluate` needs `with.predictions`"))?),
        )?;
        let cadmap = ctx.workspace.join(text("cadmap").ok_or_else(|| err("`evaluate` needs `with.cadmap`"))?);
        let model = text("model").unwrap_or_else(|| "model".into());
        let seed = seed(w)?;
        // Face level.
        let mut confusion = vec![vec![0u64; PARTS.len()]; PARTS.len()];
        let mut per_mesh = Vec::new();
        for p in &preds {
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
            per_mesh.push(serde_json::json!({ "mesh": p.stem, "faces": n, "accuracy": ok as f64 / n.max(1) as f64 }));
        }
        let total: u64 = confusion.iter().flatten().sum();
        let correct: u64 = (0..PARTS.len()).map(|i| confusion[i][i]).sum();
        let accuracy = correct as f64 / total.max(1) as f64;
        let (probs, labels) = labelled_rows(&preds);
        let conformal = match text("calibration") {
            None => serde_json::Value::Null,
            Some(c) => {
                let path = ctx.workspace.join(c);
                let cal: hangar_cad::conformal::Calibration =
                    serde_json::from_slice(&std::fs::read(&path).map_err(|e| err(format!("{}: {e}", path.display())))?)
                        .map_err(|e| err(format!("{}: {e}", path.display())))?;
                let sets = hangar_cad::conformal::prediction_sets(&cal, &probs).map_err(|e| err(e.to_string()))?;
                // Each test mesh's own coverage: its faces are not exchangeable with another
                // mesh's, so the face-level figure can hide meshes far below 1 - alpha. The
                // rows of `sets` are the meshes' labelled faces, mesh after mesh.
                let mut mesh_cov = Vec::new();
                let mut start = 0;
                for p in &preds {
                    let n = p.probs.iter().zip(&p.labels).filter(|(_, &l)| l >= 0).count();
                    if n > 0 {
                        let (s, l) = (&sets[start..start + n], &labels[start..start + n]);
                        mesh_cov.push(hangar_cad::conformal::coverage(s, l).map_err(|e| err(e.to_string()))?);
                    }
                    start += n;
                }
                let n = mesh_cov.len().max(1) as f64;
                serde_json::json!({
                    "alpha": cal.alpha, "method": cal.method,
                    "coverage": hangar_cad::conformal::coverage(&sets, &labels).map_err(|e| err(e.to_string()))?,
                    "mean_set_size": hangar_cad::conformal::mean_set_size(&sets).map_err(|e| err(e.to_string()))?,
                    "per_mesh_coverage": {
                        "mean": mesh_cov.iter().sum::<f64>() / n,
                        "min": mesh_cov.iter().copied().fold(f64::INFINITY, f64::min).min(1.0),
                        "below_target": mesh_cov.iter().filter(|&&c| c < 1.0 - cal.alpha).count(),
                    },
                })
            }
        };
        // Surface level.
        let (mut top_labels, mut conf_labels, mut truth) = (Vec::new(), Vec::new(), Vec::new());
        let mut ranks: Vec<u32> = Vec::new();
        let mut has_conformal = false;
        // Surfaces whose nearest faces are not of their own part (a root cap inside the
        // fuselage): no segmenter can label them from the mesh, so they are left out.
        let mut left_out = 0u64;
        for p in &preds {
            let path = cadmap.join(format!("{}.surfaces.json", p.stem));
            let doc: serde_json::Value =
                serde_json::from_slice(&std::fs::read(&path).map_err(|e| err(format!("{}: {e}", path.display())))?)
                    .map_err(|e| err(format!("{}: {e}", path.display())))?;
            ranks = doc["refinement_rank"]
                .as_array()
                .map(|a| a.iter().filter_map(|x| x.as_u64().map(|v| v as u32)).collect())
                .unwrap_or_default();
            for s in doc["surfaces"].as_array().cloned().unwrap_or_default() {
                let Some(t) = s["true_part"].as_str().and_then(part_index) else { continue };
                if s.get("truth").is_some_and(|v| v["label"].as_str().and_then(part_index) != Some(t)) {
                    left_out += 1;
                    continue;
                }
                truth.push(t);
                top_labels.push(s["top1"]["label"].as_str().and_then(part_index));
                has_conformal |= !s["conformal"].is_null();
                conf_labels.push(s["conformal"]["label"].as_str().and_then(part_index));
            }
        }
        let top = tally(&top_labels, &truth, &ranks).map_err(|e| err(e.to_string()))?;
        let conf = if has_conformal {
            Some(tally(&conf_labels, &truth, &ranks).map_err(|e| err(e.to_string()))?)
        } else {
            None
        };
        let doc = serde_json::json!({
            "model": model,
            "seed": seed,
            "test_meshes": preds.iter().map(|p| p.stem.as_str()).collect::<Vec<_>>(),
            "faces": { "accuracy": accuracy, "per_mesh": per_mesh, "confusion": confusion, "classes": PARTS, "conformal": conformal },
            "surfaces": { "without_conformal": top, "with_conformal": conf, "evaluated": truth.len(), "left_out": left_out },
        });
        let [(_, out)] = ctx.outs.as_slice() else { return Err(err("`evaluate` writes one directory out")) };
        std::fs::create_dir_all(out)?;
        std::fs::write(out.join("evaluation.json"), serde_json::to_vec_pretty(&doc).unwrap_or_default())?;
        let seed_note = seed.map(|s| format!(", seed {s}")).unwrap_or_default();
        let mut md = format!(
            "# Evaluation: {model}{seed_note}\n\nFace-level top-1 accuracy over {} test meshes: {:.2} %\n\n",
            preds.len(),
            accuracy * 100.0
        );
        let _ = writeln!(
            md,
            "CAD surfaces: {} evaluated, {left_out} left out (no faces of their own part nearest them, e.g. root caps inside the fuselage)\n",
            truth.len()
        );
        md.push_str("| model | incorrect | under-refined | over-refined | accuracy % |\n|---|---|---|---|---|\n");
        md.push_str(&row(&model, &top));
        md.push('\n');
        if let Some(c) = &conf {
            md.push_str(&row(&format!("{model} + conformal"), c));
            md.push('\n');
        }
        std::fs::write(out.join("evaluation.md"), md)?;
        writeln!(ctx.log, "{}: face accuracy {:.3}, {} surfaces", ctx.job, accuracy, truth.len())?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn a_seed_is_a_whole_number_or_its_text() {
        assert_eq!(seed(&json!({})).unwrap(), None);
        assert_eq!(seed(&json!({"seed": null})).unwrap(), None);
        assert_eq!(seed(&json!({"seed": 3})).unwrap(), Some(3));
        assert_eq!(seed(&json!({"seed": " 12 "})).unwrap(), Some(12));
        for bad in [json!(-1), json!(1.5), json!("one"), json!([1])] {
            let e = seed(&json!({ "seed": bad })).unwrap_err().0;
            assert!(e.contains("`with.seed`"), "{e}");
        }
    }
}
