//! Tests of RAPS and temperature scaling, held to a reference construction of the sets
//! written the way the RAPS paper describes them (sort, cumulative mass plus penalty, a
//! prefix of the ranking and one randomised boundary class), not the way `raps` computes
//! them (a score per class against the threshold).

use super::raps::*;
use super::*;

/// `meshes` synthetic meshes of `faces` rows over 4 classes: a peaked true class with a
/// noisy tail, 10-20 % of rows wrong, drawn from `seed`.
fn synthetic(seed: u64, meshes: usize, faces: usize) -> Vec<(Vec<Vec<f64>>, Vec<usize>)> {
    let mut r = rng::SplitMix64::new(seed);
    (0..meshes)
        .map(|_| {
            let mut probs = Vec::new();
            let mut labels = Vec::new();
            for _ in 0..faces {
                let y = r.below(4);
                let top = if r.next_f64() < 0.85 { y } else { (y + 1 + r.below(3)) % 4 };
                let mut row: Vec<f64> = (0..4).map(|_| 0.02 + 0.2 * r.next_f64()).collect();
                row[top] += 1.0 + 2.0 * r.next_f64();
                let sum: f64 = row.iter().sum();
                probs.push(row.iter().map(|p| p / sum).collect());
                labels.push(y);
            }
            (probs, labels)
        })
        .collect()
}

/// The paper's construction of one row's set: the classes in rank order while their
/// cumulative mass plus penalty stays within `tau`, then (randomised) the next class when
/// `u` clears the boundary: included iff `cum + pen - u * p <= tau`; an empty set then gets
/// the top class unless `zero_sets` (the authors' code and its `allow_zero_sets`).
fn reference_set(row: &[f64], tau: f64, reg: &Regularization, u: Option<f64>, zero_sets: bool) -> Vec<bool> {
    let mut order: Vec<usize> = (0..row.len()).collect();
    order.sort_by(|&a, &b| row[b].partial_cmp(&row[a]).unwrap().then(a.cmp(&b)));
    let mut set = vec![false; row.len()];
    let mut cum = 0.0;
    for (i, &c) in order.iter().enumerate() {
        cum += row[c];
        let pen = reg.lambda * (i + 1).saturating_sub(reg.k_reg) as f64;
        let inside = match u {
            None => cum + pen <= tau,
            Some(u) => cum + pen - u * row[c] <= tau,
        };
        if !inside {
            break;
        }
        set[c] = true;
    }
    if !zero_sets && !set.contains(&true) {
        set[order[0]] = true;
    }
    set
}

fn rows_of(meshes: &[(Vec<Vec<f64>>, Vec<usize>)]) -> (Vec<Vec<f64>>, Vec<usize>) {
    (meshes.iter().flat_map(|m| m.0.clone()).collect(), meshes.iter().flat_map(|m| m.1.clone()).collect())
}

#[test]
fn without_penalty_or_temperature_raps_is_aps() {
    let meshes = synthetic(3, 6, 40);
    let (probs, labels) = rows_of(&meshes);
    for randomized in [false, true] {
        let raps = RapsOptions {
            alpha: 0.1,
            randomized,
            seed: Some(5),
            k_reg: Some(1),
            lambda: Some(0.0),
            temperature: false,
            empty_sets: false,
        };
        let r = calibrate_raps(&meshes, &raps).unwrap();
        let a = calibrate(
            &probs,
            &labels,
            &CalibrateOptions { alpha: 0.1, randomized, seed: Some(5), ..Default::default() },
        )
        .unwrap();
        assert_eq!((r.threshold, r.n, r.k), (a.threshold, a.n, a.k));
        assert_eq!(prediction_sets(&r, &probs).unwrap(), prediction_sets(&a, &probs).unwrap());
    }
}

#[test]
fn sets_are_the_reference_construction() {
    let meshes = synthetic(7, 10, 60);
    let (test, _) = rows_of(&synthetic(8, 4, 80));
    let mut emptied = 0;
    // At alpha 0.3 the threshold falls below the top probability of the surest rows.
    for (alpha, randomized, empty_sets) in (0..8).map(|b| ([0.05, 0.3][b & 1], b & 2 == 2, b & 4 == 4)) {
        let opts = RapsOptions { alpha, randomized, seed: Some(2), empty_sets, ..Default::default() };
        let cal = calibrate_raps(&meshes, &opts).unwrap();
        let (reg, t, tau) = (cal.regularization.unwrap(), cal.temperature.unwrap(), cal.threshold.unwrap());
        assert!(LAMBDAS.contains(&reg.lambda) && reg.k_reg >= 1 && reg.tuning_rows == 2 * 60, "{reg:?}");
        assert_eq!(cal.empty_sets, empty_sets);
        let sets = prediction_sets(&cal, &test).unwrap();
        for (i, (row, set)) in scale_rows(&test, t).iter().zip(&sets).enumerate() {
            let u = cal.seed.filter(|_| randomized).map(|s| randomization_u(s, Phase::Sets, i));
            assert_eq!(set, &reference_set(row, tau, &reg, u, empty_sets), "row {i}");
        }
        emptied += sets.iter().filter(|s| !s.contains(&true)).count();
        if !empty_sets {
            assert!(sets.iter().all(|s| s.contains(&true)), "a set without its top class");
        }
    }
    // The case the rule is for occurs here: some sets come out empty without it.
    assert!(emptied > 0, "no row left empty by the bare rule: the test shows nothing");
}

#[test]
fn coverage_holds_on_exchangeable_data_and_the_penalty_keeps_sets_small() {
    let meshes = synthetic(21, 20, 100);
    let (test, labels) = rows_of(&synthetic(22, 20, 100));
    let raps = calibrate_raps(&meshes, &RapsOptions { alpha: 0.1, ..Default::default() }).unwrap();
    let sets = prediction_sets(&raps, &test).unwrap();
    let cov = coverage(&sets, &labels).unwrap();
    assert!(cov >= 0.88, "coverage {cov}");
    // A large λ with k_reg 1 leaves only the classes the top one's mass already covers.
    let strict =
        RapsOptions { alpha: 0.1, k_reg: Some(1), lambda: Some(0.5), temperature: false, ..Default::default() };
    let c = calibrate_raps(&meshes, &strict).unwrap();
    let heavy = mean_set_size(&prediction_sets(&c, &test).unwrap()).unwrap();
    let (probs, cal_labels) = rows_of(&meshes);
    let aps = calibrate(&probs, &cal_labels, &CalibrateOptions { alpha: 0.1, ..Default::default() }).unwrap();
    let plain = mean_set_size(&prediction_sets(&aps, &test).unwrap()).unwrap();
    assert!(heavy <= plain, "RAPS {heavy} vs APS {plain}");
}

#[test]
fn the_fitted_temperature_minimises_the_likelihood_and_keeps_the_ranking() {
    let (probs, labels) = rows_of(&synthetic(5, 3, 200));
    let t = fit_temperature(&probs, &labels);
    let grid_best = (1..=400)
        .map(|i| i as f64 * 0.01)
        .map(|t| (t, nll(&probs, &labels, t)))
        .fold((1.0, f64::INFINITY), |b, x| if x.1 < b.1 { x } else { b });
    assert!((t - grid_best.0).abs() < 0.02, "fitted {t}, grid {grid_best:?}");
    assert!(nll(&probs, &labels, t) <= grid_best.1 + 1e-9);
    for (row, scaled) in probs.iter().zip(scale_rows(&probs, t)) {
        assert!((scaled.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert_eq!(rank_order(row), rank_order(&scaled));
    }
}

#[test]
fn a_raps_calibration_round_trips_and_is_checked() {
    let cal = calibrate_raps(&synthetic(1, 5, 30), &RapsOptions::default()).unwrap();
    let back: Calibration = serde_json::from_str(&serde_json::to_string(&cal).unwrap()).unwrap();
    assert_eq!((back.method, back.regularization), (Method::Raps, cal.regularization));
    back.validate().unwrap();
    let mut bad = back.clone();
    bad.regularization = None;
    assert!(bad.validate().unwrap_err().to_string().contains("needs its regularization"));
    let mut bad = back;
    bad.temperature = Some(0.0);
    assert!(bad.validate().is_err());
    // One mesh of one face cannot be split into tuning and calibration rows.
    let e = calibrate_raps(&synthetic(1, 1, 1), &RapsOptions::default()).unwrap_err();
    assert!(e.to_string().contains("RAPS needs rows for tuning and for calibration"), "{e}");
}
