//! The run memo end to end: what voids it, what it appends, that a no-op it decides
//! leaves the index closed, and that deleting it changes nothing but time.

use super::common::Ws;
use super::{fanout_ws, walk};
use std::time::Duration;

/// The run memos of the cache (a file per workspace and pipeline; beside them, the
/// workspaces' lock states).
fn memos(ws: &Ws) -> Vec<std::path::PathBuf> {
    walk(&ws.p("cache/memo")).into_iter().filter(|p| p.extension().is_some_and(|e| e == "bin")).collect()
}

/// The one run memo of the cache.
fn memo_bytes(ws: &Ws) -> Vec<u8> {
    let files = memos(ws);
    assert_eq!(files.len(), 1, "one memo: {files:?}");
    std::fs::read(&files[0]).unwrap()
}

/// The run memo speaks for the index only at the generation it was written at. A partial
/// run moves a job's latest key and leaves the memo it cannot rewrite: the next full run
/// must not take the memo's word for that job's latest key, or its key would never be
/// recorded and `gc` would drop the record the workspace's outputs came from.
#[test]
fn a_partial_run_voids_the_memo_so_the_latest_keys_stay_true() {
    let ws = Ws::new();
    ws.write("data/a.txt", "one\n");
    ws.write("data/b.txt", "two\n");
    ws.write(
        "p.yaml",
        r#"inputs:
  items: { glob: "data/*.txt" }
stages:
  upper:
    foreach: items
    run: tr a-z A-Z < ${item} > ${out}
    outs: ["out/${item.stem}.txt"]
  other:
    run: echo other > ${out}
    outs: [out/other.txt]
"#,
    );
    // Inputs older than the stat cache's racy window: a no-op re-hashes nothing.
    let past = std::time::SystemTime::now() - Duration::from_secs(10);
    for f in ["data/a.txt", "data/b.txt", "p.yaml"] {
        std::fs::File::options().write(true).open(ws.p(f)).unwrap().set_modified(past).unwrap();
    }
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 3);
    let first = memo_bytes(&ws);
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 0);
    assert_eq!(memo_bytes(&ws), first, "a no-op leaves the memo as it was");

    ws.write("data/a.txt", "changed\n");
    assert_eq!(ws.run_ok("p.yaml", &["--only", "upper"]).ran(), 1);
    // Back to the first content: the key the memo names, the outputs of the partial run.
    ws.write("data/a.txt", "one\n");
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!((r.ran(), r.json["jobs"]["restored"].as_u64()), (0, Some(1)), "{}", r.stdout);
    assert_ne!(memo_bytes(&ws), first, "the full run wrote a memo of its own");
    ws.hangar(&["gc", "--json"]);
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 0, "gc kept the record of every latest key: {}", r.stdout);
    assert_eq!(ws.read("out/a.txt"), "ONE\n");

    // A damaged memo is no memo: the run decides from the index alone, and writes it anew.
    let memo = memos(&ws).remove(0);
    std::fs::write(&memo, b"hangar-run-memo-v2\ngarbage").unwrap();
    ws.write("data/b.txt", "three\n");
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 1, "{}", r.stdout);
    assert_eq!(ws.read("out/b.txt"), "THREE\n");
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 0);
}

/// A run that adds or drops a few jobs appends them to the memo (its bytes begin with the
/// memo before it) and stores its job set as a change to the previous run's; every run's
/// set still reads back whole, for `compare --stages` and `checkout`, also after `gc`.
#[test]
fn a_few_changed_jobs_append_to_the_memo_and_every_runs_job_set_still_reads() {
    let ws = fanout_ws(3);
    let past = std::time::SystemTime::now() - Duration::from_secs(10);
    for i in 0..3 {
        let f = ws.p(&format!("data/item{i}.txt"));
        std::fs::File::options().write(true).open(f).unwrap().set_modified(past).unwrap();
    }
    assert_eq!(ws.run_ok("p.yaml", &["--name", "r1"]).ran(), 7);
    let first = memo_bytes(&ws);
    let r1_total = ws.read("out/total.txt");

    ws.write("data/item3.txt", "line one of 3\n");
    assert_eq!(ws.run_ok("p.yaml", &["--name", "r2"]).ran(), 3);
    let second = memo_bytes(&ws);
    assert!(second.len() > first.len() && second.starts_with(&first), "appended, not rewritten");

    std::fs::remove_file(ws.p("data/item0.txt")).unwrap();
    assert_eq!(ws.run_ok("p.yaml", &["--name", "r3"]).ran(), 1);
    assert!(memo_bytes(&ws).starts_with(&second), "a drop is appended too");
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 0, "the appended memo decides a no-op");
    let lock: serde_json::Value = serde_json::from_str(&ws.read("hangar.lock")).unwrap();
    let upper: Vec<&String> = lock["p.yaml"]["stages"]["upper"].as_object().unwrap().keys().collect();
    assert_eq!(upper, ["upper[data/item1.txt]", "upper[data/item2.txt]", "upper[data/item3.txt]"]);

    let only = |a: &str, b: &str, side: &str| -> Vec<String> {
        let c = ws.hangar(&["compare", "--stages", a, b, "--json"]);
        assert_eq!(c.code, 0, "{}{}", c.stdout, c.stderr);
        let upper = c.json["stages"].as_array().unwrap().iter().find(|s| s["stage"] == "upper").expect("upper differs");
        upper[side].as_array().unwrap().iter().map(|j| j.as_str().unwrap().to_string()).collect()
    };
    let c = ws.hangar(&["checkout", "r1", "--json"]);
    assert_eq!(c.code, 0, "{}{}", c.stdout, c.stderr);
    assert_eq!(ws.read("out/total.txt"), r1_total);

    // After gc too: it keeps the sets a kept run's set is a change to.
    ws.hangar(&["gc", "--json"]);
    assert_eq!(only("r1", "r2", "only_second"), ["upper[data/item3.txt]"]);
    assert_eq!(only("r2", "r3", "only_first"), ["upper[data/item0.txt]"]);
    assert_eq!(only("r1", "r3", "only_first"), ["upper[data/item0.txt]"]);
}

/// A run its memo decides whole never opens the index (sled's open and its flush at exit
/// were most of a small no-op): what it writes waits in the journal as `index` lines,
/// which every command that reads the index takes in first.
#[test]
fn a_no_op_run_leaves_the_index_closed_and_its_record_still_reaches_the_log() {
    let ws = fanout_ws(3);
    assert_eq!(ws.run_ok("p.yaml", &["--name", "cold"]).ran(), 7);
    let deferred = || std::fs::read_to_string(ws.p("cache/journal")).unwrap_or_default();
    let snapshots = || -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(ws.p("cache/index"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("snap."))
            .collect();
        names.sort();
        names
    };
    let before = snapshots();
    let lock = ws.read("hangar.lock");
    // The inputs were written within a second of being hashed: the first no-op hashes
    // them again (the racy rule), still without the index.
    for name in ["noop", "noop-again"] {
        let r = ws.run_ok("p.yaml", &["--name", name]);
        assert_eq!(r.ran(), 0, "{name}");
        // The run record, a JSON string in the line's value.
        assert!(deferred().contains(&format!(r#"\"{name}\""#)), "{name}: its record waits in the journal");
        assert_eq!(snapshots(), before, "{name}: sled was not opened (an open writes a snapshot)");
        assert_eq!(ws.read("hangar.lock"), lock, "{name}");
    }
    let log = ws.hangar(&["log", "--json"]);
    let names: Vec<&str> = log.json["runs"].as_array().unwrap().iter().filter_map(|r| r["name"].as_str()).collect();
    for name in ["cold", "noop", "noop-again"] {
        assert!(names.contains(&name), "{name} in {names:?}");
    }
    let c = ws.hangar(&["compare", "--stages", "cold", "noop-again", "--json"]);
    assert_eq!(c.code, 0, "{}{}", c.stdout, c.stderr);
    assert!(c.json["stages"].as_array().unwrap().is_empty(), "same jobs: {}", c.stdout);

    // A change opens it, and its run and the no-ops' are all there after.
    ws.write("data/item1.txt", "changed\n");
    let r = ws.run_ok("p.yaml", &["--name", "changed"]);
    assert_eq!(r.ran(), 3);
    assert!(deferred().is_empty(), "a run that opened the index took it in, flushed, and emptied the journal");
    assert_eq!(ws.hangar(&["log", "--json"]).json["runs"].as_array().unwrap().len(), 4);
}

/// `memo/` holds only what a run remembers to skip work (run memos, lock states): the
/// store's page says any of it may be deleted at any time. Deleted, the next run decides
/// by the index: nothing re-runs, every output and `hangar.lock` byte stays, and a change
/// after still re-runs exactly its jobs.
#[test]
fn deleting_the_memo_changes_nothing_but_time() {
    let ws = fanout_ws(3);
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 7);
    let outputs = |ws: &Ws| -> Vec<(String, String)> {
        ["out/total.txt", "out/upper/item0.txt", "out/count/item2.txt", "hangar.lock"]
            .iter()
            .map(|p| (p.to_string(), ws.read(p)))
            .collect()
    };
    let before = outputs(&ws);
    assert!(std::fs::read_dir(ws.p("cache/memo")).unwrap().count() >= 2, "a run memo and a lock state");
    for round in 0..2 {
        std::fs::remove_dir_all(ws.p("cache/memo")).unwrap();
        assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 0, "round {round}");
        assert_eq!(outputs(&ws), before, "round {round}");
    }
    ws.write("data/item1.txt", "changed\n");
    std::fs::remove_dir_all(ws.p("cache/memo")).unwrap();
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 3, "upper, count of item1 and the total");
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 0);
}
