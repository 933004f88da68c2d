//! `uses: calibrate`: APS calibration on the calibration meshes' predictions.
//! `with: { predictions: DIR, alpha: 0.05, class_conditional: false, randomized: false,
//! seed: 0, per_mesh: false }` -> `calibration.json` in the job's directory out.
//! `per_mesh: true` calibrates with meshes as the exchangeable units
//! ([`hangar_cad::conformal::calibrate_per_mesh`]; not with the other two options).

use super::predictions::{labelled_rows, read_dir};
use hangar_cad::conformal::{calibrate, calibrate_per_mesh, CalibrateOptions};
use hangar_engine::exec::builtin::{Builtin, BuiltinCtx, BuiltinError};

pub struct Calibrate;

impl Builtin for Calibrate {
    fn name(&self) -> &'static str {
        "calibrate"
    }

    fn version(&self) -> &'static str {
        // 2: `per_mesh`.
        "2"
    }

    fn run(&self, ctx: &mut BuiltinCtx) -> Result<(), BuiltinError> {
        let w = ctx.with;
        let dir = w
            .get("predictions")
            .and_then(|v| v.as_str())
            .ok_or_else(|| BuiltinError("`calibrate` needs `with.predictions` (a predict stage's folder)".into()))?;
        let b = |k: &str| w.get(k).map(|v| v.as_bool().unwrap_or(v.as_str() == Some("true"))).unwrap_or(false);
        let num = |k: &str, d: f64| {
            w.get(k).and_then(|v| v.as_f64().or_else(|| v.as_str().and_then(|s| s.parse().ok()))).unwrap_or(d)
        };
        let preds = read_dir(&ctx.workspace.join(dir))?;
        let opts = CalibrateOptions {
            alpha: num("alpha", 0.05),
            randomized: b("randomized"),
            class_conditional: b("class_conditional"),
            seed: Some(num("seed", 0.0) as u64),
        };
        let cal = if b("per_mesh") {
            if opts.randomized || opts.class_conditional {
                return Err(BuiltinError(
                    "`calibrate`: `per_mesh` takes neither `randomized` nor `class_conditional`".into(),
                ));
            }
            let meshes: Vec<_> = preds.iter().map(|p| labelled_rows(std::slice::from_ref(p))).collect();
            calibrate_per_mesh(&meshes, opts.alpha)
        } else {
            let (probs, labels) = labelled_rows(&preds);
            calibrate(&probs, &labels, &opts)
        }
        .map_err(|e| BuiltinError(e.to_string()))?;
        for warning in &cal.warnings {
            writeln!(ctx.log, "warning: {warning}")?;
        }
        let [(_, out)] = ctx.outs.as_slice() else {
            return Err(BuiltinError("`calibrate` writes one directory out".into()));
        };
        std::fs::create_dir_all(out)?;
        std::fs::write(out.join("calibration.json"), serde_json::to_vec_pretty(&cal).unwrap_or_default())?;
        writeln!(ctx.log, "{}: {} faces of {} meshes, threshold {:?}", ctx.job, cal.n, preds.len(), cal.threshold)?;
        Ok(())
    }
}
