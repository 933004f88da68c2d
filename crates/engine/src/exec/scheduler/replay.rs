//! A whole-run no-op decided from the run memo alone, without making the plan's jobs.
//!
//! A memo says, for each job of the last clean, complete run, its key, its outputs and the
//! stat entries of every file it read and wrote. When the plan is the one that run had,
//! a job's key is a function of those files' contents alone, so a job whose files all
//! still stat as recorded has the memo's key and its outputs in place: cached. The plan
//! is "the one that run had" when its *digest* is: everything a key is made of besides
//! file contents (the pipeline's stages, params and input sets, the items each static
//! stage listed, the files its command names, the binary and the key version, the
//! workspace and where the cache lies in it), hashed after [`Plan::list`] and before any
//! job is made. At 10^5 jobs making the jobs and their keys was three quarters of a no-op.
//!
//! Only plans whose keys read nothing else have a digest ([`replayable`]): shell stages
//! over input sets or other stages, with file outs. A built-in reads files its arguments
//! name and folders it walks, a Python environment the interpreter, a path dep or a
//! directory out a listing made per job, a `foreach: <stage>` stage jobs made at run time:
//! those plans run as before. Anything that does not check out (another digest, a job
//! missing from the memo, one file whose stat moved, `--force`, a remote) falls back to
//! the whole run. That run still takes the memo's word for each job whose files all
//! checked out and that reads no other job's outputs: its key and outputs, without
//! gathering or hashing anything again (`Prober`). A job downstream of another is keyed
//! as always, since what it reads may change in this run. This needs only the digest of
//! the plan's *stages* (the same without the items each lists: a job's id names its
//! item), so an input added or removed keeps it for every other job.
//!
//! The files are vouched for as the run prepares, before it holds the cache (while the lock
//! is taken and the journal replayed, [`vouch`]): a run that changed a job's files
//! since then wrote the index too, which voids the memo (its generation), and this no-op
//! with it.

use super::plan::{Listed, Plan};
use super::probe::{in_chunks, threads_for};
use super::*;
use crate::cache::memo::{MemoJob, PlanDigest};
use crate::fingerprint::Vouching;
use crate::jobs::{job_id, Item};
use crate::pipeline::template::Part;
use crate::pipeline::{Action, Dep, Foreach, Stage};
use std::sync::atomic::{AtomicBool, Ordering};

/// Whether every key of `p`'s jobs is made of the plan's digest and the contents of the
/// files its memo entry lists (see the module's doc).
fn replayable(p: &Pipeline) -> bool {
    p.stages.iter().all(|s| {
        matches!(s.action, Action::Shell(_))
            && s.python_env.is_none()
            && !matches!(s.foreach, Some(Foreach::Stage { .. }))
            && s.deps.iter().all(|d| matches!(d, Dep::Stage(_)))
            // A file out: its template ends in text that is not a folder's `/`.
            && s.outs.iter().all(|o| matches!(o.parts.last(), Some(Part::Lit(l)) if !l.ends_with('/')))
    })
}

/// The digests of `plan` once listed (`None`: not listed, or a plan that is not
/// [`replayable`]); `scope` is the run's.
pub(super) fn plan_digest(plan: &Plan, scope: &str) -> Option<PlanDigest> {
    let listed = plan.listed()?;
    let p = plan.p;
    if !replayable(p) {
        return None;
    }
    // The binary itself: a rebuild may make keys another way under the same version.
    let exe = std::fs::metadata(std::env::current_exe().ok()?).ok()?;
    // Into one buffer, hashed once: 10^5 small updates of the hasher cost more.
    let mut buf: Vec<u8> = Vec::with_capacity(1 << 16);
    let mut put = |b: &[u8]| {
        buf.extend_from_slice(&(b.len() as u64).to_le_bytes());
        buf.extend_from_slice(b);
    };
    put(b"hangar-plan-digest-v1");
    put(env!("CARGO_PKG_VERSION").as_bytes());
    put(keys::KEY_VERSION.as_bytes());
    {
        use std::os::unix::fs::MetadataExt;
        put(&[exe.len(), exe.ino(), exe.dev(), exe.mtime() as u64, exe.mtime_nsec() as u64]
            .map(u64::to_le_bytes)
            .concat());
    }
    put(scope.as_bytes());
    put(plan.cache_rel().unwrap_or("\0").as_bytes());
    put(p.id.as_bytes());
    put(format!("{:?}", p.params).as_bytes());
    put(format!("{:?}", p.inputs).as_bytes());
    for s in &p.stages {
        // Every field named: one added to `Stage` must be decided on here.
        let Stage {
            name,
            index,
            description: _,
            action,
            foreach,
            matrix,
            deps,
            outs,
            params,
            env,
            python_env,
            // How a job runs, not what it makes.
            resources: _,
            retries: _,
            timeout: _,
        } = s;
        put(name.as_bytes());
        put(&index.to_le_bytes());
        match action {
            Action::Shell(t) => put(t.source.as_bytes()),
            Action::Builtin { kind, with } => put(format!("{kind}:{with:?}").as_bytes()),
        }
        put(format!("{foreach:?}").as_bytes());
        put(format!("{matrix:?}").as_bytes());
        for d in deps {
            match d {
                Dep::Stage(name) => put(name.as_bytes()),
                Dep::Path(t) => put(t.source.as_bytes()),
            }
        }
        put(&outs.len().to_le_bytes());
        for o in outs {
            put(o.source.as_bytes());
        }
        put(format!("{params:?}").as_bytes());
        for (k, t) in env {
            put(k.as_bytes());
            put(t.source.as_bytes());
        }
        put(format!("{python_env:?}").as_bytes());
    }
    let Listed { stages, named } = listed;
    for files in named {
        put(&files.len().to_le_bytes());
        for f in files {
            put(f.as_bytes());
        }
    }
    let stages_digest = *blake3::hash(&buf).as_bytes();
    let mut put = |b: &[u8]| {
        buf.extend_from_slice(&(b.len() as u64).to_le_bytes());
        buf.extend_from_slice(b);
    };
    for (si, items, combos) in stages {
        put(&si.0.to_le_bytes());
        put(&items.len().to_le_bytes());
        for item in items {
            match item {
                Item::Unit => put(b"u"),
                Item::File(f) => {
                    put(b"f");
                    put(f.as_bytes());
                }
                Item::Value(v) => {
                    put(b"v");
                    put(format!("{v:?}").as_bytes());
                }
            }
        }
        put(format!("{combos:?}").as_bytes());
    }
    Some(PlanDigest { stages: stages_digest, whole: *blake3::hash(&buf).as_bytes() })
}

/// Whether every file `m` names still stats as recorded, and each output still has its
/// recorded hash: the job is cached with the memo's key and outputs.
fn unchanged(files: &mut Vouching, m: &MemoJob) -> bool {
    let outputs_listed = m.outputs.iter().all(|o| m.stats.iter().any(|(p, _)| *p == o.path));
    outputs_listed
        && m.stats.iter().all(|(path, e)| {
            files
                .vouched(path, e)
                .is_some_and(|h| m.outputs.iter().find(|o| o.path == *path).is_none_or(|o| o.hash() == h))
        })
}

/// What the memo's files said of a listed plan whose digest is the memo's.
pub(super) struct Vouched {
    /// Per job of the plan, in the order it makes them (their `JobId`s): found in the memo
    /// and [`unchanged`]. A job that reads no other job's outputs is then cached with the
    /// memo's key and outputs, whatever else changed (`Prober`).
    pub jobs: Vec<bool>,
    /// Every job's report, cached, when every job is so: the run is a no-op.
    pub cached: Option<Vec<JobReport>>,
}

/// Checks every job of `plan` (listed, its stages' digest the memo's) against `memo`:
/// named, found and checked on every core, in the plan's order (the files of neighbouring
/// jobs are neighbours in their folders). With `whole` (the whole plan's digest is the
/// memo's too) every job is the memo's, and their reports are made while all are so.
pub(super) fn vouch(plan: &Plan, memo: &RunMemo, ws: &Path, whole: bool) -> Option<Vouched> {
    let mut jobs: Vec<(usize, &Item, &crate::jobs::Combo)> = Vec::with_capacity(memo.jobs.len());
    for (si, items, combos) in &plan.listed()?.stages {
        for item in items {
            jobs.extend(combos.iter().map(|c| (si.0, item, c)));
        }
    }
    if whole && jobs.len() != memo.jobs.len() {
        return None;
    }
    let (threads, from) = threads_for(false);
    let p = plan.p;
    // Reports are made only while every job so far is so: a change needs the flags alone.
    let all = AtomicBool::new(whole);
    let checked: Vec<Checked> = in_chunks(jobs, threads, from, |chunk| {
        let mut files = Vouching::new(ws);
        let mut checked = Vec::with_capacity(chunk.len());
        for (si, item, combo) in chunk {
            let job = job_id(&p.stages[si].name, item, combo);
            let Some(m) = memo.jobs.get(&job).filter(|m| unchanged(&mut files, m)) else {
                all.store(false, Ordering::Relaxed);
                checked.push(Checked::Changed);
                continue;
            };
            if !all.load(Ordering::Relaxed) {
                checked.push(Checked::Unchanged);
                continue;
            }
            checked.push(Checked::Cached(JobReport {
                job,
                stage: p.stages[si].name.clone(),
                result: JobResult::Cached,
                reasons: vec![],
                seen_before: true,
                key: Some(m.key.clone()),
                wall_s: 0.0,
                log_err: None,
                executor_id: None,
                outputs: m.outputs.clone(),
                command: None,
                hint: None,
            }));
        }
        checked
    });
    let jobs: Vec<bool> = checked.iter().map(|c| !matches!(c, Checked::Changed)).collect();
    let cached = all.into_inner().then(|| {
        checked
            .into_iter()
            .filter_map(|c| match c {
                Checked::Cached(r) => Some(r),
                _ => None,
            })
            .collect()
    });
    Some(Vouched { jobs, cached })
}

/// One job as [`vouch`] found it.
// One a job and, in a no-op, every one `Cached`, moved into the reports: a box would be
// one more allocation a job for the small variants' sake.
#[allow(clippy::large_enum_variant)]
enum Checked {
    /// Unchanged, and so was every job before it: its report.
    Cached(JobReport),
    /// Unchanged, after some job that was not.
    Unchanged,
    Changed,
}

impl Scheduler<'_> {
    /// The run's outcome when it is a no-op the memo decides alone (see the module's doc):
    /// every job cached, the job set the memo's, nothing else written but the run's job
    /// set entry. `None`: the run goes on as a whole run.
    pub(super) fn replay(&mut self) -> Option<RunOutcome> {
        // `cached` exists only when the memo's whole plan is this one and every file
        // checked out (`vouch`); the memo is still here only at the index's generation.
        let memo = self.memo.as_ref()?;
        let forced = self.force.iter().any(|f| *f);
        if self.opts.dry_run || self.opts.partial || self.remote.is_some() || forced {
            return None;
        }
        let base = memo.job_set.clone()?;
        let reports = self.cached.take()?;
        let mut per_stage = vec![0u64; self.p.stages.len()];
        for r in &reports {
            if let Some(s) = self.p.stage(&r.stage) {
                per_stage[s.index] += 1;
            }
        }
        for (si, n) in per_stage.into_iter().enumerate() {
            self.progress.all_done(si, n);
        }
        self.progress.finish();
        // What a no-op's finish stores: the memo's job set, for this run.
        let job_set = match self.cache.store_job_set_delta(&self.run_id, &base, JobSet::default(), vec![]) {
            Ok(h) => Some(h),
            Err(e) => {
                self.progress.message(&format!("hangar: cannot record the run's job set: {e}"));
                None
            }
        };
        self.flush_and_empty_journal();
        hangar_util::drop::in_background(self.memo.take());
        Some(RunOutcome {
            run_id: self.run_id.clone(),
            pipeline: self.p.id.clone(),
            dry_run: false,
            cancelled: false,
            unknown_stages: vec![],
            jobs: reports,
            wall_s: self.started.elapsed().as_secs_f64(),
            index_error: self.index_error.take(),
            remote: None,
            cluster: None,
            job_set,
            replayed: true,
        })
    }
}
