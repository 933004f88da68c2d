//! `hangar report`: one static HTML page (plus its PNG renders) that a person opens after a
//! run, with no server and no network: the stage graph, per-stage job counts and wall
//! times, the run's metrics, and, for the built-in stages it knows (train, tables,
//! evaluate, predict, cadmap, rules), training curves, the paper's tables over seeds,
//! evaluation tables, renders and links.
//!
//! It sits on top like the CLI: it reads the pipeline (graph, stage kinds), the run record
//! in the cache (`hangar_engine::cache::runs::RunRecord`), and `hangar.lock` (which files
//! each job produced; `hangar_engine::lockfile`, the module that writes it), and hands the
//! files of known kinds to [`sections`]. The page is built in a sibling temporary folder and renamed
//! into place, so an interrupted report never leaves a half-written page behind.

mod compare;
pub mod html;
mod mesh_settings;
mod provenance;
mod renders;
mod sections;
pub mod svg;

pub use compare::{write_comparison, ComparedRun};
use hangar_engine::cache::runs::{Counts, RunRecord};
use hangar_engine::lockfile::PipelineLock;
use hangar_engine::pipeline::dag::StageGraph;
use hangar_engine::pipeline::{Action, Pipeline};
use hangar_util::output_dir;
use html::esc;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("no run of `{pipeline}` is recorded in the cache")]
    NoRun { pipeline: String },
    #[error("no run `{id}` in the cache")]
    UnknownRun { id: String },
    #[error(transparent)]
    OutputDir(#[from] output_dir::OutputDirError),
}

impl hangar_util::hint::Hint for ReportError {
    fn hint(&self) -> Option<String> {
        match self {
            ReportError::Io { .. } => None,
            ReportError::NoRun { pipeline } => Some(format!("run it first (`hangar run {pipeline}`)")),
            ReportError::UnknownRun { .. } => Some("`hangar log` lists the runs".into()),
            ReportError::OutputDir(e) => e.hint(),
        }
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io { path: path.to_path_buf(), source }
}

/// One job's output files (workspace-relative), and the run that made them.
pub struct JobFiles {
    pub stage: String,
    pub job: String,
    pub outputs: Vec<String>,
    /// From the job's record in the cache (`None` when it is gone).
    pub made: Option<hangar_engine::cache::RunInfo>,
}

/// What the report is made from.
pub struct ReportInput<'a> {
    pub pipeline: &'a Pipeline,
    /// The stage graph as planned (with the edges that path deps on produced files add).
    pub graph: &'a StageGraph,
    /// Where the run's outputs are read: the workspace when it holds them, else a folder
    /// they were put into from the cache.
    pub workspace: &'a Path,
    /// The run record (`hangar run --json`'s summary, as stored in the cache).
    pub run: RunRecord,
    /// This run's jobs and their outputs.
    pub jobs: Vec<JobFiles>,
    /// What the caller could not find (shown on the page, and returned).
    pub notes: Vec<String>,
}

/// What was written.
#[derive(Debug)]
pub struct Written {
    pub index: PathBuf,
    pub images: usize,
    /// Sections that could not be drawn, and why (missing or unreadable artefacts).
    pub notes: Vec<String>,
}

/// The run record to report: `id`, or the latest recorded (non-dry) run of the pipeline.
pub fn pick_run(
    runs: impl Iterator<Item = RunRecord>,
    pipeline: &str,
    id: Option<&str>,
) -> Result<RunRecord, ReportError> {
    let mut candidates: Vec<RunRecord> = runs.filter(|r| r.pipeline == pipeline && !r.dry_run).collect();
    if let Some(id) = id {
        return candidates.into_iter().find(|r| r.run_id == id).ok_or(ReportError::UnknownRun { id: id.into() });
    }
    // The last in time is the latest.
    candidates.sort_by(|a, b| hangar_engine::cache::runs::by_time(&a.run_id, &b.run_id));
    candidates.pop().ok_or(ReportError::NoRun { pipeline: pipeline.into() })
}

/// A pipeline's entry of `hangar.lock` as the report uses it: its run id and every job's
/// output files (stages, jobs and files in sorted order).
pub fn jobs_of(lock: Option<&PipelineLock>) -> (Option<String>, Vec<JobFiles>) {
    let Some(lock) = lock else { return (None, vec![]) };
    let jobs = lock
        .stages
        .iter()
        .flat_map(|(stage, jobs)| {
            jobs.iter().map(move |(job, j)| JobFiles {
                stage: stage.clone(),
                job: job.clone(),
                outputs: j.outputs.keys().cloned().collect(),
                made: None,
            })
        })
        .collect();
    (Some(lock.run.clone()), jobs)
}

/// Writes `<out>/index.html` and `<out>/img/*.png`, replacing a previous report there.
/// `out` must be new, empty or a report hangar wrote, and hold none of `protected`.
pub fn write(input: &ReportInput, out: &Path, protected: &[&Path]) -> Result<Written, ReportError> {
    write_with(out, protected, |tmp| build(input, tmp))
}

/// Writes the page `build` makes in a temporary sibling of `out` (given that folder, with
/// its `img/`), then swaps it in for `out`. Only a folder hangar made (`output_dir`) is
/// replaced: a folder with any file hangar did not write, or one holding the workspace, is
/// refused before anything is written.
fn write_with(
    out: &Path,
    protected: &[&Path],
    build: impl FnOnce(&Path) -> (String, usize, Vec<String>),
) -> Result<Written, ReportError> {
    let out = &output_dir::resolve(out);
    output_dir::check(out, protected)?;
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(io(parent))?;
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "report".into());
    // Leftovers of reports killed before their rename are never taken for a report: drop
    // them (only those hangar marked as its own as it made them).
    let prefix = format!(".{name}.tmp-");
    for e in std::fs::read_dir(parent).map_err(io(parent))?.flatten() {
        if e.file_name().to_string_lossy().starts_with(&prefix) && e.path().join(output_dir::MARKER).is_file() {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
    let tmp = parent.join(format!("{prefix}{}", std::process::id()));
    std::fs::create_dir_all(tmp.join("img")).map_err(io(&tmp))?;
    output_dir::mark(&tmp).map_err(io(&tmp))?;
    let (page, images, notes) = build(&tmp);
    let index = tmp.join("index.html");
    std::fs::write(&index, page).map_err(io(&index))?;
    output_dir::mark(&tmp).map_err(io(&tmp))?;
    if out.exists() {
        // Checked again just before: a file added while the page was built stays.
        output_dir::check(out, protected)?;
        std::fs::remove_dir_all(out).map_err(io(out))?;
    }
    std::fs::rename(&tmp, out).map_err(io(out))?;
    Ok(Written { index: out.join("index.html"), images, notes })
}

/// Section context: where images go, and where linked files are copied so that the
/// report folder stands alone (copied elsewhere, mailed, served: no link leaves it).
pub(crate) struct Ctx<'a> {
    pub workspace: &'a Path,
    pub img_dir: PathBuf,
    /// `files/` of the report: a linked workspace file is copied here, at its own path.
    pub files_dir: PathBuf,
    pub images: usize,
    pub notes: Vec<String>,
}

impl Ctx<'_> {
    /// A link to workspace file `rel`, copied into the report (once); a file that cannot
    /// be copied is shown unlinked.
    pub fn link(&self, rel: &str) -> String {
        let safe = Path::new(rel).components().all(|c| matches!(c, std::path::Component::Normal(_)));
        let dest = self.files_dir.join(rel);
        let copied = safe
            && (dest.is_file()
                || dest.parent().is_some_and(|d| std::fs::create_dir_all(d).is_ok())
                    && std::fs::copy(self.workspace.join(rel), &dest).is_ok());
        if copied {
            format!("<a href=\"files/{}\">{}</a>", esc(rel), esc(rel))
        } else {
            format!("<code>{}</code>", esc(rel))
        }
    }
    pub fn note(&mut self, msg: String) -> String {
        let html = format!("<p class=\"note\">{}</p>", esc(&msg));
        self.notes.push(msg);
        html
    }
}

/// The page, the number of images written beside it, and the notes on missing sections.
fn build(input: &ReportInput, tmp: &Path) -> (String, usize, Vec<String>) {
    let p = input.pipeline;
    let run = &input.run;
    let mut ctx = Ctx {
        workspace: input.workspace,
        img_dir: tmp.join("img"),
        files_dir: tmp.join("files"),
        images: 0,
        notes: vec![],
    };
    let run_id = run.run_id.as_str();
    let mut body = format!(
        "<h1>{} — run {}</h1><p class=\"meta\">pipeline <code>{}</code> · {} jobs: {} ran, {} cached, {} restored, {} failed, {} skipped · wall time {:.1} s</p>",
        esc(&p.name),
        esc(run.name.as_deref().unwrap_or(run_id)),
        esc(&p.id),
        run.jobs.total,
        run.jobs.ran,
        run.jobs.cached,
        run.jobs.restored,
        run.jobs.failed,
        run.jobs.skipped,
        run.wall_s
    );
    for n in &input.notes {
        body += &ctx.note(n.clone());
    }
    body += &provenance::section(p, run, &input.jobs);
    body += &stages_section(p, input.graph, run, &input.jobs);
    body += &metrics_section(&ctx, run);

    let kinds: BTreeMap<&str, &str> = p
        .stages
        .iter()
        .filter_map(|s| match &s.action {
            Action::Builtin { kind, .. } => Some((s.name.as_str(), kind.as_str())),
            Action::Shell(_) => None,
        })
        .collect();
    let of_kind = |kind: &str| -> Vec<&JobFiles> {
        input.jobs.iter().filter(|j| kinds.get(j.stage.as_str()) == Some(&kind)).collect()
    };
    let graph = input.graph;
    // Predictions that an evaluate stage reads are the test side; the others calibrate.
    let evaluated: Vec<&str> = p
        .stages
        .iter()
        .filter(|s| kinds.get(s.name.as_str()) == Some(&"evaluate"))
        .flat_map(|s| graph.upstream(s.index))
        .map(|i| p.stages[i].name.as_str())
        .collect();
    let test_predictions: Vec<&JobFiles> =
        of_kind("predict").into_iter().filter(|j| evaluated.contains(&j.stage.as_str())).collect();
    let all_files: Vec<&str> = input.jobs.iter().flat_map(|j| j.outputs.iter().map(String::as_str)).collect();

    body += &sections::training(&mut ctx, &of_kind("train"));
    body += &sections::paper_tables(&mut ctx, &of_kind("tables"));
    body += &sections::evaluation(&mut ctx, &of_kind("evaluate"));
    body += &renders::prediction_renders(&mut ctx, &test_predictions);
    body += &renders::cad_renders(&mut ctx, &of_kind("cadmap"), &all_files);
    body += &mesh_settings::mesh_settings(&mut ctx, &of_kind("rules"));
    (html::page(&format!("{} — hangar report", p.name), &body), ctx.images, ctx.notes)
}

/// The graph, then the per-stage table.
fn stages_section(p: &Pipeline, graph: &StageGraph, run: &RunRecord, jobs: &[JobFiles]) -> String {
    let mut layer = vec![0usize; p.stages.len()];
    for &i in &graph.order {
        layer[i] = graph.upstream(i).iter().map(|&u| layer[u] + 1).max().unwrap_or(0);
    }
    // A stage the run did not include (`--only`) counts as idle.
    let none = Counts::default();
    let nodes: Vec<svg::DagNode> = p
        .stages
        .iter()
        .map(|s| {
            let c = run.stage(&s.name).unwrap_or(&none);
            let (ran, cached, failed) = (c.ran, c.cached + c.restored, c.failed);
            let class = if failed > 0 {
                "failed"
            } else if ran > 0 {
                "ran"
            } else if cached > 0 {
                "cached"
            } else {
                "idle"
            };
            svg::DagNode {
                name: s.name.clone(),
                detail: format!(
                    "{ran} ran · {cached} cached{}",
                    if failed > 0 { format!(" · {failed} failed") } else { String::new() }
                ),
                class,
                layer: layer[s.index],
            }
        })
        .collect();
    let edges: Vec<(usize, usize)> = graph
        .graph
        .edge_indices()
        .filter_map(|e| graph.graph.edge_endpoints(e))
        .map(|(a, b)| (graph.graph[a], graph.graph[b]))
        .collect();
    let mut s = String::from("<h2 id=\"dag\">Stages</h2><p class=\"meta\">orange: jobs ran · green: all cached · red: failed</p><div class=\"dagwrap\">");
    s += &svg::dag(&nodes, &edges);
    s += "</div>";
    let rows: Vec<Vec<String>> = graph
        .order
        .iter()
        .map(|&i| {
            let st = &p.stages[i];
            let c = run.stage(&st.name);
            let kind = match &st.action {
                Action::Builtin { kind, .. } => format!("uses: {kind}"),
                Action::Shell(_) => "run:".into(),
            };
            // A stage the run did not include shows `null` counts (the page always has).
            let count = |n: fn(&Counts) -> usize| c.map_or_else(|| "null".to_string(), |c| n(c).to_string());
            let mut row = vec![
                format!("<code>{}</code>", esc(&st.name)),
                esc(&kind),
                count(|c| c.total),
                count(|c| c.ran),
                count(|c| c.cached),
                count(|c| c.restored),
                count(|c| c.failed),
                made_seconds(jobs, &st.name),
            ];
            // Core-hours are the cluster's accounting: a local run has none to show.
            if let Some(cl) = &run.cluster {
                row.push(cl.stages.get(&st.name).map_or_else(String::new, |c| format!("{:.4}", c.cpu_hours)));
            }
            row.push(esc(st.description.as_deref().unwrap_or("")));
            row
        })
        .collect();
    let mut head = vec!["stage", "kind", "jobs", "ran", "cached", "restored", "failed", "job seconds (made)"];
    if run.cluster.is_some() {
        head.push("cpu hours");
    }
    head.push("description");
    s += &html::table("stages", &head, &rows);
    s
}

/// The wall seconds the jobs of `stage` took in the runs that made their outputs (not this
/// run's: a no-op ran nothing), as their records hold them.
fn made_seconds(jobs: &[JobFiles], stage: &str) -> String {
    let ms: u64 = jobs
        .iter()
        .filter(|j| j.stage == stage)
        .filter_map(|j| j.made.as_ref())
        .map(|m| m.ended_ms.saturating_sub(m.started_ms))
        .sum();
    format!("{:.2}", ms as f64 / 1000.0)
}

fn metrics_section(ctx: &Ctx, run: &RunRecord) -> String {
    let Some(files) = run.metrics.as_ref().filter(|m| !m.is_empty()) else { return String::new() };
    let mut rows = vec![];
    for (file, m) in files {
        let link = if m.contains_key("error") { format!("<code>{}</code>", esc(file)) } else { ctx.link(file) };
        for (k, v) in m {
            rows.push(vec![link.clone(), esc(k), html::num(v)]);
        }
    }
    format!("<h2 id=\"metrics\">Metrics</h2>{}", html::table("metrics", &["file", "metric", "value"], &rows))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_latest_real_run_is_picked_unless_one_is_named() {
        let run = |id: &str, pipeline: &str, dry_run: bool| {
            let r = serde_json::json!({"run_id": id, "pipeline": pipeline, "dry_run": dry_run, "jobs": {}, "stages": {}, "wall_s": 1.0});
            RunRecord::from_slice(r.to_string().as_bytes()).unwrap()
        };
        let runs = || {
            vec![
                run("20261201T000000Z-1", "p.yaml", false),
                run("20261203T000000Z-1", "p.yaml", true),
                run("20261202T000000Z-1", "p.yaml", false),
                run("20261204T000000Z-1", "q.yaml", false),
            ]
            .into_iter()
        };
        assert_eq!(pick_run(runs(), "p.yaml", None).unwrap().run_id, "20261202T000000Z-1");
        assert_eq!(pick_run(runs(), "p.yaml", Some("20261201T000000Z-1")).unwrap().run_id, "20261201T000000Z-1");
        assert!(matches!(pick_run(runs(), "p.yaml", Some("nope")), Err(ReportError::UnknownRun { .. })));
        assert!(matches!(pick_run(runs(), "r.yaml", None), Err(ReportError::NoRun { .. })));
    }
}
