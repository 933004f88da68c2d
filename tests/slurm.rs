//! The Slurm executor against a real Slurm controller and daemon (`.ci/slurm-up.sh` starts
//! a one-node cluster on localhost). Runs when `HANGAR_TEST_SLURM` is set; without it the
//! Slurm tests print a loud skip note, and fail when `CI` is set (CI must run them).
//!
//! Slurm's records are checked with `scontrol show job <id>` (no slurmdbd here, so no
//! `sacct`): slurm-up.sh sets MinJobAge=600, so finished jobs stay visible for 10 minutes.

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

fn fanout(ws: &Ws) {
    for i in 0..4 {
        ws.write(&format!("data/item{i}.txt"), &format!("line one of {i}\nline two\n"));
    }
    ws.write(
        "p.yaml",
        r#"inputs:
  items: { glob: "data/*.txt" }
stages:
  upper:
    foreach: items
    run: tr a-z A-Z < ${item} > ${out}; echo "ran on $(hostname) as $SLURM_JOB_ID"
    outs: ["out/upper/${item.stem}.txt"]
  total:
    deps: [upper]
    uses: concat
    outs: [out/total.txt]
"#,
    );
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
    for kv in cache.jobs.iter() {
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
    if !slurm_enabled() {
        return;
    }
    let _one = SLURM.lock().unwrap_or_else(|e| e.into_inner());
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
        assert!(id.chars().all(|c| c.is_ascii_digit()), "{id}");
        assert!(!host.is_empty());
        let info = scontrol_job(id);
        assert!(info.contains("JobState=COMPLETED"), "Slurm job {id} ({job}):\n{info}");
        assert!(info.contains(&format!("JobName=hangar:{job}")), "Slurm job {id} is not {job}:\n{info}");
        ids.insert(id.to_string());
    }
    assert_eq!(ids.len(), 5, "each job is its own Slurm job: {recs:?}");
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
    if !slurm_enabled() {
        return;
    }
    let _one = SLURM.lock().unwrap_or_else(|e| e.into_inner());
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
    if !slurm_enabled() {
        return;
    }
    let _one = SLURM.lock().unwrap_or_else(|e| e.into_inner());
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
