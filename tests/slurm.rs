//! The Slurm executor against a real Slurm controller and daemon (`.ci/slurm-up.sh` starts
//! a one-node cluster on localhost). Runs when `HANGAR_TEST_SLURM` is set; without it the
//! Slurm tests print a loud skip note, and fail when `CI` is set (CI must run them).
//!
//! Slurm's records are checked with `scontrol show job <id>` (slurm-up.sh sets
//! MinJobAge=600, so finished jobs stay visible for 10 minutes) and with `sacct`
//! (slurm-up.sh starts slurmdbd over MariaDB).

mod common;
use common::Ws;
use std::collections::HashSet;
use std::process::Command;
use std::sync::Mutex;
use std::time::Instant;

/// One Slurm test at a time: they count the cluster's jobs.
static SLURM: Mutex<()> = Mutex::new(());

fn slurm_enabled() -> bool {
    if std::env::var_os("HANGAR_TEST_SLURM").is_some() {
        return true;
    }
    if std::env::var_os("CI").is_some() {
        panic!("CI is set but HANGAR_TEST_SLURM is not: .ci/run must start Slurm (.ci/slurm-up.sh) and set it");
    }
    // Straight to stderr: the test harness captures eprintln! of passing tests.
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "\n*** SKIPPED: Slurm tests need a running cluster: run .ci/slurm-up.sh as root, then set HANGAR_TEST_SLURM=1 ***\n"
    );
    false
}

/// The cluster, one test at a time; `None` (after a loud note) when none is running.
fn slurm_cluster() -> Option<std::sync::MutexGuard<'static, ()>> {
    slurm_enabled().then(|| SLURM.lock().unwrap_or_else(|e| e.into_inner()))
}

/// `p.yaml`: stage `stage` runs `run` once per `data/*.txt` into `out/<stage>/`, and
/// `total` concatenates its outputs.
fn write_fan_in(ws: &Ws, stage: &str, run: &str) {
    ws.write(
        "p.yaml",
        &format!(
            "inputs:\n  items: {{ glob: \"data/*.txt\" }}\nstages:\n  {stage}:\n    foreach: items\n    run: {run}\n    \
             outs: [\"out/{stage}/${{item.stem}}.txt\"]\n  total:\n    deps: [{stage}]\n    uses: concat\n    outs: [out/total.txt]\n"
        ),
    );
}

fn fanout(ws: &Ws) {
    for i in 0..4 {
        ws.write(&format!("data/item{i}.txt"), &format!("line one of {i}\nline two\n"));
    }
    write_fan_in(ws, "upper", r#"tr a-z A-Z < ${item} > ${out}; echo "ran on $(hostname) as $SLURM_JOB_ID""#);
}

/// Ids of every job Slurm still knows (finished ones for MinJobAge).
fn slurm_ids() -> HashSet<String> {
    let out = Command::new("squeue").args(["-h", "--states=all", "-o", "%i"]).output().expect("squeue runs");
    String::from_utf8_lossy(&out.stdout).lines().map(|l| l.trim().to_string()).filter(|l| !l.is_empty()).collect()
}

fn scontrol_job(id: &str) -> String {
    let out = Command::new("scontrol").args(["show", "job", id]).output().expect("scontrol runs");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// (job id, executor id) of every record the run `run_id` wrote.
fn records(ws: &Ws, run_id: &str) -> Vec<(String, Option<String>, String)> {
    let cache = hangar::cache::Cache::open(&ws.p("cache")).expect("cache opens");
    let mut v = vec![];
    for kv in cache.index().unwrap().jobs.iter() {
        let (_, bytes) = kv.unwrap();
        let rec: hangar::cache::JobRecord = serde_json::from_slice(&bytes).unwrap();
        if rec.run.run_id == run_id {
            v.push((rec.job, rec.run.executor_id, rec.run.host));
        }
    }
    v.sort();
    v
}

const SLURM_ARGS: [&str; 4] = ["--executor", "slurm", "--slurm-poll", "0.3"];

#[test]
fn fanout_runs_through_slurm_then_is_cached() {
    let Some(_one) = slurm_cluster() else { return };
    let t0 = Instant::now();
    let ws = Ws::new();
    fanout(&ws);
    let r = ws.run_ok("p.yaml", &SLURM_ARGS);
    assert_eq!(r.ran(), 5, "{}", r.stdout);
    assert_eq!(r.json["jobs"]["failed"], 0);

    // Same outputs as a local run.
    let local = Ws::new();
    fanout(&local);
    local.run_ok("p.yaml", &[]);
    for f in ["out/upper/item0.txt", "out/upper/item3.txt", "out/total.txt"] {
        assert_eq!(ws.read(f), local.read(f), "{f} differs from a local run");
    }
    assert_eq!(ws.read("out/upper/item1.txt"), "LINE ONE OF 1\nLINE TWO\n");

    // Every job ran as a Slurm job: its id is in the run record and in Slurm's records.
    let run_id = r.json["run_id"].as_str().unwrap().to_string();
    let recs = records(&ws, &run_id);
    assert_eq!(recs.len(), 5, "{recs:?}");
    let mut ids = HashSet::new();
    for (job, id, host) in &recs {
        let id = id.as_deref().unwrap_or_else(|| panic!("job {job} has no Slurm id in its record"));
        let (array, task) = id.split_once('_').unwrap_or_else(|| panic!("{id} is not an array task"));
        assert!(array.chars().all(|c| c.is_ascii_digit()) && task.chars().all(|c| c.is_ascii_digit()), "{id}");
        assert!(!host.is_empty());
        let info = scontrol_job(id);
        assert!(info.contains("JobState=COMPLETED"), "Slurm job {id} ({job}):\n{info}");
        let stage = job.split('[').next().unwrap();
        assert!(info.contains(&format!("JobName=hangar:{stage}#")), "Slurm job {id} is not {job}'s array:\n{info}");
        ids.insert(id.to_string());
    }
    assert_eq!(ids.len(), 5, "each job is its own array task: {recs:?}");
    // The four ready together were one array: two submissions in all.
    assert_eq!(r.json["cluster"]["submissions"], 2, "{}", r.stdout);
    // Every job's id and Slurm's accounting (slurmdbd) are in the run record.
    let log = ws.hangar(&["log", "--json"]);
    let run = &log.json["runs"][0]["cluster"];
    assert_eq!(run["accounting"], "sacct", "{}", log.stdout);
    let jobs = run["jobs"].as_array().unwrap();
    assert_eq!(jobs.len(), 5);
    for j in jobs {
        assert_eq!(j["state"], "COMPLETED", "{j}");
        assert_eq!(j["exit_code"], "0:0", "{j}");
        assert!(ids.contains(j["executor_id"].as_str().unwrap()), "{j}");
    }
    // The job's stdout log was written on the node, inside the Slurm job.
    let logs = ws.p(&format!("cache/logs/{run_id}/upper"));
    let outs: Vec<String> = std::fs::read_dir(&logs)
        .unwrap()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "out"))
        .map(|e| std::fs::read_to_string(e.path()).unwrap())
        .collect();
    assert_eq!(outs.len(), 4);
    assert!(outs.iter().all(|o| o.contains("as ") && !o.trim_end().ends_with("as")), "{outs:?}");

    // The report's stage table shows the cluster's core-hours per stage.
    let rep = ws.hangar(&["report", "p.yaml", "-o", "out/report", "--json"]);
    assert_eq!(rep.code, 0, "{}\n{}", rep.stdout, rep.stderr);
    let page = ws.read("out/report/index.html");
    assert!(page.contains("<th>cpu hours</th>"), "no cpu hours column in the report");

    // A second run submits nothing.
    let before = slurm_ids();
    let r2 = ws.run_ok("p.yaml", &SLURM_ARGS);
    assert_eq!(r2.ran(), 0, "{}", r2.stdout);
    assert_eq!(r2.json["jobs"]["cached"], 5);
    let new: Vec<String> = slurm_ids().difference(&before).cloned().collect();
    assert!(new.is_empty(), "a cached run submitted Slurm jobs {new:?}");
    eprintln!("slurm fan-out test: {:.1}s", t0.elapsed().as_secs_f64());
}

#[test]
fn failures_and_timeouts_are_reported() {
    let Some(_one) = slurm_cluster() else { return };
    let t0 = Instant::now();
    let ws = Ws::new();
    ws.write(
        "f.yaml",
        r#"stages:
  bad:
    run: echo "boom from the node" >&2; exit 3
    outs: [out/bad.txt]
  slow:
    run: sleep 30; echo late > ${out}
    outs: [out/slow.txt]
    timeout: 2s
  good:
    run: echo fine > ${out}
    outs: [out/good.txt]
"#,
    );
    let mut args = vec!["run", "f.yaml", "--keep-going"];
    args.extend_from_slice(&SLURM_ARGS);
    let r = ws.hangar(&args);
    assert_eq!(r.code, 1, "{}\n{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("job bad failed: exited with status 3"), "{}", r.stderr);
    assert!(r.stderr.contains("boom from the node"), "the failing job's stderr is shown:\n{}", r.stderr);
    assert!(r.stderr.contains("job slow failed: timed out after 2s"), "{}", r.stderr);
    assert_eq!(ws.read("out/good.txt"), "fine\n");
    assert!(!ws.p("out/slow.txt").exists() && !ws.p("out/bad.txt").exists());
    assert!(t0.elapsed().as_secs() < 25, "the timeout did not stop the job: {:?}", t0.elapsed());

    // A partition that does not exist is refused before anything is submitted.
    let before = slurm_ids();
    let r = ws.hangar(&["run", "f.yaml", "--executor", "slurm", "--partition", "no-such-partition", "--json"]);
    assert_eq!(r.code, 2, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(r.json["error"]["kind"], "slurm", "{}", r.stdout);
    let msg = r.json["error"]["message"].as_str().unwrap();
    assert!(msg.contains("partition `no-such-partition` does not exist"), "{msg}");
    assert_eq!(slurm_ids().difference(&before).count(), 0, "jobs were submitted to a missing partition");
    // A submission Slurm refuses is the job's error.
    let r = ws.hangar(&["run", "f.yaml", "--executor", "slurm", "--slurm-arg=--mem=999999999"]);
    assert_eq!(r.code, 1);
    assert!(r.stderr.contains("Slurm refused the job (sbatch)"), "{}", r.stderr);
    assert!(r.stderr.contains("Memory specification can not be satisfied"), "{}", r.stderr);
    eprintln!("slurm failure test: {:.1}s", t0.elapsed().as_secs_f64());
}

/// Needs no Slurm: without `sbatch` on PATH the run stops before it starts.
#[test]
fn missing_sbatch_is_a_clear_error() {
    let ws = Ws::new();
    ws.write("p.yaml", "stages:\n  a:\n    run: echo x > ${out}\n    outs: [a.txt]\n");
    let out = ws.cmd(&["run", "p.yaml", "--executor", "slurm"]).env("PATH", "/nonexistent").output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("`sbatch` is not on PATH"), "{stderr}");
    assert!(!ws.p("a.txt").exists());
}

/// The remesh stage (a built-in in the managed Python environment with pymeshlab) runs
/// on the node through `hangar exec-job`. The environment is the one tests/remesh.rs
/// shares under target/ (created here if that test has not run yet).
#[test]
fn remesh_stage_runs_through_slurm() {
    let Some(_one) = slurm_cluster() else { return };
    let t0 = Instant::now();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let envs = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("hangar-test-envs");
    let ws = Ws::new();
    std::fs::create_dir_all(ws.p("stages")).unwrap();
    for f in ["remesh.py", "requirements-remesh.txt"] {
        std::fs::copy(root.join("stages").join(f), ws.p("stages").join(f)).unwrap();
    }
    ws.write(
        "p.yaml",
        "params:\n  targets: [1.0]\ninputs:\n  meshes: { glob: \"in/*.obj\" }\nstages:\n  remesh:\n    foreach: meshes\n    \
         uses: remesh\n    env: { python: stages/requirements-remesh.txt }\n    \
         with: { mesh: \"${item}\", script: stages/remesh.py, targets: \"${params.targets}\" }\n    \
         outs: [\"out/${item.stem}/\"]\n    timeout: 10m\n",
    );
    ws.write("in/sphere.obj", &common::labelled_sphere(16));
    let mut args = vec!["run", "p.yaml", "--json"];
    args.extend_from_slice(&SLURM_ARGS);
    let out = ws.cmd(&args).env("HANGAR_ENV_DIR", &envs).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(json["jobs"]["ran"], 1, "{stdout}");
    let q: serde_json::Value = serde_json::from_str(&ws.read("out/sphere/sphere-r1.0.quality.json")).unwrap();
    assert!(q["quality"]["faces"].as_u64().unwrap() > 100, "{q}");
    let recs = records(&ws, json["run_id"].as_str().unwrap());
    let id = recs[0].1.as_deref().expect("the remesh job has a Slurm id");
    assert!(scontrol_job(id).contains("JobState=COMPLETED"), "{}", scontrol_job(id));
    eprintln!("slurm remesh test: {:.1}s", t0.elapsed().as_secs_f64());
}

/// Every task Slurm accounted for under array (or job) ids `bases` (sacct, slurmdbd).
fn sacct_tasks(bases: &[&str]) -> Vec<String> {
    let out = Command::new("sacct")
        .args(["-n", "-X", "-P", "-o", "JobID", &format!("--jobs={}", bases.join(","))])
        .output()
        .expect("sacct runs");
    String::from_utf8_lossy(&out.stdout).lines().map(|l| l.trim().to_string()).filter(|l| !l.is_empty()).collect()
}

/// A PATH entry whose `sbatch` counts its calls into `count` before running Slurm's.
fn counting_sbatch(ws: &Ws) -> (String, std::path::PathBuf) {
    let real =
        String::from_utf8(Command::new("sh").args(["-c", "command -v sbatch"]).output().unwrap().stdout).unwrap();
    let count = ws.p("sbatch-calls");
    ws.write("bin/sbatch", &format!("#!/bin/sh\necho call >> '{}'\nexec {} \"$@\"\n", count.display(), real.trim()));
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(ws.p("bin/sbatch"), std::fs::Permissions::from_mode(0o755)).unwrap();
    (format!("{}:{}", ws.p("bin").display(), std::env::var("PATH").unwrap_or_default()), count)
}

/// `data/item0.txt` .. `data/item<n-1>.txt`, each `item <i>`.
fn items(ws: &Ws, n: usize) {
    for i in 0..n {
        ws.write(&format!("data/item{i}.txt"), &format!("item {i}\n"));
    }
}

fn many(ws: &Ws, n: usize) {
    for i in 0..n {
        ws.write(&format!("data/item{i:03}.txt"), &format!("item {i}\n"));
    }
    write_fan_in(ws, "upper", "tr a-z A-Z < ${item} > ${out}");
}

#[test]
fn a_500_job_fanout_is_a_few_arrays() {
    let Some(_one) = slurm_cluster() else { return };
    let t0 = Instant::now();
    let ws = Ws::new();
    many(&ws, 500);
    let (path, count) = counting_sbatch(&ws);
    let mut args = vec!["run", "p.yaml", "--json"];
    args.extend_from_slice(&SLURM_ARGS);
    let out = ws.cmd(&args).env("PATH", &path).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(json["jobs"]["ran"], 501, "{stdout}");
    let calls = std::fs::read_to_string(&count).unwrap().lines().count();
    assert!(calls <= 5, "{calls} sbatch calls for 501 jobs");
    assert_eq!(json["cluster"]["submissions"].as_u64(), Some(calls as u64));
    // Slurm's own records: the upper jobs are tasks of at most four arrays, 500 in all.
    let recs = records(&ws, json["run_id"].as_str().unwrap());
    let mut bases: Vec<String> = recs
        .iter()
        .filter(|(job, _, _)| job.starts_with("upper["))
        .map(|(_, id, _)| id.as_deref().unwrap().split('_').next().unwrap().to_string())
        .collect();
    bases.sort();
    bases.dedup();
    assert!(bases.len() <= 4, "{bases:?}");
    let tasks = sacct_tasks(&bases.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(tasks.len(), 500, "Slurm ran each upper task once: {tasks:?}");
    // The outputs equal a local run's.
    let local = Ws::new();
    many(&local, 500);
    local.run_ok("p.yaml", &[]);
    assert_eq!(ws.read("out/total.txt"), local.read("out/total.txt"));
    for i in [0, 249, 499] {
        let f = format!("out/upper/item{i:03}.txt");
        assert_eq!(ws.read(&f), local.read(&f), "{f}");
    }
    eprintln!("slurm 500-job array test: {:.1}s, {calls} sbatch calls", t0.elapsed().as_secs_f64());
}

#[test]
fn a_failed_task_is_retried_alone() {
    let Some(_one) = slurm_cluster() else { return };
    let ws = Ws::new();
    items(&ws, 4);
    // item2 fails on its first attempt only; `hold` keeps 60 MB for two seconds (MaxRSS).
    ws.write(
        "p.yaml",
        r#"inputs:
  items: { glob: "data/*.txt" }
stages:
  upper:
    foreach: items
    retries: 1
    run: |
      if [ "${item.stem}" = item2 ] && [ ! -f first-try-done ]; then touch first-try-done; exit 4; fi
      tr a-z A-Z < ${item} > ${out}
    outs: ["out/upper/${item.stem}.txt"]
  hold:
    run: python3 -c "x = bytearray(60 << 20); import time; time.sleep(2.5)"; echo held > ${out}
    outs: [out/hold.txt]
"#,
    );
    let r = ws.run_ok("p.yaml", &SLURM_ARGS);
    assert_eq!(r.ran(), 5, "{}", r.stdout);
    assert_eq!(ws.read("out/upper/item2.txt"), "ITEM 2\n");
    let recs = records(&ws, r.json["run_id"].as_str().unwrap());
    let id_of = |job: &str| recs.iter().find(|(j, _, _)| j == job).unwrap().1.clone().unwrap();
    let first = id_of("upper[data/item0.txt]");
    let retried = id_of("upper[data/item2.txt]");
    let (fbase, rbase) = (first.split('_').next().unwrap(), retried.split('_').next().unwrap());
    assert_ne!(fbase, rbase, "the retry is a new submission");
    // The first array had four tasks; the retry's has the one that failed.
    assert_eq!(sacct_tasks(&[fbase]).len(), 4, "{:?}", sacct_tasks(&[fbase]));
    assert_eq!(sacct_tasks(&[rbase]), vec![format!("{rbase}_0")]);
    let rec = recs.iter().find(|(j, _, _)| j == "upper[data/item2.txt]").unwrap();
    assert_eq!(rec.1.as_deref(), Some(retried.as_str()));
    // sacct's figures: the failed first attempt is Slurm's business; the jobs that ran
    // are accounted, and the memory peak of `hold` is seen.
    let log = ws.hangar(&["log", "--json"]);
    let cluster = &log.json["runs"][0]["cluster"];
    assert_eq!(cluster["accounting"], "sacct", "{}", log.stdout);
    let hold = cluster["jobs"].as_array().unwrap().iter().find(|j| j["job"] == "hold").expect("hold is accounted");
    assert!(hold["max_rss_bytes"].as_u64().unwrap_or(0) > 40 << 20, "{hold}");
    assert!(hold["elapsed_s"].as_f64().unwrap() >= 2.0, "{hold}");
    assert!(cluster["stages"]["hold"]["cpu_hours"].as_f64().unwrap() > 0.0, "{cluster}");
}

#[test]
fn a_killed_orchestrator_is_reattached_not_resubmitted() {
    killed_orchestrator(false);
}

/// The orchestrator died after `sbatch` but before it recorded the id: the record's job
/// name finds the array.
#[test]
fn a_submission_without_its_id_is_found_by_name() {
    killed_orchestrator(true);
}

fn killed_orchestrator(forget_id: bool) {
    let Some(_one) = slurm_cluster() else { return };
    let t0 = Instant::now();
    let ws = Ws::new();
    items(&ws, 6);
    write_fan_in(&ws, "slow", "sleep 4; tr a-z A-Z < ${item} > ${out}");
    // Two tasks at a time, so some are pending and some running when the kill comes.
    let mut args = vec!["run", "p.yaml", "--slurm-array-limit", "2"];
    args.extend_from_slice(&SLURM_ARGS);
    let mut child = ws.spawn(&args);
    // Wait until the submission is recorded with its id, then SIGKILL the orchestrator.
    let ledger = hangar::cache::submissions::Ledger::new(&ws.p("cache"));
    let t = Instant::now();
    let sub = loop {
        if let Some(s) = ledger.load().into_iter().find(|s| s.cluster_id.is_some()) {
            break s;
        }
        assert!(t.elapsed().as_secs() < 30, "no submission was recorded");
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    std::thread::sleep(std::time::Duration::from_millis(1500));
    child.kill().unwrap();
    child.wait().unwrap();
    let array = sub.cluster_id.clone().unwrap();
    assert_eq!(sub.tasks.len(), 6);
    if forget_id {
        let mut first = sub.clone();
        first.cluster_id = None;
        ledger.record(&first).unwrap();
    }

    // status shows the dead run's jobs in flight, with their ids.
    if !forget_id {
        let st = ws.hangar(&["status", "p.yaml", "--json"]);
        let in_flight = st.json["cluster_jobs"].as_array().unwrap_or_else(|| panic!("{}", st.stdout));
        assert!(!in_flight.is_empty(), "{}", st.stdout);
        assert!(in_flight.iter().all(|j| j["executor_id"].as_str().unwrap().starts_with(&format!("{array}_"))));
    }

    let r = ws.run_ok("p.yaml", &SLURM_ARGS);
    assert_eq!(r.ran(), 7, "{}", r.stdout);
    assert_eq!(r.json["cluster"]["reattached"], 6, "{}", r.stdout);
    assert_eq!(r.json["cluster"]["submissions"], 1, "only `total` was submitted: {}", r.stdout);
    // Slurm ran each slow task once, under the first run's array.
    assert_eq!(sacct_tasks(&[&array]).len(), 6, "{:?}", sacct_tasks(&[&array]));
    let recs = records(&ws, r.json["run_id"].as_str().unwrap());
    for (job, id, _) in recs.iter().filter(|(j, _, _)| j.starts_with("slow[")) {
        assert!(id.as_deref().unwrap().starts_with(&format!("{array}_")), "{job} ran as {id:?}");
    }
    for i in 0..6 {
        assert_eq!(ws.read(&format!("out/slow/item{i}.txt")), format!("ITEM {i}\n"));
    }
    assert!(ledger.load().is_empty(), "every record was handed back: {:?}", ledger.load());
    let again = ws.run_ok("p.yaml", &SLURM_ARGS);
    assert_eq!(again.ran(), 0, "{}", again.stdout);
    eprintln!("slurm re-attach test (id forgotten: {forget_id}): {:.1}s", t0.elapsed().as_secs_f64());
}
