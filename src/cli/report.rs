//! `hangar report`: picks the run record (named, or the pipeline's latest), reads
//! `hangar.lock` for the files each job produced, and writes the static HTML page
//! ([`crate::report`]). With `--compare RUN...`, several runs on one page, each run's
//! artefacts read from the cache objects its job set names.

use super::context::Env;
use super::error::CliError;
use super::lockfile::Lockfile;
use super::plan;
use super::recorded;
use crate::report::ComparedRun;
use crate::report::{self, ReportError};
use std::collections::BTreeMap;
use std::path::Path;

pub fn report(env: &Env, path: &Path, run: Option<&str>, out: &Path) -> Result<i32, CliError> {
    let p = env.load(path)?;
    let cache = env.open_cache()?;
    let record = report::pick_run(cache.read_runs().into_iter(), &p.id, run).map_err(fail)?;
    let lock = Lockfile::read(&env.workspace);
    let (mut lock_run, jobs) = report::jobs_of(lock.pipelines.get(&p.id));
    // `hangar.lock` names the run that last changed its entry: a later run with the same
    // job keys (a no-op) has exactly these outputs.
    let same_jobs = |a: &str, b: &str| cache.job_set_hash(a).is_some_and(|h| Some(h) == cache.job_set_hash(b));
    if lock_run.as_deref().is_some_and(|l| l != record.run_id && same_jobs(l, &record.run_id)) {
        lock_run = Some(record.run_id.clone());
    }
    // Relative to the workspace; an absolute `out` stays as it is (`Path::join`).
    let out = env.workspace.join(out);
    let graph = plan::planned_graph(env, &p, &cache)?;
    let input =
        report::ReportInput { pipeline: &p, graph: &graph, workspace: &env.workspace, run: record, lock_run, jobs };
    let protected = [env.workspace.as_path(), env.cache_dir.as_path(), path];
    let w = report::write(&input, &out, &protected).map_err(fail)?;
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
    let cache = env.open_cache()?;
    let runs = recorded::runs(&cache);
    let chosen = recorded::choose(&runs, wanted, 0)?;
    let mut compared = Vec::with_capacity(chosen.len());
    let mut notes = vec![];
    for r in chosen {
        if r.pipeline != p.id {
            hangar_util::errln!("warning: run {} is of `{}`, not `{}`", r.label(), r.pipeline, p.id);
        }
        let mut files: BTreeMap<String, BTreeMap<String, BTreeMap<String, std::path::PathBuf>>> = BTreeMap::new();
        match cache.job_set(&r.run_id).map_err(|e| CliError::new("cache", e.to_string()))? {
            None => notes.push(format!("run {} has no job keys recorded: only its record is shown", r.label())),
            Some(set) => {
                for (stage, job, key) in set.iter() {
                    // A job gc removed has no files to show; its section says so.
                    let Some(rec) = cache.job(key).ok().flatten() else { continue };
                    let of_job = rec.outputs.iter().map(|o| (o.path.clone(), cache.objects.path_of(&o.hash())));
                    files.entry(stage.to_string()).or_default().insert(job.to_string(), of_job.collect());
                }
            }
        }
        compared.push(ComparedRun { record: r.clone(), files });
    }
    let out = env.workspace.join(out);
    let protected = [env.workspace.as_path(), env.cache_dir.as_path(), path];
    let mut w = report::write_comparison(&p, &compared, &out, &protected).map_err(fail)?;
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

fn fail(e: ReportError) -> CliError {
    let kind = match e {
        ReportError::NoRun { .. } | ReportError::UnknownRun { .. } => "no_run",
        ReportError::OutputDir(_) => "output_dir",
        _ => "report",
    };
    CliError::new(kind, e.to_string())
}
