//! The cache's integrity promises (docs/pipeline.md, "Integrity"), each tried the way a
//! careless user or an attacker would: flipped objects, edits in place, links out of the
//! staging directory, kills, a damaged index, workspaces sharing a cache.

mod common;

use common::{chain_ws, temporaries, SmallDisk, Ws};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn objects(ws: &Ws) -> Vec<PathBuf> {
    let mut v = Vec::new();
    for d in std::fs::read_dir(ws.p("cache/objects")).unwrap() {
        for f in std::fs::read_dir(d.unwrap().path()).unwrap() {
            v.push(f.unwrap().path());
        }
    }
    v
}

fn object_of(ws: &Ws, content: &[u8]) -> PathBuf {
    let hex = blake3::hash(content).to_hex().to_string();
    ws.p(&format!("cache/objects/{}/{}", &hex[..2], &hex[2..]))
}

fn flip_first_byte(p: &Path) {
    std::fs::set_permissions(p, std::fs::Permissions::from_mode(0o644)).unwrap();
    let mut b = std::fs::read(p).unwrap();
    b[0] ^= 0x20;
    std::fs::write(p, b).unwrap();
}

#[test]
fn a_flipped_object_is_never_restored_or_fed_downstream() {
    let ws = chain_ws();
    ws.run_ok("p.yaml", &[]);
    flip_first_byte(&object_of(&ws, b"HELLO\n"));
    std::fs::remove_file(ws.p("build/a.txt")).unwrap();
    std::fs::remove_file(ws.p("build/b.txt")).unwrap();
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.stage("a", "ran"), 1, "the job of the corrupt object must run again: {}", r.stdout);
    assert_eq!(r.stage("a", "restored"), 0);
    assert!(r.stderr.contains("corrupt"), "the user is told: {}", r.stderr);
    assert_eq!(ws.read("build/a.txt"), "HELLO\n");
    assert_eq!(ws.read("build/b.txt"), "HELLO\nHELLO\n");
    let v = ws.hangar(&["verify", "--json"]);
    assert_eq!(v.code, 0, "the bad object was replaced: {}", v.stdout);
}

#[test]
fn editing_a_published_output_in_place_never_reaches_the_cache() {
    let ws = chain_ws();
    ws.run_ok("p.yaml", &[]);
    let a = ws.p("build/a.txt");
    std::fs::set_permissions(&a, std::fs::Permissions::from_mode(0o644)).unwrap();
    std::fs::OpenOptions::new().append(true).open(&a).unwrap().write_all_text("x\n");
    let v = ws.hangar(&["verify", "--json"]);
    assert_eq!(v.code, 0, "an edit of a copy must not change the object: {}", v.stdout);
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!((r.stage("a", "restored"), r.ran()), (1, 0), "{}", r.stdout);
    assert_eq!(ws.read("build/a.txt"), "HELLO\n");
}

#[test]
fn with_hard_links_an_edit_in_place_is_found_and_never_restored() {
    let ws = chain_ws();
    ws.run_ok("p.yaml", &["--link", "hardlink"]);
    let a = ws.p("build/a.txt");
    std::fs::set_permissions(&a, std::fs::Permissions::from_mode(0o644)).unwrap();
    std::fs::OpenOptions::new().append(true).open(&a).unwrap().write_all_text("x\n");
    let v = ws.hangar(&["verify", "--json"]);
    assert_eq!(v.code, 1, "verify must see the corrupted object: {}", v.stdout);
    assert_eq!(v.json["corrupt"].as_array().map(Vec::len), Some(1), "{}", v.stdout);
    let r = ws.run_ok("p.yaml", &["--link", "hardlink"]);
    assert_eq!(r.stage("a", "ran"), 1, "{}", r.stdout);
    assert_eq!(ws.read("build/a.txt"), "HELLO\n");
    assert_eq!(ws.read("build/b.txt"), "HELLO\nHELLO\n");
    assert_eq!(ws.hangar(&["verify"]).code, 0);
}

trait AppendText {
    fn write_all_text(self, s: &str);
}

impl AppendText for std::fs::File {
    fn write_all_text(mut self, s: &str) {
        std::io::Write::write_all(&mut self, s.as_bytes()).unwrap();
    }
}

#[test]
fn no_hangar_temporary_survives_in_the_workspace() {
    let ws = chain_ws();
    ws.write(
        "d.yaml",
        "stages:\n  d:\n    run: mkdir -p ${out}/sub && echo one > ${out}/sub/f.txt && echo two > ${out}/g.txt\n    outs: [build/dir/]\n",
    );
    for link in ["copy", "hardlink"] {
        ws.run_ok("p.yaml", &["--link", link]);
        ws.run_ok("p.yaml", &["--link", link, "--force", "a"]);
        ws.run_ok("d.yaml", &["--link", link]);
        ws.run_ok("d.yaml", &["--link", link, "--force", "d"]);
        assert!(temporaries(ws.path()).is_empty(), "{link}: {:?}", temporaries(ws.path()));
    }
    // What a kill between making a temporary and renaming it leaves behind: the next
    // process to open the cache sweeps it, whatever command it runs.
    let stray = ws.p("build/.a.txt.hangar-new-999999-0");
    std::fs::write(&stray, "half").unwrap();
    let target = ws.p("build/a.txt").canonicalize().unwrap();
    let line = serde_json::json!({ "placing": target });
    std::fs::write(ws.p("cache/journal"), format!("{line}\n")).unwrap();
    assert_eq!(ws.hangar(&["gc"]).code, 0);
    assert!(!stray.exists(), "gc must sweep temporaries of a killed run");
    assert!(!ws.p("cache/journal").exists(), "the journal is emptied once recovered");
    // A cache of the layout before the journal took placements in: the same.
    std::fs::write(&stray, "half").unwrap();
    std::fs::write(ws.p("cache/placing.log"), format!("{}\n", serde_json::to_string(&target).unwrap())).unwrap();
    assert_eq!(ws.hangar(&["gc"]).code, 0);
    assert!(!stray.exists() && !ws.p("cache/placing.log").exists());
}

/// A pipeline whose one job leaves `what` (a shell snippet, `$o` = its out) behind.
fn leaves(ws: &Ws, what: &str, out: &str) -> common::Run {
    ws.write("l.yaml", &format!("stages:\n  l:\n    run: o=${{out}}; {what}\n    outs: [{out}]\n"));
    ws.hangar(&["run", "l.yaml", "--json"])
}

#[test]
fn no_link_a_job_leaves_can_reach_outside_its_staging_directory() {
    let outside = tempfile::tempdir().unwrap();
    let victim = outside.path().join("victim.txt");
    std::fs::write(&victim, "secret\n").unwrap();
    std::fs::set_permissions(&victim, std::fs::Permissions::from_mode(0o644)).unwrap();
    let v = victim.display().to_string();
    let d = outside.path().display().to_string();
    let cases = [
        ("symlink in a directory out", format!("ln -s {v} $o/link.txt"), "build/d/"),
        ("symlink as a file out", format!("ln -s {v} $o"), "build/f.txt"),
        ("symlink to a directory", format!("ln -s {d} $o/sub"), "build/d/"),
        (
            "folder above the out replaced by a link",
            format!("rmdir $(dirname $o) && ln -s {d} $(dirname $o) && echo x > $o"),
            "build/x/f.txt",
        ),
        (
            "the staging directory replaced by a link",
            format!("st=$(dirname $(dirname $o)); rm -rf $st; ln -s {d} $st; mkdir -p {d}/build; echo x > $o"),
            "build/f.txt",
        ),
        ("dangling symlink", "ln -s /nonexistent/x $o/dangling".to_string(), "build/d/"),
        ("a FIFO", "mkfifo $o/pipe".to_string(), "build/d/"),
    ];
    for (name, cmd, out) in &cases {
        let ws = Ws::new();
        let r = leaves(&ws, cmd, out);
        assert_eq!(r.code, 1, "{name}: must fail: {}\n{}", r.stdout, r.stderr);
        let msg = r.json["failures"][0]["message"].as_str().unwrap_or_default().to_string();
        assert!(msg.contains("link") || msg.contains("regular file"), "{name}: {msg}");
        if ws.p("cache/objects").exists() {
            for o in objects(&ws) {
                assert!(!o.symlink_metadata().unwrap().file_type().is_symlink(), "{name}: an object is a link");
            }
        }
        let mode = std::fs::metadata(&victim).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o644, "{name}: the outside file's mode changed");
        assert!(victim.exists(), "{name}: the outside file was moved");
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "secret\n");
    }
    // A hard link is stored as a copy: the outside file keeps its inode and mode, and
    // editing it later does not touch the cache.
    let ws = Ws::new();
    let r = leaves(&ws, &format!("ln {v} $o"), "build/h.txt");
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(std::fs::metadata(&victim).unwrap().permissions().mode() & 0o777, 0o644);
    std::fs::write(&victim, "changed\n").unwrap();
    assert_eq!(ws.hangar(&["verify"]).code, 0);
    assert_eq!(ws.read("build/h.txt"), "secret\n");
}

fn wait_until(what: &str, limit: Duration, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn kill9(child: &mut std::process::Child) {
    // SAFETY: signalling a child of this test.
    unsafe { libc::kill(child.id() as i32, libc::SIGKILL) };
    let _ = child.wait();
}

#[test]
fn a_job_published_before_a_kill_never_runs_again() {
    let ws = Ws::new();
    // The log is outside the workspace and named through the environment: a file the
    // command names would be one of its inputs.
    let logdir = tempfile::tempdir().unwrap();
    let log = logdir.path().join("ran.log");
    ws.write(
        "p.yaml",
        "stages:\n  fast:\n    run: echo fast >> \"$RAN_LOG\"; echo done > ${out}\n    outs: [build/fast.txt]\n  slow:\n    run: echo slow >> \"$RAN_LOG\"; if [ -n \"$SLOW\" ]; then sleep 30; fi; echo done > ${out}\n    outs: [build/slow.txt]\n",
    );
    let mut c = ws.cmd(&["run", "p.yaml", "--jobs", "2"]);
    let mut child = c
        .env("RAN_LOG", &log)
        .env("SLOW", "1")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    wait_until("the fast job's output", Duration::from_secs(20), || ws.p("build/fast.txt").exists());
    // Well inside the index's commit and flush windows.
    kill9(&mut child);
    let log_before = std::fs::read_to_string(&log).unwrap();
    // A gc first: the replayed job must be live for it too.
    assert_eq!(ws.hangar(&["gc"]).code, 0);
    let out = ws.cmd(&["run", "p.yaml", "--jobs", "2", "--json"]).env("RAN_LOG", &log).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    let after = std::fs::read_to_string(&log).unwrap();
    let again: Vec<&str> = after[log_before.len()..].lines().collect();
    assert!(
        !again.contains(&"fast"),
        "the published job ran again: {again:?}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(j["stages"]["fast"]["cached"], 1, "{j}");
}

/// Whether `pid` runs or sleeps (neither gone nor a zombie), as `/proc` says.
fn alive(pid: i32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { return false };
    // The state letter follows the command name, which is in parentheses.
    stat.rfind(')').and_then(|i| stat[i + 1..].trim_start().chars().next()).is_some_and(|s| s != 'Z')
}

/// Starts a run whose one job leaves a `sleep` in its process group; returns hangar and the
/// sleeper's pid once it runs. `own_group`: hangar leads a process group of its own (so
/// that group, watchdog included, can be killed at once).
fn run_with_sleeper(ws: &Ws, own_group: bool) -> (std::process::Child, i32) {
    run_with(ws, own_group, "sleep 60")
}

/// [`run_with_sleeper`] with the sleeper started by `sleeper` (a command line).
fn run_with(ws: &Ws, own_group: bool, sleeper: &str) -> (std::process::Child, i32) {
    use std::os::unix::process::CommandExt;
    ws.write("slow", "");
    ws.write(
        "p.yaml",
        &format!("stages:\n  j:\n    run: if [ -f slow ]; then {sleeper} & echo $! > sleeper.pid; wait; fi; echo done > ${{out}}\n    outs: [build/j.txt]\n"),
    );
    let _ = std::fs::remove_file(ws.p("sleeper.pid"));
    let mut c = ws.cmd(&["run", "p.yaml"]);
    c.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
    if own_group {
        c.process_group(0);
    }
    let child = c.spawn().unwrap();
    wait_until("the job's sleeper", Duration::from_secs(20), || {
        std::fs::read_to_string(ws.p("sleeper.pid")).is_ok_and(|s| s.ends_with('\n'))
    });
    let pid = ws.read("sleeper.pid").trim().parse().unwrap();
    (child, pid)
}

#[test]
fn jobs_die_with_a_killed_hangar() {
    let ws = Ws::new();
    let (mut child, pid) = run_with_sleeper(&ws, false);
    kill9(&mut child);
    wait_until("the watchdog to stop the orphan", Duration::from_secs(10), || !alive(pid));
}

/// SIGKILLs hangar's own process group (`run_with(.., own_group: true)`): hangar and its
/// watchdog at once, so nothing is left to stop the job's group until the next run.
fn kill_with_watchdog(child: &mut std::process::Child) {
    // SAFETY: signalling the process group this test made.
    unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
    let _ = child.wait();
    std::thread::sleep(Duration::from_millis(200));
}

#[test]
fn jobs_of_a_killed_hangar_are_stopped_before_they_start_again() {
    let ws = Ws::new();
    let (mut child, pid) = run_with_sleeper(&ws, true);
    kill_with_watchdog(&mut child);
    assert!(alive(pid), "the sleeper outlives hangar and its watchdog (the case to handle)");
    std::fs::remove_file(ws.p("slow")).unwrap();
    let r = ws.run_ok("p.yaml", &[]);
    assert!(!alive(pid), "the orphan still runs beside the new job");
    assert!(r.stderr.contains("stopped 1 job(s)"), "{}", r.stderr);
    assert_eq!(ws.read("build/j.txt"), "done\n");
}

/// A job's descendant that left the job's process group (`setsid`) is found by the run's
/// token in its environment: by the watchdog when hangar is killed, and by the next run
/// when the watchdog died with it.
#[test]
fn a_process_that_left_its_jobs_group_dies_with_a_killed_hangar() {
    let ws = Ws::new();
    let (mut child, pid) = run_with(&ws, false, "setsid sleep 60");
    kill9(&mut child);
    wait_until("the watchdog to stop the escaped process", Duration::from_secs(10), || !alive(pid));

    let ws = Ws::new();
    let (mut child, pid) = run_with(&ws, true, "setsid sleep 60");
    kill_with_watchdog(&mut child);
    assert!(alive(pid), "the escaped sleeper outlives hangar and its watchdog (the case to handle)");
    std::fs::remove_file(ws.p("slow")).unwrap();
    let r = ws.run_ok("p.yaml", &[]);
    assert!(!alive(pid), "the escaped orphan still runs beside the new job");
    assert!(r.stderr.contains("stopped"), "{}", r.stderr);
}

#[test]
fn a_damaged_index_is_a_clear_error_never_a_hang() {
    let ws = Ws::new();
    for i in 0..400 {
        ws.write(&format!("data/i{i}.txt"), &format!("item {i}\n"));
    }
    ws.write(
        "p.yaml",
        "inputs:\n  items: { glob: \"data/*.txt\" }\nstages:\n  up:\n    foreach: items\n    run: tr a-z A-Z < ${item} > ${out}\n    outs: [\"out/${item.stem}.txt\"]\n  total:\n    deps: [up]\n    uses: concat\n    outs: [total.txt]\n",
    );
    ws.run_ok("p.yaml", &[]);
    for _ in 0..3 {
        ws.run_ok("p.yaml", &["--force", "up"]);
    }
    let pristine = tempfile::tempdir().unwrap();
    let copy = |from: &Path, to: &Path| {
        assert!(Command::new("cp").arg("-a").arg(from).arg(to).status().unwrap().success());
    };
    copy(&ws.p("cache"), &pristine.path().join("cache"));
    let full = std::fs::metadata(ws.p("cache/index/db")).unwrap().len();
    for pct in (2u64..100).step_by(6) {
        let _ = std::fs::remove_dir_all(ws.p("cache"));
        copy(&pristine.path().join("cache"), &ws.p("cache"));
        let f = std::fs::OpenOptions::new().write(true).open(ws.p("cache/index/db")).unwrap();
        f.set_len(full * pct / 100).unwrap();
        let _ = std::fs::remove_dir_all(ws.p("out"));
        let mut c = ws.cmd(&["run", "p.yaml", "--json"]);
        c.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
        let mut child = c.spawn().unwrap();
        let t = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if t.elapsed() > Duration::from_secs(60) {
                kill9(&mut child);
                panic!("{pct}%: hangar hangs on a damaged index");
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        let stdout = String::from_utf8_lossy(&out.stdout);
        match status.code() {
            Some(0) => {
                // sled dropped the damaged tail: whatever ran, the outputs are right.
                assert_eq!(ws.read("out/i7.txt"), "ITEM 7\n", "{pct}%");
            }
            Some(2) => assert!(
                stdout.contains("hangar verify") || stderr.contains("hangar verify"),
                "{pct}%: the error says what to do: {stdout}\n{stderr}"
            ),
            other => panic!("{pct}%: exit {other:?} on a damaged index:\n{stdout}\n{stderr}"),
        }
        assert!(stderr.matches("cache index").count() <= 2, "{pct}%: the error is said once:\n{stderr}");
    }
}

#[test]
fn workspaces_sharing_a_cache_keep_their_own_entries() {
    let cache = tempfile::tempdir().unwrap();
    let (w1, w2) = (chain_ws(), chain_ws());
    w2.write("in.txt", "other\n");
    w2.write("q.yaml", &w2.read("p.yaml"));
    let env = |ws: &Ws, args: &[&str]| {
        let out = ws.cmd(args).env("HANGAR_CACHE", cache.path()).output().unwrap();
        (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stdout).into_owned())
    };
    assert_eq!(env(&w1, &["run", "p.yaml"]).0, 0);
    assert_eq!(env(&w2, &["run", "p.yaml"]).0, 0);
    assert_eq!(env(&w2, &["run", "q.yaml"]).0, 0);
    // The same relative pipeline path in two workspaces: each one's status is its own.
    let (_, st) = env(&w1, &["status", "p.yaml", "--json"]);
    let st: serde_json::Value = serde_json::from_str(st.trim()).unwrap();
    assert_eq!(st["stages"]["a"]["up_to_date"], 1, "{st}");
    // gc in w1 sees neither q.yaml nor w2's inputs: it must keep all of w2's work.
    let (code, gc) = env(&w1, &["gc"]);
    assert_eq!(code, 0);
    assert!(!gc.contains("forgot"), "gc in one workspace forgot another's pipeline: {gc}");
    for p in ["p.yaml", "q.yaml"] {
        std::fs::remove_dir_all(w2.p("build")).unwrap();
        let (code, out) = env(&w2, &["run", p, "--json"]);
        assert_eq!(code, 0);
        let j: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(j["jobs"]["ran"], 0, "{p}: w2's entries were dropped by w1's gc: {j}");
    }
    // A pipeline removed from its workspace is forgotten by a gc anywhere.
    std::fs::remove_file(w2.p("q.yaml")).unwrap();
    let (_, gc) = env(&w1, &["gc"]);
    assert!(gc.contains("q.yaml"), "{gc}");
}

#[test]
fn a_relative_workspace_works_for_shell_jobs() {
    let parent = tempfile::tempdir().unwrap();
    let w = parent.path().join("w");
    std::fs::create_dir(&w).unwrap();
    std::fs::write(w.join("p.yaml"), "stages:\n  a:\n    run: echo hi > ${out}\n    outs: [a.txt]\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_hangar"))
        .current_dir(parent.path())
        .args(["-C", "w", "run", "p.yaml"])
        .env_remove("HANGAR_CACHE")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(std::fs::read_to_string(w.join("a.txt")).unwrap(), "hi\n");
}

/// SplitMix64: the kill points are random but the same on every run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Kills `hangar run` (alone, or its whole process group) at seeded random points of a run
/// of `items` small jobs; after each kill checks `verify`, then completes the run and
/// checks byte-exact outputs, no temporaries and no re-run of a job whose output was in
/// the workspace at the kill. Returns (kills, jobs re-run that had not been published).
fn kill_loop(kills: usize, items: usize, seed: u64) -> (usize, usize) {
    let ws = Ws::new();
    let logdir = tempfile::tempdir().unwrap();
    let log = logdir.path().join("ran.log");
    for i in 0..items {
        ws.write(&format!("data/i{i:04}.txt"), &format!("item {i}\n"));
    }
    let pipeline = |round: usize| {
        format!(
            "params:\n  round: {round}\ninputs:\n  items: {{ glob: \"data/*.txt\" }}\nstages:\n  work:\n    foreach: items\n    run: echo ${{item.stem}} >> \"$RAN_LOG\"; tr a-z A-Z < ${{item}} > ${{out}}; echo ${{params.round}} >> ${{out}}\n    outs: [\"out/${{item.stem}}.txt\"]\n  total:\n    deps: [work]\n    uses: concat\n    outs: [total.txt]\n"
        )
    };
    let expected = |i: usize, round: usize| format!("ITEM {i}\n{round}\n");
    let run = |args: &[&str]| ws.cmd(args).env("RAN_LOG", &log).output().unwrap();
    ws.write("p.yaml", &pipeline(0));
    let t = Instant::now();
    assert!(run(&["run", "p.yaml", "--jobs", "2"]).status.success());
    let full = t.elapsed();
    let mut rng = Rng(seed);
    let mut unpublished_reruns = 0;
    for round in 1..=kills {
        ws.write("p.yaml", &pipeline(round));
        let _ = std::fs::remove_file(&log);
        let mut c = ws.cmd(&["run", "p.yaml", "--jobs", "2"]);
        c.env("RAN_LOG", &log).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
        use std::os::unix::process::CommandExt;
        let group = round % 2 == 0;
        if group {
            c.process_group(0);
        }
        let mut child = c.spawn().unwrap();
        std::thread::sleep(full.mul_f64(0.05 + 0.9 * rng.unit()));
        let target = if group { -(child.id() as i32) } else { child.id() as i32 };
        // SAFETY: signalling this test's own child (or its process group).
        unsafe { libc::kill(target, libc::SIGKILL) };
        let _ = child.wait();
        let published: std::collections::HashSet<String> = (0..items)
            .filter(|&i| {
                std::fs::read_to_string(ws.p(&format!("out/i{i:04}.txt"))).is_ok_and(|s| s == expected(i, round))
            })
            .map(|i| format!("i{i:04}"))
            .collect();
        let v = run(&["verify", "--json"]);
        assert!(v.status.success(), "round {round}: verify after the kill: {}", String::from_utf8_lossy(&v.stdout));
        let before = std::fs::read_to_string(&log).unwrap_or_default();
        let r = run(&["run", "p.yaml", "--jobs", "2", "--json"]);
        assert!(r.status.success(), "round {round}: the completing run failed: {}", String::from_utf8_lossy(&r.stderr));
        let after = std::fs::read_to_string(&log).unwrap_or_default();
        let again: Vec<&str> = after[before.len()..].lines().collect();
        let rerun_published: Vec<&&str> = again.iter().filter(|s| published.contains(**s)).collect();
        assert!(rerun_published.is_empty(), "round {round}: published jobs ran again: {rerun_published:?}");
        unpublished_reruns += again.len();
        for i in 0..items {
            assert_eq!(ws.read(&format!("out/i{i:04}.txt")), expected(i, round), "round {round}");
        }
        let total: String = (0..items).map(|i| expected(i, round)).collect();
        assert_eq!(ws.read("total.txt"), total, "round {round}");
        assert!(temporaries(ws.path()).is_empty(), "round {round}: {:?}", temporaries(ws.path()));
        let v = run(&["verify", "--json"]);
        assert!(v.status.success(), "round {round}: verify after completing");
    }
    (kills, unpublished_reruns)
}

/// CI's fault-injection loop; `HANGAR_KILLS=300` makes it the longer loop of the issue.
#[test]
fn kills_at_random_points_lose_no_published_work_and_corrupt_nothing() {
    let kills = std::env::var("HANGAR_KILLS").ok().and_then(|s| s.parse().ok()).unwrap_or(20);
    let t = Instant::now();
    let (kills, reruns) = kill_loop(kills, 200, 0x5eed);
    eprintln!(
        "kill loop: {kills} kills, 0 re-runs of published jobs, {reruns} re-runs of unpublished ones, {:.1}s",
        t.elapsed().as_secs_f64()
    );
}

#[test]
fn a_full_disk_says_why_and_loses_no_finished_job() {
    let Some(disk) = SmallDisk::new("3m") else {
        eprintln!("skipped: mounting a tmpfs needs root (CI runs as root)");
        return;
    };
    let ws = disk.dir.path().join("w");
    std::fs::create_dir(&ws).unwrap();
    let logdir = tempfile::tempdir().unwrap();
    let log = logdir.path().join("ran.log");
    std::fs::write(
        ws.join("p.yaml"),
        "inputs:\n  n: { glob: \"n/*\" }\nstages:\n  fill:\n    foreach: n\n    run: echo ${item.name} >> \"$RAN_LOG\"; head -c 60000 /dev/zero | tr '\\0' x > ${out}\n    outs: [\"out/${item.name}.txt\"]\n",
    )
    .unwrap();
    std::fs::create_dir(ws.join("n")).unwrap();
    for i in 0..40 {
        std::fs::write(ws.join(format!("n/{i:02}")), "").unwrap();
    }
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_hangar"))
            .current_dir(&ws)
            .args(args)
            .env_remove("HANGAR_CACHE")
            .env("RAN_LOG", &log)
            .output()
            .unwrap()
    };
    let r = run(&["run", "p.yaml", "--jobs", "1", "--json"]);
    let stdout = String::from_utf8_lossy(&r.stdout).into_owned();
    assert_ne!(r.status.code(), Some(0), "40 x 2 x 60 kB cannot fit in 3 MB: {stdout}");
    let said = format!("{stdout}{}", String::from_utf8_lossy(&r.stderr));
    assert!(said.contains("No space left on device"), "the failure says why:\n{said}");
    let published: std::collections::HashSet<String> = (0..40)
        .map(|i| format!("{i:02}"))
        .filter(|n| std::fs::read(ws.join(format!("out/{n}.txt"))).is_ok_and(|b| b.len() == 60000))
        .collect();
    assert!(!published.is_empty(), "some jobs finished before the disk filled");
    disk.grow("20m");
    let before = std::fs::read_to_string(&log).unwrap();
    let r = run(&["run", "p.yaml", "--jobs", "1", "--json"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let after = std::fs::read_to_string(&log).unwrap();
    let again: Vec<&str> = after[before.len()..].lines().filter(|n| published.contains(*n)).collect();
    assert!(again.is_empty(), "jobs finished before the disk filled ran again: {again:?}");
    assert!(run(&["verify"]).status.success());
    assert!(temporaries(&ws).is_empty(), "{:?}", temporaries(&ws));
}

/// Rewrites every latest entry to the format without a workspace (as written before
/// workspaces were recorded); returns how many entries there are of each format after.
fn legacy_latest(ws: &Ws, rewrite: bool) -> (usize, usize) {
    let cache = hangar::cache::Cache::open(&ws.p("cache")).unwrap();
    let entries: Vec<(sled::IVec, sled::IVec)> = cache.index().unwrap().latest.iter().map(|r| r.unwrap()).collect();
    if rewrite {
        // The binaries that wrote this format knew no memo: none is valid beside it.
        cache.bump_generation().unwrap();
        for (k, v) in &entries {
            let parts: Vec<&[u8]> = k.split(|b| *b == 0).collect();
            if parts.len() == 3 {
                let mut legacy = parts[1].to_vec();
                legacy.push(0);
                legacy.extend_from_slice(parts[2]);
                cache.index().unwrap().latest.remove(k).unwrap();
                cache.index().unwrap().latest.insert(legacy, v.clone()).unwrap();
            }
        }
        cache.flush().unwrap();
    }
    let count = |n: usize| {
        cache
            .index()
            .unwrap()
            .latest
            .iter()
            .filter(|r| r.as_ref().unwrap().0.iter().filter(|b| **b == 0).count() == n)
            .count()
    };
    (count(1), count(2))
}

#[test]
fn latest_entries_from_before_workspaces_are_moved_not_forgotten() {
    let ws = chain_ws();
    ws.run_ok("p.yaml", &[]);
    assert_eq!(legacy_latest(&ws, true), (2, 0));
    let st = ws.hangar(&["status", "p.yaml", "--json"]);
    assert_eq!(st.json["up_to_date"], true, "old entries still count: {}", st.stdout);
    assert_eq!(legacy_latest(&ws, false), (2, 0), "status (a dry run) writes nothing");
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 0);
    assert_eq!(legacy_latest(&ws, false), (0, 2), "a run moves them to this workspace's keys");
}
