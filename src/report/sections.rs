//! The report's sections for outputs of known built-in kinds: `train` (curves), `tables`
//! (the paper's Table 1 and Table 2 over seeds) and `evaluate` (tables), and the helpers
//! every section shares (reading a job's JSON, notes, seed groups); renders are in
//! [`super::renders`], mesh settings in [`super::mesh_settings`]. A section whose files
//! are missing says so and the rest of the page is still written.
//!
//! Jobs of one stage that differ only in their `seed=` matrix value (`train[model=gat,seed=1]`,
//! `train[model=gat,seed=2]`, ...) form a group: training curves are drawn once per group,
//! one line per seed, and renders are drawn for the group's first seed only.

use super::html::{self, esc, num, pct};
use super::svg::{line_chart, Series};
use super::{Ctx, JobFiles};
use hangar_seg::train::{Checkpoint, EpochMetrics, Metrics};
use hangar_stages::artefacts::{Counts, Evaluation};
use hangar_stages::tables::{count_pm, pct_pm, TablesDoc};
use serde_json::json;
use serde_json::Value;

/// Renders per predict job and CAD files per cadmap job: enough to see, cheap to draw.
pub(super) const MESHES_PER_JOB: usize = 2;

/// Line colours of per-seed curves, cycled.
pub(crate) const PALETTE: [&str; 10] =
    ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"];

/// A job id without its `seed=` matrix label, and that seed: `train[model=gat,seed=2]` ->
/// (`train[model=gat]`, `Some("2")`); `train[seed=1]` -> (`train`, `Some("1")`).
pub(crate) fn without_seed(job: &str) -> (String, Option<String>) {
    let Some((stage, labels)) = job.strip_suffix(']').and_then(|j| j.split_once('[')) else {
        return (job.to_string(), None);
    };
    let mut seed = None;
    let rest: Vec<&str> = labels
        .split(',')
        .filter(|l| match l.strip_prefix("seed=") {
            Some(v) if seed.is_none() => {
                seed = Some(v.to_string());
                false
            }
            _ => true,
        })
        .collect();
    if seed.is_none() {
        return (job.to_string(), None);
    }
    (if rest.is_empty() { stage.to_string() } else { format!("{stage}[{}]", rest.join(",")) }, seed)
}

/// A job with its seed (from its id), if any.
type Seeded<'a> = (Option<String>, &'a JobFiles);

/// Jobs grouped by [`without_seed`], groups in order of first appearance, each group by
/// seed (numerically where the seeds are numbers).
fn seed_groups<'a>(jobs: &[&'a JobFiles]) -> Vec<(String, Vec<Seeded<'a>>)> {
    let mut groups: Vec<(String, Vec<Seeded>)> = vec![];
    for job in jobs {
        let (key, seed) = without_seed(&job.job);
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, g)) => g.push((seed, job)),
            None => groups.push((key, vec![(seed, job)])),
        }
    }
    for (_, g) in &mut groups {
        g.sort_by(|a, b| {
            let n = |s: &Option<String>| s.as_deref().and_then(|v| v.parse::<f64>().ok());
            match (n(&a.0), n(&b.0)) {
                (Some(x), Some(y)) => x.total_cmp(&y),
                _ => a.0.cmp(&b.0),
            }
        });
    }
    groups
}

pub(super) fn find<'a>(job: &'a JobFiles, suffix: &str) -> Option<&'a str> {
    job.outputs.iter().map(String::as_str).find(|o| o.ends_with(suffix))
}

/// Why a figure or table could not be drawn: the text of its note.
#[derive(Debug, thiserror::Error)]
pub(super) enum SectionError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: {source}")]
    Json { path: String, source: serde_json::Error },
    /// An artefact that reads but does not fit (its reader's message, or what is off).
    #[error("{0}")]
    Artefact(String),
}

/// The JSON file `rel` of the workspace as its writer's type.
pub(super) fn read_doc<T: serde::de::DeserializeOwned>(ctx: &Ctx, rel: &str) -> Result<T, SectionError> {
    let bytes =
        std::fs::read(ctx.workspace.join(rel)).map_err(|source| SectionError::Io { path: rel.into(), source })?;
    serde_json::from_slice(&bytes).map_err(|source| SectionError::Json { path: rel.into(), source })
}

/// The JSON output of `job` ending in `suffix` and its path: `None` when the job has no such
/// output, or when it cannot be read, and then a note about `what` is added to `s`.
fn job_json<'a>(
    ctx: &mut Ctx,
    s: &mut String,
    job: &'a JobFiles,
    suffix: &str,
    what: &str,
) -> Option<(&'a str, Value)> {
    let rel = find(job, suffix)?;
    match read_doc::<Value>(ctx, rel) {
        Ok(v) => Some((rel, v)),
        Err(e) => {
            *s += &ctx.note(format!("{what} of {}: {e}", job.job));
            None
        }
    }
}

/// [`job_json`], parsed as `T` (a note about `what` when it does not parse).
pub(super) fn job_doc<'a, T: serde::de::DeserializeOwned>(
    ctx: &mut Ctx,
    s: &mut String,
    job: &'a JobFiles,
    suffix: &str,
    what: &str,
) -> Option<(&'a str, T)> {
    let (rel, v) = job_json(ctx, s, job, suffix, what)?;
    match serde_json::from_value(v) {
        Ok(doc) => Some((rel, doc)),
        Err(e) => {
            *s += &ctx.note(format!("{what} of {}: {rel}: {e}", job.job));
            None
        }
    }
}

pub fn training(ctx: &mut Ctx, jobs: &[&JobFiles]) -> String {
    if jobs.is_empty() {
        return String::new();
    }
    let mut s = String::from("<h2 id=\"training\">Training</h2>");
    for (key, group) in seed_groups(jobs) {
        match group.as_slice() {
            [(_, job)] => training_job(ctx, &mut s, job),
            _ => training_group(ctx, &mut s, &key, &group),
        }
    }
    s
}

/// `kind (preset)` from a train job's config.json, or empty.
fn model_of(ctx: &Ctx, job: &JobFiles) -> String {
    find(job, "config.json")
        .and_then(|c| read_doc::<Checkpoint>(ctx, c).ok())
        .map(|c| {
            let noaug = if c.train.augment.is_none() { ", no augmentation" } else { "" };
            format!("{} ({}{noaug})", serde_name(&c.model.kind), c.model.preset)
        })
        .unwrap_or_default()
}

/// One number per epoch, as chart points (epoch, value).
fn curve(m: &Metrics, value: fn(&EpochMetrics) -> f64) -> Vec<(f64, f64)> {
    m.epochs.iter().map(|e| (e.epoch as f64, value(e))).collect()
}

/// A train job's table row after its first cell: epochs, best epoch, best validation
/// accuracy, majority-class rate, parameters.
fn training_row(m: &Metrics) -> [String; 5] {
    [
        m.epochs.len().to_string(),
        m.best_epoch.to_string(),
        pct(m.best_val_acc),
        pct(m.majority_val_acc),
        m.parameters.to_string(),
    ]
}

/// One train job: its figures, train vs validation curves.
fn training_job(ctx: &mut Ctx, s: &mut String, job: &JobFiles) {
    let Some((rel, m)) = job_doc::<Metrics>(ctx, s, job, "metrics.json", "training curves") else { return };
    let model = model_of(ctx, job);
    let best = Some(m.best_epoch as f64);
    *s += &format!("<h3>{} <span class=\"meta\">{}</span></h3>", esc(&job.job), esc(&model));
    *s += &html::table(
        &format!("training-{}", job.job),
        &["epochs", "best epoch", "best validation accuracy", "majority-class rate", "parameters"],
        &[training_row(&m).to_vec()],
    );
    let series = |a: fn(&EpochMetrics) -> f64, b: fn(&EpochMetrics) -> f64| {
        vec![
            Series { name: "train".into(), colour: "#1f77b4", points: curve(&m, a) },
            Series { name: "validation".into(), colour: "#ff7f0e", points: curve(&m, b) },
        ]
    };
    *s += &line_chart("loss per epoch", "epoch", &series(|e| e.train_loss, |e| e.val_loss), best);
    *s += &line_chart("face accuracy per epoch", "epoch", &series(|e| e.train_acc, |e| e.val_acc), best);
    *s += &format!("<p class=\"meta\">dashed: the best epoch, whose weights are kept · {}</p>", ctx.link(rel));
}

/// Train jobs that differ only in their seed: one table row and one curve per seed.
fn training_group(ctx: &mut Ctx, s: &mut String, key: &str, group: &[Seeded]) {
    let model = group.iter().map(|(_, j)| model_of(ctx, j)).find(|m| !m.is_empty()).unwrap_or_default();
    let seeds: Vec<&str> = group.iter().map(|(seed, _)| seed.as_deref().unwrap_or("?")).collect();
    *s += &format!(
        "<h3>{} <span class=\"meta\">{} · seeds {}</span></h3>",
        esc(key),
        esc(&model),
        esc(&seeds.join(", "))
    );
    let (mut rows, mut loss, mut val, mut links, mut best) = (vec![], vec![], vec![], vec![], vec![]);
    for (i, (seed, job)) in group.iter().enumerate() {
        let Some((rel, m)) = job_doc::<Metrics>(ctx, s, job, "metrics.json", "training curves") else { continue };
        let name = format!("seed {}", seed.as_deref().unwrap_or("?"));
        let colour = PALETTE[i % PALETTE.len()];
        rows.push([vec![esc(&name)], training_row(&m).to_vec()].concat());
        best.push(m.best_val_acc);
        loss.push(Series { name: name.clone(), colour, points: curve(&m, |e| e.train_loss) });
        val.push(Series { name, colour, points: curve(&m, |e| e.val_acc) });
        links.push(ctx.link(rel));
    }
    if rows.is_empty() {
        return;
    }
    if let Some(ms) = hangar_stages::tables::mean_std(&best).filter(|_| best.len() > 1) {
        rows.push(vec![
            "mean ± std".into(),
            String::new(),
            String::new(),
            format!("{} %", pct_pm(&ms)),
            String::new(),
            String::new(),
        ]);
    }
    *s += &html::table(
        &format!("training-{key}"),
        &["seed", "epochs", "best epoch", "best validation accuracy", "majority-class rate", "parameters"],
        &rows,
    );
    *s += &line_chart("training loss per epoch", "epoch", &loss, None);
    *s += &line_chart("validation face accuracy per epoch", "epoch", &val, None);
    *s += &format!("<p class=\"meta\">one line per seed · {}</p>", links.join(" · "));
}

/// The `tables` kind's Table 1 and Table 2 (mean ± std over seeds), then every seed's numbers.
pub fn paper_tables(ctx: &mut Ctx, jobs: &[&JobFiles]) -> String {
    if jobs.is_empty() {
        return String::new();
    }
    let mut s = String::from("<h2 id=\"tables\">Tables over seeds</h2>");
    for job in jobs {
        let Some((rel, doc)) = job_doc::<TablesDoc>(ctx, &mut s, job, "tables.json", "tables") else { continue };
        s += "<h3>Table 1: held-out face accuracy</h3>";
        s += &html::table(
            &format!("table1-{}", job.job),
            &["model", "held-out face accuracy %", "seeds", "APS coverage", "best validation accuracy %"],
            &table1_rows(&doc),
        );
        let head =
            ["model", "incorrect", "under-refined", "over-refined", "accuracy %", "most under-refined (any seed)"];
        if !doc.table2_parts.is_empty() {
            s += "<h3>Table 2: misclassified aircraft parts on the held-out data</h3>";
            s += &html::table(&format!("table2-parts-{}", job.job), &head, &table2_rows(&doc.table2_parts));
        }
        s += "<h3>Table 2 per CAD surface</h3>";
        s += &html::table(&format!("table2-{}", job.job), &head, &table2_rows(&doc.table2));
        let (per1, per2) = (table1_seed_rows(ctx, &doc), table2_seed_rows(&doc));
        s += "<h3>Per seed</h3>";
        s += &html::table(
            &format!("table1-seeds-{}", job.job),
            &["model", "seed", "test meshes", "held-out face accuracy", "APS coverage", "evaluation"],
            &per1,
        );
        s += &html::table(
            &format!("table2-seeds-{}", job.job),
            &["model", "seed", "incorrect", "under-refined", "over-refined", "accuracy"],
            &per2,
        );
        let md = find(job, "tables.md").map(|m| format!(" · {}", ctx.link(m))).unwrap_or_default();
        s += &format!(
            "<p class=\"meta\">mean ± sample standard deviation (n - 1) over seeds · {}{md}</p>",
            ctx.link(rel)
        );
    }
    s
}

/// Table 1's cells: per model, the held-out accuracy over seeds, the seeds, the APS
/// coverage against its target and the best validation accuracy.
fn table1_rows(doc: &TablesDoc) -> Vec<Vec<String>> {
    let seeds = |v: &[u64]| v.iter().map(u64::to_string).collect::<Vec<_>>().join(", ");
    doc.table1
        .iter()
        .map(|r| {
            vec![
                esc(&r.name),
                pct_pm(&hangar_stages::tables::MeanStd { mean: r.mean, std: r.std }),
                esc(&seeds(&r.seeds)),
                match (r.coverage, r.target_coverage) {
                    (Some(c), Some(t)) => format!("{:.3} ± {:.3} (target {t:.3})", c.mean, c.std),
                    _ => "-".into(),
                },
                r.validation.as_ref().map_or_else(|| "-".into(), pct_pm),
            ]
        })
        .collect()
}

/// Table 2's cells: per model and voting, the counts over seeds, the accuracy and the most
/// under-refined units of any seed.
fn table2_rows(rows: &[hangar_stages::tables::Table2Row]) -> Vec<Vec<String>> {
    rows.iter()
        .map(|r| {
            vec![
                esc(&r.name),
                count_pm(&r.incorrect),
                count_pm(&r.under_refined),
                count_pm(&r.over_refined),
                r.accuracy.as_ref().map_or_else(|| "-".into(), pct_pm),
                r.max_under_refined.to_string(),
            ]
        })
        .collect()
}

/// Table 1 per seed: each model's seeds with their test meshes, accuracy, coverage and a
/// link to the evaluation file.
fn table1_seed_rows(ctx: &Ctx, doc: &TablesDoc) -> Vec<Vec<String>> {
    doc.table1
        .iter()
        .flat_map(|r| {
            r.per_seed.iter().map(|p| {
                vec![
                    esc(&r.name),
                    p.seed.to_string(),
                    p.test_meshes.len().to_string(),
                    pct(p.face_accuracy),
                    p.coverage.map_or_else(|| "-".into(), |c| format!("{c:.3}")),
                    ctx.link(&p.evaluation),
                ]
            })
        })
        .collect()
}

/// Table 2 per seed: each row's seeds with their counts and accuracy.
fn table2_seed_rows(doc: &TablesDoc) -> Vec<Vec<String>> {
    doc.table2
        .iter()
        .flat_map(|r| {
            r.per_seed.iter().map(|p| {
                vec![
                    esc(&r.name),
                    p.seed.to_string(),
                    p.incorrect.to_string(),
                    p.under_refined.to_string(),
                    p.over_refined.to_string(),
                    p.accuracy.map(pct).unwrap_or_else(|| "-".into()),
                ]
            })
        })
        .collect()
}

pub fn evaluation(ctx: &mut Ctx, jobs: &[&JobFiles]) -> String {
    if jobs.is_empty() {
        return String::new();
    }
    let mut s = String::from("<h2 id=\"evaluation\">Evaluation</h2>");
    for job in jobs {
        let Some((rel, e)) = job_doc::<Evaluation>(ctx, &mut s, job, "evaluation.json", "evaluation") else { continue };
        let f = &e.faces;
        let seed = e.seed.map(|n| format!(" <span class=\"meta\">seed {n}</span>")).unwrap_or_default();
        s += &format!("<h3>{}{seed}</h3>", esc(&e.model));
        let c = f.conformal.as_ref();
        s += &html::table(
            &format!("faces-{}", job.job),
            &["test faces: top-1 accuracy", "conformal method", "alpha", "coverage", "mean set size"],
            &[vec![
                pct(f.accuracy),
                c.map(|c| esc(&serde_name(&c.method))).unwrap_or_default(),
                c.map(|c| num(&json!(c.alpha))).unwrap_or_default(),
                c.map(|c| pct(c.coverage)).unwrap_or_default(),
                c.map(|c| num(&json!(c.mean_set_size))).unwrap_or_default(),
            ]],
        );
        // The paper's surface table: incorrect = under + over + wrong at the same level.
        let surf = |t: &Counts, label: String| -> Vec<String> {
            let incorrect = t.under_refined + t.over_refined + t.wrong_same_level + t.unlabelled;
            vec![
                esc(&label),
                t.surfaces.to_string(),
                incorrect.to_string(),
                t.under_refined.to_string(),
                t.over_refined.to_string(),
                t.wrong_same_level.to_string(),
                if t.surfaces > 0 { pct(f64::from(t.correct) / f64::from(t.surfaces)) } else { String::new() },
            ]
        };
        let mut rows = vec![surf(&e.surfaces.without_conformal, e.model.clone())];
        if let Some(t) = &e.surfaces.with_conformal {
            rows.push(surf(t, format!("{} + conformal", e.model)));
        }
        s += &html::table(
            &format!("surfaces-{}", job.job),
            &[
                "CAD surfaces",
                "surfaces",
                "incorrect",
                "under-refined",
                "over-refined",
                "wrong, same level",
                "accuracy",
            ],
            &rows,
        );
        let mut headers = vec!["true \\ predicted".to_string()];
        headers.extend(f.classes.iter().cloned());
        let body: Vec<Vec<String>> = f
            .confusion
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let mut row = vec![esc(f.classes.get(i).map(String::as_str).unwrap_or("?"))];
                row.extend(r.iter().map(u64::to_string));
                row
            })
            .collect();
        let h: Vec<&str> = headers.iter().map(String::as_str).collect();
        s += &html::table(&format!("confusion-{}", job.job), &h, &body);
        let rows: Vec<Vec<String>> =
            f.per_mesh.iter().map(|m| vec![esc(&m.mesh), m.faces.to_string(), pct(m.accuracy)]).collect();
        s += &html::table(&format!("per-mesh-{}", job.job), &["test mesh", "faces", "top-1 accuracy"], &rows);
        if let Some(md) = find(job, "evaluation.md") {
            s += &format!("<p class=\"meta\">{} · {}</p>", ctx.link(rel), ctx.link(md));
        }
    }
    s
}

/// A unit enum's name as serde writes it (`aps_per_mesh`).
fn serde_name<T: serde::Serialize>(t: &T) -> String {
    serde_json::to_value(t).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default()
}

/// The first seed's job of every seed group (see [`without_seed`]), with a line in `s`
/// naming the groups whose other seeds are left out: renders stay a few per model.
pub(super) fn first_seeds<'a>(s: &mut String, jobs: &[&'a JobFiles]) -> Vec<&'a JobFiles> {
    let groups = seed_groups(jobs);
    let left: Vec<String> = groups
        .iter()
        .filter(|(_, g)| g.len() > 1)
        .map(|(k, g)| format!("{} (seed {} of {})", k, g[0].0.as_deref().unwrap_or("?"), g.len()))
        .collect();
    if !left.is_empty() {
        *s += &format!("<p class=\"meta\">one seed per model: {}</p>", esc(&left.join(", ")));
    }
    groups.into_iter().map(|(_, g)| g[0].1).collect()
}

/// With renders of several jobs (a matrix), the job they come from above each one's.
pub(super) fn job_heading(s: &mut String, job: &JobFiles, shown: usize) {
    if shown > 1 {
        *s += &format!("<h3><code>{}</code></h3>", esc(&job.job));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job(id: &str) -> JobFiles {
        JobFiles { stage: "train".into(), job: id.into(), outputs: vec![], made: None }
    }

    #[test]
    fn seeds_are_taken_out_of_job_ids() {
        assert_eq!(without_seed("train[model=gat,seed=2]"), ("train[model=gat]".into(), Some("2".into())));
        assert_eq!(without_seed("train[seed=1]"), ("train".into(), Some("1".into())));
        assert_eq!(without_seed("train[model=gcn]"), ("train[model=gcn]".into(), None));
        assert_eq!(without_seed("train"), ("train".into(), None));
        assert_eq!(without_seed("p[a.obj,seed=3,x=1]"), ("p[a.obj,x=1]".into(), Some("3".into())));
    }

    #[test]
    fn jobs_group_by_everything_but_the_seed_in_seed_order() {
        let jobs: Vec<JobFiles> =
            ["t[model=gat,seed=10]", "t[model=gat,seed=2]", "t[model=gcn,seed=1]", "u"].into_iter().map(job).collect();
        let refs: Vec<&JobFiles> = jobs.iter().collect();
        let g = seed_groups(&refs);
        let keys: Vec<&str> = g.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(keys, ["t[model=gat]", "t[model=gcn]", "u"]);
        let seeds: Vec<Option<&str>> = g[0].1.iter().map(|(s, _)| s.as_deref()).collect();
        assert_eq!(seeds, [Some("2"), Some("10")], "numeric order");
        let mut s = String::new();
        let first: Vec<&str> = first_seeds(&mut s, &refs).iter().map(|j| j.job.as_str()).collect();
        assert_eq!(first, ["t[model=gat,seed=2]", "t[model=gcn,seed=1]", "u"]);
        assert!(s.contains("t[model=gat] (seed 2 of 2)") && !s.contains("gcn"), "{s}");
    }

    #[test]
    fn training_reads_metrics_json_through_its_type_and_notes_one_that_does_not_fit() {
        use hangar_seg::train::{EpochMetrics, Metrics};
        let dir = tempfile::tempdir().unwrap();
        let ws = dir.path();
        let m = Metrics {
            epochs: (0..3)
                .map(|epoch| EpochMetrics {
                    epoch,
                    lr: 0.01,
                    train_loss: 1.0,
                    train_acc: 0.5,
                    val_loss: 1.0,
                    val_acc: 0.5,
                    seconds: 0.0,
                })
                .collect(),
            best_epoch: 2,
            best_val_acc: 0.8123,
            majority_val_acc: 0.3,
            parameters: 1234,
        };
        for (job, text) in [("t", serde_json::to_string(&m).unwrap()), ("u", r#"{"epochs": []}"#.to_string())] {
            std::fs::create_dir_all(ws.join(job)).unwrap();
            std::fs::write(ws.join(job).join("metrics.json"), text).unwrap();
        }
        let files = |id: &str| JobFiles {
            stage: "t".into(),
            job: id.into(),
            outputs: vec![format!("{id}/metrics.json")],
            made: None,
        };
        let jobs = [files("t"), files("u")];
        let refs: Vec<&JobFiles> = jobs.iter().collect();
        let mut ctx =
            Ctx { workspace: ws, img_dir: ws.join("img"), files_dir: ws.join("files"), images: 0, notes: vec![] };
        let html = training(&mut ctx, &refs);
        assert!(html.contains("<td>3</td><td>2</td><td>81.23 %</td><td>30.00 %</td><td>1234</td>"), "{html}");
        assert_eq!(ctx.notes.len(), 1, "{:?}", ctx.notes);
        assert!(ctx.notes[0].starts_with("training curves of u: u/metrics.json: missing field"), "{:?}", ctx.notes);
    }
}
