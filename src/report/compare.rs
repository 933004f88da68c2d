//! `hangar report --compare RUN...`: several recorded runs on one page. The runs and
//! their overrides, every metric side by side with its change against the first run, each
//! train job's curves with one line per run, and each evaluate job's figures in one table
//! with a column per run.
//!
//! The workspace holds only the latest run's files, so each run's artefacts are read from
//! the cache objects its job set names (the CLI resolves them: [`ComparedRun::files`]).

use super::html::{self, esc, num, pct};
use super::sections::PALETTE;
use super::svg::{line_chart, Series};
use super::{ReportError, Written};
use hangar_engine::cache::runs::RunRecord;
use hangar_engine::pipeline::{Action, Pipeline};
use hangar_seg::train::{EpochMetrics, Metrics};
use hangar_stages::artefacts::{Counts, Evaluation};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// One run to compare and where its outputs' bytes are.
pub struct ComparedRun {
    pub record: RunRecord,
    /// Stage -> job id -> workspace-relative output path -> the file holding its bytes;
    /// empty when the run's job set was not recorded.
    pub files: BTreeMap<String, BTreeMap<String, BTreeMap<String, PathBuf>>>,
}

impl ComparedRun {
    /// The output of `job` (of `stage`) ending in `suffix`, as `T`.
    fn doc<T: serde::de::DeserializeOwned>(&self, stage: &str, job: &str, suffix: &str) -> Result<T, String> {
        let files = self.files.get(stage).and_then(|jobs| jobs.get(job)).ok_or("the run has no such job")?;
        let (rel, path) =
            files.iter().find(|(rel, _)| rel.ends_with(suffix)).ok_or(format!("no `*{suffix}` output"))?;
        let bytes = std::fs::read(path).map_err(|e| format!("{rel}: {e}"))?;
        serde_json::from_slice(&bytes).map_err(|e| format!("{rel}: {e}"))
    }
}

/// Writes the comparison page to `<out>/index.html`, replacing what was there.
pub fn write_comparison(
    p: &Pipeline,
    runs: &[ComparedRun],
    out: &Path,
    protected: &[&Path],
) -> Result<Written, ReportError> {
    super::write_with(out, protected, |_| {
        let mut notes = vec![];
        let body = [
            format!(
                "<h1>{} — {} runs compared</h1><p class=\"meta\">pipeline <code>{}</code> · the first run is the baseline of every change</p>",
                esc(&p.name),
                runs.len(),
                esc(&p.id)
            ),
            runs_section(runs),
            metrics_section(runs),
            training_section(p, runs, &mut notes),
            evaluation_section(p, runs, &mut notes),
        ]
        .concat();
        let notes_html: String = notes.iter().map(|n| format!("<p class=\"note\">{}</p>", esc(n))).collect();
        (html::page(&format!("{} — hangar comparison", p.name), &(body + &notes_html)), 0, notes)
    })
}

fn runs_section(runs: &[ComparedRun]) -> String {
    let rows: Vec<Vec<String>> = runs
        .iter()
        .map(|r| {
            let c = &r.record;
            let sets: Vec<String> = c.overrides.iter().map(|(k, v)| format!("{k}={v}")).collect();
            vec![
                esc(&r.record.label()),
                format!("<code>{}</code>", esc(&c.run_id)),
                esc(&sets.join(" ")),
                c.jobs.ran.to_string(),
                (c.jobs.cached + c.jobs.restored).to_string(),
                format!("{:.1}", c.wall_s),
            ]
        })
        .collect();
    "<h2 id=\"runs\">Runs</h2>".to_string()
        + &html::table("compare-runs", &["run", "id", "overrides", "ran", "cached", "wall s"], &rows)
}

fn metrics_section(runs: &[ComparedRun]) -> String {
    let value = |r: &ComparedRun, f: &str, k: &str| r.record.metrics.as_ref()?.get(f)?.get(k).cloned();
    let keys: BTreeSet<(String, String)> = runs
        .iter()
        .flat_map(|r| r.record.metrics.iter().flatten())
        .flat_map(|(f, m)| m.keys().map(move |k| (f.clone(), k.clone())))
        .collect();
    if keys.is_empty() {
        return String::new();
    }
    let rows: Vec<Vec<String>> = keys
        .iter()
        .map(|(f, k)| {
            let base = value(&runs[0], f, k).and_then(|v| v.as_f64());
            let mut row = vec![format!("<code>{}</code> {}", esc(f), esc(k))];
            for (i, r) in runs.iter().enumerate() {
                let v = value(r, f, k);
                let delta = match (i, base, v.as_ref().and_then(|v| v.as_f64())) {
                    (1.., Some(b), Some(x)) => format!(" ({:+.4})", x - b),
                    _ => String::new(),
                };
                row.push(v.map(|v| num(&v)).unwrap_or_default() + &delta);
            }
            row
        })
        .collect();
    let labels: Vec<String> = runs.iter().map(|r| r.record.label()).collect();
    let head: Vec<&str> = std::iter::once("metric").chain(labels.iter().map(String::as_str)).collect();
    "<h2 id=\"metrics\">Metrics</h2>".to_string() + &html::table("compare-metrics", &head, &rows)
}

/// The (stage, job) pairs of stages of `kind` any run has, in pipeline then job order.
fn jobs_of_kind<'a>(p: &'a Pipeline, runs: &'a [ComparedRun], kind: &str) -> Vec<(&'a str, &'a str)> {
    let mut out = vec![];
    for s in &p.stages {
        if !matches!(&s.action, Action::Builtin { kind: k, .. } if k == kind) {
            continue;
        }
        let jobs: BTreeSet<&str> =
            runs.iter().filter_map(|r| r.files.get(&s.name)).flat_map(|j| j.keys().map(String::as_str)).collect();
        out.extend(jobs.into_iter().map(|j| (s.name.as_str(), j)));
    }
    out
}

fn training_section(p: &Pipeline, runs: &[ComparedRun], notes: &mut Vec<String>) -> String {
    let jobs = jobs_of_kind(p, runs, "train");
    if jobs.is_empty() {
        return String::new();
    }
    let mut s = String::from("<h2 id=\"training\">Training</h2>");
    for (stage, job) in jobs {
        let (mut rows, mut val, mut loss) = (vec![], vec![], vec![]);
        for (i, r) in runs.iter().enumerate() {
            let m: Metrics = match r.doc(stage, job, "metrics.json") {
                Ok(m) => m,
                Err(e) => {
                    notes.push(format!("training curves of {job} in run {}: {e}", r.record.label()));
                    continue;
                }
            };
            let colour = PALETTE[i % PALETTE.len()];
            let curve = |f: fn(&EpochMetrics) -> f64| m.epochs.iter().map(|e| (e.epoch as f64, f(e))).collect();
            val.push(Series { name: r.record.label(), colour, points: curve(|e| e.val_acc) });
            loss.push(Series { name: r.record.label(), colour, points: curve(|e| e.train_loss) });
            rows.push(vec![
                esc(&r.record.label()),
                m.epochs.len().to_string(),
                m.best_epoch.to_string(),
                pct(m.best_val_acc),
                m.parameters.to_string(),
            ]);
        }
        if rows.is_empty() {
            continue;
        }
        s += &format!("<h3>{}</h3>", esc(job));
        s += &html::table(
            &format!("compare-training-{job}"),
            &["run", "epochs", "best epoch", "best validation accuracy", "parameters"],
            &rows,
        );
        s += &line_chart("validation face accuracy per epoch", "epoch", &val, None);
        s += &line_chart("training loss per epoch", "epoch", &loss, None);
    }
    s
}

fn evaluation_section(p: &Pipeline, runs: &[ComparedRun], notes: &mut Vec<String>) -> String {
    let jobs = jobs_of_kind(p, runs, "evaluate");
    if jobs.is_empty() {
        return String::new();
    }
    let mut s = String::from("<h2 id=\"evaluation\">Evaluation</h2>");
    for (stage, job) in jobs {
        let mut columns: Vec<(String, Vec<String>)> = vec![];
        for r in runs {
            match r.doc::<Evaluation>(stage, job, "evaluation.json") {
                Ok(e) => columns.push((r.record.label(), evaluation_column(&e))),
                Err(e) => notes.push(format!("evaluation of {job} in run {}: {e}", r.record.label())),
            }
        }
        if columns.is_empty() {
            continue;
        }
        let rows: Vec<Vec<String>> = EVALUATION_ROWS
            .iter()
            .enumerate()
            .map(|(i, name)| std::iter::once(esc(name)).chain(columns.iter().map(|(_, c)| c[i].clone())).collect())
            .collect();
        let head: Vec<&str> = std::iter::once("").chain(columns.iter().map(|(l, _)| l.as_str())).collect();
        s += &format!("<h3>{}</h3>", esc(job));
        s += &html::table(&format!("compare-evaluation-{job}"), &head, &rows);
    }
    s
}

/// The rows of an evaluation column, in order.
const EVALUATION_ROWS: [&str; 9] = [
    "test faces: top-1 accuracy",
    "alpha",
    "coverage",
    "mean set size",
    "CAD surfaces",
    "top-1 voting: under-refined",
    "top-1 voting: accuracy",
    "conformal voting: under-refined",
    "conformal voting: accuracy",
];

fn evaluation_column(e: &Evaluation) -> Vec<String> {
    let c = e.faces.conformal.as_ref();
    let under = |t: Option<&Counts>| t.map(|t| t.under_refined.to_string()).unwrap_or_default();
    let acc = |t: Option<&Counts>| t.and_then(Counts::accuracy).map(pct).unwrap_or_default();
    let (top1, conf) = (Some(&e.surfaces.without_conformal), e.surfaces.with_conformal.as_ref());
    vec![
        pct(e.faces.accuracy),
        c.map(|c| num(&serde_json::json!(c.alpha))).unwrap_or_default(),
        c.map(|c| pct(c.coverage)).unwrap_or_default(),
        c.map(|c| num(&serde_json::json!(c.mean_set_size))).unwrap_or_default(),
        e.surfaces.without_conformal.surfaces.to_string(),
        under(top1),
        acc(top1),
        under(conf),
        acc(conf),
    ]
}
