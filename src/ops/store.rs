//! The cache's housekeeping: `gc` (drop what no root refers to) and `verify` (re-hash the
//! object store, optionally deleting what is corrupt).

use super::{OpsError, Workspace};
use hangar_engine::cache::gc::{self, GcReport, VerifyReport};
use hangar_engine::cache::Cache;

/// What `gc` keeps and how far it goes.
#[derive(Debug, Default)]
pub struct GcRequest {
    /// Report what would go, removing nothing.
    pub dry_run: bool,
    /// Named runs whose jobs are no longer kept for their name.
    pub unpin: Vec<String>,
}

/// Drops what no root refers to. The roots are every workspace's latest runs, the named
/// runs but those `unpin` names, and the jobs this workspace's `hangar.lock` names
/// (committed, it is what a clone pulls by).
pub fn gc(ws: &Workspace, cache: &Cache, req: &GcRequest) -> Result<GcReport, OpsError> {
    let known: Vec<String> = cache.read_runs().into_iter().filter_map(|r| r.name).collect();
    if let Some(n) = req.unpin.iter().find(|n| !known.contains(n)) {
        let help = hangar_util::suggest::did_you_mean(n, known.iter().map(String::as_str));
        return Err(OpsError::Usage {
            message: format!(
                "--unpin names no named run `{n}`{}",
                help.map(|h| format!(" (did you mean `{h}`?)")).unwrap_or_default()
            ),
            hint: Some("`hangar log` lists the runs and their names".into()),
        });
    }
    let lock = hangar_engine::lockfile::Lockfile::read(&ws.workspace);
    let pinned = lock
        .pipelines
        .values()
        .flat_map(|p| p.stages.values().flat_map(|jobs| jobs.values().filter_map(|j| j.key.clone())))
        .collect();
    let roots = gc::Roots { pinned, unpinned: req.unpin.clone() };
    gc::gc(cache, req.dry_run, &roots).map_err(|source| OpsError::Io { context: "gc failed".into(), source })
}

/// Re-hashes every object; with `repair`, deletes the corrupt ones (the jobs that need
/// them run again).
pub fn verify(cache: &Cache, repair: bool) -> Result<VerifyReport, OpsError> {
    let r = gc::verify(cache).map_err(|source| OpsError::Io { context: "verify failed".into(), source })?;
    if repair {
        for name in &r.corrupt {
            if let Ok(h) = hangar_engine::fingerprint::Hash::from_hex(name) {
                let _ = std::fs::remove_file(cache.objects.path_of(&h));
            }
        }
    }
    Ok(r)
}
