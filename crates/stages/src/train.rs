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
//! `gcn` | `pointnet2` | `pointmlp`, default `gat`), `features` (`xyz`, the paper's, or `xyz+normal`; see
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

use crate::{err, StageError};
use hangar_engine::exec::builtin::{args, BuiltinCtx, TypedBuiltin};
use hangar_seg::features::Features;
use hangar_seg::model::{ModelConfig, ModelKind};
use hangar_seg::train::TrainConfig;
use hangar_seg::{augment::Aug, data};

pub struct Train;

/// `train`'s `with.model`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrainModel {
    /// The paper's network.
    #[default]
    Gat,
    /// The paper's ablation, the model without its augmentation layer, as one value a
    /// `matrix:` axis can hold.
    GatNoaug,
    /// The naive GCN baseline.
    Gcn,
    /// PointNet++ on the vertices.
    Pointnet2,
    /// PointMLP on the vertices.
    Pointmlp,
}

/// `with:` of `train` (the module doc has the defaults' reasons).
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainArgs {
    /// Base aircraft held out (file-name prefixes before `-v`): a list or one name.
    #[serde(deserialize_with = "args::list")]
    pub holdout: Vec<String>,
    /// `paper` | `cpu` | `small`; default `paper`.
    #[serde(default)]
    pub preset: Option<String>,
    /// Default `gat`.
    #[serde(default)]
    pub model: Option<TrainModel>,
    /// Default that of `TrainConfig`.
    #[serde(default, deserialize_with = "args::opt")]
    pub epochs: Option<usize>,
    #[serde(default, deserialize_with = "args::opt")]
    pub lr: Option<f64>,
    #[serde(default, deserialize_with = "args::opt")]
    pub lr_decays: Option<usize>,
    /// Default 0.
    #[serde(default, deserialize_with = "args::opt")]
    pub seed: Option<u64>,
    /// Default 0.5.
    #[serde(default, deserialize_with = "args::opt")]
    pub calibration_fraction: Option<f64>,
    #[serde(default, deserialize_with = "args::opt")]
    pub face_budget: Option<usize>,
    /// Default true.
    #[serde(default, deserialize_with = "args::opt")]
    pub augment: Option<bool>,
    /// A workspace-relative directory for prepared graphs.
    #[serde(default)]
    pub cache: Option<String>,
    /// `cpu` (default), or `cuda` in a build with the `cuda` feature.
    #[serde(default)]
    pub device: Option<String>,
    /// `xyz` or `xyz+normal`; default the preset's.
    #[serde(default)]
    pub features: Option<String>,
    /// Default false.
    #[serde(default, deserialize_with = "args::opt")]
    pub class_weights: Option<bool>,
    /// Default `seed`.
    #[serde(default, deserialize_with = "args::opt")]
    pub split_seed: Option<u64>,
}

/// The device named by `with.device` (`None`: the CPU).
pub(crate) fn device(name: Option<&str>) -> Result<candle_core::Device, StageError> {
    hangar_seg::device::by_name(name.unwrap_or("cpu")).map_err(StageError::Device)
}

impl TypedBuiltin for Train {
    type Args = TrainArgs;
    type Error = StageError;

    fn name(&self) -> &'static str {
        "train"
    }

    fn version(&self) -> &'static str {
        // 2: metrics.json without per-epoch wall times (byte-reproducible).
        // 3: the GAT layer, norms and biases through fused ops (same maths, other rounding).
        // 4: the held-out side split by variant (a variant's remeshes stay together).
        // 5: the GCN baseline as Kipf & Welling's node classifier (`vertex_sum` readout).
        // 6: PointMLP's `cpu` preset with its full-resolution path at the authors' widths.
        // 7: ReLUs and the face pooling through fused ops (same forward, other rounding of
        // the gradients).
        "7"
    }

    fn run(&self, args: TrainArgs, ctx: &mut BuiltinCtx) -> Result<(), StageError> {
        let (mc, tc) = configs(&args)?;
        let holdout = args.holdout;
        let cal = args.calibration_fraction.unwrap_or(0.5);
        let cache = args.cache.as_ref().map(|c| ctx.workspace.join(c));
        let device = device(args.device.as_deref())?;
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
        let split_seed = args.split_seed.unwrap_or(tc.seed);
        let split = data::split(&meshes, &holdout, cal, split_seed)?;
        let train_set = load_graphs(ctx, cache.as_deref(), &split.train)?;
        let val_set = load_graphs(ctx, cache.as_deref(), &split.val)?;
        writeln!(
            ctx.log,
            "{}: {} training meshes, {} calibration (validation), {} test; held out: {}",
            ctx.job,
            split.train.len(),
            split.val.len(),
            split.test.len(),
            holdout.join(", ")
        )?;
        let cancel = ctx.cancel.clone();
        let stop = move || cancel.is_cancelled();
        let steps = ctx.steps();
        steps.report(0, tc.epochs, "epoch");
        let mut on = |e: hangar_seg::train::TrainEvent| {
            if let hangar_seg::train::TrainEvent::Epoch(m) = e {
                steps.report(m.epoch + 1, tc.epochs, "epoch");
            }
        };
        let trained = hangar_seg::train::train_until(&mc, &tc, &train_set, &val_set, &device, ctx.log, &mut on, &stop)?;
        hangar_seg::train::write_checkpoint(&trained, &dir)?;
        std::fs::write(dir.join("split.json"), serde_json::to_vec_pretty(&split)?)?;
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

/// The model and training configurations `with:` asks for: the preset's model (its
/// features replaced when given), `TrainConfig`'s defaults under the given values.
fn configs(args: &TrainArgs) -> Result<(ModelConfig, TrainConfig), StageError> {
    let (kind, ablated) = match args.model.unwrap_or_default() {
        TrainModel::Gat => (ModelKind::Gat, false),
        TrainModel::GatNoaug => (ModelKind::Gat, true),
        TrainModel::Gcn => (ModelKind::Gcn, false),
        TrainModel::Pointnet2 => (ModelKind::PointNet2, false),
        TrainModel::Pointmlp => (ModelKind::PointMlp, false),
    };
    let mut mc = ModelConfig::preset(args.preset.as_deref().unwrap_or("paper"), kind)?;
    if let Some(f) = &args.features {
        mc.features = Features::parse(f)
            .ok_or_else(|| err(format!("`with.features` must be `xyz` or `xyz+normal`, not `{f}`")))?;
    }
    let d = TrainConfig::default();
    let augment = !ablated && args.augment.unwrap_or(true);
    let tc = TrainConfig {
        epochs: args.epochs.unwrap_or(d.epochs),
        lr: args.lr.unwrap_or(d.lr),
        lr_decays: args.lr_decays.unwrap_or(d.lr_decays),
        seed: args.seed.unwrap_or(0),
        face_budget: args.face_budget.unwrap_or(d.face_budget),
        augment: augment.then_some(Aug::PAPER),
        class_weights: args.class_weights.unwrap_or(false),
        ..d
    };
    if tc.epochs == 0 || tc.lr.is_nan() || tc.lr <= 0.0 {
        return Err(err("`train`: `epochs` must be >= 1 and `lr` > 0"));
    }
    Ok((mc, tc))
}

/// The graphs of the workspace-relative meshes `list`, in order, through the prepared-graph
/// `cache` when there is one; each keeps its workspace-relative path.
fn load_graphs(
    ctx: &BuiltinCtx,
    cache: Option<&std::path::Path>,
    list: &[String],
) -> Result<Vec<data::Graph>, StageError> {
    list.iter()
        .map(|p| {
            let mut g = data::load_graph(&ctx.workspace.join(p), cache)?;
            g.path = p.clone();
            Ok(g)
        })
        .collect()
}
