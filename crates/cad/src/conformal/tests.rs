//! Tests of `conformal`, beside it.

#[test]
fn out_of_range_label_names_the_valid_classes() {
    let e = super::ConformalError::LabelOutOfRange { row: 2, label: 3, classes: 3 };
    assert_eq!(e.to_string(), "row 2: label 3 is out of range (there are 3 classes: 0 to 2)");
}

use super::*;

fn opts(alpha: f64) -> CalibrateOptions {
    CalibrateOptions { alpha, ..Default::default() }
}

/// A mesh whose faces' true class (0) is also their top class, with these APS scores.
fn mesh(scores: &[f64]) -> (Vec<Vec<f64>>, Vec<usize>) {
    (
        scores.iter().map(|&s| vec![s, (1.0 - s) / 3.0, (1.0 - s) / 3.0, (1.0 - s) / 3.0]).collect(),
        vec![0; scores.len()],
    )
}

#[test]
fn per_mesh_calibration_weighs_meshes_not_faces() {
    // alpha 0.5, 3 meshes: the threshold is the first score where the meshes' covered
    // shares sum to (3 + 1) * 0.5 = 2: 0.3 (0.5), 0.5 (1.5), 0.6 (1.75), 0.7 (2.0).
    let meshes = [mesh(&[0.3, 0.9]), mesh(&[0.5]), mesh(&[0.6, 0.7, 0.8, 0.95])];
    let c = calibrate_per_mesh(&meshes, 0.5).unwrap();
    assert_eq!((c.method, c.n, c.threshold), (Method::ApsPerMesh, 3, Some(0.7)));
    assert!(c.warnings.is_empty());
    c.validate().unwrap();
    // Face-level APS on the same 7 faces counts the 4-face mesh four times:
    // k = ceil(8 * 0.5) = 4 -> the 4th smallest score, 0.7, here by coincidence; a
    // mesh of many easy faces pulls it down while the per-mesh threshold stays.
    let mut big = mesh(&[0.3; 40]);
    big.0.extend(mesh(&[0.9]).0);
    big.1.push(0);
    let faces =
        calibrate(&[big.0.clone(), meshes[1].0.clone()].concat(), &[big.1.clone(), vec![0]].concat(), &opts(0.5))
            .unwrap();
    assert_eq!(faces.threshold, Some(0.3));
    let per_mesh = calibrate_per_mesh(&[big, meshes[1].clone()], 0.5).unwrap();
    // Shares: 0.3 -> 40/41, 0.5 -> 1 + 40/41 >= (2 + 1) * 0.5 = 1.5.
    assert_eq!(per_mesh.threshold, Some(0.5));
}

#[test]
fn per_mesh_calibration_needs_enough_meshes_for_a_finite_threshold() {
    let few: Vec<_> = (0..18).map(|_| mesh(&[0.4, 0.6])).collect();
    let c = calibrate_per_mesh(&few, 0.05).unwrap();
    assert_eq!(c.threshold, None);
    assert!(c.warnings[0].contains("at least 19 meshes"), "{:?}", c.warnings);
    let enough: Vec<_> = (0..19).map(|_| mesh(&[0.4, 0.6])).collect();
    assert_eq!(calibrate_per_mesh(&enough, 0.05).unwrap().threshold, Some(0.6));
    assert!(calibrate_per_mesh(&[], 0.05).is_err());
}

#[test]
fn scores_follow_rank_order_with_ties_to_lower_index() {
    let s = aps_scores(&[0.2, 0.5, 0.3], None);
    assert_eq!(s, vec![1.0, 0.5, 0.8]);
    // Ties: class 0 ranks before class 2, and -0.0 ties with 0.0.
    let s = aps_scores(&[0.4, 0.2, 0.4, -0.0, 0.0], None);
    assert_eq!(s, vec![0.4, 1.0, 0.8, 1.0, 1.0]);
    let r = aps_scores(&[0.2, 0.5, 0.3], Some(0.5));
    assert_eq!(r, vec![1.0 - 0.1, 0.25, 0.8 - 0.15]);
}

#[test]
fn quantile_rank_is_exact_at_integers() {
    assert_eq!(quantile_rank(19, 0.05), 19);
    assert_eq!(quantile_rank(18, 0.05), 19); // ceil(19 * 0.95) = ceil(18.05)
    assert_eq!(quantile_rank(9, 0.1), 9);
    assert_eq!(quantile_rank(500, 0.05), 476);
    assert_eq!(quantile_rank(0, 0.5), 1);
    assert_eq!(min_points_for_finite_threshold(0.05), 19);
    assert_eq!(min_points_for_finite_threshold(0.1), 9);
    assert_eq!(min_points_for_finite_threshold(0.3), 3); // ceil(4 * 0.7) = 3
    assert_eq!(min_points_for_finite_threshold(0.9), 1);
    for a in [0.01, 0.02, 0.05, 0.1, 0.2, 0.25, 0.3, 0.33, 0.5, 0.77] {
        let m = min_points_for_finite_threshold(a);
        assert!(quantile_rank(m, a) <= m, "{a}");
        assert!(m == 1 || quantile_rank(m - 1, a) > m - 1, "{a}");
    }
}

#[test]
fn small_calibration_threshold() {
    // n = 4, alpha = 0.4: k = ceil(5 * 0.6) = 3.
    let probs = vec![vec![0.9, 0.1], vec![0.6, 0.4], vec![0.3, 0.7], vec![0.5, 0.5]];
    let labels = [0, 1, 1, 1];
    // scores: 0.9, 1.0, 0.7, 1.0 -> sorted 0.7, 0.9, 1.0, 1.0 -> third is 1.0
    let cal = calibrate(&probs, &labels, &opts(0.4)).unwrap();
    assert_eq!(cal.k, 3);
    assert_eq!(cal.threshold, Some(1.0));
    let cal = calibrate(&probs, &labels, &opts(0.7)).unwrap(); // k = ceil(1.5) = 2
    assert_eq!(cal.threshold, Some(0.9));
    let sets = prediction_sets(&cal, &[vec![0.95, 0.05], vec![0.2, 0.8], vec![0.5, 0.5]]).unwrap();
    // Scores: [0.95, 1.0] -> {} by the rule, so its top class {0}; [1.0, 0.8] -> {1};
    // [0.5, 1.0] -> {0} (tie: class 0 first).
    assert_eq!(sets, vec![vec![true, false], vec![false, true], vec![true, false]]);
}

#[test]
fn a_row_surer_than_the_threshold_gets_its_top_class_unless_empty_sets_are_asked_for() {
    let probs = vec![vec![0.9, 0.1]; 20];
    let cal = calibrate(&probs, &[0; 20], &opts(0.1)).unwrap();
    assert_eq!(cal.threshold, Some(0.9));
    // Score 0.95 > 0.9 for class 0: the bare rule's set is empty.
    let sure = [vec![0.95, 0.05], vec![0.04, 0.96]];
    let sets = prediction_sets(&cal, &sure).unwrap();
    assert_eq!(sets, vec![vec![true, false], vec![false, true]]);
    assert_eq!(coverage(&sets, &[0, 1]).unwrap(), 1.0);
    let bare = calibrate(&probs, &[0; 20], &CalibrateOptions { empty_sets: true, ..opts(0.1) }).unwrap();
    assert_eq!(bare.threshold, cal.threshold, "the threshold does not depend on it");
    let sets = prediction_sets(&bare, &sure).unwrap();
    assert_eq!(sets, vec![vec![false, false], vec![false, false]]);
    assert_eq!(mean_set_size(&sets).unwrap(), 0.0);
    assert_eq!(coverage(&sets, &[0, 1]).unwrap(), 0.0);
    // A calibration written before the field existed reads as sets that are never empty.
    let mut json: serde_json::Value = serde_json::to_value(&bare).unwrap();
    json.as_object_mut().unwrap().remove("empty_sets");
    let old: Calibration = serde_json::from_value(json).unwrap();
    assert!(!old.empty_sets);
}

#[test]
fn calibration_json_round_trip_keeps_null_threshold() {
    let probs = vec![vec![0.5, 0.5]; 3];
    let cal = calibrate(&probs, &[0, 1, 0], &opts(0.05)).unwrap();
    assert_eq!(cal.threshold, None);
    assert_eq!(cal.warnings.len(), 1);
    let v = serde_json::to_value(&cal).unwrap();
    assert!(v["threshold"].is_null());
    assert_eq!(v["method"], "aps");
    let back: Calibration = serde_json::from_value(v).unwrap();
    assert_eq!(back, cal);
}

#[test]
fn json_round_trip_of_thresholds_is_within_one_ulp() {
    // serde_json parses floats best-effort unless its `float_roundtrip` feature is on; the
    // drift must stay within one ULP (see `Calibration`).
    let mut r = rng::SplitMix64::new(11);
    for _ in 0..20_000 {
        let x = r.next_f64() * if r.below(2) == 0 { 1.0 } else { 1e-3 };
        let s = serde_json::to_string(&Some(x)).unwrap();
        let y: Option<f64> = serde_json::from_str(&s).unwrap();
        assert!(y.unwrap().to_bits().abs_diff(x.to_bits()) <= 1, "{s}");
    }
}

#[test]
fn validate_rejects_inconsistent_calibrations() {
    let probs = vec![vec![0.5, 0.5]; 30];
    let labels = vec![0; 30];
    let cal = calibrate(&probs, &labels, &CalibrateOptions { randomized: true, ..opts(0.1) }).unwrap();
    assert_eq!(cal.seed, Some(0));
    let mut c = cal.clone();
    c.seed = None;
    assert!(matches!(prediction_sets(&c, &probs), Err(ConformalError::BadCalibration(_))));
    let mut c = cal.clone();
    c.randomized = false;
    assert!(c.validate().is_err());
    let mut c = cal.clone();
    c.thresholds = Some(vec![None, None]);
    assert!(c.validate().is_err());
    let mut c = calibrate(&probs, &labels, &CalibrateOptions { class_conditional: true, ..opts(0.1) }).unwrap();
    c.thresholds = Some(vec![None]);
    assert!(c.validate().is_err());
    let err = prediction_sets(&cal, &[vec![0.5, 0.5], vec![1.0]]).unwrap_err();
    assert_eq!(err.row(), Some(2));
}
