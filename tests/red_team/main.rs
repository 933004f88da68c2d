//! The second red-team round (issue 33), one test per class it found: a command never
//! destroys what it did not make, an input edited mid-job never enters the cache, and no
//! signal, full disk, hostile remote or closed stream leaves the workspace worse. Each test
//! names its class; the note maps rows to tests.

#[path = "../common/mod.rs"]
mod common;
mod process;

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
