//! `hangar conformal calibrate | sets`: APS conformal prediction on CSV files of class
//! probabilities, for any classifier (see `hangar_cad::conformal`).
//!
//! Outputs go to `-o` (written atomically) or stdout; warnings go to stderr. Bad input exits
//! with code 2 and names the file and row.

use super::CliError;
use clap::Subcommand;
use hangar_cad::conformal::{self, CalibrateOptions, Calibration, ConformalError};
use std::path::{Path, PathBuf};

#[derive(Subcommand, Debug)]
pub enum ConformalCommand {
    /// Calibrate prediction sets on held-out probabilities and their true labels.
    Calibrate {
        /// CSV of class probabilities: one row per sample, one column per class (header optional).
        #[arg(long)]
        probs: PathBuf,
        /// CSV of true labels: one 0-based class index per row, matching --probs row by row.
        #[arg(long)]
        labels: PathBuf,
        /// Miscoverage: a set misses the true class with probability at most alpha.
        #[arg(long, default_value_t = 0.05)]
        alpha: f64,
        /// One threshold per true class (Mondrian): coverage holds for every class.
        #[arg(long)]
        class_conditional: bool,
        /// Randomised APS (a seeded uniform U per row): smaller sets, coverage closer to 1 - alpha.
        #[arg(long)]
        randomized: bool,
        /// Seed for --randomized [default: 0].
        #[arg(long)]
        seed: Option<u64>,
        /// Leave a row whose every score exceeds the threshold with an empty set, instead of
        /// its top class.
        #[arg(long)]
        empty_sets: bool,
        /// Calibration JSON to write [default: stdout].
        #[arg(short, long)]
        out: Option<PathBuf>,
    },
    /// Prediction sets for new probabilities: one 0/1 column per class.
    Sets {
        /// Calibration JSON from `hangar conformal calibrate`.
        #[arg(long)]
        calibration: PathBuf,
        /// CSV of class probabilities, as for `calibrate`.
        #[arg(long)]
        probs: PathBuf,
        /// Sets CSV to write [default: stdout].
        #[arg(short, long)]
        out: Option<PathBuf>,
    },
}

/// Bad input, with the file it came from and the row when there is one.
fn input_err(e: ConformalError, file: Option<&Path>) -> CliError {
    let kind = if matches!(e, ConformalError::Io { .. }) { "io" } else { "conformal" };
    let message = match (file, &e) {
        // Csv and Io errors already carry their path.
        (Some(f), e) if !matches!(e, ConformalError::Csv { .. } | ConformalError::Io { .. }) => {
            format!("{}: {e}", f.display())
        }
        _ => e.to_string(),
    };
    let mut detail = serde_json::Map::new();
    if let Some(f) = file {
        detail.insert("file".into(), f.display().to_string().into());
    }
    if let Some(r) = e.row() {
        detail.insert("row".into(), r.into());
    }
    CliError {
        hint: None,
        detail: (!detail.is_empty()).then_some(serde_json::Value::Object(detail)),
        ..CliError::new(kind, message)
    }
}

fn warn(warnings: &[String]) {
    for w in warnings {
        hangar_util::errln!("warning: {w}");
    }
}

pub fn run(cmd: ConformalCommand, json: bool) -> Result<i32, CliError> {
    match cmd {
        ConformalCommand::Calibrate { probs, labels, alpha, class_conditional, randomized, seed, empty_sets, out } => {
            let opts = CalibrateOptions { alpha, randomized, class_conditional, seed, empty_sets };
            calibrate(&probs, &labels, &opts, out.as_deref(), json)
        }
        ConformalCommand::Sets { calibration, probs, out } => sets(&calibration, &probs, out.as_deref(), json),
    }
}

fn calibrate(
    probs_path: &Path,
    labels_path: &Path,
    opts: &CalibrateOptions,
    out: Option<&Path>,
    json: bool,
) -> Result<i32, CliError> {
    let probs = conformal::read_probs_csv(probs_path).map_err(|e| input_err(e, None))?;
    let labels = conformal::read_labels_csv(labels_path).map_err(|e| input_err(e, None))?;
    let cal = conformal::calibrate(&probs, &labels, opts).map_err(|e| {
        // Which file the row is in: labels for label problems, probabilities otherwise.
        let file = match e {
            ConformalError::LabelOutOfRange { .. } => Some(labels_path),
            ConformalError::LengthMismatch { .. } | ConformalError::InvalidAlpha(_) => None,
            _ => Some(probs_path),
        };
        input_err(e, file)
    })?;
    if opts.seed.is_some() && !opts.randomized {
        hangar_util::errln!("warning: --seed has no effect without --randomized");
    }
    warn(&cal.warnings);
    let text = serde_json::to_string_pretty(&cal).map_err(|e| CliError {
        code: 1,
        kind: "internal",
        message: format!("cannot serialise the calibration: {e}"),
        hint: None,
        detail: None,
    })? + "\n";
    match out {
        None => out!("{text}"),
        Some(path) => {
            conformal::write_atomic(path, text.as_bytes()).map_err(|e| input_err(e, None))?;
            if json {
                outln!("{}", serde_json::json!({ "out": path.display().to_string(), "calibration": cal }));
            } else {
                outln!("{} -> {}", summary(&cal), path.display());
            }
        }
    }
    Ok(0)
}

fn fmt_threshold(t: Option<f64>) -> String {
    t.map_or_else(|| "+inf".into(), |v| format!("{v:.6}"))
}

fn summary(cal: &Calibration) -> String {
    let t = match &cal.thresholds {
        Some(ts) => {
            let per: Vec<String> = ts.iter().enumerate().map(|(c, &t)| format!("{c}: {}", fmt_threshold(t))).collect();
            format!("thresholds per class {{{}}}", per.join(", "))
        }
        None => format!("threshold {}", fmt_threshold(cal.threshold)),
    };
    format!("{} on {} points, {} classes, alpha {}: {t}", cal.method.as_str(), cal.n, cal.classes, cal.alpha)
}

fn sets(cal_path: &Path, probs_path: &Path, out: Option<&Path>, json: bool) -> Result<i32, CliError> {
    let text = hangar_util::text::read_text(cal_path)
        .map_err(|e| input_err(ConformalError::Io { path: cal_path.to_path_buf(), source: e.into() }, None))?;
    let cal: Calibration = serde_json::from_str(&text).map_err(|e| CliError {
        code: 2,
        kind: "conformal",
        message: format!("{}: not a calibration file: {e}", cal_path.display()),
        hint: None,
        detail: None,
    })?;
    let probs = conformal::read_probs_csv(probs_path).map_err(|e| input_err(e, None))?;
    let sets = conformal::prediction_sets(&cal, &probs).map_err(|e| {
        let file = if matches!(e, ConformalError::BadCalibration(_)) { cal_path } else { probs_path };
        input_err(e, Some(file))
    })?;
    warn(&cal.warnings);
    let mean = conformal::mean_set_size(&sets).map_err(|e| input_err(e, Some(probs_path)))?;
    let empty = sets.iter().filter(|s| !s.contains(&true)).count();
    match out {
        None if json => {
            let rows: Vec<Vec<u8>> = sets.iter().map(|s| s.iter().map(|&b| u8::from(b)).collect()).collect();
            outln!(
                "{}",
                serde_json::json!({ "rows": sets.len(), "mean_set_size": mean, "empty_sets": empty, "sets": rows })
            );
        }
        None => out!("{}", conformal::sets_to_csv(&sets)),
        Some(path) => {
            conformal::write_sets_csv(path, &sets).map_err(|e| input_err(e, None))?;
            if json {
                outln!(
                    "{}",
                    serde_json::json!({
                        "out": path.display().to_string(), "rows": sets.len(), "mean_set_size": mean, "empty_sets": empty,
                    })
                );
            } else {
                outln!("{} prediction sets (mean size {mean:.3}, {empty} empty) -> {}", sets.len(), path.display());
            }
        }
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hangar_util::rng::SplitMix64;
    use std::fmt::Write as _;

    /// Softmax rows and labels drawn from them.
    fn data(n: usize, classes: usize, seed: u64) -> (String, String, Vec<Vec<f64>>, Vec<usize>) {
        let mut r = SplitMix64::new(seed);
        let (mut p, mut l) = ("p0,p1,p2\n".to_string(), String::new());
        let (mut rows, mut labels) = (Vec::new(), Vec::new());
        for _ in 0..n {
            let z: Vec<f64> = (0..classes).map(|_| (2.0 * r.normal()).exp()).collect();
            let s: f64 = z.iter().sum();
            let row: Vec<f64> = z.iter().map(|v| v / s).collect();
            let u = r.next_f64();
            let mut acc = 0.0;
            let y = row.iter().position(|&q| {
                acc += q;
                u < acc
            });
            let y = y.unwrap_or(classes - 1);
            let cells: Vec<String> = row.iter().map(|v| format!("{v:e}")).collect();
            writeln!(p, "{}", cells.join(",")).unwrap();
            writeln!(l, "{y}").unwrap();
            // What the file holds, so in-memory and file paths see the same numbers.
            rows.push(cells.iter().map(|c| c.parse().unwrap()).collect());
            labels.push(y);
        }
        (p, l, rows, labels)
    }

    fn calibrate_cmd(dir: &Path, out: Option<PathBuf>) -> ConformalCommand {
        ConformalCommand::Calibrate {
            probs: dir.join("p.csv"),
            labels: dir.join("l.csv"),
            alpha: 0.1,
            class_conditional: false,
            randomized: false,
            seed: None,
            empty_sets: false,
            out,
        }
    }

    #[test]
    fn calibrate_then_sets_through_files() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let (p, l, rows, labels) = data(300, 3, 5);
        std::fs::write(d.join("p.csv"), p).unwrap();
        std::fs::write(d.join("l.csv"), l).unwrap();
        assert_eq!(run(calibrate_cmd(d, Some(d.join("cal.json"))), false).unwrap(), 0);
        let cal: Calibration = serde_json::from_str(&std::fs::read_to_string(d.join("cal.json")).unwrap()).unwrap();
        let expected =
            conformal::calibrate(&rows, &labels, &CalibrateOptions { alpha: 0.1, ..Default::default() }).unwrap();
        assert_eq!(cal.k, expected.k);
        let (a, b) = (cal.threshold.unwrap(), expected.threshold.unwrap());
        assert!(a.to_bits().abs_diff(b.to_bits()) <= 1, "{a} vs {b}");

        let cmd = ConformalCommand::Sets {
            calibration: d.join("cal.json"),
            probs: d.join("p.csv"),
            out: Some(d.join("sets.csv")),
        };
        assert_eq!(run(cmd, true).unwrap(), 0);
        let text = std::fs::read_to_string(d.join("sets.csv")).unwrap();
        let want = conformal::sets_to_csv(&conformal::prediction_sets(&cal, &rows).unwrap());
        assert_eq!(text, want);
        assert_eq!(text.lines().count(), 300);
        assert!(text.lines().all(|line| line.split(',').count() == 3));
        // Only the two outputs and the inputs: no temporary files left.
        assert_eq!(std::fs::read_dir(d).unwrap().count(), 4);
    }

    #[test]
    fn class_conditional_randomized_through_files() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let (p, l, ..) = data(200, 3, 9);
        std::fs::write(d.join("p.csv"), p).unwrap();
        std::fs::write(d.join("l.csv"), l).unwrap();
        let cmd = ConformalCommand::Calibrate {
            probs: d.join("p.csv"),
            labels: d.join("l.csv"),
            alpha: 0.1,
            class_conditional: true,
            randomized: true,
            seed: Some(42),
            empty_sets: true,
            out: Some(d.join("cal.json")),
        };
        assert_eq!(run(cmd, true).unwrap(), 0);
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("cal.json")).unwrap()).unwrap();
        assert_eq!(v["method"], "aps_class_conditional_randomized");
        assert_eq!(v["seed"], 42);
        assert_eq!(v["thresholds"].as_array().unwrap().len(), 3);
        assert_eq!(v["empty_sets"], true, "--empty-sets is recorded");
        let cmd = ConformalCommand::Sets { calibration: d.join("cal.json"), probs: d.join("p.csv"), out: None };
        assert_eq!(run(cmd, false).unwrap(), 0);
    }

    #[test]
    fn bad_input_is_code_2_and_names_file_and_row() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(d.join("p.csv"), "0.5,0.5\n0.2,0.7\n").unwrap();
        std::fs::write(d.join("l.csv"), "0\n1\n").unwrap();
        let e = run(calibrate_cmd(d, None), false).unwrap_err();
        assert_eq!(e.code, 2);
        assert!(
            e.message.contains("p.csv") && e.message.contains("row 2") && e.message.contains("1e-3"),
            "{}",
            e.message
        );
        assert_eq!(e.detail.unwrap()["row"], 2);

        std::fs::write(d.join("p.csv"), "0.5,0.5\n0.3,0.7\n").unwrap();
        std::fs::write(d.join("l.csv"), "0\n2\n").unwrap();
        let e = run(calibrate_cmd(d, None), false).unwrap_err();
        assert!(e.message.contains("l.csv") && e.message.contains("row 2"), "{}", e.message);

        std::fs::write(d.join("l.csv"), "0\nx\n").unwrap();
        let e = run(calibrate_cmd(d, None), false).unwrap_err();
        assert!(e.message.contains("l.csv") && e.message.contains("line 2"), "{}", e.message);

        let e = run(calibrate_cmd(&d.join("nowhere"), None), false).unwrap_err();
        assert_eq!((e.code, e.kind), (2, "io"));

        std::fs::write(d.join("cal.json"), "{\"method\": \"aps\"}").unwrap();
        let cmd = ConformalCommand::Sets { calibration: d.join("cal.json"), probs: d.join("p.csv"), out: None };
        let e = run(cmd, false).unwrap_err();
        assert!(e.code == 2 && e.message.contains("not a calibration file"), "{}", e.message);
    }
}
