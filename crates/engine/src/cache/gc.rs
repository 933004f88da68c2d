//! Garbage collection and verification of a cache.

use super::{Cache, JobRecord, LatestEntry};
use serde::Serialize;
use std::collections::HashSet;
use std::io;
use std::path::Path;

/// Logs of this many most recent runs are kept even when no cached job points at them.
const KEEP_RECENT_RUN_LOGS: usize = 5;
/// Job sets of this many most recent runs are kept, besides those of named runs: a set is
/// ~10 MB at 10^5 jobs and every run that changes a key has its own.
pub const KEEP_RECENT_JOB_SETS: usize = 20;

#[derive(Debug, Default, Serialize)]
pub struct GcReport {
    pub dry_run: bool,
    pub pipelines_forgotten: Vec<String>,
    /// Workspaces sharing this cache that this machine cannot see (their folder is not
    /// there): their entries are kept.
    pub workspaces_unseen: Vec<String>,
    pub jobs_removed: usize,
    pub objects_removed: usize,
    pub bytes_freed: u64,
    pub log_dirs_removed: usize,
    pub jobs_kept: usize,
    pub objects_kept: usize,
    /// Runs whose job sets were dropped (their records stay).
    pub job_sets_dropped: usize,
    /// Named runs (`run --name`), whose jobs are roots: `checkout NAME` works after gc.
    pub named_runs_kept: Vec<String>,
    /// Jobs kept because the caller pinned them (the workspace's `hangar.lock`).
    pub pinned_jobs: usize,
    /// Recorded runs that lose jobs (dropped, or with `dry_run` to be dropped): after gc,
    /// `checkout` of these cannot put all their outputs back. Newest first.
    pub runs_losing_jobs: Vec<RunLoss>,
}

/// A run some of whose jobs gc drops.
#[derive(Debug, Serialize)]
pub struct RunLoss {
    /// Its `--name`, else its id.
    pub run: String,
    pub named: bool,
    /// Jobs of its job set that gc drops, of `jobs`.
    pub dropped: usize,
    pub jobs: usize,
}

/// What a gc keeps besides the latest entries of every workspace and the named runs.
#[derive(Debug, Default)]
pub struct Roots {
    /// Job keys kept whatever refers to them (those a `hangar.lock` names).
    pub pinned: HashSet<String>,
    /// Named runs whose jobs are not roots this time (`gc --unpin NAME`).
    pub unpinned: Vec<String>,
}

/// Whose a `latest` entry is: `<workspace>\0<pipeline>\0<job>`, or (written before
/// workspaces were recorded) `<pipeline>\0<job>`, whose workspace is unknown.
enum Owner {
    Pipeline { workspace: String, pipeline: String },
    Unknown,
}

fn owner(key: &[u8]) -> Owner {
    let mut parts = key.split(|b| *b == 0);
    match (parts.next(), parts.next(), parts.next()) {
        (Some(ws), Some(p), Some(_)) => Owner::Pipeline {
            workspace: String::from_utf8_lossy(ws).into_owned(),
            pipeline: String::from_utf8_lossy(p).into_owned(),
        },
        _ => Owner::Unknown,
    }
}

/// Drops every job record no pipeline's latest run, no named run (but those `roots`
/// unpins) and no pinned key refers to (with the components that made its key), every object no kept record names, old logs, and the job sets of runs
/// neither named nor among the [`KEEP_RECENT_JOB_SETS`] latest. Run records stay; the kept
/// job sets still serve `compare --stages`, and `checkout` of a run whose jobs are gone
/// says so. The roots are the latest entries of every workspace sharing the
/// cache: an entry is forgotten only when its workspace is there and its pipeline file is
/// gone from it; the entries of a workspace gc cannot see (and of unknown ones) are kept.
pub fn gc(cache: &Cache, dry_run: bool, roots: &Roots) -> io::Result<GcReport> {
    let mut report = GcReport { dry_run, ..Default::default() };
    if !dry_run {
        // Records and latest entries may go: no run memo may vouch for them any more.
        cache.bump_generation()?;
    }
    let mut referenced = latest_roots(cache, &mut report)?;
    // Named runs are roots too, as DVC keeps every named experiment: without this, `gc`
    // then `checkout alpha` found 7 of its 47 jobs gone.
    let mut runs = cache.read_runs();
    runs.sort_by(|a, b| super::runs::by_time(&b.run_id, &a.run_id));
    for r in &runs {
        let Some(name) = &r.name else { continue };
        if roots.unpinned.contains(name) {
            continue;
        }
        if let Some(set) = cache.job_set(&r.run_id).map_err(io::Error::other)? {
            referenced.extend(set.iter().map(|(_, _, key)| key.to_string()));
            report.named_runs_kept.push(name.clone());
        }
    }
    report.pinned_jobs = roots.pinned.iter().filter(|k| !referenced.contains(*k)).count();
    referenced.extend(roots.pinned.iter().cloned());
    report.named_runs_kept.sort();
    report.named_runs_kept.dedup();
    // Before anything goes: which runs lose jobs, named or not, by what they are called.
    report.runs_losing_jobs = runs_losing_jobs(cache, &runs, &referenced)?;
    let (live_objects, live_runs) = sweep_jobs(cache, &referenced, &mut report)?;
    report.job_sets_dropped = drop_old_job_sets(cache, dry_run)?;
    for (name, path, size) in cache.objects.list()? {
        if live_objects.contains(&name) {
            report.objects_kept += 1;
        } else {
            report.objects_removed += 1;
            report.bytes_freed += size;
            if !dry_run {
                std::fs::remove_file(&path)?;
            }
        }
    }
    sweep_logs(cache, &live_runs, &mut report)?;
    if !dry_run {
        cache.flush()?;
    }
    Ok(report)
}

/// The keys the `latest` entries name: every workspace's, but an entry whose workspace is
/// there and whose pipeline file is gone from it (forgotten, unless a dry run).
fn latest_roots(cache: &Cache, report: &mut GcReport) -> io::Result<HashSet<String>> {
    let mut referenced = HashSet::new();
    let mut gone = HashSet::new();
    let mut unseen = HashSet::new();
    for item in cache.index()?.latest.iter() {
        let (k, v) = item.map_err(io::Error::other)?;
        if let Owner::Pipeline { workspace, pipeline } = owner(&k) {
            let ws = Path::new(&workspace);
            if !ws.is_dir() {
                unseen.insert(workspace.clone());
            } else if !ws.join(&pipeline).is_file() {
                gone.insert(ws.join(&pipeline).to_string_lossy().into_owned());
                if !report.dry_run {
                    cache.index()?.latest.remove(&k).map_err(io::Error::other)?;
                }
                continue;
            }
        }
        if let Ok(e) = serde_json::from_slice::<LatestEntry>(&v) {
            referenced.insert(e.key);
        }
    }
    report.pipelines_forgotten = gone.into_iter().collect();
    report.pipelines_forgotten.sort();
    report.workspaces_unseen = unseen.into_iter().collect();
    report.workspaces_unseen.sort();
    Ok(referenced)
}

/// Drops the records (and what made them) of the keys not `referenced`; the objects and
/// the runs the kept records name.
fn sweep_jobs(
    cache: &Cache,
    referenced: &HashSet<String>,
    report: &mut GcReport,
) -> io::Result<(HashSet<String>, HashSet<String>)> {
    let mut live_objects = HashSet::new();
    let mut live_runs = HashSet::new();
    for item in cache.index()?.jobs.iter() {
        let (k, v) = item.map_err(io::Error::other)?;
        let key = String::from_utf8_lossy(&k).into_owned();
        if referenced.contains(&key) {
            if let Ok(rec) = serde_json::from_slice::<JobRecord>(&v) {
                live_objects.extend(rec.outputs.iter().map(|o| o.hash.clone()));
                live_runs.insert(rec.run.run_id.clone());
            }
            report.jobs_kept += 1;
        } else {
            report.jobs_removed += 1;
            if !report.dry_run {
                cache.index()?.jobs.remove(&k).map_err(io::Error::other)?;
            }
        }
    }
    // What made a key goes with its record.
    for item in cache.index()?.components.iter() {
        let (k, _) = item.map_err(io::Error::other)?;
        if !report.dry_run && !referenced.contains(String::from_utf8_lossy(&k).as_ref()) {
            cache.index()?.components.remove(&k).map_err(io::Error::other)?;
        }
    }
    Ok((live_objects, live_runs))
}

/// Removes the job logs of runs no kept record names, but the newest
/// [`KEEP_RECENT_RUN_LOGS`].
fn sweep_logs(cache: &Cache, live_runs: &HashSet<String>, report: &mut GcReport) -> io::Result<()> {
    let Ok(entries) = std::fs::read_dir(cache.logs_dir()) else { return Ok(()) };
    let mut runs: Vec<String> =
        entries.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    runs.sort_by(|a, b| super::runs::by_time(a, b));
    let recent: HashSet<String> = runs.iter().rev().take(KEEP_RECENT_RUN_LOGS).cloned().collect();
    for r in runs {
        if !live_runs.contains(&r) && !recent.contains(&r) {
            report.log_dirs_removed += 1;
            if !report.dry_run {
                std::fs::remove_dir_all(cache.logs_dir().join(&r))?;
            }
        }
    }
    Ok(())
}

/// The runs (newest first) some of whose jobs are in the index and not `referenced`.
fn runs_losing_jobs(
    cache: &Cache,
    runs: &[super::runs::RunRecord],
    referenced: &HashSet<String>,
) -> io::Result<Vec<RunLoss>> {
    let present = |key: &str| cache.index().ok().and_then(|t| t.jobs.contains_key(key.as_bytes()).ok());
    let mut out = Vec::new();
    for r in runs {
        let Some(set) = cache.job_set(&r.run_id).map_err(io::Error::other)? else { continue };
        let keys: Vec<&str> = set.iter().map(|(_, _, key)| key).collect();
        let dropped = keys.iter().filter(|k| !referenced.contains(**k) && present(k) == Some(true)).count();
        if dropped > 0 {
            out.push(RunLoss { run: r.label(), named: r.name.is_some(), dropped, jobs: keys.len() });
        }
    }
    Ok(out)
}

/// Drops the job sets of runs that are neither named nor among the
/// [`KEEP_RECENT_JOB_SETS`] latest, then the sets no run names any more; how many runs
/// lost theirs.
fn drop_old_job_sets(cache: &Cache, dry_run: bool) -> io::Result<usize> {
    let mut runs = cache.read_runs();
    // Newest first.
    runs.sort_by(|a, b| super::runs::by_time(&b.run_id, &a.run_id));
    let keep: HashSet<&str> = runs
        .iter()
        .enumerate()
        .filter(|(i, r)| *i < KEEP_RECENT_JOB_SETS || r.name.is_some())
        .map(|(_, r)| r.run_id.as_str())
        .collect();
    let mut dropped = 0;
    let mut kept_sets = HashSet::new();
    for item in cache.index()?.run_jobs.iter() {
        let (k, v) = item.map_err(io::Error::other)?;
        if keep.contains(String::from_utf8_lossy(&k).as_ref()) {
            // A delta keeps the sets it is based on.
            kept_sets.extend(cache.job_set_chain(&v).map_err(io::Error::other)?);
            continue;
        }
        dropped += 1;
        if !dry_run {
            cache.index()?.run_jobs.remove(&k).map_err(io::Error::other)?;
        }
    }
    if !dry_run {
        for item in cache.index()?.job_sets.iter() {
            let (k, _) = item.map_err(io::Error::other)?;
            if !kept_sets.contains(k.as_ref()) {
                cache.index()?.job_sets.remove(&k).map_err(io::Error::other)?;
            }
        }
    }
    Ok(dropped)
}

#[derive(Debug, Default, Serialize)]
pub struct VerifyReport {
    pub objects_checked: usize,
    /// Objects whose bytes no longer match their name.
    pub corrupt: Vec<String>,
    /// Objects named by a job record but absent from the store: (job, path, hash).
    pub missing: Vec<MissingObject>,
}

#[derive(Debug, Serialize)]
pub struct MissingObject {
    pub job: String,
    pub path: String,
    pub hash: String,
}

impl VerifyReport {
    pub fn ok(&self) -> bool {
        self.corrupt.is_empty() && self.missing.is_empty()
    }
}

/// Re-hashes every object and checks that every recorded output has its object.
pub fn verify(cache: &Cache) -> io::Result<VerifyReport> {
    let mut report = VerifyReport::default();
    for (name, path, _) in cache.objects.list()? {
        report.objects_checked += 1;
        if !cache.objects.check(&name, &path).unwrap_or(false) {
            report.corrupt.push(name);
        }
    }
    let corrupt: HashSet<&String> = report.corrupt.iter().collect();
    let mut missing = Vec::new();
    for item in cache.index()?.jobs.iter() {
        let (_, v) = item.map_err(io::Error::other)?;
        let Ok(rec) = serde_json::from_slice::<JobRecord>(&v) else { continue };
        for o in &rec.outputs {
            if !corrupt.contains(&o.hash) && !cache.objects.contains(&o.hash()) {
                missing.push(MissingObject { job: rec.job.clone(), path: o.path.clone(), hash: o.hash.clone() });
            }
        }
    }
    report.missing = missing;
    Ok(report)
}
