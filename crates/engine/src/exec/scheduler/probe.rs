//! What deciding a ready job reads, and nothing else: its key components and key, its
//! latest key, and what the caches hold for that key ([`Found`]). Nothing here writes
//! (putting back what was found is [`super::restore`]'s). Read for a batch of ready jobs
//! at once, split over the machine's cores: at 10^5 cached jobs these reads (two `stat`s
//! and four index lookups a job) were most of a no-op run, one job after another on one
//! core.

use super::error::JobError;
use super::inputs::{Gathered, KeyInputs};
use super::keys;
use super::plan::{JobId, Plan};
use super::status::{self, Found};
use crate::cache::memo::RunMemo;
use crate::cache::Cache;
use crate::remote::Remote;

/// Batches smaller than this are read on the scheduler's thread: threads cost more.
const PARALLEL_FROM: usize = 256;
/// Threads at most (index reads stop scaling before the cores do).
const MAX_THREADS: usize = 8;
/// With a remote, probes wait on the network: this many at once, from this many jobs
/// (a run pulling 3,000 jobs from the CI's Garage: 16 at once ~300 jobs/s, 64 ~750).
const REMOTE_THREADS: usize = 64;
const REMOTE_PARALLEL_FROM: usize = 4;
/// Ready jobs probed at once: their probes (cache records included) live until applied.
pub const BATCH: usize = 4096;

/// What was read for one job.
pub struct Probe {
    /// The key the job had last, if any.
    pub latest_key: Option<String>,
    pub read: Read,
}

pub enum Read {
    /// Decided by the plan alone (an upstream failed or would run first): nothing read.
    NotNeeded,
    Failed(JobError),
    Keyed(Box<Keyed>),
}

/// A job whose key is known.
pub struct Keyed {
    pub gathered: Gathered,
    pub key: String,
    /// `None` for a `--force`d job: it runs whatever the cache has.
    pub found: Option<Result<Found, sled::Error>>,
}

/// Everything a probe reads; shared by the threads.
pub struct Prober<'s, 'a> {
    pub plan: &'s Plan<'a>,
    pub cache: &'s Cache,
    /// What a key is made of (the workspace included).
    pub inputs: KeyInputs<'s>,
    pub scope: &'s str,
    pub pipeline: &'s str,
    /// Per stage: `--force`d.
    pub force: &'s [bool],
    /// The remote cache, asked for what the local one lacks.
    pub remote: Option<&'s Remote>,
    /// The scope's run memo, when it is valid: the latest keys and the cached jobs it
    /// knows are read from it instead of the index.
    pub memo: Option<&'s RunMemo>,
    /// Per job (`JobId`), when the plan is the memo's: its memo entry's files all as
    /// recorded (`replay::vouch`).
    pub vouched: &'s [bool],
}

impl Prober<'_, '_> {
    /// What `j` reads; `true` with it when its freshness is still to be read from the index,
    /// which is not open yet (see [`Prober::probe_chunk`]).
    fn probe(&self, j: JobId) -> (Probe, bool) {
        let n = self.plan.node(j);
        let memo = self.memo.map(|m| m.jobs.get(&n.id));
        let latest_key = match memo {
            // A valid memo holds every latest entry of the scope: one it lacks is none.
            Some(m) => m.map(|m| m.key.clone()),
            None => self.cache.latest_key_or_legacy(self.scope, self.pipeline, &n.id),
        };
        if self.plan.upstream_problem(j).is_some() || self.plan.upstream_unknown(j).is_some() {
            return (Probe { latest_key, read: Read::NotNeeded }, false);
        }
        if let Some(m) = memo.flatten().filter(|_| self.vouched.get(j.0) == Some(&true) && self.reads_no_job(j)) {
            return (Probe { latest_key, read: Read::Keyed(Box::new(vouched(m))) }, false);
        }
        let known = memo.flatten().map_or(&[][..], |m| &m.stats[..]);
        let gathered = match self.inputs.gather(self.plan, j, known) {
            Ok(g) => g,
            Err(e) => return (Probe { latest_key, read: Read::Failed(e) }, false),
        };
        let key = keys::derive(&gathered.components);
        let mut later = false;
        let found = if self.force[n.stage.0] {
            None
        } else {
            match memo.flatten().and_then(|m| status::from_memo(self.cache, self.inputs.ws, m, &key, &n.outs)) {
                Some(f) => Some(Ok(f)),
                None if !self.cache.index_is_open() => {
                    later = true;
                    None
                }
                None => Some(self.lookup(j, &key)),
            }
        };
        (Probe { latest_key, read: Read::Keyed(Box::new(Keyed { gathered, key, found })) }, later)
    }

    /// Whether `j` reads no other job's outputs (and is not `--force`d): then, vouched for,
    /// its key is the memo's whatever else the run changes.
    fn reads_no_job(&self, j: JobId) -> bool {
        let n = self.plan.node(j);
        !self.force[n.stage.0]
            && n.source.is_none()
            && n.path_deps.is_empty()
            && self.plan.p.stages[n.stage.0].deps.is_empty()
    }

    /// What the index, else the remote, holds for `key` of job `j`.
    fn lookup(&self, j: JobId, key: &str) -> Result<Found, sled::Error> {
        status::lookup(self.cache, self.inputs.ws, key, &self.plan.node(j).outs, self.remote)
    }

    /// The probes of `jobs`, in order. Jobs the memo cannot decide while the index is still
    /// closed start its open on a thread and are read last: the open (a snapshot written
    /// and synced, at 10^5 jobs 0.04-0.2 s) overlaps the memo's decisions of the others
    /// instead of stopping them.
    fn probe_chunk(&self, jobs: &[JobId]) -> Vec<Probe> {
        let mut out = Vec::with_capacity(jobs.len());
        let mut later = Vec::new();
        for (i, &j) in jobs.iter().enumerate() {
            let (probe, wait) = self.probe(j);
            if wait {
                if later.is_empty() {
                    self.cache.open_index_in_background();
                }
                later.push(i);
            }
            out.push(probe);
        }
        for i in later {
            if let Read::Keyed(k) = &mut out[i].read {
                k.found = Some(self.lookup(jobs[i], &k.key));
            }
        }
        out
    }

    /// The probes of `batch`, in its order.
    pub fn probe_all(&self, batch: &[JobId]) -> Vec<Probe> {
        let (threads, from) = threads_for(self.remote.is_some());
        in_chunks(batch.to_vec(), threads, from, |c| self.probe_chunk(&c))
    }
}

/// Threads and the batch size from which they pay, for work that reads the index and the
/// workspace, or, with a remote, waits on the network.
pub(super) fn threads_for(remote: bool) -> (usize, usize) {
    match remote {
        true => (REMOTE_THREADS, REMOTE_PARALLEL_FROM),
        false => (std::thread::available_parallelism().map_or(1, |n| n.get()).min(MAX_THREADS), PARALLEL_FROM),
    }
}

/// `f` over `items` in consecutive chunks, one a thread (up to `threads`) when there are at
/// least `from` items, else on this thread; the results in `items`' order.
pub(super) fn in_chunks<T: Send, R: Send>(
    mut items: Vec<T>,
    threads: usize,
    from: usize,
    f: impl Fn(Vec<T>) -> Vec<R> + Sync,
) -> Vec<R> {
    if items.len() < from || threads < 2 {
        return f(items);
    }
    let total = items.len();
    let size = total.div_ceil(threads);
    let mut chunks = Vec::with_capacity(threads);
    while items.len() > size {
        let tail = items.split_off(size);
        chunks.push(std::mem::replace(&mut items, tail));
    }
    chunks.push(items);
    let f = &f;
    let mut chunks = chunks.into_iter();
    let first = chunks.next().unwrap_or_default();
    std::thread::scope(|s| {
        let rest: Vec<_> = chunks.map(|c| s.spawn(move || f(c))).collect();
        let mine = f(first);
        // Sized for one result an item (what the callers give) before the first is moved
        // in: growing it as the chunks come copied 10^5 reports once more.
        let mut out = Vec::with_capacity(total.max(mine.len()));
        out.extend(mine);
        for h in rest {
            out.extend(h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)));
        }
        out
    })
}

/// A job the memo vouched for (its plan the memo's, every file of its entry as recorded,
/// reading no other job's outputs): keyed and cached as the memo says, its input files
/// (every path of its entry but its outputs) its key components, which is all a settled
/// job keeps of them (its next memo entry names them).
fn vouched(m: &crate::cache::memo::MemoJob) -> Keyed {
    let components = m
        .stats
        .iter()
        .filter(|(path, _)| !m.outputs.iter().any(|o| o.path == *path))
        .map(|(path, e)| (keys::KeyComponent::Input { path: path.clone() }, crate::fingerprint::entry_hash(e)))
        .collect();
    Keyed {
        gathered: Gathered { components, deps: vec![] },
        key: m.key.clone(),
        found: Some(Ok(Found::Cached(m.outputs.clone()))),
    }
}
