//! Regularized Adaptive Prediction Sets (RAPS; Angelopoulos, Bates, Malik & Jordan, ICLR
//! 2021) with temperature scaling (Guo et al., 2017), as that paper uses them.
//!
//! The calibration meshes are cut in two: a tuning split (every `TUNE_EVERY`-th mesh, so a
//! mesh's faces stay on one side; with one mesh, every `TUNE_EVERY`-th face) fits the
//! temperature, and chooses `k_reg` and λ where they are not given; the rest sets the
//! threshold, so the coverage guarantee rests on points the tuning never saw.
//!
//! The rule, exactly (rows temperature-scaled first: `p_c ∝ p_c^(1/T)`, classes ranked as
//! in APS):
//! - the score of (x, y) is the APS score (the mass of the classes ranked at or above y,
//!   minus `U p_y` when randomised) plus `λ · max(0, o(x, y) − k_reg)`, o the 1-based rank
//!   of y: classes beyond the `k_reg` most likely pay λ each, which keeps sets small when
//!   the probabilities' tail is noise;
//! - threshold and sets as in APS: the k-th smallest calibration score, k =
//!   ceil((n + 1)(1 − α)); a set holds every class whose score is at most it. λ = 0 and
//!   T = 1 give APS exactly.
//! - T minimises the negative log-likelihood of the tuning rows (golden-section search on
//!   1/T, in which it is convex); `k_reg` is the ceil((n_t + 1)(1 − α))-th smallest rank
//!   of the true class among the n_t tuning rows; λ is the value of [`LAMBDAS`] whose
//!   sets, calibrated and measured on the tuning rows, are smallest on average (ties: the
//!   smaller λ).

use super::{
    aps_scores, infinite_warning, kth_smallest, quantile_rank, randomization_u, rank_order, validate_labels,
    validate_rows, Calibration, ConformalError, Method, Phase,
};
use serde::{Deserialize, Serialize};

/// One mesh of every `TUNE_EVERY` goes to the tuning split.
pub const TUNE_EVERY: usize = 5;

/// The λ grid of the automatic choice (the RAPS paper's).
pub const LAMBDAS: [f64; 5] = [0.001, 0.01, 0.1, 0.2, 0.5];

/// Where 1/T is searched.
const INV_T_RANGE: (f64, f64) = (0.05, 20.0);

/// Options of [`calibrate_raps`]; `None` means chosen on the tuning split.
#[derive(Debug, Clone, PartialEq)]
pub struct RapsOptions {
    pub alpha: f64,
    pub randomized: bool,
    pub seed: Option<u64>,
    pub k_reg: Option<usize>,
    pub lambda: Option<f64>,
    /// Fit a temperature on the tuning split (else T = 1).
    pub temperature: bool,
    /// As [`super::CalibrateOptions::empty_sets`] (the tuning counts sets the same way).
    pub empty_sets: bool,
}

impl Default for RapsOptions {
    fn default() -> Self {
        RapsOptions {
            alpha: 0.05,
            randomized: false,
            seed: None,
            k_reg: None,
            lambda: None,
            temperature: true,
            empty_sets: false,
        }
    }
}

/// The regularization of a RAPS calibration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Regularization {
    pub k_reg: usize,
    pub lambda: f64,
    /// Rows of the tuning split (0 when nothing was fitted or chosen on it).
    pub tuning_rows: usize,
}

/// Rows scaled by the temperature `t`: `p_c^(1/t)`, normalised (in log space, so that
/// small probabilities do not underflow before they are compared).
pub fn scale_rows(probs: &[Vec<f64>], t: f64) -> Vec<Vec<f64>> {
    probs.iter().map(|row| scale_row(row, t)).collect()
}

fn scale_row(row: &[f64], t: f64) -> Vec<f64> {
    let logs: Vec<f64> = row.iter().map(|&p| if p > 0.0 { p.ln() / t } else { f64::NEG_INFINITY }).collect();
    let top = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = logs.iter().map(|&l| (l - top).exp()).collect();
    let sum: f64 = e.iter().sum();
    e.iter().map(|v| v / sum).collect()
}

/// Mean negative log-likelihood of `labels` under `probs` scaled by temperature `t`.
pub fn nll(probs: &[Vec<f64>], labels: &[usize], t: f64) -> f64 {
    let floor = f64::MIN_POSITIVE.ln();
    let total: f64 = probs.iter().zip(labels).map(|(row, &y)| -scale_row(row, t)[y].ln().max(floor)).sum();
    total / probs.len().max(1) as f64
}

/// The temperature minimising [`nll`] over the rows (golden-section search on 1/T).
pub fn fit_temperature(probs: &[Vec<f64>], labels: &[usize]) -> f64 {
    let f = |inv_t: f64| nll(probs, labels, 1.0 / inv_t);
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let (mut a, mut b) = INV_T_RANGE;
    let (mut c, mut d) = (b - g * (b - a), a + g * (b - a));
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..80 {
        if fc <= fd {
            (b, d, fd) = (d, c, fc);
            c = b - g * (b - a);
            fc = f(c);
        } else {
            (a, c, fc) = (c, d, fd);
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    2.0 / (a + b)
}

/// The RAPS score of every class of one row: [`aps_scores`] plus the rank penalty.
pub fn raps_scores(row: &[f64], u: Option<f64>, reg: &Regularization) -> Vec<f64> {
    let mut scores = aps_scores(row, u);
    for (i, c) in rank_order(row).into_iter().enumerate() {
        scores[c] += reg.lambda * (i + 1).saturating_sub(reg.k_reg) as f64;
    }
    scores
}

/// Calibration rows' true-class scores, U drawn per row position as in APS.
fn true_scores(probs: &[Vec<f64>], labels: &[usize], seed: Option<u64>, reg: &Regularization) -> Vec<f64> {
    probs
        .iter()
        .zip(labels)
        .enumerate()
        .map(|(i, (row, &y))| raps_scores(row, seed.map(|s| randomization_u(s, Phase::Calibration, i)), reg)[y])
        .collect()
}

/// Mean size of the sets `threshold` gives the rows; `empty_sets: false` counts an empty
/// one as its top class (a non-empty one holds it already: scores rise with the rank).
fn mean_size(
    probs: &[Vec<f64>],
    threshold: Option<f64>,
    seed: Option<u64>,
    reg: &Regularization,
    empty_sets: bool,
) -> f64 {
    let least = usize::from(!empty_sets);
    let total: usize = probs
        .iter()
        .enumerate()
        .map(|(i, row)| {
            let s = raps_scores(row, seed.map(|s| randomization_u(s, Phase::Sets, i)), reg);
            s.iter().filter(|&&v| threshold.is_none_or(|t| v <= t)).count().max(least)
        })
        .sum();
    total as f64 / probs.len().max(1) as f64
}

/// Splits the calibration meshes into (tuning, calibration) rows and labels.
type Rows = (Vec<Vec<f64>>, Vec<usize>);

fn split(meshes: &[(Vec<Vec<f64>>, Vec<usize>)]) -> (Rows, Rows) {
    let (mut tune, mut cal): (Rows, Rows) = Default::default();
    let whole = meshes.iter().filter(|m| !m.0.is_empty()).count() >= 2;
    for (m, (probs, labels)) in meshes.iter().filter(|m| !m.0.is_empty()).enumerate() {
        for (f, (row, &y)) in probs.iter().zip(labels).enumerate() {
            let to_tune = if whole { m % TUNE_EVERY == 0 } else { f % TUNE_EVERY == 0 };
            let side = if to_tune { &mut tune } else { &mut cal };
            side.0.push(row.clone());
            side.1.push(y);
        }
    }
    (tune, cal)
}

/// The regularization chosen on the tuning rows (scaled already) where not given.
fn choose(tune: &Rows, opts: &RapsOptions, seed: Option<u64>) -> Regularization {
    let n = tune.0.len();
    let k_reg = opts.k_reg.unwrap_or_else(|| {
        let mut ranks: Vec<f64> = tune
            .0
            .iter()
            .zip(&tune.1)
            .map(|(row, &y)| (rank_order(row).iter().position(|&c| c == y).unwrap_or(0) + 1) as f64)
            .collect();
        kth_smallest(&mut ranks, quantile_rank(n, opts.alpha)).map_or(1, |r| r as usize)
    });
    let lambda = opts.lambda.unwrap_or_else(|| {
        let size = |lambda: f64| {
            let reg = Regularization { k_reg, lambda, tuning_rows: n };
            let mut s = true_scores(&tune.0, &tune.1, seed, &reg);
            mean_size(&tune.0, kth_smallest(&mut s, quantile_rank(n, opts.alpha)), seed, &reg, opts.empty_sets)
        };
        LAMBDAS
            .iter()
            .copied()
            .map(|l| (l, size(l)))
            .fold((LAMBDAS[0], f64::INFINITY), |best, (l, s)| if s < best.1 { (l, s) } else { best })
            .0
    });
    Regularization { k_reg, lambda, tuning_rows: n }
}

/// Calibrates RAPS on the calibration meshes (each its probability rows and labels).
pub fn calibrate_raps(
    meshes: &[(Vec<Vec<f64>>, Vec<usize>)],
    opts: &RapsOptions,
) -> Result<Calibration, ConformalError> {
    let alpha = opts.alpha;
    if !(alpha > 0.0 && alpha < 1.0) {
        return Err(ConformalError::InvalidAlpha(alpha));
    }
    if let Some(l) = opts.lambda.filter(|l| !(l.is_finite() && *l >= 0.0)) {
        return Err(ConformalError::BadCalibration(format!("lambda must be a finite number >= 0, got {l}")));
    }
    let mut classes = None;
    for (probs, labels) in meshes.iter().filter(|m| !m.0.is_empty()) {
        classes = Some(validate_rows(probs, classes)?);
        validate_labels(labels, probs.len(), classes.unwrap_or(0))?;
    }
    let classes = classes.ok_or(ConformalError::Empty("probability rows"))?;
    let needs_tuning = opts.temperature || opts.k_reg.is_none() || opts.lambda.is_none();
    let (tune, cal) = if needs_tuning { split(meshes) } else { (Rows::default(), split_none(meshes)) };
    if needs_tuning && (tune.0.is_empty() || cal.0.is_empty()) {
        return Err(ConformalError::BadCalibration(format!(
            "RAPS needs rows for tuning and for calibration: {} and {} (give k_reg, lambda and temperature: false, or more meshes)",
            tune.0.len(),
            cal.0.len()
        )));
    }
    let temperature = opts.temperature.then(|| fit_temperature(&tune.0, &tune.1));
    let scale = |rows: &[Vec<f64>]| temperature.map_or_else(|| rows.to_vec(), |t| scale_rows(rows, t));
    let seed = opts.randomized.then(|| opts.seed.unwrap_or(0));
    let tune = (scale(&tune.0), tune.1);
    // Given k_reg and λ are kept as they are; only what is missing is chosen.
    let reg = choose(&tune, opts, seed);
    let cal_rows = scale(&cal.0);
    let mut scores = true_scores(&cal_rows, &cal.1, seed, &reg);
    let (n, k) = (cal_rows.len(), quantile_rank(cal_rows.len(), alpha));
    let threshold = kth_smallest(&mut scores, k);
    let warnings = if threshold.is_none() { vec![infinite_warning(alpha, n, k, "")] } else { vec![] };
    Ok(Calibration {
        method: if opts.randomized { Method::RapsRandomized } else { Method::Raps },
        alpha,
        n,
        classes,
        k,
        threshold,
        thresholds: None,
        n_per_class: None,
        randomized: opts.randomized,
        seed,
        warnings,
        temperature,
        regularization: Some(reg),
        empty_sets: opts.empty_sets,
    })
}

/// Every row to calibration (nothing to tune).
fn split_none(meshes: &[(Vec<Vec<f64>>, Vec<usize>)]) -> Rows {
    let mut cal = Rows::default();
    for (probs, labels) in meshes {
        cal.0.extend(probs.iter().cloned());
        cal.1.extend(labels.iter().copied());
    }
    cal
}
