//! Property-based fuzzing of the rules expression parser, rule sets and the conformal CSV
//! reader (issue 15): random and mutated inputs seeded from the bundled rule sets and small
//! CSV files, through the shared harness (crates/util/tests/support/fuzz.rs: fixed seed,
//! `HANGAR_FUZZ_CASES` cases, a time bound, 2 MiB stacks).

#[path = "../../util/tests/support/fuzz.rs"]
mod support;
use std::path::Path;
use support::{fuzz, read_all, repo};

#[test]
fn fuzz_rules_expressions_and_rule_sets() {
    let sets = read_all(&repo().join("examples/rules"), "yaml");
    // The expressions of the bundled rule sets, and the files themselves.
    let mut exprs: Vec<String> = sets
        .iter()
        .flat_map(|s| s.lines())
        .filter_map(|l| l.split_once(": ").map(|(_, v)| v.trim().trim_matches('"').to_string()))
        .filter(|v| v.chars().any(|c| "+-*/^(".contains(c)))
        .collect();
    exprs.push("max(1e-6, min(2, sqrt(2) ^ -2 ^ 0.5)) / (1 - -1)".into());
    fuzz("expression", exprs, |s| {
        if let Ok(e) = hangar_cad::rules::expr::parse(s) {
            let vars: indexmap::IndexMap<String, f64> = e.variables().into_iter().map(|(n, _)| (n, 1.5)).collect();
            if let Ok(v) = e.eval(&vars) {
                assert!(v.is_finite(), "evaluation gave {v}");
            }
        }
    });
    fuzz("rule set", sets, |s| {
        if let Ok(set) = hangar_cad::rules::db::parse_rule_set(s, "fuzz.yaml") {
            let _ = set.check();
        }
    });
}

#[test]
fn fuzz_conformal_csv_reader() {
    let seeds = vec![
        "p0,p1,p2\n0.2,0.3,0.5\n0.1,0.1,0.8\n\n1,0,0\n".to_string(),
        "2.500000000000000000e-01 7.500000000000000000e-01\n5.0e-01 5.0e-01\n".to_string(),
        "label\n0\n2\n1.000000000000000000e+00\n".to_string(),
        "\u{feff}0,1\r\n1,0\r\n".to_string(),
    ];
    fuzz("conformal csv", seeds, |s| {
        let p = Path::new("fuzz.csv");
        let probs = hangar_cad::conformal::csv::parse_probs(s, p);
        let labels = hangar_cad::conformal::csv::parse_labels(s, p);
        if let (Ok(probs), Ok(labels)) = (probs, labels) {
            let n = probs.len().min(labels.len());
            let _ = hangar_cad::conformal::calibrate(&probs[..n], &labels[..n], &Default::default());
        }
    });
}
