//! The remote cache's explicit commands: `hangar push` and `hangar pull` (the jobs of a
//! pipeline's `hangar.lock` entry, with a progress bar of jobs, objects and bytes) and
//! `hangar gc --remote`. A run uses the remote by itself (see the engine's `remote`).

use super::context::Env;
use super::error::CliError;
use hangar_engine::lockfile::Lockfile;
use hangar_engine::remote::gc::RemoteGc;
use hangar_engine::remote::transfer::{Pull, RemoteRecord};
use hangar_engine::remote::{human_bytes, Remote, RemoteSummary};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::{BTreeMap, HashSet};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// (stage, job, key) of the lock entry's jobs, in `only`'s stages when given.
/// A job of a `hangar.lock` entry: stage, job, key, and its output paths with their hashes.
type LockedJob = (String, String, String, BTreeMap<String, String>);

fn locked_jobs(env: &Env, pipeline: &Path, only: &[String]) -> Result<Vec<LockedJob>, CliError> {
    let p = env.load(pipeline)?;
    for s in only {
        if p.stage(s).is_none() {
            return Err(CliError::usage(format!("--only names no stage `{s}` of {}", p.id)));
        }
    }
    let lock = Lockfile::read(&env.workspace);
    let Some(entry) = lock.pipelines.get(&p.id) else {
        return Err(CliError::new(
            "remote",
            format!("{} has no entry for {} in {}", env.workspace.display(), p.id, hangar_engine::lockfile::FILE),
        )
        .with_hint(format!("run it first (`hangar run {}`); `hangar push` moves what a run produced", p.id)));
    };
    let mut jobs = Vec::new();
    for (stage, js) in &entry.stages {
        if !only.is_empty() && !only.contains(stage) {
            continue;
        }
        for (job, l) in js {
            if let Some(k) = &l.key {
                jobs.push((stage.clone(), job.clone(), k.clone(), l.outputs.clone()));
            }
        }
    }
    Ok(jobs)
}

fn bar(env: &Env, n: usize, verb: &str) -> ProgressBar {
    if env.json || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(n as u64);
    pb.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} jobs  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_prefix(verb.to_string());
    pb
}

fn show(pb: &ProgressBar, s: &RemoteSummary, up: bool) {
    let (objects, bytes) = if up { (s.pushed_objects, s.pushed_bytes) } else { (s.pulled_objects, s.pulled_bytes) };
    pb.set_message(format!("{objects} object(s), {}", human_bytes(bytes)));
    pb.inc(1);
}

fn print_summary(env: &Env, what: serde_json::Value, line: String, s: &RemoteSummary) {
    for w in s.first_error.iter() {
        hangar_util::errln!("warning: {w}");
    }
    if env.json {
        outln!("{what}");
    } else {
        outln!("{line}");
    }
}

pub fn push(env: &Env, pipeline: &Path, only: &[String]) -> Result<i32, CliError> {
    let remote = env.require_remote()?;
    let jobs = locked_jobs(env, pipeline, only)?;
    let cache = env.open_cache()?;
    let pb = bar(env, jobs.len(), "push");
    let (mut pushed, mut missing, mut failed) = (0usize, Vec::new(), 0usize);
    for (stage, job, key, _) in &jobs {
        let rec = cache.job(key).map_err(|e| CliError::new("cache_index", e.to_string()))?;
        let Some(rec) = rec.filter(|r| r.outputs.iter().all(|o| cache.objects.contains(&o.hash()))) else {
            missing.push(format!("{stage}/{job}"));
            pb.inc(1);
            continue;
        };
        let components = cache.components(key).ok().flatten().unwrap_or_default();
        match remote.push(&cache.objects, RemoteRecord::new(key, rec, components)) {
            Ok(()) => pushed += 1,
            Err(e) if e.is_network() && !remote.available() => {
                pb.finish_and_clear();
                return Err(CliError::from_hinted("remote", &e));
            }
            Err(_) => failed += 1,
        }
        show(&pb, &remote.summary(), true);
    }
    pb.finish_and_clear();
    let s = remote.summary();
    for w in remote.take_warnings() {
        hangar_util::errln!("{w}");
    }
    for m in &missing {
        hangar_util::errln!("warning: {m} is not in the local cache (gc'd?); not pushed");
    }
    let line = format!(
        "pushed {pushed} job(s) to {}: {} new object(s), {}; {} not in the local cache, {failed} failed",
        remote.url(),
        s.pushed_objects,
        human_bytes(s.pushed_bytes),
        missing.len()
    );
    let json = serde_json::json!({ "pushed": pushed, "missing": missing, "failed": failed, "remote": s });
    print_summary(env, json, line, &s);
    Ok(if failed > 0 { 1 } else { 0 })
}

pub fn pull(env: &Env, pipeline: &Path, only: &[String]) -> Result<i32, CliError> {
    let remote = env.require_remote()?;
    let jobs = locked_jobs(env, pipeline, only)?;
    let cache = env.open_cache()?;
    let mut publisher = cache.publisher(&env.workspace);
    publisher.recorded = Some(hangar_engine::lockfile::recorded_outputs(&env.workspace));
    let tmp = cache.tmp_dir().join(format!("pull-{}", std::process::id()));
    let pb = bar(env, jobs.len(), "pull");
    let (mut pulled, mut had, mut absent, mut damaged) = (0usize, 0usize, Vec::new(), Vec::new());
    let mut records = Vec::new();
    for (stage, job, key, locked) in &jobs {
        let local = cache.job(key).map_err(|e| CliError::new("cache_index", e.to_string()))?;
        if local.as_ref().is_some_and(|r| r.outputs.iter().all(|o| cache.objects.contains(&o.hash()))) {
            had += 1;
            records.push((key.clone(), local.expect("checked")));
            pb.inc(1);
            continue;
        }
        match remote.pull(&cache.objects, &tmp, key, None) {
            // The committed lock says which files the job made: a record naming any other
            // path (`p.yaml`, `src/`) or other bytes is not this job's, whatever its key.
            Pull::Found(e) if !same_outputs(&e.record.outputs, locked) => {
                damaged.push(format!(
                    "{stage}/{job}: its record lists other files than {} does",
                    hangar_engine::lockfile::FILE
                ));
            }
            Pull::Found(e) => {
                pulled += 1;
                records.push((key.clone(), e.record));
            }
            Pull::Miss => absent.push(format!("{stage}/{job}")),
            Pull::Damaged(why) => damaged.push(format!("{stage}/{job}: {why}")),
            Pull::Failed if !remote.available() => {
                pb.finish_and_clear();
                let why = remote.summary().first_error.unwrap_or_else(|| "the remote failed".into());
                return Err(CliError::new("remote", why));
            }
            Pull::Failed => {}
        }
        show(&pb, &remote.summary(), false);
    }
    pb.finish_and_clear();
    let _ = std::fs::remove_dir_all(&tmp);
    // Objects first (durable), then the index; then the workspace.
    cache.commit(&records, &[]).map_err(|e| CliError::new("cache_index", e.to_string()))?;
    cache.flush().map_err(|e| CliError::new("cache_index", e.to_string()))?;
    let mut placed = 0;
    for (_, rec) in &records {
        publisher
            .place(&rec.outs, &rec.outputs)
            .map_err(|e| CliError::new("io", format!("cannot place the outputs of {}: {e}", rec.job)))?;
        placed += 1;
    }
    for w in remote.take_warnings() {
        hangar_util::errln!("{w}");
    }
    for a in &absent {
        hangar_util::errln!("warning: the remote has no entry for {a}; `hangar run` computes it");
    }
    let s = remote.summary();
    let line = format!(
        "pulled {pulled} job(s) from {} ({} object(s), {}); {had} already here; {} placed; {} not on the remote, {} damaged",
        remote.url(),
        s.pulled_objects,
        human_bytes(s.pulled_bytes),
        placed,
        absent.len(),
        damaged.len()
    );
    let json = serde_json::json!({ "pulled": pulled, "already_local": had, "placed": placed, "absent": absent, "damaged": damaged, "remote": s });
    print_summary(env, json, line, &s);
    Ok(if damaged.is_empty() { 0 } else { 1 })
}

/// Whether a record's outputs are exactly the files and hashes a lock entry lists.
fn same_outputs(outputs: &[hangar_engine::cache::OutputFile], locked: &BTreeMap<String, String>) -> bool {
    outputs.len() == locked.len() && outputs.iter().all(|o| locked.get(&o.path) == Some(&o.hash))
}

pub fn gc(env: &Env, pipelines: &[PathBuf], dry_run: bool, grace: Duration) -> Result<i32, CliError> {
    let remote: std::sync::Arc<Remote> = env.require_remote()?;
    let mut keep = HashSet::new();
    let lock = Lockfile::read(&env.workspace);
    for path in pipelines {
        let p = env.load(path)?;
        let Some(entry) = lock.pipelines.get(&p.id) else {
            return Err(CliError::new(
                "remote",
                format!("{} has no entry for {}: nothing to keep", hangar_engine::lockfile::FILE, p.id),
            )
            .with_hint("run it, or list only pipelines that ran here"));
        };
        keep.extend(entry.stages.values().flat_map(|js| js.values().filter_map(|j| j.key.clone())));
    }
    let r: RemoteGc = remote.gc(&keep, dry_run, grace).map_err(|e| CliError::from_hinted("remote", &e))?;
    if env.json {
        outln!("{}", serde_json::to_string(&r).unwrap_or_default());
        return Ok(0);
    }
    let verb = if dry_run { "would remove" } else { "removed" };
    outln!(
        "{}: {verb} {} record(s) and {} object(s) ({}); kept {} record(s), {} object(s) ({} younger than {} s)",
        remote.url(),
        r.records_removed,
        r.objects_removed,
        human_bytes(r.bytes_freed),
        r.records_kept,
        r.objects_kept,
        r.too_young,
        grace.as_secs()
    );
    Ok(0)
}
