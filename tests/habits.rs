//! The habits of a DVC, Snakemake or git user (issue 36): the workspace is found from any
//! folder below it, an input glob that matches nothing is said, `hangar.lock` is meant
//! to be committed and a clone pulls by it, the read-only commands work beside a run,
//! and `log` and `--dry-run` speak to a person.

mod common;
use common::Ws;
use std::process::Command;
use std::time::{Duration, Instant};

const PIPE: &str = r#"
inputs:
  shapes: { glob: data/*.txt }
metrics: [out/m.json]
stages:
  count:
    foreach: shapes
    run: wc -c < ${item} > ${out}
    outs: ['out/count/${item.stem}.txt']
  total:
    deps: [count]
    run: |
      echo "{\"files\": $(cat ${deps} | wc -l)}" > ${out}
    outs: [out/m.json]
"#;

/// A workspace marked by `.hangar.yaml`, with the pipeline as `pipelines/default.yaml`.
fn marked() -> Ws {
    let ws = Ws::new();
    ws.write(".hangar.yaml", "# a hangar workspace\n");
    ws.write("pipelines/default.yaml", PIPE);
    ws.write("data/a.txt", "aaaa\n");
    ws.write("data/b.txt", "bb\n");
    ws
}

fn in_dir(ws: &Ws, dir: &str, args: &[&str]) -> common::Run {
    let out = ws.cmd(args).current_dir(ws.p(dir)).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let json = serde_json::from_str(stdout.trim()).unwrap_or(serde_json::Value::Null);
    common::Run { code: out.status.code().unwrap_or(-1), stdout, stderr, json }
}

/// Point 2: from a subfolder, every command works on the workspace above it (as git and
/// cargo find their root), a path argument is read from where the user is, and `-C`
/// starts the search elsewhere. No second workspace appears in the subfolder.
#[test]
fn the_workspace_is_found_from_any_folder_below_it() {
    let ws = marked();
    std::fs::create_dir_all(ws.p("data/deep/er")).unwrap();
    let r = in_dir(&ws, "data/deep/er", &["run", "../../../pipelines/default.yaml", "--json"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(r.json["stages"]["count"]["ran"], 2, "the aircraft glob is the workspace's: {}", r.stdout);
    assert!(ws.p("out/count/a.txt").is_file() && ws.p("cache").is_dir() && ws.p("hangar.lock").is_file());
    assert!(!ws.p("data/deep/er/cache").exists() && !ws.p("data/deep/er/hangar.lock").exists());
    // The default pipeline, from the output folder.
    let s = in_dir(&ws, "out/count", &["status", "--json"]);
    assert_eq!((s.code, s.json["up_to_date"].as_bool()), (0, Some(true)), "{}{}", s.stdout, s.stderr);
    for args in [&["log"][..], &["dag"], &["compare"]] {
        let r = in_dir(&ws, "out", args);
        assert_eq!(r.code, 0, "{args:?}: {}", r.stderr);
    }
    // `-C DIR` is "as if started in DIR".
    let elsewhere = tempfile::tempdir().unwrap();
    let out = ws
        .cmd(&["-C", ws.p("data/deep").to_str().unwrap(), "status", "--json"])
        .current_dir(elsewhere.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // A workspace inside another starts with its own marker.
    ws.write("inner/.hangar.yaml", "");
    ws.write("inner/q.yaml", "stages:\n  z:\n    run: echo z > ${out}\n    outs: [z.txt]\n");
    let r = in_dir(&ws, "inner", &["run", "q.yaml", "--json"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(ws.p("inner/z.txt").is_file() && ws.p("inner/cache").is_dir() && !ws.p("z.txt").exists());
}

/// Point 2: an input glob that matches nothing is a warning naming the set and the stage
/// (the run went on and failed far away before).
#[test]
fn an_input_glob_matching_nothing_is_a_warning() {
    let ws = marked();
    ws.write("pipelines/default.yaml", &PIPE.replace("data/*.txt", "data/*.vsp3"));
    let r = ws.hangar(&["run"]);
    assert!(
        r.stderr.contains("warning: input set `shapes` (data/*.vsp3) matches no file under")
            && r.stderr.contains("stage `count` has no jobs"),
        "{}",
        r.stderr
    );
}

fn git(dir: &std::path::Path, args: &[&str]) {
    let out = Command::new("git")
        .args(["-c", "user.name=lab", "-c", "user.email=lab@example.org", "-c", "init.defaultBranch=main"])
        .args(args)
        .current_dir(dir)
        .env("GIT_CONFIG_NOSYSTEM", "1")
        .env("HOME", dir)
        .output()
        .expect("git runs");
    assert!(out.status.success(), "git {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// Point 5: `hangar.lock` is meant to be committed (the project's own .gitignore does not
/// hide it, nor does any that hangar writes), and `git clone && hangar pull` in a fresh
/// clone restores the lock's outputs byte for byte.
#[test]
fn a_committed_lock_is_what_a_fresh_clone_pulls_by() {
    let ignore = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/.gitignore")).unwrap();
    assert!(!ignore.lines().any(|l| l.trim_start_matches('/') == "hangar.lock"), "{ignore}");
    let ws = marked();
    let remote = tempfile::tempdir().unwrap();
    let url = format!("file://{}", remote.path().display());
    ws.run_ok("pipelines/default.yaml", &[]);
    let push = ws.hangar(&["push", "--remote", &url]);
    assert_eq!(push.code, 0, "{}", push.stderr);
    ws.write(".gitignore", "/cache\n/out\n");
    git(ws.path(), &["init", "-q"]);
    git(ws.path(), &["add", "-A"]);
    git(ws.path(), &["commit", "-qm", "pipeline and lock"]);
    let listed = Command::new("git").args(["ls-files"]).current_dir(ws.path()).output().unwrap();
    let listed = String::from_utf8_lossy(&listed.stdout);
    assert!(listed.lines().any(|l| l == "hangar.lock"), "the lock is committed: {listed}");
    assert!(!listed.contains("cache/"), "hangar writes no file git would take from the cache: {listed}");

    let clones = tempfile::tempdir().unwrap();
    let clone = clones.path().join("lab");
    git(clones.path(), &["clone", "-q", ws.path().to_str().unwrap(), "lab"]);
    assert!(!clone.join("out").exists());
    let out = ws.cmd(&["pull", "--remote", &url]).current_dir(&clone).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for f in ["out/count/a.txt", "out/count/b.txt", "out/m.json"] {
        assert_eq!(std::fs::read(clone.join(f)).unwrap(), std::fs::read(ws.p(f)).unwrap(), "{f}");
    }
    let st = ws.cmd(&["status", "--json"]).current_dir(&clone).output().unwrap();
    let st: serde_json::Value = serde_json::from_slice(&st.stdout).unwrap();
    assert_eq!(st["up_to_date"], true, "nothing to run after the pull: {st}");
}

/// Point 6: `status`, `log`, `dag`, `compare` and `report` work beside a run that holds
/// the cache (reading a copy of its index; `dag` does not read it), and the run is not disturbed: it completes,
/// its record is stored, and `verify` finds the store intact.
#[test]
fn read_only_commands_work_beside_a_running_run() {
    let ws = marked();
    ws.run_ok("pipelines/default.yaml", &["--name", "first"]);
    ws.write("data/c.txt", "c\n");
    ws.write("pipelines/default.yaml", &PIPE.replace("run: wc -c < ${item}", "run: sleep 4 && wc -c < ${item}"));
    let mut run = ws.spawn(&["run", "--jobs", "1"]);
    // Until the run holds the cache (its first job then sleeps 4 s, three of them).
    let held = |r: &common::Run| r.stderr.contains("a run holds the cache");
    let t = Instant::now();
    while !held(&ws.hangar(&["log"])) && t.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let t0 = Instant::now();
    for args in
        [&["status", "--json"][..], &["log", "--json"], &["dag"], &["compare", "--json"], &["report", "-o", "rep"]]
    {
        let r = ws.hangar(args);
        assert_eq!(r.code, 0, "{args:?} beside a run: {}{}", r.stdout, r.stderr);
        // `dag` plans from the pipeline file alone: it never opens the cache.
        assert_eq!(held(&r), args[0] != "dag", "{args:?}: {}", r.stderr);
    }
    let st = ws.hangar(&["status", "--json"]);
    assert_eq!(st.json["up_to_date"], false, "the snapshot shows what is not done yet: {}", st.stdout);
    assert!(run.try_wait().unwrap().is_none(), "every command was done while the run went on ({:?})", t0.elapsed());
    assert!(run.wait().unwrap().success(), "the run was not disturbed");
    let log = ws.hangar(&["log", "--json"]);
    assert_eq!(log.json["runs"].as_array().unwrap().len(), 2, "{}", log.stdout);
    let v = ws.hangar(&["verify", "--json"]);
    assert_eq!(v.json["ok"], true, "{}", v.stdout);
    assert!(ws.hangar(&["status", "--json"]).json["up_to_date"] == true);
}

/// Point 7: `log` says what kind each run was, folds unnamed no-op runs, and an
/// interrupted or failed run shows no metrics a previous run left in the workspace.
#[test]
fn log_names_the_kind_of_each_run_and_never_inherits_metrics() {
    let ws = marked();
    ws.run_ok("pipelines/default.yaml", &[]);
    for _ in 0..3 {
        ws.run_ok("pipelines/default.yaml", &[]);
    }
    ws.run_ok("pipelines/default.yaml", &["--name", "kept"]);
    ws.write("data/c.txt", "c\n");
    ws.write("pipelines/default.yaml", &PIPE.replace("echo \"{", "exit 3; echo \"{"));
    let failed = ws.hangar(&["run", "--json"]);
    assert_eq!(failed.code, 1, "{}", failed.stderr);
    let why = failed.json["metrics"]["out/m.json"]["error"].as_str().unwrap_or_default();
    assert!(why.contains("not made by this run: job `total` failed"), "{}", failed.stdout);
    assert!(ws.p("out/m.json").is_file(), "the previous run's file is still there");

    let log = ws.hangar(&["log"]);
    let lines: Vec<&str> = log.stdout.lines().filter(|l| !l.starts_with("    ")).collect();
    let kinds: Vec<&str> = lines.iter().map(|l| l.split_whitespace().nth(1).unwrap()).collect();
    assert_eq!(kinds, ["failed", "no-op", "no-op", "ran"], "{}", log.stdout);
    assert!(lines[2].contains("(3 runs back to "), "unnamed no-ops in a row are one line: {}", log.stdout);
    assert!(log.stdout.contains("    name kept"), "a named no-op keeps its line: {}", log.stdout);
    let all = ws.hangar(&["log", "--all"]);
    assert_eq!(all.stdout.lines().filter(|l| l.contains(" no-op ")).count(), 4, "{}", all.stdout);
    let json = ws.hangar(&["log", "--json"]);
    assert_eq!(json.json["runs"][0]["kind"], "failed");
}

/// Point 7: `--dry-run` shows what each job would run, and the count of jobs not known
/// until upstream runs.
#[test]
fn a_dry_run_shows_the_commands_and_the_jobs_it_cannot_count_yet() {
    let ws = marked();
    ws.write(
        "pipelines/default.yaml",
        "stages:\n  make:\n    run: mkdir -p ${out} && echo 1 > ${out}/x.txt && echo 2 > ${out}/y.txt\n    outs: [gen/]\n  each:\n    foreach: { stage: make, glob: \"*.txt\" }\n    run: cat ${in} > ${out}\n    outs: ['each/${item.stem}.txt']\n",
    );
    let dry = ws.hangar(&["run", "--dry-run"]);
    assert_eq!(dry.code, 0, "{}", dry.stderr);
    assert!(
        dry.stdout.contains("  would run make: never run\n      mkdir -p gen && echo 1 > gen/x.txt"),
        "{}",
        dry.stdout
    );
    assert!(dry.stdout.contains("each: jobs known once its upstream has run\n"), "{}", dry.stdout);
    assert!(
        dry.stdout.contains("dry run: 1 of 1 job(s) would run, and the jobs of 1 stage(s) that upstream jobs make"),
        "{}",
        dry.stdout
    );
    ws.run_ok("pipelines/default.yaml", &[]);
    ws.write("pipelines/default.yaml", &ws.read("pipelines/default.yaml").replace("echo 2", "echo 3"));
    let dry = ws.hangar(&["run", "--dry-run"]);
    assert!(
        dry.stdout.contains("each: jobs known once its upstream has run (2 job(s) the last time)"),
        "{}",
        dry.stdout
    );
}
