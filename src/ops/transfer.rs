//! `push` and `pull` of the jobs a `hangar.lock` entry names, many jobs at a time: a
//! dataset is thousands of small outputs, and one job after another waited on the remote's
//! latency for each (two requests a job: its record, then its objects). The jobs are
//! shared among [`WORKERS`] threads that each block on the remote's runtime; results are
//! kept in the entry's order, so the report and what enters the index do not depend on
//! which request returned first. Once the remote stops answering (its breaker opens), no
//! worker starts another job.

use super::{OpsError, Workspace};
use hangar_engine::cache::{Cache, JobRecord, OutputFile};
use hangar_engine::lockfile::Lockfile;
use hangar_engine::pipeline::Pipeline;
use hangar_engine::remote::transfer::{Pull, RemoteRecord};
use hangar_engine::remote::Remote;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Jobs in flight at once: a request to the CI's Garage takes ~25 ms of waiting on a
/// 2-core machine (neither side busy), so 16 in flight pulled ~330 jobs/s and 64 ~850
/// (256: ~950, the cores then busy); file:// is the same at either.
pub const WORKERS: usize = 64;

/// A job of a `hangar.lock` entry.
#[derive(Debug, Clone)]
pub struct LockedJob {
    pub stage: String,
    pub job: String,
    pub key: String,
    /// Its output paths with their hashes, as the lock file lists them.
    pub outputs: BTreeMap<String, String>,
}

impl LockedJob {
    fn label(&self) -> String {
        format!("{}/{}", self.stage, self.job)
    }
}

/// The jobs of `p`'s entry in the workspace's `hangar.lock`, of `only`'s stages when given.
pub fn locked_jobs(ws: &Workspace, p: &Pipeline, only: &[String]) -> Result<Vec<LockedJob>, OpsError> {
    for s in only {
        if p.stage(s).is_none() {
            return Err(OpsError::Usage {
                message: format!("--only names no stage `{s}` of {}", p.id),
                hint: Some("`hangar dag` lists the stages".into()),
            });
        }
    }
    let lock = Lockfile::read(&ws.workspace);
    let Some(entry) = lock.pipelines.get(&p.id) else {
        return Err(OpsError::Usage {
            message: format!(
                "{} has no entry for {} in {}",
                ws.workspace.display(),
                p.id,
                hangar_engine::lockfile::FILE
            ),
            hint: Some(format!("run it first (`hangar run {}`); `hangar push` moves what a run produced", p.id)),
        });
    };
    let mut jobs = Vec::new();
    for (stage, js) in entry.stages.iter().filter(|(s, _)| only.is_empty() || only.contains(s)) {
        for (job, l) in js {
            if let Some(key) = &l.key {
                jobs.push(LockedJob {
                    stage: stage.clone(),
                    job: job.clone(),
                    key: key.clone(),
                    outputs: l.outputs.clone(),
                });
            }
        }
    }
    Ok(jobs)
}

/// Threads placing pulled outputs in the workspace: the work is the kernel's (creating
/// files, copying bytes), so about one a core; more only wait on the same folders' locks.
fn placers() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, 8)
}

/// `f` over `items` on up to `workers` threads, results in `items`' order; an item is
/// left `None` when `stop` said so before it started.
fn in_parallel<T: Sync, R: Send>(
    items: &[T],
    workers: usize,
    f: impl Fn(&T) -> R + Sync,
    stop: impl Fn() -> bool + Sync,
) -> Vec<Option<R>> {
    let next = AtomicUsize::new(0);
    let results: Vec<Mutex<Option<R>>> = items.iter().map(|_| Mutex::new(None)).collect();
    std::thread::scope(|s| {
        for _ in 0..workers.clamp(1, items.len().max(1)) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= items.len() || stop() {
                    break;
                }
                let r = f(&items[i]);
                *results[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
            });
        }
    });
    results.into_iter().map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner())).collect()
}

/// The remote's breaker opened: its first error says why.
fn stopped_answering(remote: &Remote) -> OpsError {
    OpsError::RemoteStopped(remote.summary().first_error.unwrap_or_else(|| "the remote failed".into()))
}

fn index_err(e: impl std::fmt::Display) -> OpsError {
    OpsError::Index {
        message: format!("cannot read the cache index: {e}"),
        hint: "run the command again; `hangar verify --repair` re-checks the object store".into(),
    }
}

/// What a push did.
#[derive(Debug, Default)]
pub struct PushReport {
    pub pushed: usize,
    /// Jobs the local cache no longer has whole (`stage/job`).
    pub missing: Vec<String>,
    pub failed: usize,
}

/// Uploads every job of `jobs` the local cache has whole (the remote skips the objects it
/// holds); `done` is called once a job is over.
pub fn push(
    cache: &Cache,
    remote: &Remote,
    jobs: &[LockedJob],
    done: &(dyn Fn() + Sync),
) -> Result<PushReport, OpsError> {
    enum Pushed {
        Ok,
        Missing,
        Failed(Option<hangar_engine::remote::RemoteError>),
    }
    let one = |j: &LockedJob| -> Result<Pushed, OpsError> {
        let rec = cache.job(&j.key).map_err(index_err)?;
        let Some(rec) = rec.filter(|r| r.outputs.iter().all(|o| cache.objects.contains(&o.hash()))) else {
            return Ok(Pushed::Missing);
        };
        let components = cache.components(&j.key).ok().flatten().unwrap_or_default();
        Ok(match remote.push(&cache.objects, RemoteRecord::new(&j.key, rec, components)) {
            Ok(()) => Pushed::Ok,
            Err(e) if e.is_network() && !remote.available() => Pushed::Failed(Some(e)),
            Err(_) => Pushed::Failed(None),
        })
    };
    let results = in_parallel(jobs, WORKERS, |j| (one(j), done()).0, || !remote.available());
    let mut report = PushReport::default();
    for (j, r) in jobs.iter().zip(results) {
        match r.transpose()? {
            Some(Pushed::Ok) => report.pushed += 1,
            Some(Pushed::Missing) => report.missing.push(j.label()),
            Some(Pushed::Failed(Some(e))) => return Err(e.into()),
            Some(Pushed::Failed(None)) => report.failed += 1,
            // Not started: the remote had stopped answering.
            None => report.failed += 1,
        }
    }
    if report.failed > 0 && !remote.available() {
        return Err(stopped_answering(remote));
    }
    Ok(report)
}

/// What a pull did.
#[derive(Debug, Default)]
pub struct PullReport {
    pub pulled: usize,
    /// Jobs the local cache already had whole.
    pub had: usize,
    pub placed: usize,
    /// Jobs the remote has no entry for (`stage/job`).
    pub absent: Vec<String>,
    /// Jobs whose remote entry is damaged or not what the lock file says, with why.
    pub damaged: Vec<String>,
}

/// Whether a record's outputs are exactly the files and hashes a lock entry lists.
fn same_outputs(outputs: &[OutputFile], locked: &BTreeMap<String, String>) -> bool {
    outputs.len() == locked.len() && outputs.iter().all(|o| locked.get(&o.path) == Some(&o.hash))
}

/// Downloads every job of `jobs` the local cache lacks, checked against the lock file,
/// then commits the records (after their objects) and places all the jobs' outputs in the
/// workspace; `done` is called once a job's download is over.
pub fn pull(
    ws: &Workspace,
    cache: &Cache,
    remote: &Remote,
    jobs: &[LockedJob],
    done: &(dyn Fn() + Sync),
) -> Result<PullReport, OpsError> {
    enum Pulled {
        Had(JobRecord),
        Got(JobRecord),
        Absent,
        Damaged(String),
        Failed,
    }
    let tmp = cache.tmp_dir().join(format!("pull-{}", std::process::id()));
    let one = |j: &LockedJob| -> Result<Pulled, OpsError> {
        let local = cache.job(&j.key).map_err(index_err)?;
        if let Some(rec) = local.filter(|r| r.outputs.iter().all(|o| cache.objects.contains(&o.hash()))) {
            return Ok(Pulled::Had(rec));
        }
        Ok(match remote.pull(&cache.objects, &tmp, &j.key, None) {
            // The committed lock says which files the job made: a record naming any other
            // path (`p.yaml`, `src/`) or other bytes is not this job's, whatever its key.
            Pull::Found(e) if !same_outputs(&e.record.outputs, &j.outputs) => {
                Pulled::Damaged(format!("its record lists other files than {} does", hangar_engine::lockfile::FILE))
            }
            Pull::Found(e) => Pulled::Got(e.record),
            Pull::Miss => Pulled::Absent,
            Pull::Damaged(why) => Pulled::Damaged(why),
            Pull::Failed => Pulled::Failed,
        })
    };
    let results = in_parallel(jobs, WORKERS, |j| (one(j), done()).0, || !remote.available());
    let _ = std::fs::remove_dir_all(&tmp);
    let mut report = PullReport::default();
    let mut records = Vec::new();
    let mut stopped = false;
    for (j, r) in jobs.iter().zip(results) {
        match r.transpose()? {
            Some(Pulled::Had(rec)) => {
                report.had += 1;
                records.push((j.key.clone(), rec));
            }
            Some(Pulled::Got(rec)) => {
                report.pulled += 1;
                records.push((j.key.clone(), rec));
            }
            Some(Pulled::Absent) => report.absent.push(j.label()),
            Some(Pulled::Damaged(why)) => report.damaged.push(format!("{}: {why}", j.label())),
            Some(Pulled::Failed) | None => stopped |= !remote.available(),
        }
    }
    if stopped {
        return Err(stopped_answering(remote));
    }
    // Objects first (durable), then the index; then the workspace.
    cache.commit(&records, &[]).map_err(index_err)?;
    cache.flush().map_err(index_err)?;
    let mut publisher = cache.publisher(&ws.workspace);
    publisher.recorded = Some(hangar_engine::lockfile::recorded_outputs(&ws.workspace));
    // Several at once: the jobs' outs are disjoint (the pipeline's check), and each out is
    // placed atomically on its own. The first failure in the entry's order is reported;
    // no placement starts after one failed.
    let failed = std::sync::atomic::AtomicBool::new(false);
    let placed = in_parallel(
        &records,
        placers(),
        |(_, rec)| {
            let r = publisher.place(&rec.outs, &rec.outputs);
            if r.is_err() {
                failed.store(true, Ordering::Relaxed);
            }
            r
        },
        || failed.load(Ordering::Relaxed),
    );
    for ((_, rec), r) in records.iter().zip(placed) {
        match r {
            Some(Ok(())) => report.placed += 1,
            Some(Err(source)) => {
                return Err(OpsError::Io { context: format!("cannot place the outputs of {}", rec.job), source })
            }
            None => {}
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parallel_results_keep_the_items_order_and_a_stop_starts_nothing_more() {
        let items: Vec<u64> = (0..200).collect();
        // Later items finish first: the order is the items', not the finishing order.
        let slow = |x: &u64| {
            std::thread::sleep(std::time::Duration::from_micros(200 - x));
            x * 2
        };
        let out = in_parallel(&items, WORKERS, slow, || false);
        assert_eq!(out, items.iter().map(|x| Some(x * 2)).collect::<Vec<_>>());
        let started = AtomicUsize::new(0);
        let out = in_parallel(
            &items,
            WORKERS,
            |x| {
                started.fetch_add(1, Ordering::SeqCst);
                *x
            },
            || started.load(Ordering::SeqCst) >= 10,
        );
        let done = out.iter().filter(|r| r.is_some()).count();
        assert!((10..10 + WORKERS).contains(&done), "{done} started after the stop");
        assert!(out[199].is_none());
    }
}
