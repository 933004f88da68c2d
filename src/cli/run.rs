//! `hangar run`: runs the pipeline (or the part `--only` names; the scheduler stores the
//! run's job set), builds the run record, stores it in the cache and updates `hangar.lock` (not for a dry
//! run), then prints the per-stage counts or, with `--json`, the record itself. Exit 1 when
//! a job failed, 130 when the run was cancelled.

use super::args::RunOptions;
use super::context::Env;
use super::error::CliError;
use crate::ops::run::{RunRequest, RunResult};
use hangar_engine::cache::runs::RunRecord;
use hangar_engine::exec::scheduler::RunOutcome;
use hangar_engine::lockfile;

pub fn run(env: &Env, mut o: RunOptions) -> Result<i32, CliError> {
    if let Some(stages) = target_stages(env, &o.pipeline)? {
        hangar_util::errln!("building {} of {}", stages.join(", "), super::args::DEFAULT_PIPELINE);
        o.pipeline = super::args::DEFAULT_PIPELINE.into();
        o.only.extend(stages);
        o.sched.partial = true;
    }
    let full = env.load_with(&o.pipeline, &o.overrides)?;
    env.preflight(&full)?;
    let req = RunRequest { only: o.only, sched: o.sched, slurm: o.slurm, name: o.name, overrides: o.overrides };
    let r = crate::ops::run::run(env, &full, req, || env.open_cache_deferred())?;
    if let Some(e) = &r.lock_error {
        hangar_util::errln!("warning: cannot write {}: {e}", lockfile::FILE);
    }
    if env.json {
        outln!("{}", r.record.to_json());
    } else {
        print_human(env, &r.record, &r.outcome);
    }
    let code = r.exit_code();
    let RunResult { record, outcome, cache, .. } = r;
    hangar_util::drop::in_background((outcome, record));
    cache.close();
    Ok(code)
}

fn target_stages(env: &Env, arg: &std::path::Path) -> Result<Option<Vec<String>>, CliError> {
    let text = arg.to_string_lossy();
    let is_yaml = matches!(arg.extension().and_then(|e| e.to_str()), Some("yaml" | "yml"));
    let located = env.locate(arg);
    if is_yaml || (located.is_file() && looks_like_yaml(&located)) {
        return Ok(None);
    }
    let default = std::path::Path::new(super::args::DEFAULT_PIPELINE);
    let Ok(p) = env.load(default) else { return Ok(None) };
    if p.stage(&text).is_some() {
        return Ok(Some(vec![text.into_owned()]));
    }
    let abs = env.workspace.join(&located);
    let rel = abs.strip_prefix(&env.workspace).map(|r| r.to_string_lossy().into_owned());
    if let Ok(rel) = &rel {
        let stages: Vec<String> = p.stages_writing(rel).into_iter().map(str::to_string).collect();
        if !stages.is_empty() {
            return Ok(Some(stages));
        }
    }
    if located.exists() {
        return Err(CliError::usage(format!(
            "`{text}` is neither a pipeline file nor a path a stage of {} writes",
            default.display()
        ))
        .with_hint("a pipeline is a .yaml file; `hangar dag` lists the stages"));
    }
    let names = p.stages.iter().map(|s| s.name.as_str());
    match hangar_util::suggest::did_you_mean(&text, names) {
        Some(s) => Err(CliError::usage(format!("`{text}` is neither a file nor a stage of {}", default.display()))
            .with_hint(format!("did you mean `hangar run {s}`?"))),
        None => Ok(None),
    }
}

/// A file that parses as a YAML mapping (a pipeline saved without its extension), not an
/// output such as a mesh or a CSV; one over 8 MiB is not read (no pipeline is that big).
fn looks_like_yaml(path: &std::path::Path) -> bool {
    if std::fs::metadata(path).map_or(true, |m| m.len() > 8 << 20) {
        return false;
    }
    let Ok(text) = std::fs::read_to_string(path) else { return false };
    hangar_util::yaml::from_str::<std::collections::BTreeMap<String, serde_json::Value>>(&text).is_ok()
}

fn print_human(env: &Env, r: &RunRecord, out: &RunOutcome) {
    for (name, c) in &r.stages {
        let mut parts = vec![];
        for (n, w) in [
            (c.ran, "ran"),
            (c.cached, "cached"),
            (c.restored, "restored"),
            (c.pulled, "pulled"),
            (c.pullable, "pullable from the remote"),
            (c.failed, "failed"),
            (c.skipped, "skipped"),
            (c.would_run, "would run"),
        ] {
            if n > 0 {
                parts.push(format!("{n} {w}"));
            }
        }
        outln!("{name}: {} job(s){}{}", c.total, if parts.is_empty() { "" } else { ": " }, parts.join(", "));
    }
    for w in r.would_run.iter().flatten() {
        outln!("  would run {}: {}", w.job, w.reasons.join("; "));
        for line in w.command.iter().flat_map(|c| c.lines()) {
            outln!("      {line}");
        }
    }
    let lock = (!out.unknown_stages.is_empty()).then(|| lockfile::Lockfile::read(&env.workspace));
    let last_time = |stage: &str| {
        let entry = lock.as_ref()?.pipelines.get(&r.pipeline)?;
        entry.stages.get(stage).map(|jobs| format!(" ({} job(s) the last time)", jobs.len()))
    };
    for s in &out.unknown_stages {
        outln!("{s}: jobs known once its upstream has run{}", last_time(s).unwrap_or_default());
    }
    for f in &r.failures {
        hangar_util::errln!("error: job {} failed: {}", f.job, f.message);
        if let Some(h) = &f.hint {
            hangar_util::errln!("  help: {h}");
        }
        if let Some(l) = &f.log {
            hangar_util::errln!("  log: {l}");
        }
    }
    let t = &r.jobs;
    if r.dry_run {
        let later = if out.unknown_stages.is_empty() {
            String::new()
        } else {
            format!(", and the jobs of {} stage(s) that upstream jobs make", out.unknown_stages.len())
        };
        outln!(
            "dry run: {} of {} job(s) would run{later}; {} up to date (or restored from the cache), {} on the remote",
            t.would_run,
            t.total,
            t.cached,
            t.pullable
        );
        return;
    }
    let pulled = if t.pulled > 0 { format!(", {} pulled", t.pulled) } else { String::new() };
    outln!(
        "{} job(s) in {:.2}s: {} ran, {} cached, {} restored{pulled}, {} failed, {} skipped",
        t.total,
        out.wall_s,
        t.ran,
        t.cached,
        t.restored,
        t.failed,
        t.skipped
    );
    if let Some(line) = r.remote.as_ref().and_then(|s| s.describe()) {
        outln!("{line}");
    }
}
