//! `hangar log`: the run records in the cache, newest first: when, what kind of run
//! (`ran`, `no-op`, `restored`, `failed`, `interrupted`), what ran, what was cached, wall
//! time, and up to six of each metrics file's numbers (`--json`: all). Unnamed no-op runs
//! in a row are one line unless `--all`.

use super::context::Env;
use super::error::CliError;
use hangar_engine::cache::runs::RunRecord;

/// Metrics shown per file in the text form.
const SHOWN_METRICS: usize = 6;

pub fn log(env: &Env, limit: usize, all: bool) -> Result<i32, CliError> {
    let cache = env.open_cache_to_read()?;
    let mut runs = cache.read_runs();
    // Newest first.
    runs.sort_by(|a, b| hangar_engine::cache::runs::by_time(&b.run_id, &a.run_id));
    runs.truncate(limit);
    if env.json {
        let runs: Vec<serde_json::Value> = runs.iter().map(RunRecord::to_json).collect();
        outln!("{}", serde_json::json!({ "runs": runs }));
        return Ok(0);
    }
    if runs.is_empty() {
        outln!("no runs recorded in {}", env.cache_dir.display());
    }
    let folds = |r: &RunRecord| !all && r.kind() == "no-op" && r.name.is_none();
    let mut streak: Option<(usize, &str)> = None;
    for (i, r) in runs.iter().enumerate() {
        if folds(r) {
            let (n, newest) = streak.map_or((1, r.run_id.as_str()), |(n, newest)| (n + 1, newest));
            if runs.get(i + 1).is_some_and(folds) {
                streak = Some((n, newest));
                continue;
            }
            streak = None;
            if n > 1 {
                outln!("{}  no-op       ({n} runs back to {}: nothing ran; --all lists each)", newest, r.run_id);
                continue;
            }
        }
        print_human(r);
    }
    Ok(0)
}

fn print_human(r: &RunRecord) {
    let j = &r.jobs;
    // The counts unpadded: the columns this line once asked for were never applied (the
    // numbers were JSON values, whose Display ignores widths), and scripts read it as is.
    outln!(
        "{}  {:<11} {:<28} {} jobs: {} ran, {} cached, {} restored, {} failed  {:>8.2}s",
        r.run_id,
        r.kind(),
        r.pipeline,
        j.total,
        j.ran,
        j.cached,
        j.restored,
        j.failed,
        r.wall_s
    );
    if r.name.is_some() || !r.overrides.is_empty() {
        let set: Vec<String> = r.overrides.iter().map(|(k, v)| format!("{k}={v}")).collect();
        let name = r.name.as_deref().map(|n| format!("name {n}")).into_iter();
        let set = (!set.is_empty()).then(|| format!("set {}", set.join(" "))).into_iter();
        outln!("    {}", name.chain(set).collect::<Vec<_>>().join("  "));
    }
    if let Some(c) = &r.cluster {
        let hours: f64 = c.stages.values().map(|s| s.cpu_hours).sum();
        let rss = c.stages.values().filter_map(|s| s.max_rss_bytes).max();
        outln!(
            "    {}: {} job(s) in {} submission(s){}, {hours:.3} core-hours{} ({})",
            c.executor,
            c.jobs.len(),
            c.submissions,
            if c.reattached > 0 { format!(", {} re-attached", c.reattached) } else { String::new() },
            rss.map(|b| format!(", MaxRSS {}", hangar_util::bytes::human(b))).unwrap_or_default(),
            c.accounting
        );
    }
    for (file, m) in r.metrics.iter().flatten() {
        let shown: Vec<String> = m
            .iter()
            .take(SHOWN_METRICS)
            .map(|(k, v)| match v.as_f64() {
                Some(x) if x.fract() != 0.0 => format!("{k}={x:.4}"),
                _ => format!("{k}={v}"),
            })
            .collect();
        let more = if m.len() > SHOWN_METRICS {
            format!(" (+{} more; --json has all)", m.len() - SHOWN_METRICS)
        } else {
            String::new()
        };
        outln!("    {file}: {}{more}", shown.join(", "));
    }
}
