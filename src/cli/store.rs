//! Renders the cache's housekeeping ([`crate::ops::store`]): `hangar gc` and `hangar verify`.

use super::context::Env;
use super::error::CliError;
use crate::ops::store::{self, GcRequest};
use hangar_util::bytes::human as human_bytes;

/// `hangar gc` ([`crate::ops::store::gc`]).
pub fn gc(env: &Env, dry_run: bool, unpin: &[String]) -> Result<i32, CliError> {
    let cache = env.open_cache()?;
    let r = store::gc(env, &cache, &GcRequest { dry_run, unpin: unpin.to_vec() })?;
    if env.json {
        outln!("{}", serde_json::to_string(&r).unwrap_or_default());
        return Ok(0);
    }
    let verb = if dry_run { "would free" } else { "freed" };
    outln!(
        "{verb} {} in {} object(s); {} job entr(ies), {} log dir(s); kept {} job(s), {} object(s)",
        human_bytes(r.bytes_freed),
        r.objects_removed,
        r.jobs_removed,
        r.log_dirs_removed,
        r.jobs_kept,
        r.objects_kept
    );
    if r.job_sets_dropped > 0 {
        outln!(
            "{} the job keys of {} old unnamed run(s) (their records stay)",
            if dry_run { "would drop" } else { "dropped" },
            r.job_sets_dropped
        );
    }
    if !r.named_runs_kept.is_empty() {
        outln!("kept the jobs of named run(s): {}", r.named_runs_kept.join(", "));
    }
    if r.pinned_jobs > 0 {
        outln!("kept {} job(s) that {} names", r.pinned_jobs, hangar_engine::lockfile::FILE);
    }
    if !r.runs_losing_jobs.is_empty() {
        let verb = if dry_run { "would lose" } else { "lost" };
        outln!("runs that {verb} jobs (`hangar checkout` of them runs those again):");
        for l in &r.runs_losing_jobs {
            let named = if l.named { "  (named; --unpin)" } else { "" };
            outln!("  {}: {} of {} job(s){named}", l.run, l.dropped, l.jobs);
        }
    }
    for p in &r.pipelines_forgotten {
        outln!("forgot pipeline `{p}` (its file is gone)");
    }
    for w in &r.workspaces_unseen {
        outln!("kept the entries of workspace `{w}` (it is not visible from here)");
    }
    Ok(0)
}

/// `hangar verify` ([`crate::ops::store::verify`]): exit 1 on damage.
pub fn verify(env: &Env, repair: bool) -> Result<i32, CliError> {
    let cache = env.open_cache()?;
    let r = store::verify(&cache, repair)?;
    if env.json {
        outln!(
            "{}",
            serde_json::json!({ "ok": r.ok(), "objects_checked": r.objects_checked, "corrupt": r.corrupt, "missing": r.missing, "repaired": repair })
        );
    } else {
        outln!("checked {} object(s): {} corrupt, {} missing", r.objects_checked, r.corrupt.len(), r.missing.len());
        for c in &r.corrupt {
            outln!("corrupt: objects/{}/{}", &c[..2], &c[2..]);
        }
        for m in &r.missing {
            outln!("missing: {} of {} ({})", m.path, m.job, m.hash);
        }
        if !r.ok() && !repair {
            outln!("help: `hangar verify --repair` deletes corrupt objects; jobs that need a lost object run again");
        }
    }
    Ok(if r.ok() { 0 } else { 1 })
}
