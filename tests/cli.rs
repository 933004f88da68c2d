//! The bytes of what the pipeline commands print and write, which scripts read: `run
//! --json` is the stored run record (keys sorted), `log` lines keep their layout, old run
//! records (without the fields added later) still read, `hangar.lock` is pretty JSON with
//! sorted keys, and `dag --format` takes exactly the engine's format names.

mod common;
use common::Ws;

const PIPE: &str = "
name: tiny
metrics: [out/m.json]
stages:
  a:
    run: |
      echo '{\"acc\": 0.5, \"n\": 3}' > ${out}
    outs: [out/m.json]
  b:
    deps: [a]
    run: cat ${deps} > ${out}
    outs: [out/b.txt]
";

fn ws() -> Ws {
    let ws = Ws::new();
    ws.write("p.yaml", PIPE);
    ws
}

#[test]
fn run_json_is_the_stored_record_with_sorted_keys() {
    let ws = ws();
    let run = ws.run_ok("p.yaml", &[]);
    let keys: Vec<&str> = run.json.as_object().unwrap().keys().map(String::as_str).collect();
    assert_eq!(
        keys,
        [
            "cancelled",
            "dry_run",
            "failures",
            "jobs",
            "kind",
            "metrics",
            "pipeline",
            "provenance",
            "run_id",
            "stages",
            "wall_s",
            "would_run"
        ]
    );
    assert!(run.stdout.starts_with("{\"cancelled\":false,\"dry_run\":false,\"failures\":[],\"jobs\":{\"cached\":0,"));
    assert_eq!(run.json["metrics"]["out/m.json"], serde_json::json!({"acc": 0.5, "n": 3}));
    assert!(run.json["would_run"].is_null());
    let log = ws.hangar(&["log", "--json"]);
    assert_eq!(log.json["runs"][0], run.json, "the record is stored as printed");

    let dry = ws.hangar(&["run", "p.yaml", "-n", "--json"]);
    assert!(dry.json["metrics"].is_null() && dry.json["would_run"] == serde_json::json!([]), "{}", dry.stdout);
    assert_eq!(ws.hangar(&["log", "--json"]).json["runs"].as_array().unwrap().len(), 1, "dry runs are not stored");
}

#[test]
fn log_lines_keep_their_layout() {
    let ws = ws();
    let run = ws.run_ok("p.yaml", &[]);
    let log = ws.hangar(&["log"]);
    assert_eq!(log.code, 0);
    let lines: Vec<&str> = log.stdout.lines().collect();
    assert_eq!(lines.len(), 2, "{}", log.stdout);
    // The kind padded to 11, the pipeline to 28, counts unpadded, the wall time to 8.
    let head = format!(
        "{}  {:<11} {:<28} 2 jobs: 2 ran, 0 cached, 0 restored, 0 failed  ",
        run.json["run_id"].as_str().unwrap(),
        "ran",
        "p.yaml"
    );
    assert!(lines[0].starts_with(&head) && lines[0].ends_with('s'), "{:?}", lines[0]);
    assert_eq!(lines[0].len(), head.len() + 9, "{:?}", lines[0]);
    assert_eq!(lines[1], "    out/m.json: acc=0.5000, n=3");
}

#[test]
fn old_run_records_still_read() {
    let ws = ws();
    ws.run_ok("p.yaml", &[]);
    {
        // A record as the first versions wrote it: no metrics, failures, would_run or
        // cancelled, and stage counts without the later ones.
        let cache = hangar::cache::Cache::open(&ws.p("cache")).unwrap();
        let old = r#"{"run_id":"20000101T000000Z-1","pipeline":"p.yaml","dry_run":false,"jobs":{"total":2,"ran":2,"cached":0,"failed":0,"wall_s":0.25},"stages":{"a":{"total":1,"ran":1},"b":{"total":1,"ran":1}},"wall_s":0.5}"#;
        cache.index().unwrap().runs.insert("20000101T000000Z-1", old.as_bytes()).unwrap();
        cache.index().unwrap().runs.insert("garbage", &b"not a record"[..]).unwrap();
        cache.flush().unwrap();
    }
    let log = ws.hangar(&["log"]);
    assert_eq!(log.code, 0, "{}", log.stderr);
    let last = log.stdout.lines().last().unwrap();
    assert!(
        last.starts_with("20000101T000000Z-1  ran         p.yaml")
            && last.contains("2 jobs: 2 ran, 0 cached, 0 restored"),
        "{last}"
    );
    let json = ws.hangar(&["log", "--json"]);
    assert_eq!(json.json["runs"].as_array().unwrap().len(), 2, "the garbage entry is skipped");
    let report = ws.hangar(&["report", "p.yaml", "--run", "20000101T000000Z-1", "--json"]);
    assert_eq!(report.code, 0, "{}\n{}", report.stdout, report.stderr);
    assert_eq!(report.json["run_id"], "20000101T000000Z-1");
    let page = ws.read("report/index.html");
    assert!(page.contains("run 20000101T000000Z-1") && !page.contains("id=\"metrics\""), "no metrics, no section");
}

#[test]
fn the_lockfile_is_pretty_json_with_sorted_keys_and_keeps_other_pipelines() {
    let ws = ws();
    ws.write("q.yaml", "stages:\n  z:\n    run: echo z > ${out}\n    outs: [out/z.txt]\n");
    ws.run_ok("q.yaml", &[]);
    let run = ws.run_ok("p.yaml", &[]);
    let text = ws.read("hangar.lock");
    let lock: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(text, serde_json::to_string_pretty(&lock).unwrap(), "pretty, sorted, no trailing newline");
    assert_eq!(lock.as_object().unwrap().keys().collect::<Vec<_>>(), ["p.yaml", "q.yaml"]);
    let p = &lock["p.yaml"];
    assert_eq!(p["run"], run.json["run_id"]);
    assert_eq!(p["stages"]["a"]["a"].as_object().unwrap().keys().collect::<Vec<_>>(), ["key", "outputs"]);
    assert!(p["stages"]["b"]["b"]["outputs"]["out/b.txt"].as_str().is_some_and(|h| h.len() == 64));
}

#[test]
fn a_run_that_changes_no_job_leaves_the_lockfile_as_it_was() {
    let ws = ws();
    let first = ws.run_ok("p.yaml", &[]);
    let text = ws.read("hangar.lock");
    let mtime = || std::fs::metadata(ws.p("hangar.lock")).unwrap().modified().unwrap();
    let before = mtime();
    std::thread::sleep(std::time::Duration::from_millis(20));
    let noop = ws.run_ok("p.yaml", &[]);
    assert_eq!(noop.ran(), 0);
    assert_eq!((ws.read("hangar.lock"), mtime()), (text.clone(), before), "not even rewritten");
    let lock: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(lock["p.yaml"]["run"], first.json["run_id"], "the last run that changed the entry");

    // A report of the no-op run shows its outputs without a note: they are the same jobs.
    let rep = ws.hangar(&["report", "p.yaml", "--json"]);
    assert_eq!(
        (rep.json["run_id"].clone(), rep.json["notes"].clone()),
        (noop.json["run_id"].clone(), serde_json::json!([]))
    );

    // A file someone else wrote (a hand edit, a git checkout) is read and merged again.
    ws.write("hangar.lock", "{}");
    ws.run_ok("p.yaml", &[]);
    let again: serde_json::Value = serde_json::from_str(&ws.read("hangar.lock")).unwrap();
    assert_eq!(again["p.yaml"]["stages"], lock["p.yaml"]["stages"]);

    // A changed job changes the entry and its run.
    ws.write("p.yaml", &ws.read("p.yaml").replace("0.5", "0.6"));
    let changed = ws.run_ok("p.yaml", &[]);
    let now: serde_json::Value = serde_json::from_str(&ws.read("hangar.lock")).unwrap();
    assert_eq!(now["p.yaml"]["run"], changed.json["run_id"]);
}

#[test]
fn dag_formats_are_the_engines_names() {
    let ws = ws();
    let text = ws.hangar(&["dag", "p.yaml"]);
    assert_eq!(text.stdout, "a (run)\nb (run)  <- a\n");
    let dot = ws.hangar(&["dag", "p.yaml", "--format", "mermaid", "--json"]);
    assert_eq!(dot.json["format"], "mermaid");
    assert!(dot.json["graph"].as_str().unwrap().starts_with("flowchart LR\n"));
    let bad = ws.hangar(&["dag", "p.yaml", "--format", "Dot"]);
    assert_eq!(bad.code, 2);
    assert!(bad.stderr.contains("[possible values: dot, mermaid, text]"), "{}", bad.stderr);
}

/// `hangar run b` and `hangar run out/b.txt`, as a Snakemake or make user types them: the
/// stage, or the stage that writes the output, is built with what it needs (the pipeline
/// is the default one); a word that is neither gets a did-you-mean; a text file given as a
/// pipeline is not dumped into the error; a `deps:` typo of a stage name is named.
#[test]
fn run_builds_a_stage_or_an_output_named_as_a_target() {
    let ws = Ws::new();
    ws.write("pipelines/default.yaml", PIPE);
    let r = ws.hangar(&["run", "b", "--json"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!((r.stage("a", "ran"), r.stage("b", "ran")), (1, 1), "{}", r.stdout);
    assert_eq!(ws.read("out/b.txt").trim(), r#"{"acc": 0.5, "n": 3}"#);
    std::fs::remove_file(ws.p("out/b.txt")).unwrap();
    let r = ws.hangar(&["run", "out/b.txt", "--json"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.json["stages"].get("b").is_some() && ws.p("out/b.txt").is_file(), "{}", r.stdout);
    let r = ws.hangar(&["run", "out", "--json"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(r.json["jobs"]["total"], 2, "a folder target builds every stage writing into it: {}", r.stdout);
    let r = ws.hangar(&["run", "bb"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("did you mean `hangar run b`?"), "{}", r.stderr);
    let long: String = (0..200).map(|i| format!("line {i}\n")).collect();
    ws.write("notes.yaml", &long);
    let r = ws.hangar(&["run", "notes.yaml"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("expected a pipeline") && !r.stderr.contains("line 150"), "{}", r.stderr);
    ws.write("typo.yaml", "stages:\n  train:\n    run: echo > ${out}\n    outs: [t.txt]\n  use:\n    deps: [trian]\n    run: echo > ${out}\n    outs: [u.txt]\n");
    let r = ws.hangar(&["run", "typo.yaml"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("dep `trian`") && r.stderr.contains("did you mean the stage `train`?"), "{}", r.stderr);
}

/// What to do next is a field of the error: a `help:` line under the message on stderr,
/// `error.hint` beside `error.message` with `--json` (the message itself without it),
/// for a command's error and for a failed job's.
#[test]
fn an_error_says_what_to_do_next_as_a_field_of_its_own() {
    let ws = ws();
    ws.run_ok("p.yaml", &["--name", "first"]);
    let text = ws.hangar(&["checkout", "frist"]);
    assert_eq!(text.code, 2);
    assert!(
        text.stderr.contains("error: no recorded run is `frist` (did you mean `first`?)\n  help: `hangar log` lists"),
        "{}",
        text.stderr
    );
    let json = ws.hangar(&["--json", "checkout", "frist"]);
    let e = &json.json["error"];
    assert_eq!(e["kind"], "no_run");
    assert!(!e["message"].as_str().unwrap().contains("help"), "{e}");
    assert!(e["hint"].as_str().unwrap().starts_with("`hangar log` lists"), "{e}");

    // A job whose out would replace a file hangar did not make.
    ws.write("q.yaml", "stages:\n  c:\n    run: echo c > ${out}\n    outs: [p.yaml]\n");
    let r = ws.hangar(&["run", "q.yaml"]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(r.stderr.contains("which hangar did not make\n  help: move `p.yaml` away"), "{}", r.stderr);
    let r = ws.hangar(&["run", "q.yaml", "--json"]);
    let f = &r.json["failures"][0];
    assert!(f["hint"].as_str().unwrap().starts_with("move `p.yaml` away"), "{}", r.stdout);
    assert!(!f["message"].as_str().unwrap().contains("help:"), "{f}");
}
