//! `hangar run`: runs the pipeline (or the part `--only` names; the scheduler stores the
//! run's job set), builds the run record, stores it in the cache and updates `hangar.lock` (not for a dry
//! run), then prints the per-stage counts or, with `--json`, the record itself. Exit 1 when
//! a job failed, 130 when the run was cancelled.

use super::args::RunOptions;
use super::context::Env;
use super::error::CliError;
use super::{lockfile, metrics, plan};
use hangar_engine::cache::runs::{round_millis, Counts, Failure, RunRecord, WouldRun};
use hangar_engine::exec::scheduler::{JobReport, JobResult, RunOutcome};
use hangar_engine::pipeline::Pipeline;

pub fn run(env: &Env, o: RunOptions) -> Result<i32, CliError> {
    if let Some(e) = not_a_pipeline(env, &o.pipeline) {
        return Err(e);
    }
    let p = env.load_with(&o.pipeline, &o.overrides)?;
    env.preflight(&p)?;
    // `--only` needs the cache to choose the jobs; a whole run expands them while it opens.
    let only;
    let (cache, p, prepared) = if o.only.is_empty() {
        let (cache, prepared) = plan::open_and_prepare(env, &p)?;
        (cache, &p, Some(prepared))
    } else {
        let cache = env.open_cache()?;
        only = plan::upstream_of(env, &p, &cache, &o.only)?;
        (cache, &only, None)
    };
    let out = plan::schedule(env, p, &cache, prepared, o.sched, o.slurm.as_ref())?;
    let mut record = record(env, p, &out);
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
        print_human(&record, &out);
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

/// The record of `out`, a run of `p`: counts, failures, and the metrics it produced (a dry
/// run: the jobs it would run instead).
/// `hangar run summary` or `hangar run build/summary.txt`, as Snakemake and make read a
/// target: when the argument is not a pipeline file but names a stage of the default
/// pipeline, or a file `hangar.lock` lists as an output, say so and give the command that
/// builds it (`--only STAGE`), instead of a missing file or an output parsed as YAML.
fn not_a_pipeline(env: &Env, arg: &std::path::Path) -> Option<CliError> {
    let text = arg.to_string_lossy();
    let is_yaml = matches!(arg.extension().and_then(|e| e.to_str()), Some("yaml" | "yml"));
    let exists = env.workspace.join(arg).is_file();
    let default = std::path::Path::new(super::args::DEFAULT_PIPELINE);
    let hint = |stage: &str, what: String| {
        CliError::usage(format!(
            "{what}, not a pipeline file\n  help: build it with `hangar run --only {stage}` (the pipeline is the first argument, {} by default)",
            default.display()
        ))
    };
    if !exists && !is_yaml && !text.contains('/') {
        let p = env.load(default).ok()?;
        if p.stage(&text).is_some() {
            return Some(hint(&text, format!("`{text}` is a stage of {}", default.display())));
        }
        return None;
    }
    if exists && !is_yaml {
        let lock = lockfile::Lockfile::read(&env.workspace);
        let rel = text.trim_start_matches("./");
        for (pipeline, entry) in &lock.pipelines {
            for (stage, jobs) in &entry.stages {
                if jobs.values().any(|j| j.outputs.contains_key(rel)) {
                    return Some(hint(stage, format!("`{rel}` is an output of stage `{stage}` of {pipeline}")));
                }
            }
        }
    }
    None
}

fn record(env: &Env, p: &Pipeline, out: &RunOutcome) -> RunRecord {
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
        metrics: (!dry).then(|| metrics::collect(&env.workspace, &p.metrics)),
        name: None,
        overrides: Default::default(),
        remote: out.remote.clone(),
        cluster: out.cluster.clone(),
        would_run: dry.then(|| {
            out.jobs
                .iter()
                .filter(|j| would_run(j))
                .map(|j| WouldRun { job: j.job.clone(), reasons: j.reasons.clone() })
                .collect()
        }),
    }
}

fn print_human(r: &RunRecord, out: &RunOutcome) {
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
    }
    for s in &out.unknown_stages {
        outln!("{s}: jobs known once its upstream has run");
    }
    for f in &r.failures {
        hangar_util::errln!("error: job {} failed: {}", f.job, f.message);
        if let Some(l) = &f.log {
            hangar_util::errln!("  log: {l}");
        }
    }
    let t = &r.jobs;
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
