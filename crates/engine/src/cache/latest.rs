//! The `latest` tree's upkeep: which key each job of a pipeline had last, per workspace
//! (`<workspace>\0<pipeline>\0<job>`), the move of entries written before keys carried
//! their workspace, and the pruning of jobs a pipeline no longer has; and the batching of
//! finished work into few index commits.

use super::{Cache, JobRecord, LatestEntry};
use std::collections::HashSet;
use std::time::{Duration, Instant};

impl Cache {
    /// The latest entry of `job`: this workspace's (`scope`), else one written before
    /// entries carried their workspace (`<pipeline>\0<job>`), which a run then moves
    /// ([`Cache::migrate_legacy_latest`]). An unreadable index reads as no entry.
    pub fn latest_or_legacy(&self, scope: &str, pipeline: &str, job: &str) -> Option<LatestEntry> {
        match self.latest(scope, job).ok().flatten() {
            Some(e) => Some(e),
            None => self.latest(pipeline, job).ok().flatten(),
        }
    }

    /// [`Cache::latest_or_legacy`]'s key alone: what a run needs of every job, without
    /// building the components (an aggregate of 10^5 jobs has 10^5 of them).
    pub fn latest_key_or_legacy(&self, scope: &str, pipeline: &str, job: &str) -> Option<String> {
        #[derive(serde::Deserialize)]
        struct KeyOnly {
            key: String,
        }
        let get = |k: Vec<u8>| -> Option<String> {
            let v = self.index().ok()?.latest.get(k).ok().flatten()?;
            serde_json::from_slice::<KeyOnly>(&v).ok().map(|e| e.key)
        };
        get(Cache::latest_key(scope, job)).or_else(|| get(Cache::latest_key(pipeline, job)))
    }

    /// Moves `pipeline`'s entries of the format without a workspace to `scope`'s keys,
    /// in one batch; an entry `scope` already has wins.
    pub fn migrate_legacy_latest(&self, pipeline: &str, scope: &str) -> Result<(), sled::Error> {
        let prefix = Cache::latest_key(pipeline, "");
        let mut batch = sled::Batch::default();
        let mut moved = false;
        for item in self.index()?.latest.scan_prefix(&prefix) {
            let (k, v) = item?;
            let job = &k[prefix.len()..];
            if job.contains(&0) {
                continue;
            }
            let scoped = Cache::latest_key(scope, &String::from_utf8_lossy(job));
            if self.index()?.latest.get(&scoped)?.is_none() {
                batch.insert(scoped, v);
            }
            batch.remove(k);
            moved = true;
        }
        if moved {
            self.bump_generation()?;
        }
        self.index()?.latest.apply_batch(batch)
    }

    /// [`Cache::prune_latest`], skipped when `scope`'s job ids are those it was last pruned
    /// to (the usual case: a scan of every latest entry costs ~0.1 s at 10^5 jobs).
    pub fn prune_latest_if_changed(&self, scope: &str, keep: &HashSet<&str>) -> Result<(), sled::Error> {
        let mut ids: Vec<&str> = keep.iter().copied().collect();
        ids.sort_unstable();
        let mut h = blake3::Hasher::new();
        for id in ids {
            h.update(id.as_bytes());
            h.update(&[0]);
        }
        let digest = h.finalize();
        let tree = self.index()?.db.open_tree("pruned_to")?;
        if tree.get(scope.as_bytes())?.is_some_and(|d| d.as_ref() == digest.as_bytes()) {
            return Ok(());
        }
        self.prune_latest(scope, keep)?;
        tree.insert(scope.as_bytes(), digest.as_bytes())?;
        Ok(())
    }

    /// Makes the next [`Cache::prune_latest_if_changed`] of `scope` scan: a run that does
    /// not prune (partial, failed, cancelled) may have written entries of other job ids.
    pub fn forget_pruned(&self, scope: &str) -> Result<(), sled::Error> {
        self.index()?.db.open_tree("pruned_to")?.remove(scope.as_bytes()).map(|_| ())
    }

    /// Forgets `scope`'s latest keys of the jobs `gone`, when the caller knows them (a run
    /// memo names every latest entry); what it was last pruned to is then no longer known.
    pub fn remove_latest(&self, scope: &str, gone: &[&str]) -> Result<(), sled::Error> {
        self.forget_pruned(scope)?;
        if gone.is_empty() {
            return Ok(());
        }
        self.bump_generation()?;
        let mut batch = sled::Batch::default();
        for id in gone {
            batch.remove(Cache::latest_key(scope, id));
        }
        self.index()?.latest.apply_batch(batch)
    }

    /// Forgets `scope`'s latest keys of jobs not in `keep` (an item removed), so `gc` can
    /// drop their cache entries.
    pub fn prune_latest(&self, scope: &str, keep: &HashSet<&str>) -> Result<(), sled::Error> {
        let prefix = Cache::latest_key(scope, "");
        let mut batch = sled::Batch::default();
        let mut removed = false;
        for item in self.index()?.latest.scan_prefix(&prefix) {
            // An error ends the scan: a damaged index can yield errors forever.
            let (k, _) = item?;
            let id = String::from_utf8_lossy(&k[prefix.len()..]).into_owned();
            if !keep.contains(id.as_str()) {
                batch.remove(k);
                removed = true;
            }
        }
        if removed {
            self.bump_generation()?;
        }
        self.index()?.latest.apply_batch(batch)
    }
}

const COMMIT_EVERY: Duration = Duration::from_millis(250);
const COMMIT_BATCH: usize = 512;

/// Finished work waiting for its index commit: committed every [`COMMIT_EVERY`] or
/// [`COMMIT_BATCH`] entries, whichever comes first (each commit syncs its objects).
pub struct CommitBatch {
    records: Vec<(String, JobRecord)>,
    latest: Vec<(Vec<u8>, LatestEntry)>,
    /// Keys whose push a write-mode run owes the remote (`unpushed`).
    unpushed: Vec<String>,
    last: Instant,
}

impl Default for CommitBatch {
    fn default() -> Self {
        CommitBatch { records: Vec::new(), latest: Vec::new(), unpushed: Vec::new(), last: Instant::now() }
    }
}

impl CommitBatch {
    /// How often a waiting batch is looked at.
    pub const EVERY: Duration = COMMIT_EVERY;

    pub fn record(&mut self, key: String, rec: JobRecord) {
        self.records.push((key, rec));
    }

    pub fn latest(&mut self, key: Vec<u8>, entry: LatestEntry) {
        self.latest.push((key, entry));
    }

    /// Marks `key` as owed to the remote, in the commit that records it.
    pub fn unpushed(&mut self, key: String) {
        self.unpushed.push(key);
    }

    /// Drops what waits (the journal keeps it; the next process replays it).
    pub fn discard(&mut self) {
        self.records.clear();
        self.latest.clear();
        self.unpushed.clear();
    }

    /// Commits what waits if `force`d or due; nothing waiting is nothing to do.
    pub fn commit_if_due(&mut self, cache: &Cache, force: bool) -> std::io::Result<()> {
        let due = self.records.len() + self.latest.len() >= COMMIT_BATCH || self.last.elapsed() >= COMMIT_EVERY;
        if !(force || due) || (self.records.is_empty() && self.latest.is_empty()) {
            return Ok(());
        }
        let r = cache.commit_marked(&self.records, &self.latest, &self.unpushed);
        self.discard();
        self.last = Instant::now();
        r
    }
}
