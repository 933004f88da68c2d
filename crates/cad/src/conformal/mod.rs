//! Conformal prediction with Adaptive Prediction Sets (APS; Romano, Sesia & Candès, NeurIPS
//! 2020) for any classifier that emits one probability row per sample.
//!
//! [`calibrate`] turns held-out (probability row, true label) pairs into a [`Calibration`];
//! [`prediction_sets`] then gives each new row the set of classes that contains its true class
//! with probability >= 1 - alpha, provided calibration and test data are exchangeable
//! (marginally; per true class with the class-conditional variant).
//!
//! The rule, exactly:
//! - rank the classes of a row by probability, descending; equal probabilities rank the lower
//!   class index first;
//! - the score of (x, y) is the total probability of the classes ranked at or above y, summed
//!   in that rank order (the same order at calibration and at prediction, so identical rows
//!   give bit-identical scores);
//! - randomised APS subtracts `U * p_y`, U uniform in (0, 1), drawn per row from the seed
//!   (see [`randomization_u`]);
//! - the threshold is the k-th smallest calibration score, k = ceil((n + 1)(1 - alpha)); when
//!   k > n it is +infinity (every set is full) and a warning says how many points a finite
//!   threshold needs;
//! - the set of x holds every y whose score is <= the threshold, and its top class when no
//!   class is (as the RAPS authors' reference code does unless `allow_zero_sets`): the
//!   rule alone leaves the rows the model is surest of with empty sets, since a row whose
//!   top probability exceeds the threshold has every score above it. Sets are then supersets
//!   of the rule's, so the coverage guarantee holds; `empty_sets: true` keeps the rule's
//!   sets as they are ([`Calibration::empty_sets`]).
//!
//! The class-conditional (Mondrian) variant computes one threshold per true class from that
//! class's calibration points alone, with its own k from its own count.

pub mod csv;
pub mod raps;
use hangar_util::rng;

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

pub use csv::{read_labels_csv, read_probs_csv, sets_to_csv, write_atomic, write_sets_csv};
pub use raps::{calibrate_raps, RapsOptions, Regularization};

/// How far a probability row's sum may stray from 1 (CSV files round).
pub const SUM_TOLERANCE: f64 = 1e-3;

/// Why conformal input was refused. Rows are 1-based positions in the input (CSV headers and
/// blank lines not counted); classes and columns are 0-based class indices.
#[derive(Debug, thiserror::Error)]
pub enum ConformalError {
    #[error("alpha must lie strictly between 0 and 1, got {0}")]
    InvalidAlpha(f64),
    #[error("no {0}: need at least one row")]
    Empty(&'static str),
    #[error("row {row}: no columns (need one probability per class)")]
    NoClasses { row: usize },
    #[error("row {row} has {found} columns, expected {expected} (one per class)")]
    WidthMismatch { row: usize, expected: usize, found: usize },
    #[error("row {row}, class {class}: probability {value} is {problem}")]
    BadProbability { row: usize, class: usize, value: f64, problem: &'static str },
    #[error("row {row}: probabilities sum to {sum}, not 1 (tolerance {SUM_TOLERANCE:e})")]
    RowSum { row: usize, sum: f64 },
    #[error("row {row}: label {label} is out of range (there are {classes} classes: 0 to {})", .classes.saturating_sub(1))]
    LabelOutOfRange { row: usize, label: usize, classes: usize },
    #[error("{rows} probability rows but {labels} labels: row {first_unmatched} has no partner")]
    LengthMismatch { rows: usize, labels: usize, first_unmatched: usize },
    #[error("invalid calibration: {0}")]
    BadCalibration(String),
    #[error("{}: line {line} (data row {row}): {message}", path.display())]
    Csv { path: PathBuf, line: usize, row: usize, message: String },
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

impl ConformalError {
    /// The 1-based input row the error is about, when it is about one.
    pub fn row(&self) -> Option<usize> {
        match self {
            ConformalError::NoClasses { row }
            | ConformalError::WidthMismatch { row, .. }
            | ConformalError::BadProbability { row, .. }
            | ConformalError::RowSum { row, .. }
            | ConformalError::LabelOutOfRange { row, .. }
            | ConformalError::Csv { row, .. } => Some(*row),
            ConformalError::LengthMismatch { first_unmatched, .. } => Some(*first_unmatched),
            _ => None,
        }
    }
}

/// Which score and which thresholds a calibration uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    Aps,
    ApsRandomized,
    ApsClassConditional,
    ApsClassConditionalRandomized,
    /// Meshes, not faces, as the exchangeable units ([`calibrate_per_mesh`]).
    ApsPerMesh,
    /// Regularized APS with temperature scaling ([`raps`]).
    Raps,
    RapsRandomized,
}

impl Method {
    pub fn new(randomized: bool, class_conditional: bool) -> Self {
        match (randomized, class_conditional) {
            (false, false) => Method::Aps,
            (true, false) => Method::ApsRandomized,
            (false, true) => Method::ApsClassConditional,
            (true, true) => Method::ApsClassConditionalRandomized,
        }
    }

    pub fn is_randomized(self) -> bool {
        matches!(self, Method::ApsRandomized | Method::ApsClassConditionalRandomized | Method::RapsRandomized)
    }

    pub fn is_raps(self) -> bool {
        matches!(self, Method::Raps | Method::RapsRandomized)
    }

    pub fn is_class_conditional(self) -> bool {
        matches!(self, Method::ApsClassConditional | Method::ApsClassConditionalRandomized)
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Method::Aps => "aps",
            Method::ApsRandomized => "aps_randomized",
            Method::ApsClassConditional => "aps_class_conditional",
            Method::ApsClassConditionalRandomized => "aps_class_conditional_randomized",
            Method::ApsPerMesh => "aps_per_mesh",
            Method::Raps => "raps",
            Method::RapsRandomized => "raps_randomized",
        }
    }
}

/// Options of [`calibrate`].
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrateOptions {
    /// Miscoverage level in (0, 1): sets miss the true class with probability <= alpha.
    pub alpha: f64,
    /// Randomised APS (tie-breaking U); exact coverage 1 - alpha in the limit, smaller sets.
    pub randomized: bool,
    /// One threshold per true class (Mondrian): coverage holds for each class.
    pub class_conditional: bool,
    /// Seed of the randomisation; `None` means 0. Ignored (and not recorded) unless randomised.
    pub seed: Option<u64>,
    /// Leave a row whose scores all exceed the threshold with an empty set, instead of its
    /// top class ([`Calibration::empty_sets`]).
    pub empty_sets: bool,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        CalibrateOptions { alpha: 0.05, randomized: false, class_conditional: false, seed: None, empty_sets: false }
    }
}

/// A calibrated APS predictor; serialise it to reuse it on new data.
///
/// JSON keeps thresholds as decimal numbers. Without serde_json's `float_roundtrip` feature
/// they can come back one ULP off, which changes a set only where a score equals the
/// threshold to the last bit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub method: Method,
    pub alpha: f64,
    /// Calibration points.
    pub n: usize,
    /// Number of classes (probability columns).
    pub classes: usize,
    /// k = ceil((n + 1)(1 - alpha)): the rank of the marginal threshold among the n scores.
    pub k: usize,
    /// The marginal threshold; `None` is +infinity (k > n; JSON null). For class-conditional
    /// methods it is informative only: sets use `thresholds`.
    pub threshold: Option<f64>,
    /// Class-conditional methods: the threshold of each true class (`None` = +infinity).
    #[serde(default)]
    pub thresholds: Option<Vec<Option<f64>>>,
    /// Class-conditional methods: the calibration points of each class.
    #[serde(default)]
    pub n_per_class: Option<Vec<usize>>,
    pub randomized: bool,
    /// Randomised methods: the seed of U (calibration and set construction).
    #[serde(default)]
    pub seed: Option<u64>,
    #[serde(default)]
    pub warnings: Vec<String>,
    /// The temperature rows are scaled by before scoring (`p_c^(1/T)`, normalised);
    /// `None` is T = 1.
    #[serde(default)]
    pub temperature: Option<f64>,
    /// RAPS methods: the rank penalty ([`raps`]).
    #[serde(default)]
    pub regularization: Option<Regularization>,
    /// Whether a row whose scores all exceed its threshold keeps an empty set; `false` (and
    /// absent): it gets its top class. An empty set votes for no class on a CAD surface,
    /// so a surface of confident faces was left to the few unsure ones (a wing surface of
    /// 38 faces, 33 of them with empty sets, went to `engine` on 5 votes in the default
    /// pipeline's seed 9).
    #[serde(default)]
    pub empty_sets: bool,
}

impl Calibration {
    /// Checks a calibration that may have been edited or come from elsewhere.
    pub fn validate(&self) -> Result<(), ConformalError> {
        let bad = |m: String| Err(ConformalError::BadCalibration(m));
        if !(self.alpha > 0.0 && self.alpha < 1.0) {
            return bad(format!("alpha must lie strictly between 0 and 1, got {}", self.alpha));
        }
        if self.classes == 0 {
            return bad("classes must be at least 1".into());
        }
        if self.randomized != self.method.is_randomized() {
            return bad(format!("method {} contradicts randomized = {}", self.method.as_str(), self.randomized));
        }
        if self.randomized && self.seed.is_none() {
            return bad("a randomised calibration needs its seed".into());
        }
        if self.temperature.is_some_and(|t| !(t.is_finite() && t > 0.0)) {
            return bad("temperature must be a finite number above 0 or null".into());
        }
        match (&self.regularization, self.method.is_raps()) {
            (None, true) => return bad(format!("method {} needs its regularization", self.method.as_str())),
            (Some(_), false) => return bad(format!("method {} takes no regularization", self.method.as_str())),
            (Some(r), true) if !(r.lambda.is_finite() && r.lambda >= 0.0) => {
                return bad("the regularization's lambda must be a finite number >= 0".into())
            }
            _ => {}
        }
        let finite = |t: &Option<f64>| t.is_none_or(|v| v.is_finite());
        if !finite(&self.threshold) {
            return bad("threshold must be a finite number or null (+infinity)".into());
        }
        match (&self.thresholds, self.method.is_class_conditional()) {
            (None, true) => return bad(format!("method {} needs per-class thresholds", self.method.as_str())),
            (Some(_), false) => return bad(format!("method {} takes no per-class thresholds", self.method.as_str())),
            (Some(t), true) if t.len() != self.classes => {
                return bad(format!("{} per-class thresholds for {} classes", t.len(), self.classes))
            }
            (Some(t), true) if !t.iter().all(finite) => {
                return bad("per-class thresholds must be finite numbers or null (+infinity)".into())
            }
            _ => {}
        }
        Ok(())
    }

    /// The threshold that decides class `c` (`None` = +infinity).
    fn threshold_for(&self, c: usize) -> Option<f64> {
        match &self.thresholds {
            Some(t) => t[c],
            None => self.threshold,
        }
    }
}

/// Which draw of U a row gets: calibration and set construction use separate streams, so a
/// test row never reuses the U of the calibration row at the same position.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Calibration,
    Sets,
}

/// The U of randomised APS for 0-based `row` of the input of `phase`: a counter-based hash of
/// (seed, phase, row), so a row's U does not depend on the other rows; in (0, 1).
pub fn randomization_u(seed: u64, phase: Phase, row: usize) -> f64 {
    let stream: u64 = match phase {
        Phase::Calibration => 0x243f_6a88_85a3_08d3,
        Phase::Sets => 0x1319_8a2e_0370_7344,
    };
    rng::unit_open(rng::mix64(rng::mix64(seed ^ stream).wrapping_add(row as u64)))
}

/// Classes of `row` by probability descending, equal probabilities lower index first.
/// `partial_cmp`, not `total_cmp`: -0.0 and 0.0 must tie. Rows are validated (no NaN).
fn rank_order(row: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..row.len()).collect();
    order.sort_by(|&a, &b| row[b].partial_cmp(&row[a]).unwrap_or(std::cmp::Ordering::Equal).then(a.cmp(&b)));
    order
}

/// The class ranked first in `row` (the highest probability; equal ones: the lower index).
pub fn top_class(row: &[f64]) -> usize {
    rank_order(row)[0]
}

/// The APS score of every class of one (validated) row, with the randomised term when `u` is
/// given: `scores[y]` = mass of the classes ranked at or above y, minus `u * p_y`.
pub fn aps_scores(row: &[f64], u: Option<f64>) -> Vec<f64> {
    let mut scores = vec![0.0; row.len()];
    let mut cum = 0.0;
    for j in rank_order(row) {
        cum += row[j];
        scores[j] = match u {
            Some(u) => cum - u * row[j],
            None => cum,
        };
    }
    scores
}

/// k = ceil((n + 1)(1 - alpha)), at least 1.
pub fn quantile_rank(n: usize, alpha: f64) -> usize {
    let x = (n as f64 + 1.0) * (1.0 - alpha);
    // (n + 1)(1 - alpha) is often an integer in exact arithmetic (n = 19, alpha = 0.05) but
    // lands a hair above it in floating point, where a bare ceil would add one.
    let k = (x - x.max(1.0) * 1e-12).ceil();
    k.max(1.0) as usize
}

/// The smallest n with ceil((n + 1)(1 - alpha)) <= n, i.e. a finite threshold.
pub fn min_points_for_finite_threshold(alpha: f64) -> usize {
    // (n + 1)(1 - alpha) <= n  <=>  n >= 1/alpha - 1; then settle rounding with quantile_rank.
    let guess = (1.0 / alpha - 1.0).ceil().max(1.0);
    if guess >= 1e15 {
        return guess as usize; // beyond any data set; exactness no longer matters
    }
    let mut n = guess as usize;
    while quantile_rank(n, alpha) > n {
        n += 1;
    }
    while n > 1 && quantile_rank(n - 1, alpha) < n {
        n -= 1;
    }
    n
}

/// Checks probability rows; returns the number of classes.
fn validate_rows(probs: &[Vec<f64>], expected: Option<usize>) -> Result<usize, ConformalError> {
    let first = probs.first().ok_or(ConformalError::Empty("probability rows"))?;
    let classes = expected.unwrap_or(first.len());
    for (i, row) in probs.iter().enumerate() {
        let r = i + 1;
        if row.is_empty() {
            return Err(ConformalError::NoClasses { row: r });
        }
        if row.len() != classes {
            return Err(ConformalError::WidthMismatch { row: r, expected: classes, found: row.len() });
        }
        let mut sum = 0.0;
        for (c, &p) in row.iter().enumerate() {
            let problem = if p.is_nan() {
                "not a number"
            } else if !p.is_finite() {
                "not finite"
            } else if p < 0.0 {
                "negative"
            } else {
                sum += p;
                continue;
            };
            return Err(ConformalError::BadProbability { row: r, class: c, value: p, problem });
        }
        if (sum - 1.0).abs() > SUM_TOLERANCE {
            return Err(ConformalError::RowSum { row: r, sum });
        }
    }
    Ok(classes)
}

fn validate_labels(labels: &[usize], rows: usize, classes: usize) -> Result<(), ConformalError> {
    if labels.len() != rows {
        let first_unmatched = rows.min(labels.len()) + 1;
        return Err(ConformalError::LengthMismatch { rows, labels: labels.len(), first_unmatched });
    }
    match labels.iter().position(|&l| l >= classes) {
        Some(i) => Err(ConformalError::LabelOutOfRange { row: i + 1, label: labels[i], classes }),
        None => Ok(()),
    }
}

/// The k-th smallest of `scores` (1-based k), or `None` (+infinity) when k exceeds their count.
fn kth_smallest(scores: &mut [f64], k: usize) -> Option<f64> {
    if k == 0 || k > scores.len() {
        return None;
    }
    let (_, kth, _) = scores.select_nth_unstable_by(k - 1, f64::total_cmp);
    Some(*kth)
}

fn infinite_warning(alpha: f64, n: usize, k: usize, whose: &str) -> String {
    format!(
        "{whose}alpha = {alpha} with {n} calibration points: ceil((n+1)(1-alpha)) = {k} > n, so the threshold is \
         +infinity and every prediction set holds all classes; a finite threshold needs at least {} points",
        min_points_for_finite_threshold(alpha)
    )
}

/// Calibrates APS on held-out probability rows and their true labels (0-based class indices).
pub fn calibrate(probs: &[Vec<f64>], labels: &[usize], opts: &CalibrateOptions) -> Result<Calibration, ConformalError> {
    let alpha = opts.alpha;
    if !(alpha > 0.0 && alpha < 1.0) {
        return Err(ConformalError::InvalidAlpha(alpha));
    }
    let classes = validate_rows(probs, None)?;
    validate_labels(labels, probs.len(), classes)?;
    let seed = opts.randomized.then(|| opts.seed.unwrap_or(0));
    let scores: Vec<f64> = probs
        .iter()
        .zip(labels)
        .enumerate()
        .map(|(i, (row, &y))| aps_scores(row, seed.map(|s| randomization_u(s, Phase::Calibration, i)))[y])
        .collect();

    let n = probs.len();
    let k = quantile_rank(n, alpha);
    let mut warnings = Vec::new();
    let threshold = kth_smallest(&mut scores.clone(), k);
    let (mut thresholds, mut n_per_class) = (None, None);
    if opts.class_conditional {
        let mut per_class: Vec<Vec<f64>> = vec![Vec::new(); classes];
        for (&s, &y) in scores.iter().zip(labels) {
            per_class[y].push(s);
        }
        let t = per_class
            .iter_mut()
            .enumerate()
            .map(|(c, s)| {
                let kc = quantile_rank(s.len(), alpha);
                let t = kth_smallest(s, kc);
                if t.is_none() {
                    warnings.push(infinite_warning(alpha, s.len(), kc, &format!("class {c}: ")));
                }
                t
            })
            .collect();
        thresholds = Some(t);
        n_per_class = Some(per_class.iter().map(Vec::len).collect());
    } else if threshold.is_none() {
        warnings.push(infinite_warning(alpha, n, k, ""));
    }
    Ok(Calibration {
        method: Method::new(opts.randomized, opts.class_conditional),
        alpha,
        n,
        classes,
        k,
        threshold,
        thresholds,
        n_per_class,
        randomized: opts.randomized,
        seed,
        warnings,
        temperature: None,
        regularization: None,
        empty_sets: opts.empty_sets,
    })
}

/// APS calibrated with whole meshes as the exchangeable units: the faces of one mesh are
/// not exchangeable with another's (they share a geometry and the network's errors on it),
/// so the face-level guarantee does not carry over to a new mesh. Here `meshes` holds each
/// calibration mesh's probability rows and labels; with `F_m(t)` the share of mesh m's
/// faces whose APS score is at most t, the threshold is the smallest score t with
/// `sum_m F_m(t) >= (M + 1)(1 - alpha)` over the M meshes. For a new mesh exchangeable with
/// them, its expected share of covered faces is then at least 1 - alpha (the sum with the
/// new mesh's share, which is at most 1, reaches the same bound, and the symmetric
/// threshold of all M + 1 meshes is no larger). A finite threshold needs M >= 1/alpha - 1
/// meshes (19 at alpha = 0.05); with fewer it is +infinity and sets hold every class.
/// `n` of the result counts meshes, `k` is `ceil((M + 1)(1 - alpha))`.
pub fn calibrate_per_mesh(meshes: &[(Vec<Vec<f64>>, Vec<usize>)], alpha: f64) -> Result<Calibration, ConformalError> {
    if !(alpha > 0.0 && alpha < 1.0) {
        return Err(ConformalError::InvalidAlpha(alpha));
    }
    let mut weighted: Vec<(f64, f64)> = Vec::new();
    let mut classes = None;
    let mut m = 0usize;
    for (probs, labels) in meshes {
        if probs.is_empty() {
            continue;
        }
        let c = validate_rows(probs, classes)?;
        classes = Some(c);
        validate_labels(labels, probs.len(), c)?;
        let w = 1.0 / probs.len() as f64;
        weighted.extend(probs.iter().zip(labels).map(|(row, &y)| (aps_scores(row, None)[y], w)));
        m += 1;
    }
    let classes = classes.ok_or(ConformalError::Empty("probability rows"))?;
    weighted.sort_by(|a, b| a.0.total_cmp(&b.0));
    let target = (m as f64 + 1.0) * (1.0 - alpha);
    let mut cum = 0.0;
    let mut threshold = None;
    for (i, &(score, w)) in weighted.iter().enumerate() {
        cum += w;
        // Equal scores enter together: the threshold is a score, and F_m counts <=.
        let last_of_tie = weighted.get(i + 1).is_none_or(|next| next.0 != score);
        if last_of_tie && cum >= target - 1e-9 {
            threshold = Some(score);
            break;
        }
    }
    let mut warnings = Vec::new();
    if threshold.is_none() {
        warnings.push(format!(
            "alpha = {alpha} with {m} calibration meshes: a finite per-mesh threshold needs at least {} \
             meshes, so every prediction set holds all classes",
            min_points_for_finite_threshold(alpha)
        ));
    }
    Ok(Calibration {
        method: Method::ApsPerMesh,
        alpha,
        n: m,
        classes,
        k: quantile_rank(m, alpha),
        threshold,
        thresholds: None,
        n_per_class: None,
        randomized: false,
        seed: None,
        warnings,
        temperature: None,
        regularization: None,
        empty_sets: false,
    })
}

/// The prediction set of each row: `sets[i][c]` is true when class c is in row i's set.
/// Randomised calibrations draw U per row position (`Phase::Sets`), so the same rows give the
/// same sets.
pub fn prediction_sets(cal: &Calibration, probs: &[Vec<f64>]) -> Result<Vec<Vec<bool>>, ConformalError> {
    cal.validate()?;
    validate_rows(probs, Some(cal.classes))?;
    let seed = if cal.randomized { cal.seed } else { None };
    let scaled = cal.temperature.map(|t| raps::scale_rows(probs, t));
    let sets = scaled
        .as_deref()
        .unwrap_or(probs)
        .iter()
        .enumerate()
        .map(|(i, row)| {
            let u = seed.map(|s| randomization_u(s, Phase::Sets, i));
            let scores = match &cal.regularization {
                Some(reg) => raps::raps_scores(row, u, reg),
                None => aps_scores(row, u),
            };
            let mut set: Vec<bool> =
                scores.iter().enumerate().map(|(c, &s)| cal.threshold_for(c).is_none_or(|t| s <= t)).collect();
            if !cal.empty_sets && !set.contains(&true) {
                set[top_class(row)] = true;
            }
            set
        })
        .collect();
    Ok(sets)
}

fn check_sets_labels(sets: &[Vec<bool>], labels: &[usize]) -> Result<(), ConformalError> {
    if sets.is_empty() {
        return Err(ConformalError::Empty("prediction sets"));
    }
    if labels.len() != sets.len() {
        let first_unmatched = sets.len().min(labels.len()) + 1;
        return Err(ConformalError::LengthMismatch { rows: sets.len(), labels: labels.len(), first_unmatched });
    }
    for (i, (s, &y)) in sets.iter().zip(labels).enumerate() {
        if y >= s.len() {
            return Err(ConformalError::LabelOutOfRange { row: i + 1, label: y, classes: s.len() });
        }
    }
    Ok(())
}

/// Fraction of rows whose set contains the true label.
pub fn coverage(sets: &[Vec<bool>], labels: &[usize]) -> Result<f64, ConformalError> {
    check_sets_labels(sets, labels)?;
    let hits = sets.iter().zip(labels).filter(|(s, &y)| s[y]).count();
    Ok(hits as f64 / sets.len() as f64)
}

/// Coverage among the rows of each true class (`None` for a class with no rows).
pub fn coverage_per_class(
    sets: &[Vec<bool>],
    labels: &[usize],
    classes: usize,
) -> Result<Vec<Option<f64>>, ConformalError> {
    check_sets_labels(sets, labels)?;
    let mut hits = vec![0usize; classes];
    let mut total = vec![0usize; classes];
    for (i, (s, &y)) in sets.iter().zip(labels).enumerate() {
        if y >= classes {
            return Err(ConformalError::LabelOutOfRange { row: i + 1, label: y, classes });
        }
        total[y] += 1;
        hits[y] += usize::from(s[y]);
    }
    Ok(hits.iter().zip(&total).map(|(&h, &t)| (t > 0).then(|| h as f64 / t as f64)).collect())
}

/// Mean number of classes per set.
pub fn mean_set_size(sets: &[Vec<bool>]) -> Result<f64, ConformalError> {
    if sets.is_empty() {
        return Err(ConformalError::Empty("prediction sets"));
    }
    let total: usize = sets.iter().map(|s| s.iter().filter(|&&b| b).count()).sum();
    Ok(total as f64 / sets.len() as f64)
}

#[cfg(test)]
mod tests;

#[cfg(test)]
#[path = "raps_tests.rs"]
mod raps_tests;
