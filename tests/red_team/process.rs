//! The red-team rows about processes and streams: signals during an in-process built-in,
//! a closed or full stderr, numeric flags checked before anything is allocated, help that
//! cannot be written, an interrupted upload, and the kill loop over the commands that move
//! data (push, pull, checkout, gc).

use super::*;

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
