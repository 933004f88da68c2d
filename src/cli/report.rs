//! `hangar report`: picks the run record (named, or the pipeline's latest), reads
//! `hangar.lock` for the files each job produced, and writes the static HTML page
//! ([`crate::report`]).

use super::context::Env;
use super::error::CliError;
use super::lockfile::Lockfile;
use super::plan;
use crate::report::{self, ReportError};
use std::path::Path;

pub fn report(env: &Env, path: &Path, run: Option<&str>, out: &Path) -> Result<i32, CliError> {
    let p = env.load(path)?;
    let cache = env.open_cache()?;
    let record = report::pick_run(cache.read_runs().into_iter(), &p.id, run).map_err(fail)?;
    let lock = Lockfile::read(&env.workspace);
    let (lock_run, jobs) = report::jobs_of(lock.pipelines.get(&p.id));
    let out = if out.is_absolute() { out.to_path_buf() } else { env.workspace.join(out) };
    let graph = plan::planned_graph(env, &p, &cache)?;
    let input =
        report::ReportInput { pipeline: &p, graph: &graph, workspace: &env.workspace, run: record, lock_run, jobs };
    let w = report::write(&input, &out).map_err(fail)?;
    if env.json {
        outln!(
            "{}",
            serde_json::json!({ "index": w.index, "images": w.images, "run_id": input.run.run_id, "notes": w.notes })
        );
    } else {
        for n in &w.notes {
            eprintln!("note: {n}");
        }
        outln!("wrote {} ({} images): open it in a browser", w.index.display(), w.images);
    }
    Ok(0)
}

fn fail(e: ReportError) -> CliError {
    let kind = match e {
        ReportError::NoRun { .. } | ReportError::UnknownRun { .. } => "no_run",
        _ => "report",
    };
    CliError::new(kind, e.to_string())
}
