//! `uses: predict`: per-face class probabilities of meshes from a trained checkpoint.
//!
//! ```yaml
//! predict:
//!   uses: predict
//!   deps: [{ stage: train }, { stage: remesh, glob: "*.obj" }]
//!   with: { checkpoint: build/model/, split: test }
//!   outs: ["build/predict/"]
//! ```
//!
//! Arguments: `checkpoint` (the `train` stage's directory, workspace-relative; required);
//! the meshes are `with.meshes` (a list of workspace-relative paths) if given, else the
//! checkpoint's `split.json` list named by `with.split` (`train` | `val` | `test`) if given,
//! else every `.obj` among the job's inputs; `device` (`cpu`, or `cuda` with the feature).
//!
//! Writes into its single directory out, per mesh `<stem>`: `<stem>.probs.csv`,
//! `<stem>.labels.csv`, `<stem>.pred.obj` (formats in `hangar::seg`), and `summary.json`:
//! `{"meshes": [{"mesh", "stem", "faces", "accuracy"}], "accuracy"}` (accuracy over the
//! faces with a part label).

use super::train::{device, strings, text};
use hangar_engine::exec::builtin::{Builtin, BuiltinCtx, BuiltinError};
use hangar_seg::{data, predict};

pub struct Predict;

fn err(m: impl Into<String>) -> BuiltinError {
    BuiltinError(m.into())
}

impl Builtin for Predict {
    fn name(&self) -> &'static str {
        "predict"
    }

    fn version(&self) -> &'static str {
        // 2: the GAT layer, norms and biases through fused ops (same maths, other rounding).
        "2"
    }

    fn run(&self, ctx: &mut BuiltinCtx) -> Result<(), BuiltinError> {
        let known = ["checkpoint", "meshes", "split", "device"];
        if let Some(k) = ctx.with.as_object().and_then(|o| o.keys().find(|k| !known.contains(&k.as_str())).cloned()) {
            return Err(err(format!("`predict` has no argument `{k}` (it takes {})", known.join(", "))));
        }
        let ckpt = ctx.workspace.join(
            text(ctx, "checkpoint")
                .ok_or_else(|| err("`predict` needs `with.checkpoint` (the train stage's directory)"))?,
        );
        let meshes: Vec<String> = if let Some(v) = ctx.with.get("meshes") {
            strings(v).ok_or_else(|| err("`with.meshes` must be a list of paths"))?
        } else if let Some(which) = text(ctx, "split") {
            let s: data::Split = std::fs::read(ckpt.join("split.json"))
                .map_err(|e| err(format!("{}: {e}", ckpt.join("split.json").display())))
                .and_then(|b| serde_json::from_slice(&b).map_err(|e| err(e.to_string())))?;
            match which {
                "train" => s.train,
                "val" => s.val,
                "test" => s.test,
                w => return Err(err(format!("`with.split` must be train, val or test, not `{w}`"))),
            }
        } else {
            ctx.deps.iter().filter(|d| d.ends_with(".obj")).cloned().collect()
        };
        if meshes.is_empty() {
            return Err(err("`predict` has no meshes (give `with.meshes`, `with.split`, or `.obj` inputs)"));
        }
        let device = device(ctx)?;
        let [(out, dir)] = ctx.outs.as_slice() else {
            return Err(err("`predict` writes one directory out, e.g. outs: [\"build/predict/\"]"));
        };
        let (out, dir) = (out.clone(), dir.clone());
        let predictor = predict::Predictor::load(&ckpt, &device).map_err(|e| err(e.0))?;
        let mut seen = std::collections::BTreeSet::new();
        let mut rows = Vec::new();
        let (mut correct, mut total) = (0.0, 0usize);
        for m in &meshes {
            let g = data::load_graph(&ctx.workspace.join(m), None).map_err(|e| err(e.0))?;
            let stem = g.stem();
            if !seen.insert(stem.clone()) {
                return Err(err(format!("two meshes share the file stem `{stem}`")));
            }
            let probs = predictor.probs(&g).map_err(|e| err(format!("{m}: {}", e.0)))?;
            predict::write_prediction(&g, &probs, &dir, &stem).map_err(|e| err(e.0))?;
            let acc = predict::accuracy(&g, &probs);
            let n = g.labelled_faces();
            correct += acc * n as f64;
            total += n;
            rows.push(serde_json::json!({"mesh": m, "stem": stem, "faces": g.faces.len(), "accuracy": acc}));
        }
        let acc = correct / total.max(1) as f64;
        let summary = serde_json::json!({"meshes": rows, "accuracy": acc});
        std::fs::write(dir.join("summary.json"), serde_json::to_vec_pretty(&summary).map_err(|e| err(e.to_string()))?)?;
        writeln!(ctx.log, "{}: {} mesh(es) into {out}; face accuracy {acc:.4}", ctx.job, meshes.len())?;
        Ok(())
    }
}
