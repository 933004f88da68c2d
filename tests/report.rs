//! `hangar report` on a small shell pipeline: it refuses before any run (saying what to
//! do), then writes one page with the stage graph and table, replacing the previous page.
//! (The full report, with curves, tables and renders, is checked in tests/pipeline_e2e.rs.)

mod common;

use common::Ws;
use std::os::unix::fs::MetadataExt;

const PIPE: &str = "
name: tiny
metrics: [out/m.json]
stages:
  a:
    description: writes <one> number
    run: |
      echo '{\"acc\": 0.5}' > ${out}
    outs: [out/m.json]
  b:
    deps: [a]
    run: cat ${deps} > ${out}
    outs: [out/b.txt]
";

#[test]
fn report_before_a_run_says_what_to_do_then_draws_the_stages() {
    let ws = Ws::new();
    ws.write("p.yaml", PIPE);
    let r = ws.hangar(&["report", "p.yaml", "--json"]);
    assert_eq!(r.code, 2);
    assert_eq!(r.json["error"]["kind"], "no_run");
    assert!(r.json["error"]["message"].as_str().unwrap().contains("hangar run p.yaml"), "{}", r.stdout);

    ws.run_ok("p.yaml", &[]);
    let r = ws.hangar(&["report", "p.yaml", "-o", "out/report", "--json"]);
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(r.json["images"], 0);
    let page = ws.read("out/report/index.html");
    assert!(page.contains("<table id=\"stages\">") && page.contains("<table id=\"metrics\">"));
    assert!(page.contains("writes &lt;one&gt; number"), "descriptions are escaped");
    assert!(!page.contains("cpu hours"), "a local run has no cluster accounting to show");
    assert_eq!(page.matches("class=\"edge\"").count(), 1, "a -> b");
    assert!(!page.contains("id=\"training\""), "no train stage, no training section");

    // A second report replaces the first as a whole, and leaves no temp folder behind; a
    // file the user put into the folder is never replaced (issue 33: `report -o .`).
    let unknown = ws.hangar(&["report", "p.yaml", "--run", "20000101T000000Z-1", "-o", "out/report"]);
    assert_eq!(unknown.code, 2, "{}", unknown.stderr);
    assert!(unknown.stderr.contains("hangar log"), "{}", unknown.stderr);
    assert!(ws.p("out/report/index.html").exists(), "a failed report leaves the old one alone");
    std::fs::write(ws.p("out/report/mine.txt"), "mine").unwrap();
    let refused = ws.hangar(&["report", "p.yaml", "-o", "out/report"]);
    assert_eq!(refused.code, 2, "{}", refused.stderr);
    assert!(refused.stderr.contains("mine.txt"), "{}", refused.stderr);
    std::fs::remove_file(ws.p("out/report/mine.txt")).unwrap();
    // A killed report's temporary (hangar marks it as its own before writing into it).
    std::fs::create_dir_all(ws.p("out/.report.tmp-999999")).unwrap();
    std::fs::write(ws.p("out/.report.tmp-999999/.hangar-output"), "img\n").unwrap();
    let before = std::fs::metadata(ws.p("out/report/index.html")).unwrap().ino();
    assert_eq!(ws.hangar(&["report", "p.yaml", "-o", "out/report"]).code, 0);
    assert_ne!(std::fs::metadata(ws.p("out/report/index.html")).unwrap().ino(), before, "replaced whole");
    let leftovers: Vec<_> = std::fs::read_dir(ws.p("out"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty());
}
