//! The remote cache's explicit commands: `hangar push` and `hangar pull` (the jobs of a
//! pipeline's `hangar.lock` entry, with a progress bar of jobs, objects and bytes) and
//! `hangar gc --remote`. A run uses the remote by itself (see the engine's `remote`).

use super::context::Env;
use super::error::CliError;
use crate::ops::transfer;
use hangar_engine::lockfile::Lockfile;
use hangar_engine::remote::gc::RemoteGc;
use hangar_engine::remote::{human_bytes, Remote, RemoteSummary};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::HashSet;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Duration;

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
    let jobs = transfer::locked_jobs(env, &env.load(pipeline)?, only)?;
    let cache = env.open_cache()?;
    let pb = bar(env, jobs.len(), "push");
    let shown = || show(&pb, &remote.summary(), true);
    let r = transfer::push(&cache, &remote, &jobs, &shown);
    pb.finish_and_clear();
    let r = r?;
    let s = remote.summary();
    for w in remote.take_warnings() {
        hangar_util::errln!("{w}");
    }
    for m in &r.missing {
        hangar_util::errln!("warning: {m} is not in the local cache (gc'd?); not pushed");
    }
    let line = format!(
        "pushed {} job(s) to {}: {} new object(s), {}; {} not in the local cache, {} failed",
        r.pushed,
        remote.url(),
        s.pushed_objects,
        human_bytes(s.pushed_bytes),
        r.missing.len(),
        r.failed
    );
    let json = serde_json::json!({ "pushed": r.pushed, "missing": r.missing, "failed": r.failed, "remote": s });
    print_summary(env, json, line, &s);
    Ok(if r.failed > 0 { 1 } else { 0 })
}

pub fn pull(env: &Env, pipeline: &Path, only: &[String]) -> Result<i32, CliError> {
    let remote = env.require_remote()?;
    let jobs = transfer::locked_jobs(env, &env.load(pipeline)?, only)?;
    let cache = env.open_cache()?;
    let pb = bar(env, jobs.len(), "pull");
    let shown = || show(&pb, &remote.summary(), false);
    let r = transfer::pull(env, &cache, &remote, &jobs, &shown);
    pb.finish_and_clear();
    let r = r?;
    for w in remote.take_warnings() {
        hangar_util::errln!("{w}");
    }
    for a in &r.absent {
        hangar_util::errln!("warning: the remote has no entry for {a}; `hangar run` computes it");
    }
    let s = remote.summary();
    let line = format!(
        "pulled {} job(s) from {} ({} object(s), {}); {} already here; {} placed; {} not on the remote, {} damaged",
        r.pulled,
        remote.url(),
        s.pulled_objects,
        human_bytes(s.pulled_bytes),
        r.had,
        r.placed,
        r.absent.len(),
        r.damaged.len()
    );
    let json = serde_json::json!({
        "pulled": r.pulled, "already_local": r.had, "placed": r.placed,
        "absent": r.absent, "damaged": r.damaged, "remote": s
    });
    print_summary(env, json, line, &s);
    Ok(if r.damaged.is_empty() { 0 } else { 1 })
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
