//! `uses: train`: trains the face-segmentation network on every `.obj` among the job's
//! inputs, split by base aircraft, into the job's single directory out.
//!
//! ```yaml
//! train:
//!   uses: train
//!   deps: [remesh]
//!   with: { holdout: [canard, turboprop], preset: small, epochs: 20, lr: 1e-3, seed: 0,
//!           model: gat, calibration_fraction: 0.5 }
//!   outs: ["build/model/"]
//! ```
//!
//! Arguments (all optional but `holdout`): `holdout` (base aircraft names, i.e. file-name
//! prefixes before `-v`; a list or one string), `preset` (`paper` | `cpu` | `small`, default
//! `paper`), `model` (`gat` | `gat-noaug` (the model without its augmentation layer) |
//! `gcn`, default `gat`), `features` (`xyz`, the paper's, or `xyz+normal`; see
//! `seg::features`), `class_weights` (false: inverse-frequency weighted loss when true), `epochs` (200), `lr` (1e-4),
//! `lr_decays` (15), `seed` (0), `calibration_fraction` (0.5: the share of held-out meshes
//! that validate during training and calibrate the conformal stage; the rest are test),
//! `split_seed` (the seed of the held-out side's calibration/test cut; default `seed`),
//! `face_budget` (20000 faces per mesh and step; 0 = all), `augment` (true), `cache` (a
//! workspace-relative directory for prepared graphs; none by default), `device` (`cpu`, or
//! `cuda` in a build with the `cuda` feature).
//!
//! Writes `model.safetensors`, `config.json`, `metrics.json` (see `hangar::seg`) and
//! `split.json` (`{"holdout", "train", "val", "test"}`: workspace-relative mesh paths).

use hangar_engine::exec::builtin::{Builtin, BuiltinCtx, BuiltinError};
use hangar_seg::features::Features;
use hangar_seg::model::{ModelConfig, ModelKind};
use hangar_seg::train::TrainConfig;
use hangar_seg::{augment::Aug, data};

pub struct Train;

fn err(m: impl Into<String>) -> BuiltinError {
    BuiltinError(m.into())
}

pub(crate) fn num(ctx: &BuiltinCtx, key: &str, default: f64) -> Result<f64, BuiltinError> {
    match ctx.with.get(key) {
        None | Some(serde_json::Value::Null) => Ok(default),
        Some(v) => v
            .as_f64()
            .or_else(|| v.as_str().and_then(|s| s.trim().parse().ok()))
            .ok_or_else(|| err(format!("`with.{key}` must be a number, not {v}"))),
    }
}

fn whole(ctx: &BuiltinCtx, key: &str, default: usize) -> Result<usize, BuiltinError> {
    let v = num(ctx, key, default as f64)?;
    if v < 0.0 || v.fract() != 0.0 {
        return Err(err(format!("`with.{key}` must be a whole number >= 0, got {v}")));
    }
    Ok(v as usize)
}

/// A boolean argument (`true`/`false`, or those words as text).
fn flag(ctx: &BuiltinCtx, key: &str, default: bool) -> Result<bool, BuiltinError> {
    match ctx.with.get(key) {
        None | Some(serde_json::Value::Null) => Ok(default),
        Some(v) => v
            .as_bool()
            .or_else(|| match v.as_str().map(str::trim) {
                Some("true") => Some(true),
                Some("false") => Some(false),
                _ => None,
            })
            .ok_or_else(|| err(format!("`with.{key}` must be true or false, not {v}"))),
    }
}

pub(crate) fn text<'a>(ctx: &'a BuiltinCtx, key: &str) -> Option<&'a str> {
    ctx.with.get(key).and_then(|v| v.as_str())
}

pub(crate) fn strings(v: &serde_json::Value) -> Option<Vec<String>> {
    match v {
        serde_json::Value::String(s) => Some(vec![s.clone()]),
        serde_json::Value::Array(a) => a.iter().map(|x| x.as_str().map(str::to_string)).collect(),
        _ => None,
    }
}

pub(crate) fn device(ctx: &BuiltinCtx) -> Result<candle_core::Device, BuiltinError> {
    hangar_seg::device::by_name(text(ctx, "device").unwrap_or("cpu")).map_err(|e| err(format!("`with.device`: {e}")))
}

impl Builtin for Train {
    fn name(&self) -> &'static str {
        "train"
    }

    fn version(&self) -> &'static str {
        // 2: metrics.json without per-epoch wall times (byte-reproducible).
        // 3: the GAT layer, norms and biases through fused ops (same maths, other rounding).
        // 4: the held-out side split by variant (a variant's remeshes stay together).
        "4"
    }

    fn run(&self, ctx: &mut BuiltinCtx) -> Result<(), BuiltinError> {
        let known = [
            "holdout",
            "preset",
            "model",
            "epochs",
            "lr",
            "lr_decays",
            "seed",
            "calibration_fraction",
            "face_budget",
            "augment",
            "cache",
            "device",
            "features",
            "class_weights",
            "split_seed",
        ];
        if let Some(k) = ctx.with.as_object().and_then(|o| o.keys().find(|k| !known.contains(&k.as_str())).cloned()) {
            return Err(err(format!("`train` has no argument `{k}` (it takes {})", known.join(", "))));
        }
        let holdout = ctx
            .with
            .get("holdout")
            .and_then(strings)
            .ok_or_else(|| err("`train` needs `with.holdout`: the base aircraft to hold out (names)"))?;
        // `gat-noaug` is the paper's ablation, the model without its augmentation layer, as
        // one value a `matrix:` axis can hold.
        let (kind, ablated) = match text(ctx, "model").unwrap_or("gat") {
            "gat" => (ModelKind::Gat, false),
            "gat-noaug" => (ModelKind::Gat, true),
            "gcn" => (ModelKind::Gcn, false),
            m => return Err(err(format!("`with.model` must be `gat`, `gat-noaug` or `gcn`, not `{m}`"))),
        };
        let mut mc = ModelConfig::preset(text(ctx, "preset").unwrap_or("paper"), kind).map_err(|e| err(e.0))?;
        if let Some(f) = text(ctx, "features") {
            mc.features = Features::parse(f)
                .ok_or_else(|| err(format!("`with.features` must be `xyz` or `xyz+normal`, not `{f}`")))?;
        }
        let d = TrainConfig::default();
        let augment = !ablated && flag(ctx, "augment", true)?;
        let tc = TrainConfig {
            epochs: whole(ctx, "epochs", d.epochs)?,
            lr: num(ctx, "lr", d.lr)?,
            lr_decays: whole(ctx, "lr_decays", d.lr_decays)?,
            seed: whole(ctx, "seed", 0)? as u64,
            face_budget: whole(ctx, "face_budget", d.face_budget)?,
            augment: augment.then_some(Aug::PAPER),
            class_weights: flag(ctx, "class_weights", false)?,
            ..d
        };
        if tc.epochs == 0 || tc.lr.is_nan() || tc.lr <= 0.0 {
            return Err(err("`train`: `epochs` must be >= 1 and `lr` > 0"));
        }
        let cal = num(ctx, "calibration_fraction", 0.5)?;
        let cache = text(ctx, "cache").map(|c| ctx.workspace.join(c));
        let device = device(ctx)?;
        let [(out, dir)] = ctx.outs.as_slice() else {
            return Err(err("`train` writes one directory out, e.g. outs: [\"build/model/\"]"));
        };
        let (out, dir) = (out.clone(), dir.clone());
        let meshes: Vec<String> = ctx.deps.iter().filter(|d| d.ends_with(".obj")).cloned().collect();
        if meshes.is_empty() {
            return Err(err("`train` found no `.obj` meshes among its inputs"));
        }
        // A seed sweep (`matrix: { seed: [...] }`) compares trainings on one split: give
        // `split_seed` and only the training's draws change with `seed`.
        let split_seed = whole(ctx, "split_seed", tc.seed as usize)? as u64;
        let split = data::split(&meshes, &holdout, cal, split_seed).map_err(|e| err(e.0))?;
        let load = |list: &[String]| -> Result<Vec<data::Graph>, BuiltinError> {
            list.iter()
                .map(|p| {
                    let mut g = data::load_graph(&ctx.workspace.join(p), cache.as_deref()).map_err(|e| err(e.0))?;
                    g.path = p.clone();
                    Ok(g)
                })
                .collect()
        };
        let train_set = load(&split.train)?;
        let val_set = load(&split.val)?;
        writeln!(
            ctx.log,
            "{}: {} training meshes, {} calibration (validation), {} test; held out: {}",
            ctx.job,
            split.train.len(),
            split.val.len(),
            split.test.len(),
            holdout.join(", ")
        )?;
        let trained =
            hangar_seg::train::train(&mc, &tc, &train_set, &val_set, &device, ctx.log).map_err(|e| err(e.0))?;
        hangar_seg::train::write_checkpoint(&trained, &dir).map_err(|e| err(e.0))?;
        std::fs::write(dir.join("split.json"), serde_json::to_vec_pretty(&split).map_err(|e| err(e.to_string()))?)?;
        writeln!(
            ctx.log,
            "{}: best validation accuracy {:.4} at epoch {} (majority class {:.4}) into {out}",
            ctx.job,
            trained.metrics.best_val_acc,
            trained.metrics.best_epoch + 1,
            trained.metrics.majority_val_acc
        )?;
        Ok(())
    }
}
