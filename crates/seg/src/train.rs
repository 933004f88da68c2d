//! Training: cross entropy over (a budget of) labelled faces plus `gamma * sum_i ||I - A_i
//! A_i^T||^2` over the T-Net matrices; Adam (candle's AdamW with no weight decay) with a
//! staircase learning-rate decay (`lr * decay^k`, k stepping up `lr_decays` times at equal
//! intervals of the run); the scheduled augmentation; one mesh per step, meshes shuffled
//! each epoch; validation every epoch; the best validation epoch's weights kept.
//! Deterministic on CPU given the seed (every random draw comes from [`Rng`]).

use super::augment::{augment, Aug};
use super::data::Graph;
use super::features::Features;
use super::layers::{node_features, FacesT, GraphT, Mode};
use super::model::{Model, ModelConfig};
use super::params::Params;
use super::rng::Rng;
use super::{Result, SegError};
use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use hangar_util::part::Part;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;
use std::time::Instant;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TrainConfig {
    pub epochs: usize,
    pub lr: f64,
    /// How many times the learning rate is multiplied by `lr_decay` over the run.
    pub lr_decays: usize,
    pub lr_decay: f64,
    /// Weight of the T-Net regularisers.
    pub gamma: f64,
    pub seed: u64,
    /// At most this many faces per mesh enter the loss of a step (sampled without
    /// replacement); 0 means all.
    pub face_budget: usize,
    /// Augmentation targets (reached at the last epoch); `None` for no augmentation.
    pub augment: Option<Aug>,
    /// Weigh each face's loss by the inverse frequency of its class in the training set
    /// (normalised so the mean weight over the training faces is 1), so the rare engines
    /// and stabilizers count as much as the fuselage and wings.
    #[serde(default)]
    pub class_weights: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            epochs: 200,
            lr: 1e-4,
            lr_decays: 15,
            lr_decay: 0.65,
            gamma: 0.1,
            seed: 0,
            face_budget: 20_000,
            augment: Some(Aug::PAPER),
            class_weights: false,
        }
    }
}

impl TrainConfig {
    /// The learning rate of `epoch` (staircase).
    pub fn lr_at(&self, epoch: usize) -> f64 {
        let k = (epoch * (self.lr_decays + 1)).checked_div(self.epochs).unwrap_or(0).min(self.lr_decays);
        self.lr * self.lr_decay.powi(k as i32)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EpochMetrics {
    pub epoch: usize,
    pub lr: f64,
    pub train_loss: f64,
    pub train_acc: f64,
    pub val_loss: f64,
    pub val_acc: f64,
    /// Wall time of the epoch (training and validation). Not written to metrics.json: a
    /// run's outputs must be byte-identical for identical inputs (the job log has it).
    #[serde(skip)]
    pub seconds: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Metrics {
    pub epochs: Vec<EpochMetrics>,
    pub best_epoch: usize,
    pub best_val_acc: f64,
    /// The accuracy of always predicting the validation set's most common class.
    pub majority_val_acc: f64,
    pub parameters: usize,
}

/// A checkpoint's `config.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Checkpoint {
    pub model: ModelConfig,
    pub train: TrainConfig,
    pub classes: Vec<String>,
    pub best_epoch: usize,
    pub best_val_acc: f64,
}

/// A mesh ready for steps: its graph tensors and its labelled faces.
pub struct Prepared<'a> {
    pub graph: &'a Graph,
    pub gt: GraphT,
    pub labelled: Vec<usize>,
}

impl<'a> Prepared<'a> {
    pub fn new(graph: &'a Graph, dtype: DType, device: &Device) -> Result<Prepared<'a>> {
        let labelled = (0..graph.faces.len()).filter(|&f| graph.labels[f] >= 0).collect();
        Ok(Prepared { graph, gt: GraphT::new(graph, dtype, device)?, labelled })
    }
}

/// What a step's loss is made of besides the faces: the node features, the T-Net weight
/// and the class weights (`[classes]`, none for plain cross entropy).
pub struct LossSpec<'a> {
    pub features: Features,
    pub gamma: f64,
    pub class_weights: Option<&'a Tensor>,
}

/// Loss, correct count and face count of one forward pass over `faces` of `p`.
#[allow(clippy::too_many_arguments)]
pub fn step_loss(
    model: &Model,
    p: &Prepared,
    pos: &[[f32; 3]],
    faces: &[usize],
    spec: &LossSpec,
    mode: &mut Mode,
    dtype: DType,
    device: &Device,
) -> Result<(Tensor, usize)> {
    let x = node_features(spec.features, pos, &p.graph.faces, dtype, device)?;
    let ft = FacesT::new(p.graph, Some(faces), device)?;
    let targets: Vec<u32> = faces.iter().map(|&f| p.graph.labels[f] as u32).collect();
    let targets = Tensor::from_vec(targets, faces.len(), device)?;
    let (logits, mats) = model.forward(&x, pos, &p.gt, &ft, mode)?;
    let mut loss = match spec.class_weights {
        None => candle_nn::loss::cross_entropy(&logits, &targets)?,
        Some(w) => {
            // sum_f w[y_f] * -log p_f(y_f) / sum_f w[y_f]
            let w = w.index_select(&targets, 0)?;
            let logp = candle_nn::ops::log_softmax(&logits, 1)?.gather(&targets.unsqueeze(1)?, 1)?.squeeze(1)?;
            ((logp * &w)?.sum_all()? / w.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?)?.neg()?
        }
    };
    let gamma = spec.gamma;
    for a in &mats {
        loss = (loss + (super::layers::tnet_regulariser(a)? * gamma)?)?;
    }
    let pred = logits.argmax(1)?;
    let correct = pred.eq(&targets)?.to_dtype(DType::F64)?.sum_all()?.to_scalar::<f64>()? as usize;
    Ok((loss, correct))
}

/// Mean loss (plain cross entropy) and accuracy over every labelled face of `set` (no
/// dropout, no augmentation).
pub fn evaluate(
    model: &Model,
    set: &[Prepared],
    features: Features,
    gamma: f64,
    dtype: DType,
    device: &Device,
) -> Result<(f64, f64)> {
    let spec = LossSpec { features, gamma, class_weights: None };
    let (mut loss, mut correct, mut total) = (0.0, 0usize, 0usize);
    for p in set {
        if p.labelled.is_empty() {
            continue;
        }
        let (l, c) = step_loss(model, p, &p.graph.pos, &p.labelled, &spec, &mut Mode::eval(), dtype, device)?;
        loss += l.to_dtype(DType::F64)?.to_scalar::<f64>()? * p.labelled.len() as f64;
        correct += c;
        total += p.labelled.len();
    }
    let t = total.max(1) as f64;
    Ok((loss / t, correct as f64 / t))
}

fn class_counts(set: &[&Graph]) -> [usize; 4] {
    let mut n = [0usize; 4];
    for g in set {
        for &l in &g.labels {
            if (0..4).contains(&l) {
                n[l as usize] += 1;
            }
        }
    }
    n
}

fn majority(set: &[&Graph]) -> f64 {
    let n = class_counts(set);
    let t: usize = n.iter().sum();
    n.iter().copied().max().unwrap_or(0) as f64 / t.max(1) as f64
}

/// Inverse class frequencies over `set`, scaled so the mean weight over its labelled faces
/// is 1 (`total / (classes present * count)`); 0 for a class absent from it.
pub fn balanced_weights(set: &[&Graph]) -> [f64; 4] {
    let n = class_counts(set);
    let total: usize = n.iter().sum();
    let present = n.iter().filter(|&&c| c > 0).count().max(1);
    n.map(|c| if c == 0 { 0.0 } else { total as f64 / (present * c) as f64 })
}

/// What [`train`] returns: the trained store (best epoch's weights), the model and metrics.
pub struct Trained {
    pub params: Params,
    pub model: Model,
    pub metrics: Metrics,
    pub checkpoint: Checkpoint,
}

/// What [`train_with`] reports to its caller as it goes (to draw progress, say).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrainEvent<'a> {
    /// Training step `step` (1-based) of `steps` in `epoch` (0-based) of `epochs` is done;
    /// `loss` and `acc` are the epoch's running means over its faces so far.
    Step { epoch: usize, epochs: usize, step: usize, steps: usize, loss: f64, acc: f64 },
    /// An epoch is done, validation included (reported before its log line is written).
    Epoch(&'a EpochMetrics),
}

/// Trains `mc` on `train_set`, validating on `val_set` each epoch; progress lines go to
/// `log`. Runs in f32 on `device`.
pub fn train(
    mc: &ModelConfig,
    tc: &TrainConfig,
    train_set: &[Graph],
    val_set: &[Graph],
    device: &Device,
    log: &mut (dyn Write + Send),
) -> Result<Trained> {
    train_with(mc, tc, train_set, val_set, device, log, &mut |_| {})
}

/// [`train`], calling `on` after every step and every epoch.
pub fn train_with(
    mc: &ModelConfig,
    tc: &TrainConfig,
    train_set: &[Graph],
    val_set: &[Graph],
    device: &Device,
    log: &mut (dyn Write + Send),
    on: &mut (dyn FnMut(TrainEvent) + Send),
) -> Result<Trained> {
    train_until(mc, tc, train_set, val_set, device, log, on, &|| false)
}

/// The error [`train_until`] returns when `stop` asked it to.
pub const STOPPED: &str = "training stopped on request";

/// [`train_with`], asking `stop` before every step and every validation: when it says
/// yes, training ends with [`STOPPED`] within one step (a run's ^C must not wait for the
/// remaining epochs).
#[allow(clippy::too_many_arguments)]
pub fn train_until(
    mc: &ModelConfig,
    tc: &TrainConfig,
    train_set: &[Graph],
    val_set: &[Graph],
    device: &Device,
    log: &mut (dyn Write + Send),
    on: &mut (dyn FnMut(TrainEvent) + Send),
    stop: &(dyn Fn() -> bool + Sync),
) -> Result<Trained> {
    // On a worker of a rayon pool of its own (as many threads as the pool it is called
    // from), where the fused ops and matrix products spread their work: called from any
    // other thread, each of them handed its work to the pool's threads and slept until
    // they were done, two wake-ups a parallel op. `hangar bench train`: 0.50-0.52 ->
    // 0.42-0.44 s an epoch (small preset), 1.03-1.06 -> 0.94-0.98 (cpu), 0.55 -> 0.41
    // (pointnet2); the same weights, byte for byte. Its own pool, not the global one: a
    // worker of a shared pool waiting inside one training may pick up a second training
    // injected into it and run it to the end before going on with its own.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(rayon::current_num_threads())
        .thread_name(|i| format!("train-{i}"))
        .build()
        .map_err(|e| SegError(format!("cannot start the training's threads: {e}")))?;
    pool.install(|| {
        if train_set.iter().all(|g| g.labelled_faces() == 0) {
            return Err(SegError("no labelled faces to train on".into()));
        }
        let dtype = DType::F32;
        let mut params = Params::new(tc.seed, dtype, device.clone());
        let model = Model::new(&mut params, mc)?;
        let tr: Vec<Prepared> = train_set.iter().map(|g| Prepared::new(g, dtype, device)).collect::<Result<_>>()?;
        let va: Vec<Prepared> = val_set.iter().map(|g| Prepared::new(g, dtype, device)).collect::<Result<_>>()?;
        let opt = AdamW::new(
            params.all_vars(),
            ParamsAdamW { lr: tc.lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 },
        )?;
        let weights = class_weight_tensor(tc, train_set, log, dtype, device)?;
        let spec = LossSpec { features: mc.features, gamma: tc.gamma, class_weights: weights.as_ref() };
        let rng = Rng::stream(tc.seed, 3);
        let mode = Mode { train: true, rng: Rng::stream(tc.seed, 4) };
        let mut run = Run { model: &model, tc, spec, opt, rng, mode, dtype, device };
        let mut epochs = Vec::new();
        let mut best: Option<(usize, f64, std::collections::BTreeMap<String, Tensor>)> = None;
        writeln!(
            log,
            "training {:?}/{} ({} parameters) on {} meshes, validating on {}",
            mc.kind,
            mc.preset,
            params.count(),
            tr.len(),
            va.len()
        )?;
        for epoch in 0..tc.epochs {
            let t0 = Instant::now();
            let lr = tc.lr_at(epoch);
            let (loss_sum, correct, total) = run.epoch(epoch, lr, &tr, on, stop)?;
            if stop() {
                return Err(SegError(STOPPED.into()));
            }
            let (val_loss, val_acc) = evaluate(&model, &va, mc.features, tc.gamma, dtype, device)?;
            let m = EpochMetrics {
                epoch,
                lr,
                train_loss: loss_sum / total.max(1) as f64,
                train_acc: correct as f64 / total.max(1) as f64,
                val_loss,
                val_acc,
                seconds: t0.elapsed().as_secs_f64(),
            };
            on(TrainEvent::Epoch(&m));
            log_epoch(log, &m, tc.epochs)?;
            if best.as_ref().is_none_or(|b| val_acc > b.1) {
                best = Some((epoch, val_acc, params.snapshot()?));
            }
            epochs.push(m);
        }
        drop(run);
        trained(params, model, mc, tc, epochs, best, val_set)
    })
}

/// The class weights as a `[classes]` tensor when `tc` asks for them (logged, rounded),
/// else none.
fn class_weight_tensor(
    tc: &TrainConfig,
    train_set: &[Graph],
    log: &mut dyn Write,
    dtype: DType,
    device: &Device,
) -> Result<Option<Tensor>> {
    if !tc.class_weights {
        return Ok(None);
    }
    let w = balanced_weights(&train_set.iter().collect::<Vec<_>>());
    writeln!(log, "class weights {:?}", w.map(|x| (x * 1000.0).round() / 1000.0))?;
    Ok(Some(Tensor::from_vec(w.to_vec(), 4, device)?.to_dtype(dtype)?))
}

/// What the training steps share across epochs: the optimiser and the two random streams
/// (3: order, face budget and augmentation; 4: the model's own draws), in one place so
/// their draws keep their order.
struct Run<'a> {
    model: &'a Model,
    tc: &'a TrainConfig,
    spec: LossSpec<'a>,
    opt: AdamW,
    rng: Rng,
    mode: Mode,
    dtype: DType,
    device: &'a Device,
}

impl Run<'_> {
    /// The training steps of `epoch` at learning rate `lr`, one per labelled mesh of `tr`
    /// in a shuffled order; returns the face-weighted loss sum, the correct and the total
    /// face counts.
    fn epoch(
        &mut self,
        epoch: usize,
        lr: f64,
        tr: &[Prepared],
        on: &mut dyn FnMut(TrainEvent),
        stop: &dyn Fn() -> bool,
    ) -> Result<(f64, usize, usize)> {
        let tc = self.tc;
        self.opt.set_learning_rate(lr);
        let xi = tc.augment.map(|a| a.at(epoch, tc.epochs));
        let mut order: Vec<usize> = (0..tr.len()).collect();
        self.rng.shuffle(&mut order);
        let (mut loss_sum, mut correct, mut total) = (0.0, 0usize, 0usize);
        let steps = tr.iter().filter(|p| !p.labelled.is_empty()).count();
        let mut step = 0;
        for &i in &order {
            let p = &tr[i];
            if p.labelled.is_empty() {
                continue;
            }
            if stop() {
                return Err(SegError(STOPPED.into()));
            }
            let (lv, c, n) = self.step(epoch, p, xi.as_ref())?;
            loss_sum += lv * n as f64;
            correct += c;
            total += n;
            step += 1;
            let (loss, acc) = (loss_sum / total as f64, correct as f64 / total as f64);
            on(TrainEvent::Step { epoch, epochs: tc.epochs, step, steps, loss, acc });
        }
        Ok((loss_sum, correct, total))
    }

    /// One optimiser step on mesh `p`: its faces (a budget of them, drawn without
    /// replacement), augmented by `xi`; returns the loss, the correct and the face counts.
    fn step(&mut self, epoch: usize, p: &Prepared, xi: Option<&Aug>) -> Result<(f64, usize, usize)> {
        let budget = self.tc.face_budget;
        let mut faces = p.labelled.clone();
        if budget > 0 && faces.len() > budget {
            for k in 0..budget {
                let j = k + self.rng.below(faces.len() - k);
                faces.swap(k, j);
            }
            faces.truncate(budget);
            faces.sort_unstable();
        }
        let pos = match xi {
            Some(xi) => augment(&p.graph.pos, xi, &mut self.rng),
            None => p.graph.pos.clone(),
        };
        let (loss, c) = step_loss(self.model, p, &pos, &faces, &self.spec, &mut self.mode, self.dtype, self.device)?;
        let lv = loss.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        if !lv.is_finite() {
            return Err(SegError(format!("epoch {epoch}: the loss is {lv} on {}", p.graph.path)));
        }
        self.opt.backward_step(&loss)?;
        Ok((lv, c, faces.len()))
    }
}

/// An epoch's line in the training log.
fn log_epoch(log: &mut dyn Write, m: &EpochMetrics, epochs: usize) -> Result<()> {
    writeln!(
        log,
        "epoch {:>4}/{}: lr {:.2e}  train loss {:.4} acc {:.4}  val loss {:.4} acc {:.4}  ({:.1}s)",
        m.epoch + 1,
        epochs,
        m.lr,
        m.train_loss,
        m.train_acc,
        m.val_loss,
        m.val_acc,
        m.seconds
    )?;
    Ok(())
}

/// The end of a run: the best validation epoch's weights restored into `params`, with the
/// run's metrics and checkpoint.
fn trained(
    params: Params,
    model: Model,
    mc: &ModelConfig,
    tc: &TrainConfig,
    epochs: Vec<EpochMetrics>,
    best: Option<(usize, f64, std::collections::BTreeMap<String, Tensor>)>,
    val_set: &[Graph],
) -> Result<Trained> {
    let (best_epoch, best_val_acc) = match &best {
        Some((e, a, snap)) => {
            params.restore(snap)?;
            (*e, *a)
        }
        None => (0, 0.0),
    };
    let metrics = Metrics {
        epochs,
        best_epoch,
        best_val_acc,
        majority_val_acc: majority(&val_set.iter().collect::<Vec<_>>()),
        parameters: params.count(),
    };
    let checkpoint = Checkpoint {
        model: mc.clone(),
        train: tc.clone(),
        classes: Part::NAMES.iter().map(|s| s.to_string()).collect(),
        best_epoch,
        best_val_acc,
    };
    Ok(Trained { params, model, metrics, checkpoint })
}

/// Writes `model.safetensors`, `config.json` and `metrics.json` into `dir`.
pub fn write_checkpoint(t: &Trained, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    t.params.save(&dir.join("model.safetensors"))?;
    std::fs::write(dir.join("config.json"), serde_json::to_vec_pretty(&t.checkpoint)?)?;
    std::fs::write(dir.join("metrics.json"), serde_json::to_vec_pretty(&t.metrics)?)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn balanced_weights_make_every_present_class_count_alike() {
        let g = |labels: Vec<i64>| Graph {
            path: "m.obj".into(),
            pos: vec![],
            src: vec![],
            dst: vec![],
            faces: vec![],
            labels,
        };
        let a = g(vec![0, 0, 0, 0, 0, 0, 3, 3, -1]);
        let b = g(vec![1, 1, 0, 0]);
        let w = balanced_weights(&[&a, &b]);
        // 12 labelled faces: 8 fuselage, 2 stabilizer, 0 engine, 2 wing; 3 classes present.
        assert_eq!(w, [12.0 / 24.0, 12.0 / 6.0, 0.0, 12.0 / 6.0]);
        // Each present class carries the same total weight, and the mean weight is 1.
        let n = [8.0, 2.0, 0.0, 2.0];
        let per_class: Vec<f64> = (0..4).map(|c| w[c] * n[c]).collect();
        assert_eq!(per_class, vec![4.0, 4.0, 0.0, 4.0]);
        assert_eq!(per_class.iter().sum::<f64>() / 12.0, 1.0);
    }

    #[test]
    fn staircase_decays_fifteen_times() {
        let tc = TrainConfig::default();
        assert_eq!(tc.lr_at(0), 1e-4);
        let mut ks: Vec<f64> = (0..200).map(|e| tc.lr_at(e)).collect();
        assert!((ks[199] - 1e-4 * 0.65f64.powi(15)).abs() < 1e-18);
        ks.dedup();
        assert_eq!(ks.len(), 16);
    }
}
