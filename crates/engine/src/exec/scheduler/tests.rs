//! The coordinator against a fake executor: retries, failure propagation, `--keep-going`,
//! dynamic fan-out, and which changes move a job's key.

use super::{JobResult, Options, RunOutcome, Scheduler};
use crate::cache::Cache;
use crate::exec::builtin::Registry;
use crate::exec::progress::ProgressMode;
use crate::exec::{Attempt, BoxFuture, Executor, JobSpec, Outcome};
use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// Whether attempt `n` (from 1) of a job fails.
type FailRule = Box<dyn Fn(&str, u32) -> bool + Send + Sync>;

/// Writes each out (a directory out gets `a.obj`, `b.obj` and `notes.md`) unless `fails`
/// says this attempt of the job fails.
struct Fake {
    attempts: Mutex<HashMap<String, u32>>,
    fails: FailRule,
    /// The outs hold the job's key too: what a job makes changes with anything it reads.
    keyed: bool,
}

impl Fake {
    fn new(fails: impl Fn(&str, u32) -> bool + Send + Sync + 'static) -> Arc<Fake> {
        Arc::new(Fake { attempts: Mutex::new(HashMap::new()), fails: Box::new(fails), keyed: false })
    }

    /// A fake whose jobs never fail and write their key into their outs.
    fn keyed() -> Arc<Fake> {
        Arc::new(Fake { attempts: Mutex::new(HashMap::new()), fails: Box::new(|_, _| false), keyed: true })
    }

    fn attempts(&self, job: &str) -> u32 {
        self.attempts.lock().unwrap().get(job).copied().unwrap_or(0)
    }
}

fn write_outs(spec: &JobSpec, keyed: bool) -> std::io::Result<()> {
    let key = if keyed { spec.key.as_str() } else { "" };
    for o in &spec.outs {
        let staged = spec.staged(o);
        if o.ends_with('/') {
            for f in ["a.obj", "b.obj", "notes.md"] {
                std::fs::write(staged.join(f), format!("{} {f}{key}\n", spec.id))?;
            }
        } else {
            std::fs::write(staged, format!("{}{key}\n", spec.id))?;
        }
    }
    Ok(())
}

impl Executor for Fake {
    fn name(&self) -> &'static str {
        "fake"
    }

    fn execute(&self, spec: Arc<JobSpec>) -> BoxFuture<Attempt> {
        let n = {
            let mut m = self.attempts.lock().unwrap();
            let n = m.entry(spec.id.clone()).or_default();
            *n += 1;
            *n
        };
        let outcome = if (self.fails)(&spec.id, n) {
            Outcome::Failed { exit_code: Some(1), message: format!("{} failed", spec.id) }
        } else {
            match write_outs(&spec, self.keyed) {
                Ok(()) => Outcome::Success,
                Err(e) => Outcome::Failed { exit_code: None, message: e.to_string() },
            }
        };
        Box::pin(async move { Attempt { outcome, host: "fake".into(), executor_id: None } })
    }

    fn cancel_all(&self) {}
}

struct World {
    ws: tempfile::TempDir,
    cache_dir: tempfile::TempDir,
}

impl World {
    fn new() -> World {
        World { ws: tempfile::tempdir().unwrap(), cache_dir: tempfile::tempdir().unwrap() }
    }

    fn write(&self, rel: &str, text: &str) {
        let p = self.ws.path().join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        let _ = std::fs::remove_file(&p);
        std::fs::write(p, text).unwrap();
    }

    /// Writes `text` at `rel` with an mtime `age_s` seconds ago: outside the racy window,
    /// so the memo's entry of it vouches for it at the next run.
    fn write_aged(&self, rel: &str, text: &str, age_s: u64) {
        self.write(rel, text);
        let f = std::fs::File::options().write(true).open(self.ws.path().join(rel)).unwrap();
        f.set_modified(std::time::SystemTime::now() - std::time::Duration::from_secs(age_s)).unwrap();
    }

    fn run(&self, yaml: &str, keep_going: bool, exec: Arc<Fake>) -> RunOutcome {
        let registry = Arc::new(Registry::default());
        let p = crate::pipeline::parse(yaml, Path::new("p.yaml"), "p.yaml".into(), registry.as_ref()).unwrap();
        let cache = Cache::open(self.cache_dir.path()).unwrap();
        let opts = Options {
            jobs: 2,
            gpus: 0,
            keep_going,
            force: vec![],
            dry_run: false,
            progress: ProgressMode::Quiet,
            partial: false,
        };
        let prepared =
            Scheduler::prepare_to_run(&p, self.ws.path(), &cache.dir, &|| cache.open_index_in_background()).unwrap();
        let s = Scheduler::new(&p, &cache, prepared, opts, registry.clone(), exec).unwrap();
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        rt.block_on(s.run()).unwrap()
    }
}

fn result(out: &RunOutcome, job: &str) -> JobResult {
    out.jobs.iter().find(|j| j.job == job).unwrap_or_else(|| panic!("no job {job} in {out:?}")).result
}

fn key(out: &RunOutcome, job: &str) -> String {
    out.jobs.iter().find(|j| j.job == job).and_then(|j| j.key.clone()).unwrap_or_else(|| panic!("no key of {job}"))
}

fn reasons(out: &RunOutcome, job: &str) -> Vec<String> {
    out.jobs.iter().find(|j| j.job == job).unwrap().reasons.clone()
}

#[test]
fn a_failing_job_is_retried_retries_times() {
    let w = World::new();
    let yaml = "stages:\n  flaky:\n    retries: 2\n    run: x\n    outs: [f.txt]\n  \
                broken:\n    retries: 1\n    run: x\n    outs: [b.txt]\n";
    let fake = Fake::new(|job, n| job == "broken" || n < 3);
    let out = w.run(yaml, true, fake.clone());
    assert_eq!(result(&out, "flaky"), JobResult::Ran);
    assert_eq!(fake.attempts("flaky"), 3, "two failures, then the retry that works");
    assert_eq!(result(&out, "broken"), JobResult::Failed);
    assert_eq!(fake.attempts("broken"), 2, "one attempt and one retry");
    assert_eq!(reasons(&out, "broken")[0], "broken failed");
}

#[test]
fn downstream_of_a_failure_is_skipped_and_keep_going_runs_siblings() {
    let yaml = "stages:\n  a:\n    run: x\n    outs: [a.txt]\n  b:\n    deps: [a]\n    run: x\n    outs: [b.txt]\n  \
                c:\n    deps: [a.txt]\n    run: x\n    outs: [c.txt]\n  sib:\n    run: x\n    outs: [s.txt]\n";
    let w = World::new();
    let out = w.run(yaml, true, Fake::new(|job, _| job == "a"));
    assert_eq!(result(&out, "a"), JobResult::Failed);
    assert_eq!(result(&out, "b"), JobResult::Skipped);
    assert_eq!(reasons(&out, "b"), ["upstream stage `a` did not complete"]);
    assert_eq!(reasons(&out, "c"), ["upstream `a` did not complete"], "a path dep on its output");
    assert_eq!(result(&out, "sib"), JobResult::Ran, "--keep-going runs what does not depend on the failure");

    // Without --keep-going the run stops at the failure: nothing starts after it.
    let w = World::new();
    let yaml1 =
        "stages:\n  a:\n    run: x\n    outs: [a.txt]\n  sib:\n    deps: [a.txt]\n    run: x\n    outs: [s.txt]\n  \
                 later:\n    deps: [s.txt]\n    run: x\n    outs: [l.txt]\n";
    let out = w.run(yaml1, false, Fake::new(|job, _| job == "a"));
    assert_eq!(result(&out, "a"), JobResult::Failed);
    assert!(out.jobs.iter().filter(|j| j.job != "a").all(|j| j.result == JobResult::Skipped), "{out:?}");
}

#[test]
fn a_dynamic_fan_out_creates_its_jobs() {
    let w = World::new();
    let yaml = "stages:\n  gen:\n    run: x\n    outs: [gen/]\n  \
                each:\n    foreach: { stage: gen, glob: \"*.obj\" }\n    run: x\n    outs: [\"each/${item.stem}.txt\"]\n  \
                sum:\n    deps: [each]\n    run: x\n    outs: [sum.txt]\n";
    let fake = Fake::new(|_, _| false);
    let out = w.run(yaml, false, fake.clone());
    let each: Vec<&str> = out.jobs.iter().filter(|j| j.stage == "each").map(|j| j.job.as_str()).collect();
    assert_eq!(each.len(), 2, "one job per *.obj the upstream job wrote: {each:?}");
    assert!(each.contains(&"each[gen/a.obj]") && each.contains(&"each[gen/b.obj]"), "{each:?}");
    assert_eq!(result(&out, "sum"), JobResult::Ran, "the aggregate waits for the jobs created at run time");
    assert_eq!(fake.attempts("sum"), 1);

    // The next run finds them all cached.
    let again = w.run(yaml, false, fake.clone());
    assert!(again.jobs.iter().all(|j| j.result == JobResult::Cached), "{again:?}");
    assert_eq!(again.jobs.len(), 4);
}

#[test]
fn only_what_a_job_reads_moves_its_key() {
    let w = World::new();
    w.write("data/in.txt", "one\n");
    w.write("data/other.txt", "unrelated\n");
    let yaml = |scale: u32, unused: u32| {
        format!(
            "params: {{ scale: {scale}, unused: {unused} }}\nstages:\n  a:\n    deps: [data/in.txt]\n    \
             run: echo ${{params.scale}}\n    outs: [a.txt]\n"
        )
    };
    let fake = Fake::new(|_, _| false);
    let first = key(&w.run(&yaml(1, 1), false, fake.clone()), "a");
    w.write("data/other.txt", "still unrelated, edited\n");
    let out = w.run(&yaml(1, 2), false, fake.clone());
    assert_eq!(key(&out, "a"), first, "an unread file and an unread param leave the key");
    assert_eq!(result(&out, "a"), JobResult::Cached);
    let scaled = key(&w.run(&yaml(2, 2), false, fake.clone()), "a");
    assert_ne!(scaled, first, "a param the command reads moves it");
    w.write("data/in.txt", "two\n");
    let edited = w.run(&yaml(2, 2), false, fake.clone());
    assert_ne!(key(&edited, "a"), scaled, "a dep's content moves it");
    assert_eq!(fake.attempts("a"), 3);
}

#[test]
fn the_reports_are_gathered_in_the_vector_that_held_them() {
    let report = |job: &str| super::JobReport {
        job: job.into(),
        stage: "s".into(),
        result: JobResult::Cached,
        reasons: vec![],
        seen_before: true,
        key: None,
        wall_s: 0.0,
        log_err: None,
        executor_id: None,
        outputs: Arc::default(),
        command: None,
        hint: None,
    };
    let held = vec![Some(report("a")), None, Some(report("b")), None];
    let at = held.as_ptr() as usize;
    let jobs = super::in_place(held);
    assert_eq!(jobs.iter().map(|r| r.job.as_str()).collect::<Vec<_>>(), ["a", "b"]);
    assert_eq!(jobs.as_ptr() as usize, at, "no second vector at 10^5 reports");
}

#[test]
fn a_settled_jobs_memo_entry_still_names_the_files_it_read_and_wrote() {
    // Settling drops every key component but the inputs'; the memo is written after all
    // jobs settled, from those paths and the outputs.
    let w = World::new();
    w.write("data/a.txt", "a\n");
    w.write("data/b.txt", "b\n");
    let yaml = "inputs:\n  items: { glob: \"data/*.txt\" }\nstages:\n  per:\n    foreach: items\n    \
                run: x\n    outs: [\"out/${item.stem}.txt\"]\n  sum:\n    deps: [per]\n    run: x\n    outs: [sum.txt]\n";
    let out = w.run(yaml, false, Fake::new(|_, _| false));
    assert!(out.jobs.iter().all(|j| j.result == JobResult::Ran), "{out:?}");
    let registry = Registry::default();
    let p = crate::pipeline::parse(yaml, Path::new("p.yaml"), "p.yaml".into(), &registry).unwrap();
    let ws = std::fs::canonicalize(w.ws.path()).unwrap();
    let memo = {
        let cache = Cache::open(w.cache_dir.path()).unwrap();
        cache.read_memo(&format!("{}\0{}", ws.to_string_lossy(), p.id)).expect("a complete run's memo")
    };
    let paths = |id: &str| -> Vec<String> {
        let mut v: Vec<String> = memo.jobs[id].stats.iter().map(|(p, _)| p.clone()).collect();
        v.sort();
        v
    };
    assert_eq!(paths("per[data/a.txt]"), ["data/a.txt", "out/a.txt"]);
    assert_eq!(paths("per[data/b.txt]"), ["data/b.txt", "out/b.txt"]);
    assert_eq!(paths("sum"), ["sum.txt"], "an upstream output is a dep by its record, not a stat");
    // And the no-op after it decides every job from the memo.
    let again = w.run(yaml, false, Fake::new(|_, _| false));
    assert!(again.jobs.iter().all(|j| j.result == JobResult::Cached), "{again:?}");
}

/// The jobs that had `result`, sorted.
fn with_result(out: &RunOutcome, result: JobResult) -> Vec<&str> {
    let mut v: Vec<&str> = out.jobs.iter().filter(|j| j.result == result).map(|j| j.job.as_str()).collect();
    v.sort_unstable();
    v
}

#[test]
fn the_memo_decides_a_no_op_of_its_plan_alone_and_any_change_a_key_or_an_output_sees_ends_that() {
    let w = World::new();
    for n in ["a", "b", "c"] {
        w.write_aged(&format!("data/{n}.txt"), n, 100);
    }
    let yaml = |scale: u32| {
        format!(
            "params: {{ scale: {scale} }}\ninputs:\n  items: {{ glob: \"data/*.txt\" }}\nstages:\n  per:\n    \
             foreach: items\n    run: sh helper.sh ${{params.scale}} < ${{item}} > ${{out}}\n    \
             outs: [\"out/${{item.stem}}.txt\"]\n  sum:\n    deps: [per]\n    run: cat ${{deps}} > ${{out}}\n    \
             outs: [sum.txt]\n"
        )
    };
    let fake = Fake::keyed();
    let cold = w.run(&yaml(1), false, fake.clone());
    assert_eq!(with_result(&cold, JobResult::Ran).len(), 4, "{cold:?}");
    assert!(!cold.replayed);
    let noop = w.run(&yaml(1), false, fake.clone());
    assert!(noop.replayed, "the plan and every file as the memo has them: {noop:?}");
    // What the whole run says of it: every job, in the plan's order, with the key it had.
    let jobs =
        |o: &RunOutcome| o.jobs.iter().map(|j| (j.job.clone(), j.stage.clone(), j.key.clone())).collect::<Vec<_>>();
    assert_eq!(jobs(&noop), jobs(&cold));
    assert!(noop.jobs.iter().all(|j| j.result == JobResult::Cached && j.seen_before && !j.outputs.is_empty()));
    assert_eq!(noop.job_set, cold.job_set, "the job set the memo's");

    // Each change: the memo cannot decide the run, which does what a whole run does (the
    // jobs it vouched for that read no other job's outputs taken from it as they are, `sum`
    // keyed again: what it reads may change); the run after it is the memo's again.
    let expect = |what: &str, out: RunOutcome, ran: &[&str], restored: &[&str]| {
        assert!(!out.replayed, "{what}: {out:?}");
        assert_eq!(with_result(&out, JobResult::Ran), ran, "{what}");
        assert_eq!(with_result(&out, JobResult::Restored), restored, "{what}");
        let scale = if what.starts_with("a param") { 2 } else { 1 };
        let again = w.run(&yaml(scale), false, fake.clone());
        assert!(again.replayed, "after {what}: {again:?}");
    };
    w.write_aged("data/b.txt", "bb", 100);
    expect("an input's content", w.run(&yaml(1), false, fake.clone()), &["per[data/b.txt]", "sum"], &[]);
    std::fs::remove_file(w.ws.path().join("out/a.txt")).unwrap();
    expect("an output removed", w.run(&yaml(1), false, fake.clone()), &[], &["per[data/a.txt]"]);
    std::fs::write(w.ws.path().join("sum.txt"), "edited\n").unwrap();
    expect("an output edited", w.run(&yaml(1), false, fake.clone()), &[], &["sum"]);
    w.write_aged("data/d.txt", "d", 100);
    expect("an input added", w.run(&yaml(1), false, fake.clone()), &["per[data/d.txt]", "sum"], &[]);
    std::fs::remove_file(w.ws.path().join("data/d.txt")).unwrap();
    // The jobs as they were before d came, and then after: each `sum` a key the cache knows.
    expect("an input removed", w.run(&yaml(1), false, fake.clone()), &[], &["sum"]);
    w.write_aged("data/d.txt", "d", 100);
    expect("an input back", w.run(&yaml(1), false, fake.clone()), &[], &["sum"]);
    w.write_aged("helper.sh", "tr a-z A-Z\n", 100);
    let all = ["per[data/a.txt]", "per[data/b.txt]", "per[data/c.txt]", "per[data/d.txt]", "sum"];
    expect("a file the command names", w.run(&yaml(1), false, fake.clone()), &all, &[]);
    expect("a param the command reads", w.run(&yaml(2), false, fake.clone()), &all, &[]);
    // The same bytes at another mtime: nothing runs; the memo learns the new stat.
    w.write_aged("data/c.txt", "c", 50);
    let touched = w.run(&yaml(2), false, fake.clone());
    assert!(!touched.replayed && touched.jobs.iter().all(|j| j.result == JobResult::Cached), "{touched:?}");
    assert!(w.run(&yaml(2), false, fake.clone()).replayed);
}

#[test]
fn a_plan_whose_keys_read_more_than_the_memos_files_is_never_decided_by_it_alone() {
    // A folder out (a listing per job), jobs made at run time, a path dep, a built-in: each
    // reads what no memo entry lists, so every no-op is a whole run.
    let stages = [
        "gen:\n    run: x\n    outs: [gen/]\n  each:\n    foreach: { stage: gen, glob: \"*.obj\" }\n    run: x\n    \
         outs: [\"each/${item.stem}.txt\"]\n",
        "a:\n    run: x\n    outs: [a.txt]\n  b:\n    deps: [data/]\n    run: x\n    outs: [b.txt]\n",
        "a:\n    run: x\n    outs: [\"out/${params.sub}\"]\n",
    ];
    for (i, st) in stages.iter().enumerate() {
        let w = World::new();
        w.write_aged("data/in.txt", "x", 100);
        let yaml = format!("params: {{ sub: x/ }}\nstages:\n  {st}");
        let fake = Fake::new(|_, _| false);
        w.run(&yaml, false, fake.clone());
        let again = w.run(&yaml, false, fake.clone());
        assert!(!again.replayed, "pipeline {i}: {again:?}");
        assert!(again.jobs.iter().all(|j| j.result == JobResult::Cached), "pipeline {i}: {again:?}");
    }
}
