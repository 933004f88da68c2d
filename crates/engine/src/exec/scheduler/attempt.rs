//! A job's attempts, from the queue to a terminal state: [`Scheduler::launch`] starts
//! what the pool has room for, [`Scheduler::finished`] takes an attempt's end (published,
//! retried or failed), and every terminal state goes through [`Scheduler::finish_job`],
//! which releases the job's dependents and creates the jobs of `foreach: <stage>` stages
//! from what it produced.

use super::dispatch::{Dispatch, Finished};
use super::outcome::{JobReport, JobResult};
use super::plan::{JobId, Spawned, StageId, Status};
use super::{input_guard, keys, Scheduler, STDERR_TAIL_LINES};
use crate::exec::Outcome;
use crate::remote::transfer::RemoteRecord;
use hangar_util::hint::Hint;
use std::path::Path;
use std::sync::Arc;

impl<'a> Scheduler<'a> {
    /// Starts queued jobs while their resources are free (in order: a big job at the
    /// front is not overtaken forever by small ones).
    pub(super) fn launch(&mut self) {
        while let Some(&j) = self.queue.front() {
            if self.stopping {
                self.queue.pop_front();
                self.skip(j, "the run stopped before this job started".into());
                continue;
            }
            if !self.pool.try_take(self.plan.node(j).resources) {
                break;
            }
            self.queue.pop_front();
            let latest = self.latest_of(j).and_then(|(k, e)| String::from_utf8(k).ok().map(|k| (k, e)));
            let n = self.plan.node_mut(j);
            n.status = Status::Running;
            n.attempts += 1;
            let dispatch = Dispatch {
                job: j,
                spec: n.spec.clone().expect("queued job has a spec"),
                key: n.key.clone().expect("a queued job has a key"),
                latest,
                previous: self.previous_outputs.remove(&j).unwrap_or_default(),
                inputs: input_guard::inputs_of(&n.components),
                outs: n.outs.clone(),
                attempts: n.attempts,
                run_id: self.run_id.clone(),
                executor: self.executor.clone(),
                publisher: self.publisher.clone(),
                envs: self.envs.clone(),
                registry: self.registry.clone(),
            };
            self.running += 1;
            // On this thread, the one driving the run (the executor's once-per-run setup).
            self.executor.prepare();
            let tx = self.tx.clone();
            tokio::spawn(async move {
                let _ = tx.send(dispatch.run().await);
            });
        }
    }

    /// An attempt ended: the job is done, retried, or failed.
    pub(super) fn finished(&mut self, f: Finished) {
        let j = f.job;
        self.running -= 1;
        self.pool.give(self.plan.node(j).resources);
        let secs = (f.ended_ms.saturating_sub(f.started_ms)) as f64 / 1000.0;
        // What a failure names of the spec, borrowed rather than the spec copied.
        let (timeout, log_err) = {
            let spec = self.plan.node(j).spec.as_deref().expect("running job has a spec");
            (spec.timeout, spec.log_err.clone())
        };
        let (failure, hint) = match (&f.attempt.outcome, f.published) {
            (Outcome::Success, Some(Ok(rec))) => {
                let n = self.plan.node_mut(j);
                n.outputs = Arc::new(rec.outputs.clone());
                let key = n.key.clone().expect("a job that ran has a key");
                if let Some(r) = self.remote.as_ref().filter(|r| r.writes()) {
                    let entry = RemoteRecord::new(&key, rec.clone(), keys::stored(&n.components));
                    r.push_later(&self.cache.objects, entry);
                    self.batch.unpushed(key.clone());
                }
                self.batch.record(key, rec);
                self.note_latest(j, None);
                let reasons = if self.force[self.plan.stage_of(j).0] { vec!["forced".into()] } else { vec![] };
                self.finish_job(j, Status::Done, JobResult::Ran, reasons, f.attempt.executor_id, secs);
                return;
            }
            (Outcome::Success, Some(Err(e))) => (e.to_string(), e.hint()),
            (Outcome::Success, None) => ("the job was not published".into(), None),
            (Outcome::Failed { message, .. }, _) => (message.clone(), f.hint),
            (Outcome::TimedOut, _) => {
                (format!("timed out after {:?} (its process group was killed)", timeout.unwrap_or_default()), None)
            }
            (Outcome::Cancelled, _) => ("cancelled".into(), None),
        };
        let retries = self.p.stages[self.plan.stage_of(j).0].retries;
        let attempts = self.plan.node(j).attempts;
        if !self.stopping && attempts <= retries {
            let id = &self.plan.node(j).id;
            self.progress.message(&format!("hangar: {id} failed ({failure}); retry {attempts} of {retries}"));
            self.plan.node_mut(j).status = Status::Queued;
            self.queue.push_front(j);
            return;
        }
        let tail = stderr_tail(&log_err);
        let msg = if tail.is_empty() { failure } else { format!("{failure}\n{tail}") };
        self.fail(j, msg, hint, Some(log_err.to_string_lossy().into_owned()));
        let r = self.reports[j.0].as_mut().expect("just reported");
        r.wall_s = secs;
        r.executor_id = f.attempt.executor_id;
    }

    /// Fails `j` with `message` (and what to do about it, when something can be said).
    pub(super) fn fail(&mut self, j: JobId, message: String, hint: Option<String>, log_err: Option<String>) {
        if !self.opts.keep_going && !self.stopping {
            self.stopping = true;
        }
        self.finish_job(j, Status::Failed, JobResult::Failed, vec![message], None, 0.0);
        if let Some(r) = self.reports[j.0].as_mut() {
            r.log_err = log_err;
            r.hint = hint;
        }
    }

    pub(super) fn skip(&mut self, j: JobId, reason: String) {
        self.finish_job(j, Status::Skipped, JobResult::Skipped, vec![reason], None, 0.0);
    }

    /// Records a terminal state and lets everything waiting on the job move on.
    pub(super) fn finish_job(
        &mut self,
        j: JobId,
        status: Status,
        result: JobResult,
        reasons: Vec<String>,
        executor_id: Option<String>,
        secs: f64,
    ) {
        let stage = self.plan.stage_of(j);
        let n = self.plan.node(j);
        self.progress.job_done(stage.0, &n.id, result.word(), secs);
        self.reports[j.0] = Some(JobReport {
            job: n.id.clone(),
            stage: self.p.stages[stage.0].name.clone(),
            result,
            reasons,
            seen_before: n.seen_before,
            key: n.key.clone(),
            wall_s: secs,
            log_err: None,
            executor_id,
            outputs: n.outputs.clone(),
            command: None,
            hint: None,
        });
        for child in self.plan.settle(j, status) {
            self.spawn_children(child, j);
        }
        self.plan.settled(j);
    }

    /// Creates the jobs of `foreach: <stage>` stage `child` for the files job `j` produced.
    pub(super) fn spawn_children(&mut self, child: StageId, j: JobId) {
        let spawned = self.plan.spawn_children(child, j);
        self.adopt_new_jobs();
        for s in spawned {
            match s {
                Spawned::Wired => {}
                Spawned::Failed(k, msg, hint) => self.fail(k, msg, hint, None),
                Spawned::Unnamed(e) => {
                    // The job cannot even be named (e.g. an out outside the workspace).
                    let shown = hangar_util::hint::render(&e.to_string(), e.hint().as_deref());
                    self.progress.message(&format!("hangar: {shown}"));
                    self.stopping |= !self.opts.keep_going;
                }
            }
        }
    }
}

fn stderr_tail(path: &Path) -> String {
    let Ok(text) = std::fs::read_to_string(path) else { return String::new() };
    crate::exec::quoted_tail(&text, STDERR_TAIL_LINES)
}
