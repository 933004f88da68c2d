//! APS conformal prediction: coverage on synthetic exchangeable data over many random
//! calibration/test splits, agreement with a straightforward reference computation, the
//! infinite-threshold case, and input errors that name their row.

use hangar_cad::conformal::{
    self, calibrate, coverage, coverage_per_class, mean_set_size, prediction_sets, randomization_u, CalibrateOptions,
    Calibration, ConformalError, Method, Phase,
};
use hangar_util::rng::SplitMix64;

const CLASSES: usize = 4;

/// Softmax outputs of random logits (class biases make the classes unequally frequent) and
/// labels drawn from them: a perfectly calibrated model, so the data are exchangeable.
fn synthetic(n: usize, seed: u64) -> (Vec<Vec<f64>>, Vec<usize>) {
    let bias = [0.8, 0.0, -0.6, 0.3];
    let mut r = SplitMix64::new(seed);
    let mut probs = Vec::with_capacity(n);
    let mut labels = Vec::with_capacity(n);
    for _ in 0..n {
        let z: Vec<f64> = bias.iter().map(|b| (b + 1.5 * r.normal()).exp()).collect();
        let s: f64 = z.iter().sum();
        let p: Vec<f64> = z.iter().map(|v| v / s).collect();
        let u = r.next_f64();
        let mut acc = 0.0;
        let y = p
            .iter()
            .position(|&q| {
                acc += q;
                u < acc
            })
            .unwrap_or(CLASSES - 1);
        probs.push(p);
        labels.push(y);
    }
    (probs, labels)
}

fn pick<T: Clone>(v: &[T], idx: &[usize]) -> Vec<T> {
    idx.iter().map(|&i| v[i].clone()).collect()
}

fn mean_se(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, (var / n).sqrt())
}

struct SplitStats {
    coverage: Vec<f64>,
    per_class: Vec<Vec<f64>>,
    size: Vec<f64>,
    k: usize,
}

/// Calibrates on `n_cal` random points of a fixed pool and tests on the rest, `splits` times.
fn run_splits(opts: &CalibrateOptions, n_cal: usize, splits: usize) -> SplitStats {
    let (probs, labels) = synthetic(3000, 17);
    let mut r = SplitMix64::new(99);
    let mut idx: Vec<usize> = (0..probs.len()).collect();
    let mut st = SplitStats { coverage: vec![], per_class: vec![vec![]; CLASSES], size: vec![], k: 0 };
    for s in 0..splits {
        r.shuffle(&mut idx);
        let (cal_i, test_i) = idx.split_at(n_cal);
        let o = CalibrateOptions { seed: Some(s as u64), ..opts.clone() };
        let cal = calibrate(&pick(&probs, cal_i), &pick(&labels, cal_i), &o).unwrap();
        st.k = cal.k;
        let test_y = pick(&labels, test_i);
        let sets = prediction_sets(&cal, &pick(&probs, test_i)).unwrap();
        st.coverage.push(coverage(&sets, &test_y).unwrap());
        st.size.push(mean_set_size(&sets).unwrap());
        for (c, v) in coverage_per_class(&sets, &test_y, CLASSES).unwrap().into_iter().enumerate() {
            st.per_class[c].push(v.unwrap());
        }
    }
    st
}

/// Mean coverage >= 1 - alpha (up to three standard errors of the Monte Carlo mean), not
/// absurdly above it, and equal to k/(n+1), its exact expectation for continuous scores.
fn check_marginal(st: &SplitStats, alpha: f64, n_cal: usize) -> f64 {
    let (m, se) = mean_se(&st.coverage);
    let exact = st.k as f64 / (n_cal + 1) as f64;
    eprintln!("mean coverage {m:.4} +- {se:.4} (exact expectation {exact:.4}, 1 - alpha {})", 1.0 - alpha);
    assert!(m >= 1.0 - alpha - 3.0 * se, "mean coverage {m} below 1 - alpha = {}", 1.0 - alpha);
    assert!(m <= 1.0 - alpha + 0.05, "mean coverage {m} absurdly high");
    assert!((m - exact).abs() <= 4.0 * se, "mean coverage {m} vs k/(n+1) = {exact}");
    mean_se(&st.size).0
}

#[test]
fn plain_and_randomized_aps_cover_marginally() {
    for alpha in [0.05, 0.1] {
        // The bare rule (empty sets kept) has coverage k/(n+1) exactly in expectation.
        let bare = CalibrateOptions { alpha, empty_sets: true, ..Default::default() };
        let plain = run_splits(&bare, 500, 300);
        let size_plain = check_marginal(&plain, alpha, 500);
        let rand = run_splits(&CalibrateOptions { randomized: true, ..bare.clone() }, 500, 300);
        let size_rand = check_marginal(&rand, alpha, 500);
        eprintln!("alpha {alpha}: mean set size plain {size_plain:.3}, randomised {size_rand:.3}");
        // Randomisation only trims the boundary class: never larger sets on average.
        assert!(size_rand <= size_plain + 0.01, "{size_rand} vs {size_plain}");
        assert!(size_plain < CLASSES as f64 && size_rand > 1.0);
        // The default gives an empty set its top class: the same splits, supersets, so at
        // least the bare rule's coverage in every split, and never an empty set.
        for (randomized, bare_st) in [(false, &plain), (true, &rand)] {
            let st = run_splits(&CalibrateOptions { alpha, randomized, ..Default::default() }, 500, 300);
            for (with_top, without) in st.coverage.iter().zip(&bare_st.coverage) {
                assert!(with_top >= without, "randomized {randomized}: {with_top} < {without}");
            }
            assert!(st.size.iter().all(|&s| s >= 1.0), "randomized {randomized}: an empty set");
            let (m, se) = mean_se(&st.coverage);
            assert!(m >= 1.0 - alpha - 3.0 * se, "randomized {randomized}: mean coverage {m}");
        }
    }
}

#[test]
fn class_conditional_covers_every_class() {
    let alpha = 0.1;
    for randomized in [false, true] {
        let st = run_splits(
            &CalibrateOptions { alpha, class_conditional: true, randomized, ..Default::default() },
            500,
            300,
        );
        for (c, cov) in st.per_class.iter().enumerate() {
            let (m, se) = mean_se(cov);
            eprintln!("randomized {randomized}, class {c}: mean coverage {m:.4} +- {se:.4}");
            assert!(m >= 1.0 - alpha - 3.0 * se, "class {c}: {m}");
            assert!(m <= 1.0 - alpha + 0.05, "class {c}: {m}");
        }
    }
}

// ---- an independent, straightforward reference ----

/// k = ceil((n+1)(1-alpha)) for alpha = num/den, in integers.
fn ref_k(n: usize, num: usize, den: usize) -> usize {
    ((n + 1) * (den - num)).div_ceil(den)
}

/// Scores of every class: insertion-sort the classes (probability descending, lower index
/// first on ties), accumulate in that order.
fn ref_scores(p: &[f64], u: Option<f64>) -> Vec<f64> {
    let mut order: Vec<usize> = Vec::new();
    for j in 0..p.len() {
        let at = order.iter().position(|&o| p[j] > p[o]).unwrap_or(order.len());
        order.insert(at, j);
    }
    let mut out = vec![0.0; p.len()];
    let mut cum = 0.0;
    for &j in &order {
        cum += p[j];
        out[j] = cum - u.map_or(0.0, |u| u * p[j]);
    }
    out
}

fn ref_threshold(mut scores: Vec<f64>, k: usize) -> Option<f64> {
    scores.sort_by(|a, b| a.partial_cmp(b).unwrap());
    (k <= scores.len()).then(|| scores[k - 1])
}

fn u_of(seed: Option<u64>, phase: Phase, i: usize) -> Option<f64> {
    seed.map(|s| randomization_u(s, phase, i))
}

fn ref_calibrate(
    probs: &[Vec<f64>],
    labels: &[usize],
    num: usize,
    den: usize,
    seed: Option<u64>,
    cc: bool,
) -> Vec<Option<f64>> {
    let scores: Vec<f64> = probs
        .iter()
        .zip(labels)
        .enumerate()
        .map(|(i, (p, &y))| ref_scores(p, u_of(seed, Phase::Calibration, i))[y])
        .collect();
    if !cc {
        return vec![ref_threshold(scores.clone(), ref_k(scores.len(), num, den)); CLASSES];
    }
    (0..CLASSES)
        .map(|c| {
            let sc: Vec<f64> = scores.iter().zip(labels).filter(|(_, &y)| y == c).map(|(&s, _)| s).collect();
            let k = ref_k(sc.len(), num, den);
            ref_threshold(sc, k)
        })
        .collect()
}

/// The sets: every class whose score is within its threshold; when none is, the top class
/// (highest probability, lower index on ties) unless `empty_sets`.
fn ref_sets(probs: &[Vec<f64>], t: &[Option<f64>], seed: Option<u64>, empty_sets: bool) -> Vec<Vec<bool>> {
    probs
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let s = ref_scores(p, u_of(seed, Phase::Sets, i));
            let mut set: Vec<bool> = (0..CLASSES).map(|c| t[c].is_none_or(|t| s[c] <= t)).collect();
            if !empty_sets && set.iter().all(|&b| !b) {
                let top = (0..CLASSES).fold(0, |best, c| if p[c] > p[best] { c } else { best });
                set[top] = true;
            }
            set
        })
        .collect()
}

#[test]
fn thresholds_and_sets_match_the_reference() {
    let (probs, labels) = synthetic(1400, 3);
    // Rounded copies make exact probability ties common (the tie rule matters).
    let tied: Vec<Vec<f64>> = probs
        .iter()
        .map(|p| {
            let mut q: Vec<f64> = p.iter().map(|v| (v * 8.0).round() / 8.0).collect();
            let s: f64 = q.iter().sum();
            q.iter_mut().for_each(|v| *v /= s);
            q
        })
        .collect();
    for data in [&probs, &tied] {
        let (cal_p, test_p) = data.split_at(700);
        let cal_y = &labels[..700];
        for (num, den) in [(1, 20), (1, 10), (1, 5), (1, 2)] {
            let alpha = num as f64 / den as f64;
            for (randomized, cc, empty_sets) in (0..8).map(|b| (b & 1 == 1, b & 2 == 2, b & 4 == 4)) {
                let opts = CalibrateOptions { alpha, randomized, class_conditional: cc, seed: Some(7), empty_sets };
                let cal = calibrate(cal_p, cal_y, &opts).unwrap();
                let seed = randomized.then_some(7);
                let want = ref_calibrate(cal_p, cal_y, num, den, seed, cc);
                assert_eq!(cal.k, ref_k(700, num, den));
                assert_eq!(cal.method, Method::new(randomized, cc));
                let got: Vec<Option<f64>> = match &cal.thresholds {
                    Some(t) => t.clone(),
                    None => vec![cal.threshold; CLASSES],
                };
                assert_eq!(got, want, "alpha {alpha}, randomized {randomized}, class-conditional {cc}");
                if cc {
                    let counts: Vec<usize> = (0..CLASSES).map(|c| cal_y.iter().filter(|&&y| y == c).count()).collect();
                    assert_eq!(cal.n_per_class.as_ref(), Some(&counts));
                }
                let sets = prediction_sets(&cal, test_p).unwrap();
                assert_eq!(
                    sets,
                    ref_sets(test_p, &want, seed, empty_sets),
                    "alpha {alpha}, randomized {randomized}, cc {cc}, empty sets {empty_sets}"
                );
            }
        }
    }
}

#[test]
fn too_few_points_give_full_sets_and_a_warning() {
    let (probs, labels) = synthetic(30, 5);
    // n = 10, alpha = 0.05: k = ceil(11 * 0.95) = 11 > 10.
    let cal = calibrate(&probs[..10], &labels[..10], &CalibrateOptions::default()).unwrap();
    assert_eq!(cal.threshold, None);
    assert_eq!(cal.k, 11);
    assert_eq!(cal.warnings.len(), 1);
    let w = &cal.warnings[0];
    assert!(w.contains("+infinity") && w.contains("at least 19"), "{w}");
    let sets = prediction_sets(&cal, &probs[10..]).unwrap();
    assert!(sets.iter().all(|s| s.iter().all(|&b| b)));
    let json = serde_json::to_value(&cal).unwrap();
    assert!(json["threshold"].is_null());
    let back: Calibration = serde_json::from_value(json).unwrap();
    assert_eq!(prediction_sets(&back, &probs[10..]).unwrap(), sets);

    // 19 points suffice.
    let cal = calibrate(&probs[..19], &labels[..19], &CalibrateOptions::default()).unwrap();
    assert!(cal.threshold.is_some() && cal.warnings.is_empty());

    // Class-conditional: each class needs its own 19 points; a missing class is infinite too.
    let (probs, labels) = synthetic(200, 8);
    let keep: Vec<usize> = (0..200).filter(|&i| labels[i] != 3).collect();
    let p = pick(&probs, &keep);
    let l = pick(&labels, &keep);
    let opts = CalibrateOptions { alpha: 0.05, class_conditional: true, ..Default::default() };
    let cal = calibrate(&p, &l, &opts).unwrap();
    let t = cal.thresholds.as_ref().unwrap();
    assert_eq!(t[3], None);
    assert!(cal.warnings.iter().any(|w| w.starts_with("class 3:") && w.contains("0 calibration points")));
    let sets = prediction_sets(&cal, &probs).unwrap();
    assert!(sets.iter().all(|s| s[3]), "class 3 is in every set");
    let json = serde_json::to_value(&cal).unwrap();
    assert!(json["thresholds"][3].is_null());
}

/// Bad calibration input: probabilities, labels, the row to be named, what the message says.
type BadCase = (Vec<Vec<f64>>, Vec<usize>, usize, &'static str);

fn row_of(r: Result<Calibration, ConformalError>) -> (Option<usize>, String) {
    let e = r.unwrap_err();
    (e.row(), e.to_string())
}

#[test]
fn every_bad_input_names_its_row() {
    let o = CalibrateOptions::default();
    let good = vec![vec![0.5, 0.5], vec![0.2, 0.8], vec![1.0, 0.0]];
    let labels = [0, 1, 0];

    for alpha in [0.0, 1.0, -0.1, 1.5, f64::NAN] {
        let e = calibrate(&good, &labels, &CalibrateOptions { alpha, ..o.clone() }).unwrap_err();
        assert!(matches!(e, ConformalError::InvalidAlpha(_)) && e.to_string().contains("alpha"), "{e}");
    }

    let cases: Vec<BadCase> = vec![
        (vec![vec![0.5, 0.5], vec![0.2, 0.8], vec![1.0]], labels.to_vec(), 3, "columns"),
        (vec![vec![0.5, 0.5], vec![1.2, -0.2], vec![1.0, 0.0]], labels.to_vec(), 2, "negative"),
        (vec![vec![0.5, 0.5], vec![0.2, 0.8], vec![f64::NAN, 1.0]], labels.to_vec(), 3, "not a number"),
        (vec![vec![f64::INFINITY, 0.5], vec![0.2, 0.8]], vec![0, 1], 1, "not finite"),
        (vec![vec![0.5, 0.5], vec![0.2, 0.7], vec![1.0, 0.0]], labels.to_vec(), 2, "1e-3"),
        (vec![vec![0.5, 0.5], vec![0.2, 0.8], vec![1.0, 0.0]], vec![0, 1, 2], 3, "out of range"),
        (vec![vec![0.5, 0.5], vec![0.2, 0.8], vec![1.0, 0.0]], vec![0, 1], 3, "labels"),
        (vec![vec![]], vec![0], 1, "no columns"),
    ];
    for (probs, labels, row, what) in cases {
        let (r, m) = row_of(calibrate(&probs, &labels, &o));
        assert_eq!(r, Some(row), "{m}");
        assert!(m.contains(&format!("row {row}")) && m.contains(what), "{m}");
    }
    // Within the tolerance is fine.
    calibrate(&[vec![0.5, 0.5004]], &[0], &o).unwrap();

    let e = calibrate(&[], &[], &o).unwrap_err();
    assert!(matches!(e, ConformalError::Empty(_)), "{e}");

    // Prediction: rows of another width than the calibration's classes, bad values.
    let cal = calibrate(&good, &labels, &CalibrateOptions { alpha: 0.5, ..o.clone() }).unwrap();
    let e = prediction_sets(&cal, &[vec![0.5, 0.5], vec![0.2, 0.3, 0.5]]).unwrap_err();
    assert_eq!(e.row(), Some(2));
    assert!(e.to_string().contains("row 2 has 3 columns, expected 2"), "{e}");
    let e = prediction_sets(&cal, &[vec![0.5, 0.5], vec![0.5, 0.5], vec![0.9, 0.0]]).unwrap_err();
    assert_eq!(e.row(), Some(3));
    assert!(prediction_sets(&cal, &[]).is_err());

    // Coverage helpers.
    let sets = vec![vec![true, false], vec![false, true]];
    assert_eq!(coverage(&sets, &[0, 0]).unwrap(), 0.5);
    assert_eq!(coverage(&sets, &[0, 5]).unwrap_err().row(), Some(2));
    assert_eq!(coverage(&sets, &[0]).unwrap_err().row(), Some(2));
    assert!(mean_set_size(&[]).is_err());
}

#[test]
fn csv_files_feed_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("p.csv");
    let l = dir.path().join("l.csv");
    std::fs::write(&p, "fuselage,stabilizer,engine,wing\n0.7,0.1,0.1,0.1\n0.1,0.6,0.2,0.1\n0.25,0.25,0.25,0.25\n")
        .unwrap();
    std::fs::write(&l, "0\n1\n3\n").unwrap();
    let probs = conformal::read_probs_csv(&p).unwrap();
    let labels = conformal::read_labels_csv(&l).unwrap();
    assert_eq!(probs.len(), 3);
    assert_eq!(labels, vec![0, 1, 3]);
    let cal = calibrate(&probs, &labels, &CalibrateOptions { alpha: 0.5, ..Default::default() }).unwrap();
    // Scores 0.7, 0.6, 1.0 (uniform row: class 3 ranks last); k = ceil(4 * 0.5) = 2 -> 0.7.
    assert_eq!(cal.threshold, Some(0.7));
    let out = dir.path().join("s.csv");
    conformal::write_sets_csv(&out, &prediction_sets(&cal, &probs).unwrap()).unwrap();
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "1,0,0,0\n0,1,0,0\n1,1,0,0\n");

    std::fs::write(&p, "0.7,0.1,0.1,0.1\n0.1,0.6,0.2\n").unwrap();
    let probs = conformal::read_probs_csv(&p).unwrap();
    let e = calibrate(&probs, &[0, 1], &CalibrateOptions::default()).unwrap_err();
    assert!(e.to_string().contains("row 2 has 3 columns, expected 4"), "{e}");
}
