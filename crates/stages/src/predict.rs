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
//! `<stem>.labels.csv`, `<stem>.pred.obj` (formats in `hangar::seg`; read back by
//! `predictions`), and `summary.json` ([`PredictSummary`]):
//! `{"meshes": [{"mesh", "stem", "faces", "accuracy"}], "accuracy"}` (accuracy over the
//! faces with a part label).

use super::train::device;
use crate::{err, StageError};
use hangar_engine::exec::builtin::{args, BuiltinCtx, TypedBuiltin};
use hangar_seg::{data, predict};
use serde::{Deserialize, Serialize};

pub struct Predict;

/// Which list of the checkpoint's `split.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SplitPart {
    Train,
    Val,
    Test,
}

/// `with:` of `predict`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictArgs {
    /// The `train` stage's directory (workspace-relative).
    pub checkpoint: String,
    /// The meshes (workspace-relative paths): one or a list.
    #[serde(default, deserialize_with = "args::opt_list")]
    pub meshes: Option<Vec<String>>,
    /// Without `meshes`: this list of the checkpoint's `split.json`.
    #[serde(default)]
    pub split: Option<SplitPart>,
    /// `cpu` (default), or `cuda` in a build with the `cuda` feature.
    #[serde(default)]
    pub device: Option<String>,
}

/// `summary.json` of a `predict` folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictSummary {
    pub meshes: Vec<MeshSummary>,
    /// Accuracy over every mesh's faces that have a part label.
    pub accuracy: f64,
}

/// One predicted mesh in [`PredictSummary`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshSummary {
    /// The mesh (workspace-relative).
    pub mesh: String,
    /// The stem its files in the folder are named by.
    pub stem: String,
    pub faces: usize,
    pub accuracy: f64,
}

impl TypedBuiltin for Predict {
    type Args = PredictArgs;
    type Error = StageError;

    fn name(&self) -> &'static str {
        "predict"
    }

    fn version(&self) -> &'static str {
        // 2: the GAT layer, norms and biases through fused ops (same maths, other rounding).
        "2"
    }

    fn run(&self, args: PredictArgs, ctx: &mut BuiltinCtx) -> Result<(), StageError> {
        let ckpt = ctx.workspace.join(&args.checkpoint);
        let meshes: Vec<String> = if let Some(m) = args.meshes {
            m
        } else if let Some(which) = args.split {
            let split = ckpt.join("split.json");
            let s: data::Split = serde_json::from_slice(&std::fs::read(&split).map_err(StageError::file(&split))?)?;
            match which {
                SplitPart::Train => s.train,
                SplitPart::Val => s.val,
                SplitPart::Test => s.test,
            }
        } else {
            ctx.deps.iter().filter(|d| d.ends_with(".obj")).cloned().collect()
        };
        if meshes.is_empty() {
            return Err(err("`predict` has no meshes (give `with.meshes`, `with.split`, or `.obj` inputs)"));
        }
        let device = device(args.device.as_deref())?;
        let [(out, dir)] = ctx.outs.as_slice() else {
            return Err(err("`predict` writes one directory out, e.g. outs: [\"build/predict/\"]"));
        };
        let (out, dir) = (out.clone(), dir.clone());
        let predictor = predict::Predictor::load(&ckpt, &device)?;
        let mut seen = std::collections::BTreeSet::new();
        let mut rows = Vec::new();
        let (mut correct, mut total) = (0.0, 0usize);
        let steps = ctx.steps();
        for (i, m) in meshes.iter().enumerate() {
            ctx.cancel.check()?;
            steps.report(i, meshes.len(), "mesh");
            let g = data::load_graph(&ctx.workspace.join(m), None)?;
            let stem = g.stem();
            if !seen.insert(stem.clone()) {
                return Err(err(format!("two meshes share the file stem `{stem}`")));
            }
            let probs = predictor.probs(&g).map_err(|source| StageError::Mesh { mesh: m.clone(), source })?;
            predict::write_prediction(&g, &probs, &dir, &stem)?;
            let acc = predict::accuracy(&g, &probs);
            let n = g.labelled_faces();
            correct += acc * n as f64;
            total += n;
            rows.push(MeshSummary { mesh: m.clone(), stem, faces: g.faces.len(), accuracy: acc });
        }
        let acc = correct / total.max(1) as f64;
        let summary = PredictSummary { meshes: rows, accuracy: acc };
        crate::artefacts::write_json(&dir.join("summary.json"), &summary)?;
        writeln!(ctx.log, "{}: {} mesh(es) into {out}; face accuracy {acc:.4}", ctx.job, meshes.len())?;
        Ok(())
    }
}
