//! What `report` reads: the run record (named, or the pipeline's latest), each job's
//! output files and the run that made them, and, for a run the workspace no longer holds,
//! a private folder of its outputs taken from the cache ([`run_data`]); with several runs,
//! each run's artefacts as the cache objects its job set names ([`compared_runs`]).

use super::{recorded, OpsError, Workspace};
use crate::report::{self, ComparedRun, JobFiles, ReportError};
use hangar_engine::cache::runs::RunRecord;
use hangar_engine::cache::Cache;
use hangar_engine::lockfile::Lockfile;
use hangar_engine::pipeline::Pipeline;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// One run's report data.
pub struct RunData {
    pub record: RunRecord,
    pub jobs: Vec<JobFiles>,
    /// What the page should say it left out, and why.
    pub notes: Vec<String>,
    /// The run's outputs when the workspace does not hold them (removed when dropped):
    /// the report reads them from here, else from the workspace.
    pub staged: Option<tempfile::TempDir>,
}

/// The data of the run `run` names (else `p`'s latest). `hangar.lock` names the run that
/// last changed its entry: a later run with the same job keys (a no-op) has exactly these
/// outputs, which the workspace holds; another run's outputs are read from the cache,
/// never from the workspace (which holds the latest run's).
pub fn run_data(ws: &Workspace, p: &Pipeline, cache: &Cache, run: Option<&str>) -> Result<RunData, OpsError> {
    let record = pick(cache, &p.id, run)?;
    let lock = Lockfile::read(&ws.workspace);
    let (lock_run, lock_jobs) = report::jobs_of(lock.pipelines.get(&p.id));
    let same_jobs =
        |a: &str, b: &str| a == b || cache.job_set_hash(a).is_some_and(|h| Some(h) == cache.job_set_hash(b));
    let in_workspace = lock_run.as_deref().is_some_and(|l| same_jobs(l, &record.run_id));
    let mut notes = Vec::new();
    let (jobs, hashes) = match cache.job_set(&record.run_id).map_err(|e| OpsError::IndexRead(Box::new(e)))? {
        Some(set) => run_jobs(cache, set.iter(), &mut notes),
        None if in_workspace => {
            let keys: Vec<(String, String, String)> = lock_jobs
                .iter()
                .filter_map(|j| {
                    let key = lock.pipelines.get(&p.id)?.stages.get(&j.stage)?.get(&j.job)?.key.clone()?;
                    Some((j.stage.clone(), j.job.clone(), key))
                })
                .collect();
            run_jobs(cache, keys.iter().map(|(s, j, k)| (s.as_str(), j.as_str(), k.as_str())), &mut notes)
        }
        None => {
            notes.push(format!(
                "the cache no longer knows which jobs run {} had (`hangar gc` keeps the 20 latest runs' and every named run's): only its record is shown",
                record.label()
            ));
            (Vec::new(), BTreeMap::new())
        }
    };
    let staged = if in_workspace { None } else { Some(stage_outputs(cache, &jobs, &hashes, &mut notes)?) };
    Ok(RunData { record, jobs, notes, staged })
}

/// The run to report: `wanted` (an id, unique prefix or `--name`), else the pipeline's
/// latest.
fn pick(cache: &Cache, pipeline: &str, wanted: Option<&str>) -> Result<RunRecord, OpsError> {
    let Some(w) = wanted else {
        return report::pick_run(cache.read_runs().into_iter(), pipeline, None).map_err(OpsError::from);
    };
    let runs = recorded::runs(cache);
    let chosen = recorded::choose(&runs, &[w.to_string()], 1)?;
    chosen.first().map(|r| (*r).clone()).ok_or_else(|| OpsError::from(ReportError::UnknownRun { id: w.into() }))
}

/// Each job of a run with its outputs and the run that made them, from its record; the
/// output hashes beside, by path.
fn run_jobs<'k>(
    cache: &Cache,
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
    cache: &Cache,
    jobs: &[JobFiles],
    hashes: &BTreeMap<String, String>,
    notes: &mut Vec<String>,
) -> Result<tempfile::TempDir, OpsError> {
    let dir = tempfile::Builder::new()
        .prefix("hangar-report-run-")
        .tempdir()
        .map_err(|source| OpsError::Io { context: "cannot make a folder for the run's outputs".into(), source })?;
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

/// Runs `wanted` names (all runs when none), each with its files as cache objects by
/// stage and job; notes for runs whose job keys are gone.
pub struct Compared {
    pub runs: Vec<ComparedRun>,
    pub notes: Vec<String>,
}

/// The runs of a comparison page ([`Compared`]); `warn` hears of each run of another
/// pipeline as it is met (so a later failure does not lose it).
pub fn compared_runs(
    p: &Pipeline,
    cache: &Cache,
    wanted: &[String],
    warn: &mut dyn FnMut(String),
) -> Result<Compared, OpsError> {
    let runs = recorded::runs(cache);
    let chosen = recorded::choose(&runs, wanted, 0)?;
    let mut compared = Vec::with_capacity(chosen.len());
    let mut notes = vec![];
    for r in chosen {
        if r.pipeline != p.id {
            warn(format!("run {} is of `{}`, not `{}`", r.label(), r.pipeline, p.id));
        }
        let mut files: BTreeMap<String, BTreeMap<String, BTreeMap<String, PathBuf>>> = BTreeMap::new();
        match cache.job_set(&r.run_id).map_err(|e| OpsError::IndexRead(Box::new(e)))? {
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
    Ok(Compared { runs: compared, notes })
}
