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
    assert!(r.json["error"]["hint"].as_str().unwrap().contains("hangar run p.yaml"), "{}", r.stdout);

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

const PARAM_PIPE: &str = "
name: tiny
params: { x: 1 }
metrics: [out/m.json]
stages:
  a:
    run: |
      sleep 0.3; echo '{\"x\": '${params.x}'}' > ${out}
    outs: [out/m.json]
  b:
    deps: [a]
    run: cat ${deps} ${deps} > ${out}
    outs: [out/b.txt]
";

/// Every link and image of the page at `index` that is not an anchor: each must be a
/// relative path to a file inside the report folder (so the folder stands alone).
fn targets(index: &std::path::Path) -> Vec<String> {
    let page = std::fs::read_to_string(index).unwrap();
    let mut out = Vec::new();
    for attr in ["href=\"", "src=\""] {
        for part in page.split(attr).skip(1) {
            let t = part.split('"').next().unwrap().replace("&amp;", "&");
            if !t.starts_with('#') {
                out.push(t);
            }
        }
    }
    out
}

/// Point 8 of issue 36: the report says where its numbers come from (params and
/// overrides, pipeline hash, version, host, start and end, the runs that made the outputs
/// with their job times, a timeline), after a no-op too; it is a folder that stands alone
/// (every link inside it, so a copy keeps working); `--run NAME` shows that run alone;
/// and in Chromium at 1280 px nothing overflows and every image loads.
#[test]
fn the_report_has_provenance_stands_alone_and_shows_a_named_run_alone() {
    let ws = Ws::new();
    ws.write("p.yaml", PARAM_PIPE);
    ws.run_ok("p.yaml", &["--set", "x=7", "--name", "seven"]);
    ws.run_ok("p.yaml", &["--name", "one"]);
    let noop = ws.run_ok("p.yaml", &[]);
    assert_eq!(noop.ran(), 0);
    let r = ws.hangar(&["report", "p.yaml", "-o", "rep", "--json"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let page = ws.read("rep/index.html");
    for part in [
        "<table id=\"provenance\">",
        &format!("<code>{}</code>", noop.json["run_id"].as_str().unwrap()),
        "no-op",
        "blake3 <code>",
        env!("CARGO_PKG_VERSION"),
        "<table id=\"params\">",
        "<table id=\"made-by\">",
        "id=\"timeline\"",
        "started",
    ] {
        assert!(page.contains(part), "`{part}` in the page");
    }
    // The stage times are those of the run that made the outputs, not the no-op's zeros.
    let row = page.split("<tr><td><code>a</code></td>").nth(1).unwrap();
    let secs: f64 = row.split("</td>").nth(6).unwrap().trim_start_matches("<td>").parse().unwrap();
    assert!(secs >= 0.3, "stage a took its sleep in the run that made it: {secs} in {row}");

    // Self-contained: every target is inside the folder, and a copy elsewhere keeps them.
    let elsewhere = tempfile::tempdir().unwrap();
    common::copy_tree(&ws.p("rep"), &elsewhere.path().join("rep"));
    let index = elsewhere.path().join("rep/index.html");
    let links = targets(&index);
    assert!(links.iter().any(|l| l == "files/out/m.json"), "{links:?}");
    for t in &links {
        assert!(!t.contains("..") && !t.contains("://") && !t.starts_with('/'), "a link out of the folder: {t}");
        assert!(elsewhere.path().join("rep").join(t).is_file(), "broken link in the copy: {t}");
    }

    // `--run seven`: that run's outputs and metrics, not the workspace's.
    let r = ws.hangar(&["report", "p.yaml", "--run", "seven", "-o", "rep7", "--json"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(ws.read("rep7/files/out/m.json").trim(), "{\"x\": 7}", "the named run's file, from the cache");
    assert_eq!(ws.read("out/m.json").trim(), "{\"x\": 1}", "the workspace is untouched");
    let page7 = ws.read("rep7/index.html");
    assert!(page7.contains("<td><code>x</code></td><td>7</td><td>--set (file: 1)</td>"), "the override is marked");
    assert!(!page7.contains("The outputs shown are those of the latest run"));

    if let Some(dom) = common::load_in_chromium(&index) {
        assert!(dom.contains("<table id=\"provenance\">"));
    }
}
