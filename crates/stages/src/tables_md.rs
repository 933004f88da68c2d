//! `tables.md`: the tables of a [`TablesDoc`] laid out as in the paper (percentages), with
//! their captions, the prediction sets' figures, and every per-seed number.

use super::{MeanStd, Table2Row, TablesDoc};
use std::fmt::Write as _;

/// `96.65 ± 0.12` from fractions.
pub fn pct_pm(m: &MeanStd) -> String {
    format!("{:.2} ± {:.2}", m.mean * 100.0, m.std * 100.0)
}

/// `7.0 ± 1.0` from counts.
pub fn count_pm(m: &MeanStd) -> String {
    format!("{:.1} ± {:.1}", m.mean, m.std)
}

fn pct(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{:.2}", v * 100.0))
}

/// `tables.md`.
pub fn markdown(doc: &TablesDoc) -> String {
    let mut s = String::from("# Tables\n\n");
    let runs: usize = doc.table1.iter().map(|r| r.seeds.len()).sum();
    let _ = writeln!(
        s,
        "From {runs} evaluations of {} models. Values are mean ± sample standard deviation (n - 1; 0 for one seed) over seeds.\n",
        doc.table1.len()
    );
    s.push_str("## Table 1: held-out face accuracy\n\n| model | held-out face accuracy % |\n|---|---|\n");
    for r in &doc.table1 {
        let _ = writeln!(s, "| {} | {} |", r.name, pct_pm(&MeanStd { mean: r.mean, std: r.std }));
    }
    s.push_str("\nTop-1 face accuracy on the test meshes of the held-out base aircraft.\n\n");
    if !doc.table2_parts.is_empty() {
        s.push_str("## Table 2: misclassified aircraft parts on the held-out data\n\n");
        table2(&mut s, &doc.table2_parts);
        s.push_str(
            "\nThe paper's unit: each part (geometry component) of each test mesh's CAD model, its class the vote of the faces \
             nearest its CAD surfaces. Root caps and other surfaces with no faces of their own part nearest them (a wing's root \
             inside the fuselage) are left out of their part's vote.\n\n",
        );
    }
    s.push_str("## Table 2 per CAD surface\n\n");
    table2(&mut s, &doc.table2);
    s.push_str(
        "\nEach CAD surface of each test mesh's CAD model as the unit; surfaces with no faces of their own part nearest them \
         (root caps inside the fuselage) are left out. Most under-refined surfaces of any seed: ",
    );
    let most: Vec<String> = doc.table2.iter().map(|r| format!("{} {}", r.name, r.max_under_refined)).collect();
    s.push_str(&most.join(", "));
    s.push_str(".\n");
    sets(&mut s, doc);
    per_seed_tables(&mut s, doc);
    s
}

/// Table 2's rows: the best-trained seed's counts (the paper's protocol) where known, and
/// the mean ± std over seeds beside them.
fn table2(s: &mut String, rows: &[Table2Row]) {
    s.push_str("| model | incorrect | under-refined | over-refined | accuracy % | over seeds: incorrect, under-refined, over-refined, accuracy % |\n");
    s.push_str("|---|---|---|---|---|---|\n");
    for r in rows {
        let acc = r.accuracy.as_ref().map_or_else(|| "-".into(), pct_pm);
        let best = match &r.best {
            Some(b) => format!("{} | {} | {} | {}", b.incorrect, b.under_refined, b.over_refined, pct(b.accuracy)),
            None => "- | - | - | -".into(),
        };
        let _ = writeln!(
            s,
            "| {} | {best} | {}, {}, {}, {acc} |",
            r.name,
            count_pm(&r.incorrect),
            count_pm(&r.under_refined),
            count_pm(&r.over_refined)
        );
    }
    s.push_str(
        "\nThe first four columns are the best-trained seed's (highest best validation accuracy; `-` when the trainings \
         are not among the inputs); counts per seed are summed over its test meshes. Conformal voting: the paper's rule \
         (a single majority class, else the more refined of the top two); the strict vote also weighs every majority class.\n",
    );
}

/// The prediction sets on the test faces, per model.
fn sets(s: &mut String, doc: &TablesDoc) {
    s.push_str("\n## Prediction sets on the test faces\n\n");
    s.push_str("| model | method | target coverage | coverage | lowest coverage of a mesh | mean set size | singleton sets % |\n");
    s.push_str("|---|---|---|---|---|---|---|\n");
    for r in &doc.table1 {
        let (Some(main), Some(t)) = (&r.sets, r.target_coverage) else {
            let _ = writeln!(s, "| {} | not calibrated | - | - | - | - | - |", r.name);
            continue;
        };
        let pm3 = |m: &MeanStd| format!("{:.3} ± {:.3}", m.mean, m.std);
        for (f, used) in std::iter::once((main, true)).chain(r.sets_compared.iter().map(|f| (f, false))) {
            let _ = writeln!(
                s,
                "| {} | {}{} | {t:.3} | {} | {} | {} | {} |",
                r.name,
                f.method,
                if used { " (voted with)" } else { "" },
                pm3(&f.coverage),
                pm3(&f.min_mesh_coverage),
                format_args!("{:.2} ± {:.2}", f.mean_set_size.mean, f.mean_set_size.std),
                pct_pm(&f.singleton_share)
            );
        }
    }
    s.push_str(
        "\nThe sets of each calibration on the same test faces: coverage over all of them, the lowest of a single test \
         mesh, the mean number of classes a face's set holds and the share of faces with a single class. The pipeline \
         votes with the first of each model.\n",
    );
}

/// The per-seed rows behind both tables: face accuracy, coverage and training, then the
/// surface counts.
fn per_seed_tables(s: &mut String, doc: &TablesDoc) {
    s.push_str("\n## Per seed\n\n");
    s.push_str(
        "| model | seed | test meshes | held-out face accuracy % | APS coverage | lowest coverage of a mesh | best validation accuracy % (epoch) |\n",
    );
    s.push_str("|---|---|---|---|---|---|---|\n");
    for r in &doc.table1 {
        for p in &r.per_seed {
            let cov = p.coverage.map_or_else(|| "-".into(), |c| format!("{c:.3}"));
            let low = p.min_mesh_coverage.map_or_else(|| "-".into(), |c| format!("{c:.3}"));
            let val = p.training.as_ref().map_or_else(
                || "-".into(),
                |t| format!("{:.2} ({} of {})", t.best_val_acc * 100.0, t.best_epoch + 1, t.epochs),
            );
            let _ = writeln!(
                s,
                "| {} | {} | {} | {:.2} | {cov} | {low} | {val} |",
                r.name,
                p.seed,
                p.test_meshes.len(),
                p.face_accuracy * 100.0
            );
        }
    }
    s.push_str(
        "\n| model | seed | incorrect | under-refined | over-refined | accuracy % |\n|---|---|---|---|---|---|\n",
    );
    for r in &doc.table2 {
        for p in &r.per_seed {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} |",
                r.name,
                p.seed,
                p.incorrect,
                p.under_refined,
                p.over_refined,
                pct(p.accuracy)
            );
        }
    }
}
