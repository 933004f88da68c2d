//! `checkout RUN`: puts a recorded run's outputs back into the workspace from the
//! cache, so an older run's files can be opened again (the workspace holds the latest
//! run's). Every job of the run must still be in the cache with all its objects; when
//! `gc` has removed some, nothing is touched and the error says how to recompute the run.
//!
//! Like `git checkout`, the outputs the workspace held of jobs the run does not have are
//! removed (only files whose bytes are still the ones `hangar.lock` recorded), and
//! `hangar.lock` then describes the checked-out run. `hangar run` afterwards puts the
//! pipeline's current outputs back, restoring from the cache without running.

use super::{recorded, OpsError, Workspace};
use hangar_engine::cache::runs::RunRecord;
use hangar_engine::cache::{Cache, JobRecord};
use hangar_engine::lockfile::{JobLock, Lockfile};
use std::collections::{BTreeMap, HashSet};

/// Jobs named in the "no longer in the cache" error before "and N more".
const NAMED_MISSING: usize = 5;

/// What a checkout put back.
#[derive(Debug)]
pub struct CheckedOut {
    pub run: RunRecord,
    pub jobs: usize,
    pub files: usize,
    /// Files of jobs the run does not have, removed (they held the recorded bytes).
    pub removed: usize,
    /// Why `hangar.lock` could not be written, when it could not (the files are back).
    pub lock_not_written: Option<String>,
}

/// Puts the outputs of the run `wanted` names back into the workspace, or, when any of its
/// jobs is gone from the cache, changes nothing and says how to recompute it.
pub fn checkout(ws: &Workspace, cache: &Cache, wanted: &str) -> Result<CheckedOut, OpsError> {
    let runs = recorded::runs(cache);
    let run = recorded::find(&runs, wanted)?;
    let set = cache.job_set(&run.run_id).map_err(index_err)?.ok_or_else(|| OpsError::NoRun {
        message: format!(
            "run {} has no job keys recorded (it ran before hangar kept them per run, or `hangar gc` dropped them: it keeps those of named runs and of the latest {}), so it cannot be checked out",
            run.label(),
            hangar_engine::cache::gc::KEEP_RECENT_JOB_SETS,
        ),
        hint: Some(rerun_hint(run)),
    })?;
    let mut records: Vec<(&str, JobRecord)> = Vec::with_capacity(set.len());
    let mut missing = Vec::new();
    for (stage, job, key) in set.iter() {
        match cache.job(key).map_err(index_err)? {
            Some(rec) if rec.outputs.iter().all(|o| cache.objects.contains(&o.hash())) => records.push((stage, rec)),
            _ => missing.push(job.to_string()),
        }
    }
    if !missing.is_empty() {
        return Err(gone(run, missing, set.len()));
    }
    let mut publisher = cache.publisher(&ws.workspace);
    publisher.recorded = Some(hangar_engine::lockfile::recorded_outputs(&ws.workspace));
    let mut lock = Lockfile::read(&ws.workspace);
    let removed = remove_others(ws, cache, lock.pipelines.get(&run.pipeline), run, &records);
    for (_, rec) in &records {
        publisher.place(&rec.outs, &rec.outputs).map_err(|source| OpsError::Io {
            context: format!("cannot put back the outputs of {}", rec.job),
            source,
        })?;
    }
    let entry = lock.pipelines.entry(run.pipeline.clone()).or_default();
    entry.run = run.run_id.clone();
    // Stages the run did not include (`--only`) keep what the workspace has of them.
    entry.stages.retain(|stage, _| !run.stages.contains_key(stage));
    for (stage, rec) in &records {
        let key = set.stages.get(*stage).and_then(|jobs| jobs.get(&rec.job)).cloned();
        let outputs = rec.outputs.iter().map(|o| (o.path.clone(), o.hash.clone())).collect();
        entry.stages.entry(stage.to_string()).or_default().insert(rec.job.clone(), JobLock { key, outputs });
    }
    let lock_not_written = lock.write(&ws.workspace).err().map(|e| e.to_string());
    let files: usize = records.iter().map(|(_, r)| r.outputs.len()).sum();
    Ok(CheckedOut { run: run.clone(), jobs: records.len(), files, removed, lock_not_written })
}

/// Removes the workspace files `lock` records for jobs of the run's stages that `records`
/// does not have, where they still hold the recorded bytes; how many.
fn remove_others(
    ws: &Workspace,
    cache: &Cache,
    lock: Option<&hangar_engine::lockfile::PipelineLock>,
    run: &RunRecord,
    records: &[(&str, JobRecord)],
) -> usize {
    let Some(lock) = lock else { return 0 };
    let kept: HashSet<&str> = records.iter().flat_map(|(_, r)| r.outputs.iter().map(|o| o.path.as_str())).collect();
    let mut removed = 0;
    for jobs in lock.stages.iter().filter(|(s, _)| run.stages.contains_key(*s)).map(|(_, jobs)| jobs) {
        for (path, hash) in jobs.values().flat_map(|j| j.outputs.iter()) {
            if kept.contains(path.as_str()) {
                continue;
            }
            let abs = ws.workspace.join(path);
            let same = cache.fingerprints.file(path, &abs).is_ok_and(|h| h.to_hex().as_str() == hash);
            if same && std::fs::remove_file(&abs).is_ok() {
                removed += 1;
            }
        }
    }
    removed
}

fn index_err(e: impl std::error::Error + Send + Sync + 'static) -> OpsError {
    OpsError::IndexRead(Box::new(e))
}

/// The refusal when some of the run's jobs are gone from the cache.
fn gone(run: &RunRecord, missing: Vec<String>, total: usize) -> OpsError {
    let named: Vec<&str> = missing.iter().take(NAMED_MISSING).map(String::as_str).collect();
    let more = missing.len().saturating_sub(NAMED_MISSING);
    let more = if more > 0 { format!(" and {more} more") } else { String::new() };
    let message = format!(
        "cannot check out run {}: {} of its {total} job(s) are no longer in the cache ({}{more}); `hangar gc` removed them. Nothing was changed.",
        run.label(),
        missing.len(),
        named.join(", "),
    );
    OpsError::RunGone { message, hint: rerun_hint(run), run_id: run.run_id.clone(), missing, jobs: total }
}

/// The command that recomputes `run`: its pipeline with its overrides.
fn rerun_hint(run: &RunRecord) -> String {
    let sets: BTreeMap<&String, String> = run
        .overrides
        .iter()
        .map(|(k, v)| (k, shell_word(&v.as_str().map_or_else(|| v.to_string(), str::to_string))))
        .collect();
    let mut cmd = format!("recompute it with `hangar run {}", run.pipeline);
    for (k, v) in sets {
        cmd += &format!(" --set {k}={v}");
    }
    cmd + "`"
}

/// `s` as one shell word: bare when it is plain, else single-quoted.
fn shell_word(s: &str) -> String {
    if !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "._-+/:=,".contains(c)) {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}
