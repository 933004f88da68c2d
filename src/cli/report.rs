//! `hangar report`: the run's data from [`crate::ops::report`], written as the static
//! HTML page ([`crate::report`]). With `--compare RUN...`, several runs on one page, each
//! run's artefacts read from the cache objects its job set names.

use super::context::Env;
use super::error::CliError;
use crate::ops::{self, plan};
use crate::report;
use std::path::Path;

pub fn report(env: &Env, path: &Path, run: Option<&str>, out: &Path) -> Result<i32, CliError> {
    let p = env.load(path)?;
    let cache = env.open_cache_to_read()?;
    let data = ops::report::run_data(env, &p, &cache, run)?;
    let out = env.here(out);
    let (graph, warnings) = plan::planned_graph(env, &p)?;
    for w in &warnings {
        hangar_util::errln!("warning: {w}");
    }
    let ops::report::RunData { record: run, jobs, notes, staged } = data;
    let workspace = staged.as_ref().map_or(env.workspace.as_path(), |d| d.path());
    let input = report::ReportInput { pipeline: &p, graph: &graph, workspace, run, jobs, notes };
    let pipeline_file = env.locate(path);
    let protected = [env.workspace.as_path(), env.cache_dir.as_path(), pipeline_file.as_path()];
    let w = report::write(&input, &out, &protected).map_err(ops::OpsError::from)?;
    if env.json {
        outln!(
            "{}",
            serde_json::json!({ "index": w.index, "images": w.images, "run_id": input.run.run_id, "notes": w.notes })
        );
    } else {
        for n in &w.notes {
            hangar_util::errln!("note: {n}");
        }
        outln!("wrote {} ({} images): open it in a browser", w.index.display(), w.images);
    }
    Ok(0)
}

pub fn compare(env: &Env, path: &Path, wanted: &[String], out: &Path) -> Result<i32, CliError> {
    let p = env.load(path)?;
    let cache = env.open_cache_to_read()?;
    let mut warn = |w: String| hangar_util::errln!("warning: {w}");
    let ops::report::Compared { runs: compared, mut notes } =
        ops::report::compared_runs(&p, &cache, wanted, &mut warn)?;
    let out = env.here(out);
    let pipeline_file = env.locate(path);
    let protected = [env.workspace.as_path(), env.cache_dir.as_path(), pipeline_file.as_path()];
    let mut w = report::write_comparison(&p, &compared, &out, &protected).map_err(ops::OpsError::from)?;
    notes.append(&mut w.notes);
    if env.json {
        let ids: Vec<&str> = compared.iter().map(|c| c.record.run_id.as_str()).collect();
        outln!("{}", serde_json::json!({ "index": w.index, "runs": ids, "notes": notes }));
    } else {
        for n in &notes {
            hangar_util::errln!("note: {n}");
        }
        outln!("wrote {} ({} runs): open it in a browser", w.index.display(), compared.len());
    }
    Ok(0)
}
