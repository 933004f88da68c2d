//! The end of a run (`Scheduler::finish`): what a complete, clean run prunes from the
//! scope's latest entries, the job set it stores (whole, or as a change to the memo's),
//! the index flush that makes the journal redundant, and the run memo the next run
//! decides unchanged jobs by.

use super::*;
use crate::fingerprint::TakenStats;

impl Scheduler<'_> {
    /// Ends the run: prunes the scope's latest entries or forgets them, stores the job
    /// set, flushes the index, remembers the run for the next one's memo, and gathers the
    /// outcome.
    pub(super) fn finish(mut self) -> RunOutcome {
        for j in 0..self.plan.nodes.len() {
            if !self.plan.node(JobId(j)).is_terminal() {
                self.skip(JobId(j), "the run stopped before this job started".into());
            }
        }
        self.maybe_commit(true);
        let remote = self.remote.clone().map(|r| {
            r.wait_pushes();
            // The pushes that completed are owed no more (the rest stay marked).
            if let Err(e) = self.cache.confirm_pushed(&r.take_pushed()) {
                self.index_failed("cannot write the cache index", &e);
            }
            r.summary()
        });
        self.show_remote_warnings();
        self.progress.finish();
        let clean = !self.opts.dry_run
            && !self.cancelled
            && self.index_error.is_none()
            && self.reports.iter().flatten().all(|r| r.result != JobResult::Failed && r.result != JobResult::Skipped);
        let complete = clean && !self.opts.partial && self.plan.all_done();
        // The stat entries this run took or wrote (both the memo's diff and the memo read
        // them), and how this run differs from the memo it started from (the scope's latest
        // entries exactly, while it is valid): what to prune, and what to store as a change.
        // Only a complete run uses either.
        let taken = if complete { self.cache.fingerprints.take_taken() } else { Default::default() };
        let diff = self.memo.as_ref().filter(|_| complete).map(|m| self.memo_diff(m, &taken));
        self.prune_latest(complete, diff.as_ref());
        // A complete run changing few jobs appends them to the memo, and stores its job set
        // as a change to the memo's (the set of the run that wrote it).
        let append = match (&self.memo, &diff) {
            (Some(m), Some(d)) if complete && m.job_set.is_some() => m.can_append(d.entries()),
            _ => false,
        };
        let job_set =
            (!self.opts.dry_run && self.index_error.is_none()).then(|| self.store_job_set(append, diff.as_ref()));
        let job_set = match job_set {
            Some(Ok(h)) => Some(h),
            Some(Err(e)) => {
                self.progress.message(&format!("hangar: cannot record the run's job set: {e}"));
                None
            }
            None => None,
        };
        self.flush_and_empty_journal();
        if complete && self.index_error.is_none() {
            self.remember_run(if append { diff.as_ref() } else { None }, job_set.as_deref(), &taken);
        }
        let outcome = RunOutcome {
            run_id: self.run_id.clone(),
            pipeline: self.p.id.clone(),
            dry_run: self.opts.dry_run,
            cancelled: self.cancelled,
            unknown_stages: self.plan.unknown_stages(),
            jobs: in_place(self.reports),
            wall_s: self.started.elapsed().as_secs_f64(),
            index_error: self.index_error,
            remote,
            cluster: None,
            job_set,
            replayed: false,
        };
        // 10^5 nodes and memo entries: freed while the caller writes the run's record.
        hangar_util::drop::in_background((std::mem::take(&mut self.plan.nodes), self.memo.take()));
        outcome
    }
}

impl Scheduler<'_> {
    /// A complete run prunes the scope's latest entries to its jobs (by the memo's ids
    /// when it has a valid one, else by a scan); any other run that wrote may have left
    /// entries of other job ids, and says so (`forget_pruned`).
    fn prune_latest(&mut self, complete: bool, diff: Option<&MemoDiff>) {
        if complete && !diff.is_some_and(MemoDiff::is_none) {
            let pruned = match diff {
                // Its ids are the scope's latest entries: those it has and this run lacks
                // go, without a scan of the tree.
                Some(d) => {
                    self.cache.remove_latest(&self.scope, &d.gone.iter().map(String::as_str).collect::<Vec<_>>())
                }
                None => {
                    let keep: HashSet<&str> = self.plan.nodes.iter().map(|n| n.id.as_str()).collect();
                    self.cache.prune_latest_if_changed(&self.scope, &keep)
                }
            };
            if let Err(e) = pruned {
                self.index_failed("cannot write the cache index", &e);
            }
        } else if !self.opts.dry_run && (!complete || diff.is_none()) {
            // A run that did not prune (partial, failed, cancelled) may have written entries
            // of other job ids; one with exactly the memo's jobs wrote none.
            let _ = self.cache.forget_pruned(&self.scope);
        }
    }

    /// Sweeps what a failed placement left, flushes the index and, when it was open,
    /// empties the journal: everything journalled is in it then (a closed index still
    /// waits for the journal's deferred entries).
    pub(super) fn flush_and_empty_journal(&mut self) {
        // Before the journal is emptied: its `placing` lines name what to sweep.
        self.cache.journal.sweep_placements(false);
        if self.opts.dry_run || self.index_error.is_some() {
            return;
        }
        match self.cache.flush() {
            Ok(()) if self.cache.index_is_open() => {
                let _ = self.cache.journal.clear();
            }
            Ok(()) => {}
            Err(e) => self.index_failed("cannot flush the cache index", &e),
        }
    }
}

/// How a run's jobs differ from the memo it started from.
struct MemoDiff {
    /// Jobs the memo lacks, or has with another key.
    rekeyed: Vec<JobId>,
    /// Jobs with the memo's key whose entry still changes (other outputs, or a file of
    /// theirs whose stat entry this run took or wrote).
    touched: Vec<JobId>,
    /// The memo's jobs this run does not have.
    gone: Vec<String>,
}

impl MemoDiff {
    /// The run has exactly the memo's jobs with the memo's keys.
    fn is_none(&self) -> bool {
        self.rekeyed.is_empty() && self.gone.is_empty()
    }

    /// Memo entries appending this change writes.
    fn entries(&self) -> usize {
        self.rekeyed.len() + self.touched.len() + self.gone.len()
    }
}

impl Scheduler<'_> {
    /// How this run's jobs differ from `memo` (one lookup a job; the ids it lost are
    /// looked for only when some are).
    fn memo_diff(&self, memo: &RunMemo, taken: &TakenStats) -> MemoDiff {
        let mut d = MemoDiff { rekeyed: vec![], touched: vec![], gone: vec![] };
        let mut found = 0;
        for (j, n) in self.plan.nodes.iter().enumerate() {
            let Some(m) = memo.jobs.get(&n.id) else {
                d.rekeyed.push(JobId(j));
                continue;
            };
            found += 1;
            if n.key.as_ref() != Some(&m.key) {
                d.rekeyed.push(JobId(j));
            } else if !(Arc::ptr_eq(&m.outputs, &n.outputs) || m.outputs == n.outputs)
                || (!taken.is_empty() && job_paths(n).any(|p| taken.contains_key(p)))
            {
                d.touched.push(JobId(j));
            }
        }
        if found < memo.jobs.len() {
            let ids: HashSet<&str> = self.plan.nodes.iter().map(|n| n.id.as_str()).collect();
            d.gone = memo.jobs.keys().filter(|id| !ids.contains(id.as_str())).cloned().collect();
            d.gone.sort_unstable();
        }
        d
    }

    /// Stores the key of every job the run completed as its job set (for `compare
    /// --stages` and `checkout`): as a change to the memo's set when `append` (or when it
    /// is the memo's set), else whole.
    fn store_job_set(&self, append: bool, diff: Option<&MemoDiff>) -> std::io::Result<String> {
        let stage_name = |j: JobId| self.p.stages[self.plan.node(j).stage.0].name.as_str();
        // With the memo's jobs and keys (only stat entries changed), the set is the memo's
        // whether or not the memo is appended to.
        let base = self.memo.as_ref().and_then(|m| m.job_set.as_deref());
        if let (Some(d), Some(base)) = (diff.filter(|d| append || d.is_none()), base) {
            let mut put = JobSet::default();
            for &j in &d.rekeyed {
                let n = self.plan.node(j);
                put.insert(stage_name(j), &n.id, n.key.as_deref().unwrap_or_default());
            }
            return self.cache.store_job_set_delta(&self.run_id, base, put, d.gone.clone());
        }
        let mut jobs: Vec<(&str, &str, &str)> = self
            .reports
            .iter()
            .flatten()
            .filter_map(|r| match (&r.key, r.result) {
                (Some(key), JobResult::Ran | JobResult::Cached | JobResult::Restored | JobResult::Pulled) => {
                    Some((r.stage.as_str(), r.job.as_str(), key.as_str()))
                }
                _ => None,
            })
            .collect();
        jobs.sort_unstable();
        self.cache.store_sorted_jobs(&self.run_id, SortedJobs(&jobs))
    }

    /// Writes the scope's run memo after a complete run whose index is flushed: every
    /// job's key and outputs, and the stat entries of the files they read and wrote.
    /// With `append`, only what changed since the memo the run started from is appended
    /// (nothing at all when nothing did and the index is as the memo says).
    fn remember_run(&self, append: Option<&MemoDiff>, job_set: Option<&str>, taken: &TakenStats) {
        let nodes = &self.plan.nodes;
        if nodes.iter().any(|n| n.key.is_none()) {
            // A job without a key (none should be, after a clean run): vouch for nothing.
            return self.cache.forget_memo(&self.scope);
        }
        let entry = |w: &mut MemoWriter, n: &Node| {
            let before = self.memo.as_ref().and_then(|m| m.jobs.get(&n.id));
            let mut paths: Vec<&str> = job_paths(n).collect();
            paths.sort_unstable();
            paths.dedup();
            let mut stats: Vec<(&str, StatEntry)> = Vec::with_capacity(paths.len());
            let mut left_out = false;
            for p in paths {
                let old = || before.and_then(|b| b.stats.iter().find(|(k, _)| k == p)).map(|(_, e)| *e);
                match taken.get(p).copied().or_else(old) {
                    Some(e) => stats.push((p, e)),
                    None => left_out = true,
                }
            }
            let key = n.key.as_deref().expect("checked above");
            w.job(&n.id, key, &n.outputs, stats.iter().map(|(p, e)| (*p, e)));
            if left_out {
                w.left_out_a_file();
            }
        };
        let written = match (append, self.memo.as_ref()) {
            (Some(d), Some(memo)) => {
                // Nothing to append unless the plan's digest is news (an empty delta carries it).
                if d.entries() == 0 && memo.plan == self.digest && self.cache.is_current(memo) {
                    return;
                }
                let mut changed: Vec<JobId> = d.rekeyed.iter().chain(&d.touched).copied().collect();
                changed.sort_unstable_by_key(|j| j.0);
                self.cache.append_memo(&self.scope, memo, job_set, self.digest, changed.len() as u64, |w| {
                    for &j in &changed {
                        entry(w, self.plan.node(j));
                    }
                    for id in &d.gone {
                        w.drop_job(id);
                    }
                })
            }
            _ => self.cache.write_memo(&self.scope, job_set, self.digest, nodes.len() as u64, |w| {
                for n in nodes {
                    entry(w, n);
                }
            }),
        };
        if written.is_err() {
            self.cache.forget_memo(&self.scope);
        }
    }
}
