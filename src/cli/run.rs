//! `hangar run`: runs the pipeline (or the part `--only` names; the scheduler stores the
//! run's job set), builds the run record, stores it in the cache and updates `hangar.lock` (not for a dry
//! run), then prints the per-stage counts or, with `--json`, the record itself. Exit 1 when
//! a job failed, 130 when the run was cancelled.

use super::args::RunOptions;
use super::context::Env;
use super::error::CliError;
use super::plan;
use hangar_engine::cache::runs::{round_millis, Counts, Failure, Provenance, RunRecord, WouldRun};
use hangar_engine::exec::scheduler::{JobReport, JobResult, RunOutcome};
use hangar_engine::lockfile;
use hangar_engine::pipeline::Pipeline;

pub fn run(env: &Env, mut o: RunOptions) -> Result<i32, CliError> {
    if let Some(stages) = target_stages(env, &o.pipeline)? {
        hangar_util::errln!("building {} of {}", stages.join(", "), super::args::DEFAULT_PIPELINE);
        o.pipeline = super::args::DEFAULT_PIPELINE.into();
        o.only.extend(stages);
        o.sched.partial = true;
    }
    let full = env.load_with(&o.pipeline, &o.overrides)?;
    env.preflight(&full)?;
    let p = &full;
    // `--only` needs the cache to choose the jobs; a whole run expands them while it opens.
    let only;
    let (cache, p, prepared) = if o.only.is_empty() {
        let (cache, prepared) = plan::open_and_prepare(env, p)?;
        (cache, p, Some(prepared))
    } else {
        let cache = env.open_cache()?;
        only = plan::upstream_of(env, p, &cache, &o.only)?;
        (cache, &only, None)
    };
    let out = plan::schedule(env, p, &cache, prepared, o.sched, o.slurm.as_ref())?;
    let mut record = record(env, &full, p, &out);
    record.name = o.name.clone();
    record.overrides =
        o.overrides.iter().map(|ov| (ov.key.clone(), serde_json::to_value(&ov.value).unwrap_or_default())).collect();
    if !record.dry_run {
        // The run happened whatever becomes of its record: a record or lockfile that cannot
        // be written does not fail it (the lockfile says so).
        let _ = cache.store_run(&record);
        // The scheduler stored the run's job set; without it the entry cannot be tied to one.
        let locked = match &out.job_set {
            Some(h) => lockfile::update(&env.workspace, &cache, &out, h, o.only.is_empty()),
            None => Err(std::io::Error::other("the run's job set was not recorded")),
        };
        if let Err(e) = locked {
            hangar_util::errln!("warning: cannot write {}: {e}", lockfile::FILE);
        }
    }
    if env.json {
        outln!("{}", record.to_json());
    } else {
        print_human(env, &record, &out);
    }
    let code = if record.cancelled {
        130
    } else if record.jobs.failed > 0 {
        1
    } else {
        0
    };
    hangar_util::drop::in_background((out, record));
    cache.close();
    Ok(code)
}

/// Counts `j` in `c`.
fn tally(c: &mut Counts, j: &JobReport) {
    c.total += 1;
    if j.result == JobResult::Ran {
        c.wall_s += j.wall_s;
    }
    match j.result {
        JobResult::Ran => c.ran += 1,
        JobResult::Cached | JobResult::Restorable => c.cached += 1,
        JobResult::Restored => c.restored += 1,
        JobResult::Pulled => c.pulled += 1,
        JobResult::Pullable => c.pullable += 1,
        JobResult::Failed => c.failed += 1,
        JobResult::Skipped => c.skipped += 1,
        JobResult::WouldRun | JobResult::Blocked => c.would_run += 1,
    }
}

fn would_run(j: &JobReport) -> bool {
    matches!(j.result, JobResult::WouldRun | JobResult::Blocked)
}

/// `hangar run summary` or `hangar run build/summary.txt`, read as make and Snakemake read
/// a target: an argument that is no pipeline file but names a stage of the default
/// pipeline, or a path one of its stages writes, is built as `--only STAGE` builds it (the
/// stage and what it needs). A word that is neither gets a did-you-mean. `None`: the
/// argument is a pipeline file.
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

/// The record of `out`, a run of `p`: counts, failures, and the metrics it produced (a dry
/// run: the jobs it would run instead); `full` is the pipeline `p` is part of (`--only`).
fn record(env: &Env, full: &Pipeline, p: &Pipeline, out: &RunOutcome) -> RunRecord {
    let mut jobs = Counts::default();
    let mut stages: indexmap::IndexMap<String, Counts> =
        p.stages.iter().map(|s| (s.name.clone(), Counts::default())).collect();
    for j in &out.jobs {
        tally(&mut jobs, j);
        // The scheduler reports jobs of the pipeline's stages only.
        if let Some(c) = stages.get_mut(&j.stage) {
            tally(c, j);
        }
    }
    let failures = out
        .jobs
        .iter()
        .filter(|j| j.result == JobResult::Failed)
        .map(|j| Failure {
            job: j.job.clone(),
            stage: j.stage.clone(),
            message: j.reasons.first().cloned().unwrap_or_default(),
            log: j.log_err.clone(),
            hint: j.hint.clone(),
        })
        .collect();
    let dry = out.dry_run;
    RunRecord {
        run_id: out.run_id.clone(),
        pipeline: out.pipeline.clone(),
        dry_run: dry,
        cancelled: out.cancelled,
        jobs,
        stages,
        wall_s: round_millis(out.wall_s),
        failures,
        metrics: (!dry).then(|| {
            let stages: Vec<&str> = p.stages.iter().map(|s| s.name.as_str()).collect();
            hangar_engine::metrics::collect_made(&env.workspace, full, &stages, out)
        }),
        name: None,
        overrides: Default::default(),
        remote: out.remote.clone(),
        cluster: out.cluster.clone(),
        provenance: Some(Provenance {
            host: hangar_engine::cache::hostname(),
            hangar: env!("CARGO_PKG_VERSION").into(),
            pipeline_hash: std::fs::read(&full.file)
                .map(|b| hangar_engine::fingerprint::hash_bytes(&b).to_hex().to_string())
                .unwrap_or_default(),
        }),
        would_run: dry.then(|| {
            out.jobs
                .iter()
                .filter(|j| would_run(j))
                .map(|j| WouldRun { job: j.job.clone(), reasons: j.reasons.clone(), command: j.command.clone() })
                .collect()
        }),
    }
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
