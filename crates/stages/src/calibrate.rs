//! `uses: calibrate`: conformal calibration on the calibration meshes' predictions.
//! `with: { predictions: DIR, method: aps, alpha: 0.05, class_conditional: false,
//! randomized: false, seed: 0, per_mesh: false, k_reg: N?, lambda: X?, temperature: true,
//! empty_sets: false }`
//! -> `calibration.json` in the job's directory out.
//! - `method: aps` (the default): Adaptive Prediction Sets; `per_mesh: true` calibrates
//!   with meshes as the exchangeable units ([`hangar_cad::conformal::calibrate_per_mesh`];
//!   not with `randomized` or `class_conditional`).
//! - `method: raps`: Regularized APS with temperature scaling
//!   ([`hangar_cad::conformal::raps`]): `k_reg` and `lambda` are chosen on a tuning split
//!   of the calibration meshes unless given, and `temperature: false` leaves the
//!   probabilities unscaled; `randomized` as for APS.
//! - `empty_sets: true` keeps the bare rule's empty sets (a face whose every score exceeds
//!   the threshold); by default such a face's set is its top class.

use super::predictions::{labelled_rows, read_dir};
use crate::{err, StageError};
use hangar_cad::conformal::{
    calibrate, calibrate_per_mesh, calibrate_raps, CalibrateOptions, Calibration, RapsOptions,
};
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
    /// `aps` (default) or `raps`.
    #[serde(default)]
    pub method: Option<SetMethod>,
    /// RAPS: classes ranked beyond it pay `lambda` each; default chosen on the tuning split.
    #[serde(default, deserialize_with = "args::opt")]
    pub k_reg: Option<usize>,
    /// RAPS: the penalty per class beyond `k_reg`; default chosen on the tuning split.
    #[serde(default, deserialize_with = "args::opt")]
    pub lambda: Option<f64>,
    /// RAPS: fit a temperature on the tuning split; default true.
    #[serde(default, deserialize_with = "args::opt")]
    pub temperature: Option<bool>,
    /// Leave a face whose every score exceeds the threshold with an empty set (the bare
    /// rule); default false: it gets its top class.
    #[serde(default, deserialize_with = "args::opt")]
    pub empty_sets: Option<bool>,
}

/// The set construction of `with.method`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SetMethod {
    Aps,
    Raps,
}

impl TypedBuiltin for Calibrate {
    type Args = CalibrateArgs;
    type Error = StageError;

    fn name(&self) -> &'static str {
        "calibrate"
    }

    fn version(&self) -> &'static str {
        // 2: `per_mesh`. 3: `method: raps`. 4: a set holds its top class unless `empty_sets`.
        "4"
    }

    fn run(&self, args: CalibrateArgs, ctx: &mut BuiltinCtx) -> Result<(), StageError> {
        let preds = read_dir(&ctx.workspace.join(&args.predictions))?;
        let opts = CalibrateOptions {
            alpha: args.alpha.unwrap_or(0.05),
            randomized: args.randomized.unwrap_or(false),
            class_conditional: args.class_conditional.unwrap_or(false),
            seed: Some(args.seed.unwrap_or(0)),
            empty_sets: args.empty_sets.unwrap_or(false),
        };
        let raps_only = [
            ("k_reg", args.k_reg.is_some()),
            ("lambda", args.lambda.is_some()),
            ("temperature", args.temperature.is_some()),
        ];
        let cal = if args.method == Some(SetMethod::Raps) {
            if args.per_mesh.unwrap_or(false) || opts.class_conditional {
                return Err(err("`calibrate`: `method: raps` takes neither `per_mesh` nor `class_conditional`"));
            }
            let raps = RapsOptions {
                alpha: opts.alpha,
                randomized: opts.randomized,
                seed: opts.seed,
                k_reg: args.k_reg,
                lambda: args.lambda,
                temperature: args.temperature.unwrap_or(true),
                empty_sets: opts.empty_sets,
            };
            let meshes: Vec<_> = preds.iter().map(|p| labelled_rows(std::slice::from_ref(p))).collect();
            calibrate_raps(&meshes, &raps)
        } else if let Some((name, _)) = raps_only.iter().find(|(_, given)| *given) {
            return Err(err(format!("`calibrate`: `{name}` is an option of `method: raps`")));
        } else if args.per_mesh.unwrap_or(false) {
            if opts.randomized || opts.class_conditional {
                return Err(err("`calibrate`: `per_mesh` takes neither `randomized` nor `class_conditional`"));
            }
            let meshes: Vec<_> = preds.iter().map(|p| labelled_rows(std::slice::from_ref(p))).collect();
            calibrate_per_mesh(&meshes, opts.alpha).map(|c| Calibration { empty_sets: opts.empty_sets, ..c })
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
