//! The second red-team round (issue 33), one test per class it found: a command never
//! destroys what it did not make, an input edited mid-job never enters the cache, and no
//! signal, full disk, hostile remote or closed stream leaves the workspace worse. Each test
//! names its class; the issue's note maps rows to tests.

mod common;

use common::{chain_ws, temporaries, SmallDisk, Ws};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Every file under `dir` (relative, sorted), `cache/` left out.
fn files(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
            if rel == "cache" {
                continue;
            }
            if e.file_type().unwrap().is_dir() {
                stack.push(p);
            } else {
                out.push(rel);
            }
        }
    }
    out.sort();
    out
}

/// Waits for `child` at most `limit`; kills it and fails past that.
fn wait_within(child: &mut std::process::Child, limit: Duration, what: &str) -> std::process::ExitStatus {
    let t = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if t.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what}: still running after {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A child that is killed (and reaped) when dropped: a test that fails while its hangar
/// runs must not leave it training for ever beside the rest of the suite.
struct Reaped(std::process::Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn signal(child: &std::process::Child, sig: i32) {
    // SAFETY: plain syscall on a pid this test started.
    unsafe { libc::kill(child.id() as i32, sig) };
}

// Row 1 (data loss): `report -o .` deleted the whole workspace.
#[test]
fn ownership_report_never_replaces_a_folder_it_did_not_make() {
    let ws = chain_ws();
    ws.run_ok("p.yaml", &[]);
    let before = files(ws.path());
    for out in [".", "..", "./build/..", "build"] {
        let r = ws.hangar(&["report", "p.yaml", "-o", out]);
        assert_eq!(r.code, 2, "report -o {out} must be refused:\n{}{}", r.stdout, r.stderr);
        assert!(r.stderr.contains("hangar did not write") || r.stderr.contains("must not contain"), "{}", r.stderr);
        assert_eq!(files(ws.path()), before, "report -o {out} changed the workspace");
    }
    assert!(ws.p("p.yaml").is_file() && ws.p("in.txt").is_file());
    // A new folder is fine, and so is replacing the report hangar wrote there...
    assert_eq!(ws.hangar(&["report", "p.yaml", "-o", "report"]).code, 0);
    assert_eq!(ws.hangar(&["report", "p.yaml", "-o", "report"]).code, 0);
    // ...until the user puts a file of theirs into it.
    ws.write("report/notes.txt", "mine\n");
    let r = ws.hangar(&["report", "p.yaml", "-o", "report"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("notes.txt"), "{}", r.stderr);
    assert_eq!(ws.read("report/notes.txt"), "mine\n");
}

// Row 1, the other output flags: a folder of the user's is never written into.
#[test]
fn ownership_domain_commands_write_only_into_their_own_folders() {
    let ws = Ws::new();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    ws.write("mine/keep.txt", "mine\n");
    let aircraft = root.join("examples/aircraft/canard.yaml");
    let spec = root.join("examples/specs/aircraft.yaml");
    let variants = |out: &str| {
        ws.hangar(&[
            "variants",
            aircraft.to_str().unwrap(),
            "--spec",
            spec.to_str().unwrap(),
            "--count",
            "0",
            "--density",
            "0.25",
            "--out",
            out,
        ])
    };
    let r = variants("mine");
    assert_eq!(r.code, 2, "{}{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("keep.txt"), "{}", r.stderr);
    assert_eq!(files(&ws.p("mine")), ["keep.txt"]);
    assert_eq!(variants("v").code, 0);
    assert_eq!(variants("v").code, 0, "hangar's own folder takes its files again");
}

// Row 2, run time: a job's out over a file of the user's (no load-time rule can know it:
// `q.yaml` writes `p.yaml`, another pipeline's file) fails the job; hangar's own outputs
// stay replaceable when its cache is new or gone (`hangar.lock` lists them).
#[test]
fn ownership_a_job_never_replaces_a_file_hangar_did_not_make() {
    let ws = chain_ws();
    ws.write("q.yaml", "stages:\n  s:\n    run: echo x > ${out}\n    outs: [p.yaml]\n");
    let pipeline = ws.read("p.yaml");
    let r = ws.hangar(&["run", "q.yaml"]);
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("would replace `p.yaml`, which hangar did not make"), "{}", r.stderr);
    assert_eq!(ws.read("p.yaml"), pipeline);
    std::fs::remove_file(ws.p("q.yaml")).unwrap();
    // A folder out over a folder holding a file of the user's.
    ws.write("build/notes.txt", "mine\n");
    ws.write("r.yaml", "stages:\n  s:\n    run: mkdir -p ${out}; echo x > ${out}/x\n    outs: [build/]\n");
    let r = ws.hangar(&["run", "r.yaml"]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(r.stderr.contains("`build/notes.txt`, which hangar did not make"), "{}", r.stderr);
    assert_eq!(ws.read("build/notes.txt"), "mine\n");
    std::fs::remove_file(ws.p("r.yaml")).unwrap();
    std::fs::remove_file(ws.p("build/notes.txt")).unwrap();
    // Hangar's outputs with the cache deleted, or another cache: `hangar.lock` vouches.
    ws.run_ok("p.yaml", &[]);
    std::fs::remove_dir_all(ws.p("cache")).unwrap();
    ws.write("in.txt", "again\n");
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 2);
    assert_eq!(ws.read("build/b.txt"), "AGAIN\nAGAIN\n");
    ws.write("in.txt", "third\n");
    assert_eq!(ws.run_ok("p.yaml", &["--cache-dir", "other"]).ran(), 2);
    assert_eq!(ws.read("build/b.txt"), "THIRD\nTHIRD\n");
}

// Row 2 (data loss): an out over a folder of inputs replaced the inputs.
#[test]
fn ownership_an_out_over_inputs_or_workspace_state_is_a_load_error() {
    let ws = Ws::new();
    ws.write("in/a.txt", "a\n");
    let cases = [
        ("inputs:\n  i: { glob: \"in/*.txt\" }\nstages:\n  s:\n    foreach: i\n    run: cat ${item} > ${out}/x\n    outs: [\"in/\"]\n", "in/*.txt"),
        ("inputs:\n  i: { files: [in/a.txt] }\nstages:\n  s:\n    foreach: i\n    run: cp ${item} ${out}\n    outs: [\"in/${item.name}\"]\n", "in/a.txt"),
        ("stages:\n  s:\n    run: echo x > ${out}\n    outs: [p.yaml]\n", "pipeline file"),
        ("stages:\n  s:\n    run: mkdir -p ${out}\n    outs: [\".git/hooks/\"]\n", "version control"),
        ("stages:\n  s:\n    run: mkdir -p ${out}\n    outs: [\"./\"]\n", "workspace itself"),
        ("stages:\n  s:\n    run: echo x > ${out}\n    outs: [hangar.lock]\n", "hangar file"),
    ];
    for (pipeline, names) in cases {
        ws.write("p.yaml", pipeline);
        let r = ws.hangar(&["run", "p.yaml"]);
        assert_eq!(r.code, 2, "{pipeline}\n{}{}", r.stdout, r.stderr);
        assert!(r.stderr.contains("outs[0]") && r.stderr.contains(names), "{pipeline}\n{}", r.stderr);
        assert_eq!(ws.read("in/a.txt"), "a\n");
        assert_eq!(ws.read("p.yaml"), pipeline);
    }
}

// Row 3 (data loss, cache): a snapshot sled left half-written on a full disk made every
// later command fail "Read corrupted data", and the help said to delete the index.
#[test]
fn full_disk_a_torn_index_snapshot_is_swept_and_every_entry_kept() {
    let ws = chain_ws();
    ws.run_ok("p.yaml", &[]);
    let torn = ws.p("cache/index/snap.00000000DEADBEEF.generating");
    std::fs::write(&torn, b"").unwrap();
    // `log` reads a copy of the index, which never takes a `*.generating` file in.
    let log = ws.hangar(&["log", "--json"]);
    assert_eq!(log.code, 0, "{}", log.stderr);
    assert_eq!(log.json["runs"].as_array().map(Vec::len), Some(1), "{}", log.stdout);
    // `verify` takes the cache and opens the index: it sweeps the leftover first.
    assert_eq!(ws.hangar(&["verify"]).code, 0);
    assert!(!torn.exists());
    std::fs::write(&torn, b"").unwrap();
    ws.write("in.txt", "again\n");
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 2, "{}", r.stdout);
    ws.write("in.txt", "hello\n");
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 0, "every cached job is still there:\n{}", r.stdout);
}

// Row 3 on a real full disk: the cache stays readable and nothing is lost.
#[test]
fn full_disk_every_command_fails_cleanly_and_recovers() {
    let Some(disk) = SmallDisk::new("4m") else {
        eprintln!("skipped: mounting a tmpfs needs root (CI runs as root)");
        return;
    };
    let ws = disk.dir.path().join("w");
    std::fs::create_dir(&ws).unwrap();
    std::fs::write(ws.join("in.txt"), "x\n").unwrap();
    std::fs::write(
        ws.join("p.yaml"),
        "stages:\n  a:\n    deps: [in.txt]\n    run: cp in.txt ${out}\n    outs: [a.txt]\n",
    )
    .unwrap();
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_hangar"))
            .current_dir(&ws)
            .args(args)
            .env_remove("HANGAR_CACHE")
            .output()
            .unwrap()
    };
    assert!(run(&["run", "p.yaml"]).status.success());
    // Fill what is left, then try every command that writes.
    let filler = disk.dir.path().join("filler");
    let _ = Command::new("sh").arg("-c").arg(format!("cat /dev/zero > {}", filler.display())).status();
    std::fs::write(ws.join("in.txt"), "y\n").unwrap_or(());
    for args in [&["run", "p.yaml"][..], &["gc"], &["status", "p.yaml"], &["log"]] {
        let r = run(args);
        assert_ne!(r.status.code(), Some(101), "{args:?} panicked: {}", String::from_utf8_lossy(&r.stderr));
        let said = String::from_utf8_lossy(&r.stderr);
        assert!(!said.contains("forgets all cached jobs") && !said.contains("delete"), "{args:?}: {said}");
    }
    std::fs::remove_file(&filler).unwrap();
    let r = run(&["run", "p.yaml", "--json"]);
    assert!(r.status.success(), "after space returns the cache works: {}", String::from_utf8_lossy(&r.stderr));
    assert!(run(&["verify"]).status.success());
}

// Row 4 (wrong result): an input edited while its job ran was recorded under the old key.
#[test]
fn inputs_an_input_edited_while_its_job_runs_is_never_cached() {
    let ws = Ws::new();
    ws.write("in.txt", "old\n");
    // The edit falls inside the job: the job makes it (once, while `edit` exists, a file
    // no key names) before it reads its input, as an editor saving mid-run would.
    ws.write("edit", "");
    ws.write(
        "p.yaml",
        "stages:\n  a:\n    deps: [in.txt]\n    run: 'if [ -e edit ]; then rm edit; echo new > in.txt; fi; cat in.txt > ${out}'\n    outs: [a.txt]\n",
    );
    let r = ws.hangar(&["run", "p.yaml"]);
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("input `in.txt` changed while the job ran"), "{}", r.stderr);
    assert!(!ws.p("a.txt").exists(), "nothing of the job was published");
    // The old content back: the job runs again (nothing was cached under its key).
    ws.write("in.txt", "old\n");
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 1);
    assert_eq!(ws.read("a.txt"), "old\n");
}

// Row 4, the second half: two runs with different caches on one workspace.
#[test]
fn inputs_one_workspace_is_held_by_one_run_whatever_its_cache() {
    let ws = Ws::new();
    ws.write("p.yaml", "stages:\n  a:\n    run: 'touch started; sleep 5; echo a > ${out}'\n    outs: [a.txt]\n");
    let mut first = Reaped(ws.spawn(&["--cache-dir", "c1", "run", "p.yaml"]));
    ws.wait_for("started");
    let r = ws.hangar(&["--cache-dir", "c2", "run", "p.yaml"]);
    assert_eq!(r.code, 2, "{}{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("workspace") && r.stderr.contains("in use"), "{}", r.stderr);
    signal(&first.0, libc::SIGTERM);
    wait_within(&mut first.0, Duration::from_secs(10), "the first run");
}

/// A workspace pushed to a fresh `file://` remote; returns the remote's folder.
fn pushed(ws: &Ws) -> tempfile::TempDir {
    let remote = tempfile::tempdir().unwrap();
    let url = format!("file://{}", remote.path().display());
    ws.run_ok("p.yaml", &["--remote", &url, "--remote-mode", "write"]);
    remote
}

fn records(remote: &Path) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(remote.join("v1/records")).unwrap().flatten().map(|e| e.path()).collect();
    v.sort();
    v
}

// Row 5 (security): a remote record naming `p.yaml` or `.git/` was placed by `pull`.
#[test]
fn remote_a_hostile_record_places_nothing_and_never_enters_the_index() {
    let ws = chain_ws();
    std::fs::create_dir_all(ws.p(".git")).unwrap();
    ws.write(".git/HEAD", "ref: refs/heads/main\n");
    let remote = pushed(&ws);
    let url = format!("file://{}", remote.path().display());
    // Every record now claims the pipeline file (or `.git/HEAD`) with job a's bytes.
    for (i, rec) in records(remote.path()).iter().enumerate() {
        let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(rec).unwrap()).unwrap();
        let target = if i == 0 { "p.yaml" } else { ".git/HEAD" };
        v["record"]["outs"] = serde_json::json!([target]);
        v["record"]["outputs"][0]["path"] = serde_json::json!(target);
        std::fs::write(rec, serde_json::to_vec(&v).unwrap()).unwrap();
    }
    // A fresh clone of the workspace (pipeline, inputs, lock), no cache.
    let clone = Ws::new();
    for f in ["p.yaml", "in.txt", "hangar.lock", ".git/HEAD"] {
        std::fs::create_dir_all(clone.p(f).parent().unwrap()).unwrap();
        std::fs::copy(ws.p(f), clone.p(f)).unwrap();
    }
    let (pipeline, head) = (clone.read("p.yaml"), clone.read(".git/HEAD"));
    let r = clone.hangar(&["pull", "p.yaml", "--remote", &url]);
    assert_ne!(r.code, 0, "damaged entries are reported: {}{}", r.stdout, r.stderr);
    assert_eq!(clone.read("p.yaml"), pipeline);
    assert_eq!(clone.read(".git/HEAD"), head);
    // A run with the remote asked: the records are refused too, the jobs run here.
    let r = clone.run_ok("p.yaml", &["--remote", &url]);
    assert_eq!(r.ran(), 2, "{}", r.stdout);
    assert_eq!(clone.read("p.yaml"), pipeline);
    assert_eq!(clone.read(".git/HEAD"), head);
}

// Row 5, the journal: a crafted line is skipped at replay.
#[test]
fn remote_a_crafted_journal_line_never_enters_the_index() {
    let ws = chain_ws();
    ws.run_ok("p.yaml", &[]);
    std::fs::create_dir_all(ws.p(".git")).unwrap();
    ws.write(".git/HEAD", "ref: refs/heads/main\n");
    let lock: serde_json::Value = serde_json::from_str(&ws.read("hangar.lock")).unwrap();
    let job = &lock["p.yaml"]["stages"]["a"]["a"];
    let (key, hash) = (job["key"].as_str().unwrap(), job["outputs"]["build/a.txt"].as_str().unwrap());
    let line = serde_json::json!({
        "key": key,
        "record": { "stage": "a", "job": "a", "outs": [".git/HEAD"],
            "outputs": [{ "path": ".git/HEAD", "hash": hash, "size": 6, "exec": false }],
            "run": { "run_id": "x", "started_ms": 0, "ended_ms": 0, "exit_code": 0, "host": "h", "attempts": 1, "log_out": "", "log_err": "" } },
    });
    std::fs::write(ws.p("cache/journal"), format!("{line}\n")).unwrap();
    std::fs::remove_file(ws.p("build/a.txt")).unwrap();
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(ws.read(".git/HEAD"), "ref: refs/heads/main\n", "{}", r.stdout);
    assert_eq!(ws.read("build/a.txt"), "HELLO\n");
}

// Row 6 (security): run names with terminal escapes were printed raw.
#[test]
fn terminal_names_from_users_never_reach_the_terminal_raw() {
    let ws = chain_ws();
    ws.run_ok("p.yaml", &["--name", "alpha\u{1b}]0;pwned\u{7}\u{1b}[2J"]);
    ws.run_ok("p.yaml", &["--name", "beta\r\u{9b}31m"]);
    for args in [&["log"][..], &["compare"], &["log", "--json"], &["compare", "--json"]] {
        let r = ws.hangar(args);
        assert_eq!(r.code, 0, "{args:?}: {}", r.stderr);
        for bad in ['\u{1b}', '\u{7}', '\r', '\u{9b}'] {
            assert!(!r.stdout.contains(bad) && !r.stderr.contains(bad), "{args:?} printed {bad:?}: {:?}", r.stdout);
        }
    }
    assert!(ws.hangar(&["log"]).stdout.contains("alpha\\u{1b}]0;pwned"));
}

// Row 7 (security): a password in the S3 endpoint was printed and stored.
#[test]
fn credentials_in_an_endpoint_are_never_printed_or_stored() {
    let ws = chain_ws();
    let r = ws
        .cmd(&["run", "p.yaml", "--json", "--remote", "s3://bucket/prefix"])
        .env("AWS_ENDPOINT_URL", "http://GKuser:s3cr3tpass@127.0.0.1:9")
        .env("AWS_ACCESS_KEY_ID", "GKuser")
        .env("AWS_SECRET_ACCESS_KEY", "s3cr3tpass")
        .env("AWS_REGION", "garage")
        .output()
        .unwrap();
    let (out, err) = (String::from_utf8_lossy(&r.stdout), String::from_utf8_lossy(&r.stderr));
    assert!(r.status.success(), "the remote never decides a run: {err}");
    assert!(!out.contains("s3cr3tpass") && !err.contains("s3cr3tpass"), "{out}\n{err}");
    let log = ws.hangar(&["log", "--json"]);
    assert!(log.stdout.contains("s3://bucket"), "the run record names its remote: {}", log.stdout);
    assert!(!log.stdout.contains("s3cr3tpass"), "{}", log.stdout);
}

// Row 8 (hang): a FIFO in a file:// remote hung `run` and `pull` for ever.
#[test]
fn remote_a_fifo_in_a_file_remote_never_hangs() {
    let ws = chain_ws();
    let remote = pushed(&ws);
    let url = format!("file://{}", remote.path().display());
    for rec in records(remote.path()) {
        std::fs::remove_file(&rec).unwrap();
        let ok = Command::new("mkfifo").arg(&rec).status().unwrap();
        assert!(ok.success());
    }
    let clone = Ws::new();
    for f in ["p.yaml", "in.txt", "hangar.lock"] {
        std::fs::copy(ws.p(f), clone.p(f)).unwrap();
    }
    let mut pull = Reaped(clone.spawn(&["pull", "p.yaml", "--remote", &url]));
    let s = wait_within(&mut pull.0, Duration::from_secs(20), "pull from a remote with FIFOs");
    assert_ne!(s.code(), Some(0), "the entries are damaged, not pulled");
    let mut run = Reaped(clone.spawn(&["run", "p.yaml", "--remote", &url]));
    let s = wait_within(&mut run.0, Duration::from_secs(20), "run with a remote with FIFOs");
    assert_eq!(s.code(), Some(0));
    assert_eq!(clone.read("build/b.txt"), "HELLO\nHELLO\n");
}

/// A pipeline whose one job is a long training (a built-in running in-process).
fn training_ws() -> Ws {
    let ws = Ws::new();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    common::copy_tree(&root.join("examples/aircraft"), &ws.p("examples/aircraft"));
    common::copy_tree(&root.join("examples/specs"), &ws.p("examples/specs"));
    ws.write(
        "p.yaml",
        "inputs:\n  aircraft: { glob: \"examples/aircraft/*.yaml\" }\nstages:\n  variants:\n    foreach: aircraft\n    uses: variants\n    \
         with: { aircraft: \"${item}\", spec: examples/specs/aircraft.yaml, count: 1, seed: 1, density: 0.25 }\n    \
         outs: [\"build/variants/${item.stem}/\"]\n  train:\n    deps: [variants]\n    uses: train\n    \
         with: { holdout: [turboprop], preset: small, epochs: 100000, seed: 1 }\n    outs: [build/model/]\n",
    );
    ws
}

/// Waits until the run's training job has started (its log says so).
fn wait_for_training(ws: &Ws) {
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(120) {
        // cache/logs/<run>/train/<n>.out
        let logs = ws.p("cache/logs");
        let started = std::fs::read_dir(&logs).into_iter().flatten().flatten().any(|run| {
            std::fs::read_dir(run.path().join("train"))
                .into_iter()
                .flatten()
                .flatten()
                .any(|f| std::fs::read_to_string(f.path()).is_ok_and(|s| s.contains("training")))
        });
        if started {
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("the training never started");
}

// Row 9 (hang): ^C or SIGTERM during an in-process built-in was ignored until it ended.
#[test]
fn signals_stop_an_in_process_training_within_two_seconds() {
    let ws = training_ws();
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // Only this run's training log may say it started.
        let _ = std::fs::remove_dir_all(ws.p("cache/logs"));
        let mut run = Reaped(ws.cmd(&["run", "p.yaml"]).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap());
        wait_for_training(&ws);
        let t = Instant::now();
        signal(&run.0, sig);
        let s = wait_within(&mut run.0, Duration::from_secs(10), "a run after a signal");
        assert!(t.elapsed() < Duration::from_secs(3), "signal {sig}: stopped after {:?}", t.elapsed());
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(s.code(), Some(130), "signal {sig}: {:?}", s.signal());
        // The lock is released and what finished stays published.
        let st = ws.hangar(&["status", "p.yaml", "--json"]);
        assert_eq!(st.code, 0, "{}", st.stderr);
        assert!(ws.p("build/variants/canard").is_dir());
    }
}

// Row 9, the second signal: a job that ignores the first is killed at the second.
#[test]
fn signals_a_second_interrupt_kills_at_once() {
    let ws = Ws::new();
    ws.write(
        "p.yaml",
        "stages:\n  a:\n    run: \"trap '' TERM INT; touch started; sleep 30; echo x > ${out}\"\n    outs: [a.txt]\n",
    );
    let mut run = Reaped(ws.cmd(&["run", "p.yaml"]).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap());
    ws.wait_for("started");
    std::thread::sleep(Duration::from_millis(100));
    let t = Instant::now();
    signal(&run.0, libc::SIGINT);
    std::thread::sleep(Duration::from_millis(300));
    assert!(run.0.try_wait().unwrap().is_none(), "the job ignores the first signal");
    signal(&run.0, libc::SIGINT);
    let s = wait_within(&mut run.0, Duration::from_secs(5), "a run after two interrupts");
    assert!(t.elapsed() < Duration::from_secs(3), "{:?}", t.elapsed());
    assert_eq!(s.code(), Some(130));
    assert!(!ws.p("a.txt").exists());
}

/// Runs `script` in bash in `ws` with the binary as `$H`; returns its exit code.
fn bash(ws: &Ws, script: &str) -> i32 {
    Command::new("bash")
        .arg("-c")
        .arg(script)
        .current_dir(ws.path())
        .env("H", env!("CARGO_BIN_EXE_hangar"))
        .env_remove("HANGAR_CACHE")
        .status()
        .unwrap()
        .code()
        .unwrap_or(-1)
}

// Row 10 (crash): a closed or full stderr panicked every command and stopped the run.
#[test]
fn streams_a_closed_or_full_stderr_never_stops_a_run() {
    let ws = Ws::new();
    let mut p = String::from("stages:\n");
    for i in 0..6 {
        p.push_str(&format!("  s{i}:\n    run: echo {i} > ${{out}}; echo noise >&2\n    outs: [o/{i}.txt]\n"));
    }
    ws.write("p.yaml", &p);
    let code = bash(&ws, "\"$H\" run p.yaml 2>&1 | head -c 1 >/dev/null; exit ${PIPESTATUS[0]}");
    assert_eq!(code, 0, "the run completes when its reader has gone");
    assert_eq!(files(&ws.p("o")).len(), 6);
    std::fs::remove_dir_all(ws.p("o")).unwrap();
    assert_eq!(bash(&ws, "\"$H\" run p.yaml 2>/dev/full"), 0);
    assert_eq!(files(&ws.p("o")).len(), 6);
    // Error paths too: a bad pipeline with stderr gone is exit 2, not a panic (101).
    ws.write("bad.yaml", "stages: [\n");
    assert_eq!(bash(&ws, "\"$H\" run bad.yaml 2>/dev/full"), 2);
    assert_eq!(bash(&ws, "\"$H\" status bad.yaml 2>&1 | head -c 1 >/dev/null; exit ${PIPESTATUS[0]}"), 2);
}

// Row 11 (crash): a huge `render` size panicked or allocated 30 GB.
#[test]
fn bounds_numeric_flags_are_checked_before_anything_is_allocated() {
    let ws = Ws::new();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let model = root.join("examples/aircraft/canard.yaml");
    let m = model.to_str().unwrap();
    for args in [
        &["render", m, "-o", "x.png", "--width", "4294967295", "--height", "4294967295"][..],
        &["render", m, "-o", "x.png", "--width", "100000", "--height", "100000"],
        &["render", m, "-o", "x.png", "--density", "1e9"],
        &["mesh", m, "-o", "x.obj", "--density", "NaN"],
        &["variants", m, "--spec", "s.yaml", "--count", "18446744073709551615", "--out", "v"],
    ] {
        let t = Instant::now();
        let r = ws.hangar(args);
        assert_eq!(r.code, 2, "{args:?}: {}", r.stderr);
        assert!(r.stderr.contains("error"), "{args:?}: {}", r.stderr);
        assert!(t.elapsed() < Duration::from_secs(5));
    }
    assert!(!ws.p("x.png").exists());
}

// Row 13 (unclear): `hangar --help > /dev/full` exited 0 without a word.
#[test]
fn streams_help_that_cannot_be_written_fails() {
    let ws = Ws::new();
    assert_eq!(bash(&ws, "\"$H\" --help > /dev/full"), 2);
    assert_eq!(bash(&ws, "\"$H\" run --help > /dev/full"), 2);
    assert_eq!(
        bash(&ws, "\"$H\" --help | head -c 1 >/dev/null; exit ${PIPESTATUS[0]}"),
        0,
        "a closed pipe is not a failure"
    );
}

// Row 12 (silent): a write-mode run killed during an upload left the remote short for
// good: the next run found the job cached locally and never pushed it.
#[test]
fn remote_an_interrupted_upload_is_pushed_by_the_next_write_run() {
    let ws = Ws::new();
    // 150 MB: the upload is still going when the output lands in the workspace.
    ws.write("p.yaml", "stages:\n  big:\n    run: head -c 150000000 /dev/urandom > ${out}\n    outs: [big.bin]\n");
    let remote = tempfile::tempdir().unwrap();
    let url = format!("file://{}", remote.path().display());
    let mut run = Reaped(ws.spawn(&["run", "p.yaml", "--remote", &url, "--remote-mode", "write"]));
    let t = Instant::now();
    while !ws.p("big.bin").exists() && t.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(5));
    }
    signal(&run.0, libc::SIGKILL);
    let _ = run.0.wait();
    // The next write-mode run has nothing to run and still pushes what it owes.
    let r = ws.run_ok("p.yaml", &["--remote", &url, "--remote-mode", "write"]);
    assert_eq!(r.ran(), 0, "{}", r.stdout);
    assert_eq!(records(remote.path()).len(), 1, "the record reached the remote");
    // A push the remote refused (unreachable) is owed too, and made by the next run.
    ws.write("p.yaml", "stages:\n  small:\n    run: echo small > ${out}\n    outs: [small.txt]\n");
    let dead = ws
        .cmd(&["run", "p.yaml", "--json", "--remote", "s3://bucket/x", "--remote-mode", "write"])
        .env("AWS_ENDPOINT_URL", "http://127.0.0.1:9")
        .env("AWS_ACCESS_KEY_ID", "k")
        .env("AWS_SECRET_ACCESS_KEY", "s")
        .env("AWS_REGION", "r")
        .output()
        .unwrap();
    assert!(dead.status.success(), "{}", String::from_utf8_lossy(&dead.stderr));
    let r = ws.run_ok("p.yaml", &["--remote", &url, "--remote-mode", "write"]);
    assert_eq!(r.ran(), 0);
    assert_eq!(records(remote.path()).len(), 2, "the refused push was made by the next write-mode run");
}

// The kill loop, extended (issue 33): SIGKILL or SIGINT at random points of `pull`,
// `push`, `gc` and `checkout`; after each, `verify` passes, the interrupted command
// completes when run again, and the workspace holds exactly the bytes it should.
#[test]
fn signals_kills_during_pull_push_gc_checkout_leave_a_sound_workspace() {
    let items = 60;
    let ws = Ws::new();
    for i in 0..items {
        ws.write(&format!("data/i{i:03}.txt"), &format!("item {i}\n"));
    }
    let pipeline = |round: usize| {
        format!(
            "params:\n  round: {round}\ninputs:\n  items: {{ glob: \"data/*.txt\" }}\nstages:\n  work:\n    foreach: items\n    run: tr a-z A-Z < ${{item}} > ${{out}}; echo ${{params.round}} >> ${{out}}\n    outs: [\"out/${{item.stem}}.txt\"]\n"
        )
    };
    let expect = |ws: &Ws, round: usize| {
        for i in 0..items {
            assert_eq!(ws.read(&format!("out/i{i:03}.txt")), format!("ITEM {i}\n{round}\n"), "round {round}");
        }
        assert!(temporaries(ws.path()).is_empty(), "{:?}", temporaries(ws.path()));
    };
    let remote = tempfile::tempdir().unwrap();
    let url = format!("file://{}", remote.path().display());
    for round in 0..2 {
        ws.write("p.yaml", &pipeline(round));
        ws.run_ok("p.yaml", &["--name", &format!("r{round}")]);
    }
    let clone = Ws::new();
    let mut seed: u64 = 0x5eed;
    let mut next = || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        seed >> 33
    };
    let kill = |child: std::process::Child, after_us: u64, sig: i32| {
        let mut child = Reaped(child);
        std::thread::sleep(Duration::from_micros(after_us));
        signal(&child.0, sig);
        wait_within(&mut child.0, Duration::from_secs(20), "a signalled command");
    };
    for n in 0..12 {
        let sig = if n % 3 == 2 { libc::SIGINT } else { libc::SIGKILL };
        let at = next() % 150_000;
        match n % 4 {
            0 => {
                kill(ws.spawn(&["push", "p.yaml", "--remote", &url]), at, sig);
                assert_eq!(ws.hangar(&["verify"]).code, 0);
                assert_eq!(ws.hangar(&["push", "p.yaml", "--remote", &url]).code, 0, "push completes");
            }
            1 => {
                for f in ["p.yaml", "hangar.lock"] {
                    std::fs::copy(ws.p(f), clone.p(f)).unwrap();
                }
                common::copy_tree(&ws.p("data"), &clone.p("data"));
                kill(clone.spawn(&["pull", "p.yaml", "--remote", &url]), at, sig);
                assert_eq!(clone.hangar(&["verify"]).code, 0);
                let r = clone.hangar(&["pull", "p.yaml", "--remote", &url]);
                assert_eq!(r.code, 0, "pull completes: {}", r.stderr);
                expect(&clone, 1);
            }
            2 => {
                kill(ws.spawn(&["checkout", "r0"]), at, sig);
                assert_eq!(ws.hangar(&["verify"]).code, 0);
                let r = ws.hangar(&["checkout", "r0"]);
                assert_eq!(r.code, 0, "checkout completes: {}", r.stderr);
                expect(&ws, 0);
                assert_eq!(ws.hangar(&["checkout", "r1"]).code, 0);
                expect(&ws, 1);
            }
            _ => {
                kill(ws.spawn(&["gc"]), at, sig);
                assert_eq!(ws.hangar(&["verify"]).code, 0);
                assert_eq!(ws.hangar(&["gc"]).code, 0, "gc completes");
                let r = ws.run_ok("p.yaml", &[]);
                assert_eq!(r.ran(), 0, "gc kept what the latest run refers to");
                expect(&ws, 1);
            }
        }
    }
}

// Row 3 for the remote: a pull that fills the disk fails cleanly; once space is back it
// completes and nothing it left is taken for a good file.
#[test]
fn full_disk_a_pull_that_fills_the_disk_recovers() {
    let Some(disk) = SmallDisk::new("2m") else {
        eprintln!("skipped: mounting a tmpfs needs root (CI runs as root)");
        return;
    };
    let ws = Ws::new();
    ws.write("p.yaml", "stages:\n  big:\n    run: head -c 1500000 /dev/urandom > ${out}\n    outs: [big.bin]\n");
    let remote = pushed(&ws);
    let url = format!("file://{}", remote.path().display());
    let clone = disk.dir.path().join("w");
    std::fs::create_dir(&clone).unwrap();
    for f in ["p.yaml", "hangar.lock"] {
        std::fs::copy(ws.p(f), clone.join(f)).unwrap();
    }
    let pull = || {
        Command::new(env!("CARGO_BIN_EXE_hangar"))
            .current_dir(&clone)
            .args(["pull", "p.yaml", "--remote", &url])
            .env_remove("HANGAR_CACHE")
            .output()
            .unwrap()
    };
    // 1.5 MB downloaded into the cache, then copied into the workspace: 2 MB cannot hold
    // both.
    let r = pull();
    let said = String::from_utf8_lossy(&r.stderr).into_owned();
    assert!(!r.status.success() && r.status.code() != Some(101), "a clean failure: {said}");
    assert!(!clone.join("big.bin").exists(), "no half-written output: {said}");
    disk.grow("20m");
    let r = pull();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(std::fs::read(clone.join("big.bin")).unwrap(), std::fs::read(ws.p("big.bin")).unwrap());
    let v = Command::new(env!("CARGO_BIN_EXE_hangar"))
        .current_dir(&clone)
        .arg("verify")
        .env_remove("HANGAR_CACHE")
        .status();
    assert!(v.unwrap().success());
    assert!(temporaries(&clone).is_empty(), "{:?}", temporaries(&clone));
}
