//! Trying a variation (issue 20, first part): `hangar run --set KEY=VALUE` and
//! `--params-file` override `params:` for one run, checked against the file's values;
//! only the jobs reading a changed param re-run, switching back restores the first run's
//! outputs without running anything, and the run record keeps `--name` and the overrides.

mod common;
use common::Ws;

const PIPE: &str = "
params:
  alpha: 0.05
  train: { epochs: 12, preset: small }
stages:
  calibrate:
    run: echo alpha ${params.alpha} > ${out}
    outs: [out/alpha.txt]
  train:
    run: echo epochs ${params.train.epochs} ${params.train.preset} > ${out}
    outs: [out/train.txt]
  report:
    deps: [calibrate, train]
    run: cat ${deps} > ${out}
    outs: [out/report.txt]
";

fn ws() -> Ws {
    let ws = Ws::new();
    ws.write("p.yaml", PIPE);
    ws
}

#[test]
fn a_variation_reruns_what_reads_it_and_switching_back_runs_nothing() {
    let ws = ws();
    let first = ws.run_ok("p.yaml", &[]);
    assert_eq!(first.ran(), 3);
    let report = ws.read("out/report.txt");

    let a = ws.run_ok("p.yaml", &["--set", "alpha=0.1", "--name", "alpha-0.1"]);
    assert_eq!((a.stage("calibrate", "ran"), a.stage("train", "ran"), a.stage("report", "ran")), (1, 0, 1));
    assert_eq!(ws.read("out/alpha.txt"), "alpha 0.1\n");
    assert_eq!(a.json["name"], "alpha-0.1");
    assert_eq!(a.json["overrides"], serde_json::json!({"alpha": 0.1}));

    ws.write("v.yaml", "train: { epochs: 40 }\n");
    let b = ws.run_ok("p.yaml", &["--params-file", "v.yaml", "--set", "train.preset=cpu"]);
    // alpha is back to the file's value: its first output comes back from the cache.
    assert_eq!((b.stage("calibrate", "ran"), b.stage("calibrate", "restored"), b.stage("train", "ran")), (0, 1, 1));
    assert_eq!(ws.read("out/train.txt"), "epochs 40 cpu\n");
    assert_eq!(b.json["overrides"], serde_json::json!({"train.epochs": 40, "train.preset": "cpu"}));

    let back = ws.run_ok("p.yaml", &[]);
    assert_eq!(back.ran(), 0, "{}", back.stdout);
    assert_eq!(ws.read("out/report.txt"), report, "the first run's bytes are restored");
    assert!(back.json.get("overrides").is_none() && back.json.get("name").is_none(), "{}", back.stdout);

    let log = ws.hangar(&["log"]);
    assert!(log.stdout.contains("    name alpha-0.1  set alpha=0.1\n"), "{}", log.stdout);
    assert!(log.stdout.contains("    set train.epochs=40 train.preset=\"cpu\"\n"), "{}", log.stdout);
}

#[test]
fn a_wrong_key_or_kind_is_an_error_naming_the_param() {
    let ws = ws();
    let r = ws.hangar(&["run", "p.yaml", "--set", "train.epoch=40"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("`params` has no `train.epoch`") && r.stderr.contains("did you mean `train.epochs`?"),
        "{}",
        r.stderr
    );
    // Located at the param the file defines (its nearest existing ancestor).
    assert!(r.stderr.contains("p.yaml:4:"), "{}", r.stderr);

    let r = ws.hangar(&["run", "p.yaml", "--set", "train.epochs=many", "--json"]);
    assert_eq!(r.code, 2);
    assert_eq!(r.json["error"]["kind"], "pipeline", "{}", r.stdout);
    let msg = r.json["error"]["message"].as_str().unwrap();
    assert!(msg.contains("`params.train.epochs` is a number in the file; `many` is not"), "{msg}");

    let r = ws.hangar(&["run", "p.yaml", "--set", "alpha"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("`alpha` is not KEY=VALUE"), "{}", r.stderr);
    assert!(!ws.p("out").exists(), "nothing ran");
}

const METRICS_PIPE: &str = r#"
params: { alpha: 0.05, epochs: 12 }
metrics: [out/m.json]
stages:
  m:
    run: |
      echo "{\"coverage\": ${params.alpha}, \"epochs\": ${params.epochs}}" > ${out}
    outs: [out/m.json]
"#;

#[test]
fn compare_puts_runs_side_by_side_with_the_params_that_differ() {
    let ws = Ws::new();
    ws.write("m.yaml", METRICS_PIPE);
    ws.run_ok("m.yaml", &["--name", "base"]);
    ws.run_ok("m.yaml", &["--set", "alpha=0.1", "--name", "a1"]);
    ws.run_ok("m.yaml", &["--set", "epochs=40", "--name", "e40"]);

    let c = ws.hangar(&["compare", "base", "a1", "e40", "--json"]);
    assert_eq!(c.code, 0, "{}{}", c.stdout, c.stderr);
    assert_eq!(c.json["params"], serde_json::json!(["alpha", "epochs"]));
    let rows = c.json["runs"].as_array().unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["base", "a1", "e40"]);
    assert_eq!(rows[1]["params"], serde_json::json!({"alpha": 0.1, "epochs": null}));
    let cov = |i: usize| &rows[i]["metrics"]["out/m.json:coverage"];
    assert_eq!(cov(0)["value"], 0.05);
    assert!(cov(0)["delta"].is_null(), "the first run is the baseline");
    assert!((cov(1)["delta"].as_f64().unwrap() - 0.05).abs() < 1e-12);
    assert_eq!(rows[2]["metrics"]["out/m.json:epochs"]["delta"], 28.0);

    let csv = ws.hangar(&["compare", "base", "a1", "--csv"]);
    let lines: Vec<&str> = csv.stdout.lines().collect();
    assert_eq!(lines[0], "run,alpha,out/m.json:coverage,Δ,out/m.json:epochs,Δ", "only alpha differs here");
    assert_eq!(lines[1], "base,-,0.05,,12,");
    assert_eq!(lines[2], "a1,0.1,0.1,+0.0500,12,+0.0000");

    // For a person: a column per run, rounded, the unchanged metric left out unless --all.
    let text = ws.hangar(&["compare", "base", "a1"]);
    let lines: Vec<&str> = text.stdout.lines().collect();
    let row = |name: &str| lines.iter().find(|l| l.starts_with(name)).copied().unwrap_or_default();
    assert!(lines[0].ends_with("base      a1        Δ"), "{}", text.stdout);
    assert_eq!(row("  alpha").split_whitespace().collect::<Vec<_>>(), ["alpha", "-", "0.1"], "{}", text.stdout);
    assert!(lines.contains(&"out/m.json"), "{}", text.stdout);
    assert_eq!(row("  coverage").split_whitespace().collect::<Vec<_>>(), ["coverage", "0.0500", "0.1000", "+0.0500"]);
    assert!(row("  epochs").is_empty() && text.stdout.contains("(1 unchanged metric(s) not shown; --all shows them)"));
    let every = ws.hangar(&["compare", "base", "a1", "--all"]);
    assert!(every.stdout.lines().any(|l| l.split_whitespace().eq(["epochs", "12", "12"])), "{}", every.stdout);
    // By default the two latest runs; an unknown run is an error that says where to look.
    let text = ws.hangar(&["compare"]);
    assert!(text.stdout.lines().next().unwrap().split_whitespace().eq(["a1", "e40", "Δ"]), "{}", text.stdout);
    let bad = ws.hangar(&["compare", "basse"]);
    assert_eq!(bad.code, 2);
    assert!(
        bad.stderr.contains("no recorded run is `basse` (did you mean `base`?)") && bad.stderr.contains("hangar log"),
        "{}",
        bad.stderr
    );
}

#[test]
fn compare_stages_names_the_stages_a_change_re_ran_and_why() {
    let ws = ws();
    let base = ws.run_ok("p.yaml", &["--name", "base"]);
    ws.run_ok("p.yaml", &["--set", "alpha=0.1", "--name", "a1"]);
    let c = ws.hangar(&["compare", "--stages", "base", "a1", "--json"]);
    assert_eq!(c.code, 0, "{}{}", c.stdout, c.stderr);
    let stages: Vec<&str> = c.json["stages"].as_array().unwrap().iter().map(|s| s["stage"].as_str().unwrap()).collect();
    assert_eq!(stages, ["calibrate", "report"], "{}", c.stdout);
    assert_eq!(c.json["same"], serde_json::json!(["train"]));
    // The rendered command holds the value too.
    let why = serde_json::json!(["the command changed", "param `alpha` changed"]);
    assert_eq!(c.json["stages"][0]["changed"][0]["reasons"], why);
    assert_eq!(
        c.json["stages"][1]["changed"][0]["reasons"],
        serde_json::json!(["upstream output `out/alpha.txt` (of `calibrate`) changed"])
    );
    assert_eq!(c.json["runs"][0], base.json["run_id"]);

    let text = ws.hangar(&["compare", "--stages", "base", "a1"]);
    assert!(
        text.stdout.contains("calibrate: 1 job(s) differ\n  calibrate: the command changed; param `alpha` changed\n"),
        "{}",
        text.stdout
    );
    assert!(text.stdout.ends_with("same keys: train\n"), "{}", text.stdout);

    let one = ws.hangar(&["compare", "--stages", "base"]);
    assert_eq!(one.code, 2);
    assert!(one.stderr.contains("compare --stages takes two runs, not 1"), "{}", one.stderr);
}

#[test]
fn checkout_puts_a_runs_files_back_and_refuses_once_gc_removed_them() {
    let ws = ws();
    ws.run_ok("p.yaml", &["--name", "base"]);
    let base_report = ws.read("out/report.txt");
    ws.run_ok("p.yaml", &["--set", "alpha=0.1", "--set", "train.preset=a b", "--name", "a1"]);
    assert_eq!(ws.read("out/alpha.txt"), "alpha 0.1\n");

    let c = ws.hangar(&["checkout", "base", "--json"]);
    assert_eq!(c.code, 0, "{}{}", c.stdout, c.stderr);
    assert_eq!((c.json["jobs"].as_u64(), c.json["files"].as_u64()), (Some(3), Some(3)));
    assert_eq!(ws.read("out/alpha.txt"), "alpha 0.05\n");
    assert_eq!(ws.read("out/report.txt"), base_report);
    let lock: serde_json::Value = serde_json::from_str(&ws.read("hangar.lock")).unwrap();
    let log = ws.hangar(&["log", "--json"]);
    let base_id = log.json["runs"].as_array().unwrap().iter().find(|r| r["name"] == "base").unwrap()["run_id"].clone();
    assert_eq!(lock["p.yaml"]["run"], base_id, "hangar.lock describes the checked-out run");

    // Back to a1 from the cache, then the file's params again: nothing runs.
    ws.hangar(&["checkout", "a1"]);
    assert_eq!(ws.read("out/train.txt"), "epochs 12 a b\n");
    let back = ws.run_ok("p.yaml", &[]);
    assert_eq!((back.ran(), back.json["jobs"]["restored"].as_u64()), (0, Some(3)), "{}", back.stdout);
    assert_eq!(ws.read("out/report.txt"), base_report);

    // gc keeps what the pipeline's latest run and every named run refer to (DVC keeps
    // named experiments): a1 survives it; an unnamed run's own jobs go.
    let unnamed = ws.run_ok("p.yaml", &["--set", "alpha=0.2", "--set", "train.preset=c d"]);
    let unnamed = unnamed.json["run_id"].as_str().unwrap().to_string();
    ws.run_ok("p.yaml", &[]);
    // The dry run names each run that would lose jobs; --unpin lets a named one go.
    let dry = ws.hangar(&["gc", "--dry-run"]);
    assert!(dry.stdout.contains("runs that would lose jobs"), "{}", dry.stdout);
    assert!(dry.stdout.contains(&format!("  {unnamed}: 3 of 3 job(s)\n")), "{}", dry.stdout);
    assert!(!dry.stdout.contains("  a1:") && !dry.stdout.contains("  base:"), "{}", dry.stdout);
    let unpinned = ws.hangar(&["gc", "--dry-run", "--unpin", "a1"]);
    assert!(
        unpinned.stdout.lines().any(|l| l.starts_with("  a1: ") && l.ends_with("(named; --unpin)")),
        "{}",
        unpinned.stdout
    );
    let typo = ws.hangar(&["gc", "--unpin", "a11"]);
    assert!(typo.code == 2 && typo.stderr.contains("did you mean `a1`?"), "{}", typo.stderr);
    let gc = ws.hangar(&["gc"]);
    assert_eq!(gc.code, 0);
    assert!(gc.stdout.contains("kept the jobs of named run(s): a1, base"), "{}", gc.stdout);
    assert_eq!(ws.hangar(&["checkout", "a1"]).code, 0);
    assert_eq!(ws.read("out/alpha.txt"), "alpha 0.1\n");
    let refused = ws.hangar(&["checkout", &unnamed]);
    assert_eq!(refused.code, 2);
    for part in [
        &format!("cannot check out run {unnamed}: 3 of its 3 job(s) are no longer in the cache")[..],
        "Nothing was changed",
        "hangar run p.yaml --set alpha=0.2 --set train.preset='c d'",
    ] {
        assert!(refused.stderr.contains(part), "`{part}` in {}", refused.stderr);
    }
    assert_eq!(ws.read("out/alpha.txt"), "alpha 0.1\n", "a refused checkout touches nothing");
}

#[test]
fn checkout_removes_the_outputs_of_jobs_the_run_does_not_have() {
    let ws = Ws::new();
    ws.write(
        "p.yaml",
        "inputs:\n  items: { glob: \"data/*.txt\" }\nstages:\n  up:\n    foreach: items\n    run: tr a-z A-Z < ${item} > ${out}\n    outs: [\"out/${item.stem}.txt\"]\n",
    );
    ws.write("data/a.txt", "a\n");
    ws.run_ok("p.yaml", &["--name", "one"]);
    ws.write("data/b.txt", "b\n");
    ws.run_ok("p.yaml", &["--name", "two"]);
    ws.write("out/mine.txt", "not an output\n");
    let c = ws.hangar(&["checkout", "one"]);
    assert_eq!(c.code, 0, "{}", c.stderr);
    assert!(c.stdout.contains("removed 1 file(s) of jobs it does not have"), "{}", c.stdout);
    assert!(!ws.p("out/b.txt").exists() && ws.read("out/A.txt".to_lowercase().as_str()) == "A\n");
    assert_eq!(ws.read("out/mine.txt"), "not an output\n", "files hangar did not write stay");
    let back = ws.run_ok("p.yaml", &[]);
    assert_eq!((back.ran(), back.json["jobs"]["restored"].as_u64()), (0, Some(1)));
    assert_eq!(ws.read("out/b.txt"), "B\n");
}

#[test]
fn gc_keeps_the_job_keys_of_named_and_recent_runs_only() {
    let ws = Ws::new();
    ws.write("m.yaml", METRICS_PIPE);
    ws.run_ok("m.yaml", &["--set", "alpha=0.5", "--name", "kept"]);
    let old = ws.run_ok("m.yaml", &["--set", "alpha=0.6"]);
    let old_id = old.json["run_id"].as_str().unwrap().to_string();
    let keep = hangar::cache::gc::KEEP_RECENT_JOB_SETS;
    for i in 0..keep {
        ws.run_ok("m.yaml", &["--set", &format!("epochs={}", 100 + i)]);
    }
    let gc = ws.hangar(&["gc", "--json"]);
    assert_eq!(gc.json["job_sets_dropped"], 1, "{}", gc.stdout);
    // The named run keeps its keys and its jobs (a gc root); the old one has no keys.
    let named = ws.hangar(&["checkout", "kept"]);
    assert_eq!(named.code, 0, "{}", named.stderr);
    let dropped = ws.hangar(&["checkout", &old_id]);
    assert!(
        dropped.stderr.contains("no job keys recorded") && dropped.stderr.contains("`hangar gc` dropped them"),
        "{}",
        dropped.stderr
    );
    let log = ws.hangar(&["log", "-n", "100", "--json"]);
    assert_eq!(log.json["runs"].as_array().unwrap().len(), keep + 2, "records stay");
}
