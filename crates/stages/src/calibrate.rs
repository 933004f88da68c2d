//! `uses: calibrate`: APS calibration on the calibration meshes' predictions.
//! `with: { predictions: DIR, alpha: 0.05, class_conditional: false, randomized: false,
//! seed: 0, per_mesh: false }` -> `calibration.json` in the job's directory out.
//! `per_mesh: true` calibrates with meshes as the exchangeable units
//! ([`hangar_cad::conformal::calibrate_per_mesh`]; not with the other two options).

use super::predictions::{labelled_rows, read_dir};
use crate::{err, StageError};
use hangar_cad::conformal::{calibrate, calibrate_per_mesh, CalibrateOptions};
use hangar_engine::exec::builtin::{args, BuiltinCtx, TypedBuiltin};

pub struct Calibrate;

/// `with:` of `calibrate`.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrateArgs {
    /// A `predict` stage's folder (workspace-relative).
    pub predictions: String,
    /// Miscoverage; default 0.05.
    #[serde(default, deserialize_with = "args::opt")]
    pub alpha: Option<f64>,
    /// Default false.
    #[serde(default, deserialize_with = "args::opt")]
    pub class_conditional: Option<bool>,
    /// Default false.
    #[serde(default, deserialize_with = "args::opt")]
    pub randomized: Option<bool>,
    /// Seed of the randomised sets; default 0.
    #[serde(default, deserialize_with = "args::opt")]
    pub seed: Option<u64>,
    /// Meshes as the exchangeable units; default false.
    #[serde(default, deserialize_with = "args::opt")]
    pub per_mesh: Option<bool>,
}

impl TypedBuiltin for Calibrate {
    type Args = CalibrateArgs;
    type Error = StageError;

    fn name(&self) -> &'static str {
        "calibrate"
    }

    fn version(&self) -> &'static str {
        // 2: `per_mesh`.
        "2"
    }

    fn run(&self, args: CalibrateArgs, ctx: &mut BuiltinCtx) -> Result<(), StageError> {
        let preds = read_dir(&ctx.workspace.join(&args.predictions))?;
        let opts = CalibrateOptions {
            alpha: args.alpha.unwrap_or(0.05),
            randomized: args.randomized.unwrap_or(false),
            class_conditional: args.class_conditional.unwrap_or(false),
            seed: Some(args.seed.unwrap_or(0)),
        };
        let cal = if args.per_mesh.unwrap_or(false) {
            if opts.randomized || opts.class_conditional {
                return Err(err("`calibrate`: `per_mesh` takes neither `randomized` nor `class_conditional`"));
            }
            let meshes: Vec<_> = preds.iter().map(|p| labelled_rows(std::slice::from_ref(p))).collect();
            calibrate_per_mesh(&meshes, opts.alpha)
        } else {
            let (probs, labels) = labelled_rows(&preds);
            calibrate(&probs, &labels, &opts)
        }?;
        for warning in &cal.warnings {
            writeln!(ctx.log, "warning: {warning}")?;
        }
        let [(_, out)] = ctx.outs.as_slice() else {
            return Err(err("`calibrate` writes one directory out"));
        };
        std::fs::create_dir_all(out)?;
        std::fs::write(out.join("calibration.json"), serde_json::to_vec_pretty(&cal).unwrap_or_default())?;
        writeln!(ctx.log, "{}: {} faces of {} meshes, threshold {:?}", ctx.job, cal.n, preds.len(), cal.threshold)?;
        Ok(())
    }
}
