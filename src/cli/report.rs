//! `hangar report`: picks the run record (named, or the pipeline's latest), reads
//! `hangar.lock` for the files each job produced, and writes the static HTML page
//! ([`crate::report`]). With `--compare RUN...`, several runs on one page, each run's
//! artefacts read from the cache objects its job set names.

use super::context::Env;
use super::error::CliError;
use super::recorded;
use crate::ops::plan;
use crate::report::ComparedRun;
use crate::report::{self, JobFiles, ReportError};
use hangar_engine::cache::runs::RunRecord;
use hangar_engine::lockfile::Lockfile;
use std::collections::BTreeMap;
use std::path::Path;

pub fn report(env: &Env, path: &Path, run: Option<&str>, out: &Path) -> Result<i32, CliError> {
    let p = env.load(path)?;
    let cache = env.open_cache_to_read()?;
    let record = pick(&cache, &p.id, run)?;
    let lock = Lockfile::read(&env.workspace);
    let (lock_run, lock_jobs) = report::jobs_of(lock.pipelines.get(&p.id));
    // `hangar.lock` names the run that last changed its entry: a later run with the same
    // job keys (a no-op) has exactly these outputs, which the workspace holds.
    let same_jobs =
        |a: &str, b: &str| a == b || cache.job_set_hash(a).is_some_and(|h| Some(h) == cache.job_set_hash(b));
    let in_workspace = lock_run.as_deref().is_some_and(|l| same_jobs(l, &record.run_id));
    let mut notes = Vec::new();
    let (jobs, hashes) = match cache.job_set(&record.run_id).map_err(|e| CliError::new("cache_index", e.to_string()))? {
        Some(set) => run_jobs(&cache, set.iter(), &mut notes),
        None if in_workspace => {
            let keys: Vec<(String, String, String)> = lock_jobs
                .iter()
                .filter_map(|j| {
                    let key = lock.pipelines.get(&p.id)?.stages.get(&j.stage)?.get(&j.job)?.key.clone()?;
                    Some((j.stage.clone(), j.job.clone(), key))
                })
                .collect();
            run_jobs(&cache, keys.iter().map(|(s, j, k)| (s.as_str(), j.as_str(), k.as_str())), &mut notes)
        }
        None => {
            notes.push(format!(
                "the cache no longer knows which jobs run {} had (`hangar gc` keeps the 20 latest runs' and every named run's): only its record is shown",
                record.label()
            ));
            (Vec::new(), BTreeMap::new())
        }
    };
    // Another run's outputs are read from the cache, never from the workspace (which
    // holds the latest run's): the page shows that run alone.
    let staged = if in_workspace { None } else { Some(stage_outputs(&cache, &jobs, &hashes, &mut notes)?) };
    let source = staged.as_ref().map_or(env.workspace.as_path(), |d| d.path());
    let out = env.here(out);
    let graph = plan::planned_graph(env, &p, &cache)?;
    let input = report::ReportInput { pipeline: &p, graph: &graph, workspace: source, run: record, jobs, notes };
    let pipeline_file = env.locate(path);
    let protected = [env.workspace.as_path(), env.cache_dir.as_path(), pipeline_file.as_path()];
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

/// The run to report: `wanted` (an id, unique prefix or `--name`), else the pipeline's
/// latest.
fn pick(cache: &hangar_engine::cache::Cache, pipeline: &str, wanted: Option<&str>) -> Result<RunRecord, CliError> {
    let Some(w) = wanted else { return report::pick_run(cache.read_runs().into_iter(), pipeline, None).map_err(fail) };
    let runs = recorded::runs(cache);
    let chosen = recorded::choose(&runs, &[w.to_string()], 1)?;
    chosen.first().map(|r| (*r).clone()).ok_or_else(|| fail(ReportError::UnknownRun { id: w.into() }))
}

/// Each job of a run with its outputs and the run that made them, from its record; the
/// output hashes beside, by path.
fn run_jobs<'k>(
    cache: &hangar_engine::cache::Cache,
    keys: impl Iterator<Item = (&'k str, &'k str, &'k str)>,
    notes: &mut Vec<String>,
) -> (Vec<JobFiles>, BTreeMap<String, String>) {
    let (mut jobs, mut hashes) = (Vec::new(), BTreeMap::new());
    let mut gone = 0;
    for (stage, job, key) in keys {
        match cache.job(key).ok().flatten() {
            Some(rec) => {
                for o in &rec.outputs {
                    hashes.insert(o.path.clone(), o.hash.clone());
                }
                jobs.push(JobFiles {
                    stage: stage.into(),
                    job: job.into(),
                    outputs: rec.outputs.iter().map(|o| o.path.clone()).collect(),
                    made: Some(rec.run),
                });
            }
            None => gone += 1,
        }
    }
    if gone > 0 {
        notes.push(format!(
            "{gone} job(s) of this run are no longer in the cache (`hangar gc`): their sections are left out"
        ));
    }
    (jobs, hashes)
}

/// A private folder holding the outputs of `jobs` taken from the cache's objects (hard
/// links where the file system allows, else copies): what the report reads for a run the
/// workspace no longer holds.
fn stage_outputs(
    cache: &hangar_engine::cache::Cache,
    jobs: &[JobFiles],
    hashes: &BTreeMap<String, String>,
    notes: &mut Vec<String>,
) -> Result<tempfile::TempDir, CliError> {
    let dir = tempfile::Builder::new()
        .prefix("hangar-report-run-")
        .tempdir()
        .map_err(super::error::io_err("cannot make a folder for the run's outputs"))?;
    let mut missing = 0;
    for rel in jobs.iter().flat_map(|j| &j.outputs) {
        let object = hashes.get(rel).and_then(|h| hangar_engine::fingerprint::Hash::from_hex(h).ok());
        let dest = dir.path().join(rel);
        let placed = object.is_some_and(|h| {
            let src = cache.objects.path_of(&h);
            dest.parent().is_some_and(|d| std::fs::create_dir_all(d).is_ok())
                && (std::fs::hard_link(&src, &dest).is_ok() || std::fs::copy(&src, &dest).is_ok())
        });
        missing += usize::from(!placed);
    }
    if missing > 0 {
        notes.push(format!("{missing} output file(s) of this run are no longer in the cache's objects (`hangar gc`)"));
    }
    Ok(dir)
}

pub fn compare(env: &Env, path: &Path, wanted: &[String], out: &Path) -> Result<i32, CliError> {
    let p = env.load(path)?;
    let cache = env.open_cache_to_read()?;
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
    let out = env.here(out);
    let pipeline_file = env.locate(path);
    let protected = [env.workspace.as_path(), env.cache_dir.as_path(), pipeline_file.as_path()];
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
    CliError::from_hinted(kind, &e)
}
