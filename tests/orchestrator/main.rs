//! The orchestrator's promises, end to end through the real binary in temp workspaces.

mod builtin_args;
#[path = "../common/mod.rs"]
mod common;
mod memo;
use common::Ws;
use std::time::{Duration, Instant};

/// N items, an uppercasing per-item stage, a line-count stage reading a param, an
/// aggregate over the per-item outputs.
fn fanout_ws(n: usize) -> Ws {
    let ws = Ws::new();
    for i in 0..n {
        ws.write(&format!("data/item{i}.txt"), &format!("line one of {i}\nline two\n"));
    }
    ws.write(
        "p.yaml",
        r#"params:
  scale: 2
  unused: 1
inputs:
  items: { glob: "data/*.txt" }
stages:
  upper:
    foreach: items
    run: tr a-z A-Z < ${item} > ${out}
    outs: ["out/upper/${item.stem}.txt"]
  count:
    foreach: items
    run: echo $(( $(wc -l < ${item}) * ${params.scale} )) > ${out}
    outs: ["out/count/${item.stem}.txt"]
  total:
    deps: [upper]
    uses: concat
    outs: [out/total.txt]
"#,
    );
    ws
}

#[test]
fn first_run_runs_all_second_runs_none() {
    let ws = fanout_ws(3);
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 7);
    assert_eq!(r.json["jobs"]["total"], 7);
    assert_eq!(ws.read("out/upper/item1.txt"), "LINE ONE OF 1\nLINE TWO\n");
    assert_eq!(ws.read("out/count/item2.txt"), "4\n");
    assert!(ws.read("out/total.txt").starts_with("LINE ONE OF 0\n"));
    let r2 = ws.run_ok("p.yaml", &[]);
    assert_eq!(r2.ran(), 0);
    assert_eq!(r2.json["jobs"]["cached"], 7);
}

/// `${deps_file}` lists a job's input files, one a line, in dependency order, to the jobs
/// whose command names it; the jobs that do not name it (the fan-out) run as before.
#[test]
fn a_deps_file_lists_the_inputs_of_the_job_that_names_it() {
    let ws = fanout_ws(3);
    let stages = "  list:\n    deps: [upper]\n    run: cp ${deps_file} ${out}\n    outs: [out/list.txt]\n  joined:\n    deps: [upper]\n    run: xargs cat < ${deps_file} > ${out}\n    outs: [out/joined.txt]\n";
    ws.write("p.yaml", &(ws.read("p.yaml") + stages));
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 9);
    assert_eq!(ws.read("out/list.txt"), "out/upper/item0.txt\nout/upper/item1.txt\nout/upper/item2.txt\n");
    assert_eq!(
        ws.read("out/joined.txt"),
        "LINE ONE OF 0\nLINE TWO\nLINE ONE OF 1\nLINE TWO\nLINE ONE OF 2\nLINE TWO\n"
    );
}

#[test]
fn changing_one_input_reruns_exactly_its_jobs_and_dependents() {
    let ws = fanout_ws(4);
    ws.run_ok("p.yaml", &[]);
    ws.write("data/item2.txt", "other\n");
    let st = ws.hangar(&["status", "p.yaml", "--json"]);
    let jobs = &st.json["stages"]["upper"]["jobs"];
    assert_eq!(st.json["stages"]["upper"]["stale"], 1, "{}", st.stdout);
    assert_eq!(jobs[0]["job"], "upper[data/item2.txt]");
    assert!(jobs[0]["reasons"][0].as_str().unwrap().contains("input `data/item2.txt` changed"), "{}", st.stdout);
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.stage("upper", "ran"), 1);
    assert_eq!(r.stage("count", "ran"), 1);
    assert_eq!(r.stage("total", "ran"), 1);
    assert_eq!(r.ran(), 3);
    assert_eq!(ws.read("out/count/item2.txt"), "2\n");
}

#[test]
fn touch_alone_reruns_nothing() {
    let ws = fanout_ws(3);
    ws.run_ok("p.yaml", &[]);
    let later = std::time::SystemTime::now() + Duration::from_secs(5);
    for i in 0..3 {
        let f = std::fs::File::options().write(true).open(ws.p(&format!("data/item{i}.txt"))).unwrap();
        f.set_modified(later).unwrap();
    }
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 0, "{}", r.stdout);
}

#[test]
fn adding_one_item_runs_one_job_per_fanout_stage_plus_aggregate() {
    let ws = fanout_ws(3);
    ws.run_ok("p.yaml", &[]);
    ws.write("data/item9.txt", "new\n");
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.stage("upper", "ran"), 1);
    assert_eq!(r.stage("upper", "cached"), 3);
    assert_eq!(r.stage("count", "ran"), 1);
    assert_eq!(r.stage("total", "ran"), 1);
    assert_eq!(r.ran(), 3);
    assert!(ws.read("out/total.txt").ends_with("NEW\n"));
}

#[test]
fn changing_a_param_reruns_only_stages_that_read_it() {
    let ws = fanout_ws(2);
    ws.run_ok("p.yaml", &[]);
    let src = ws.read("p.yaml");
    ws.write("p.yaml", &src.replace("unused: 1", "unused: 2"));
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 0);
    ws.write("p.yaml", &src.replace("scale: 2", "scale: 3"));
    let st = ws.hangar(&["status", "p.yaml", "--json"]);
    assert!(st.stdout.contains("param `scale` changed"), "{}", st.stdout);
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.stage("count", "ran"), 2);
    assert_eq!(r.stage("upper", "ran"), 0);
    assert_eq!(r.stage("total", "ran"), 0);
    assert_eq!(ws.read("out/count/item0.txt"), "6\n");
}

#[test]
fn deleted_output_is_restored_without_running() {
    let ws = fanout_ws(2);
    ws.run_ok("p.yaml", &[]);
    std::fs::remove_file(ws.p("out/upper/item0.txt")).unwrap();
    std::fs::remove_dir_all(ws.p("out/count")).unwrap();
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 0);
    assert_eq!(r.json["jobs"]["restored"], 3);
    assert_eq!(ws.read("out/upper/item0.txt"), "LINE ONE OF 0\nLINE TWO\n");
    assert_eq!(ws.read("out/count/item1.txt"), "4\n");
}

#[test]
fn identical_rerun_output_stops_the_ripple() {
    let ws = Ws::new();
    ws.write("data/a.txt", "one\ntwo\n");
    ws.write(
        "p.yaml",
        "stages:\n  lines:\n    deps: [data/a.txt]\n    run: wc -l < data/a.txt > ${out}\n    outs: [lines.txt]\n  \
         report:\n    deps: [lines.txt]\n    run: 'echo lines: $(cat lines.txt) > ${out}'\n    outs: [report.txt]\n",
    );
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 2);
    assert_eq!(ws.read("report.txt").trim(), "lines: 2");
    ws.write("data/a.txt", "uno\ndos\n");
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.stage("lines", "ran"), 1);
    assert_eq!(r.stage("report", "ran"), 0, "early cutoff: same line count, report must stay cached");
    assert_eq!(r.stage("report", "cached"), 1);
}

#[test]
fn cycles_print_the_cycle_and_missing_deps_name_the_file() {
    let ws = Ws::new();
    ws.write(
        "c.yaml",
        "stages:\n  a:\n    deps: [c]\n    run: 'true'\n  b:\n    deps: [a]\n    run: 'true'\n  c:\n    deps: [b]\n    run: 'true'\n",
    );
    let r = ws.hangar(&["run", "c.yaml"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("a -> b -> c -> a"), "{}", r.stderr);
    assert!(r.stderr.contains("c.yaml:"), "{}", r.stderr);

    ws.write("f.yaml", "stages:\n  a:\n    deps: [x.txt]\n    run: cp x.txt ${out}\n    outs: [y.txt]\n  b:\n    deps: [y.txt]\n    run: cp y.txt ${out}\n    outs: [x.txt]\n");
    let r = ws.hangar(&["run", "f.yaml"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("cycle: a -> b -> a") || r.stderr.contains("cycle: b -> a -> b"), "{}", r.stderr);

    ws.write("m.yaml", "stages:\n  a:\n    deps: [nowhere/missing.txt]\n    run: 'true'\n");
    let r = ws.hangar(&["run", "m.yaml", "--json"]);
    assert_eq!(r.code, 2);
    let err = &r.json["error"];
    assert!(err["message"].as_str().unwrap().contains("nowhere/missing.txt"), "{}", r.stdout);
    assert_eq!(err["detail"]["line"], 3);
    assert_eq!(err["detail"]["field"], "stages.a.deps[0]");
}

#[test]
fn unknown_keys_are_located_with_a_suggestion() {
    let ws = Ws::new();
    ws.write("p.yaml", "stages:\n  a:\n    run: 'true'\n    depz: [x]\n");
    let r = ws.hangar(&["run", "p.yaml"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("p.yaml:4:"), "{}", r.stderr);
    assert!(r.stderr.contains("unknown field `depz`"), "{}", r.stderr);
    assert!(r.stderr.contains("did you mean `deps`?"), "{}", r.stderr);
    ws.write("q.yaml", "params: { seed: 1 }\nstages:\n  a:\n    run: echo ${params.sede}\n");
    let r = ws.hangar(&["run", "q.yaml"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("q.yaml:4:") && r.stderr.contains("did you mean `seed`?"), "{}", r.stderr);
    ws.write("u.yaml", "stages:\n  a:\n    uses: concatt\n    outs: [x]\n");
    let r = ws.hangar(&["run", "u.yaml"]);
    assert!(r.stderr.contains("did you mean `concat`?"), "{}", r.stderr);
}

#[test]
fn shell_injection_through_a_param_or_file_name_stays_literal() {
    let ws = Ws::new();
    ws.write("data/it's $(touch pwned2).txt", "x\n");
    ws.write(
        "p.yaml",
        "params:\n  msg: \"hi'; touch pwned; echo '\"\ninputs:\n  f: { glob: \"data/*.txt\" }\nstages:\n  \
         a:\n    run: echo ${params.msg} > ${out}\n    outs: [msg.txt]\n  \
         b:\n    foreach: f\n    run: cat ${item} > ${out}\n    outs: [\"copy/${item.name}\"]\n",
    );
    ws.run_ok("p.yaml", &[]);
    assert_eq!(ws.read("msg.txt"), "hi'; touch pwned; echo '\n");
    assert!(!ws.p("pwned").exists());
    assert!(!ws.p("pwned2").exists());
    assert_eq!(ws.read("copy/it's $(touch pwned2).txt"), "x\n");
}

/// A run that fails while making its jobs, after it has started opening a new cache's
/// index on a thread, ends only once that open has: the index it leaves is whole (sled's
/// files and the generation written), and the next run opens it. A process that ended
/// mid-open left an index that failed to open ("Read corrupted data").
#[test]
fn a_run_failing_while_its_index_opens_leaves_a_whole_index() {
    for _ in 0..3 {
        let ws = Ws::new();
        ws.write("v.yaml", "inputs:\n  v: { values: [\"../../etc\"] }\nstages:\n  a:\n    foreach: v\n    run: echo x > ${out}\n    outs: [\"${item}/x\"]\n");
        let r = ws.hangar(&["run", "v.yaml"]);
        assert_eq!(r.code, 2, "{}", r.stderr);
        if ws.p("cache/index").exists() {
            assert!(ws.p("cache/index/generation").exists(), "the index was left half made");
        }
        ws.write("ok.yaml", "stages:\n  a:\n    run: echo x > ${out}\n    outs: [x.txt]\n");
        let r = ws.hangar(&["run", "ok.yaml", "--json"]);
        assert_eq!(r.code, 0, "{}", r.stdout);
    }
}

#[test]
fn outs_outside_the_workspace_are_rejected() {
    let ws = Ws::new();
    ws.write("p.yaml", "stages:\n  a:\n    run: echo x > ${out}\n    outs: [../x]\n");
    let r = ws.hangar(&["run", "p.yaml"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("p.yaml:4:") && r.stderr.contains("leaves the workspace"), "{}", r.stderr);
    ws.write("q.yaml", "stages:\n  a:\n    run: echo x > ${out}\n    outs: [/tmp/x]\n");
    assert_eq!(ws.hangar(&["run", "q.yaml"]).code, 2);
    // Through an item value.
    ws.write("v.yaml", "inputs:\n  v: { values: [\"../../etc\"] }\nstages:\n  a:\n    foreach: v\n    run: echo x > ${out}\n    outs: [\"${item}/x\"]\n");
    let r = ws.hangar(&["run", "v.yaml"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    // Through a symbolic link inside the workspace.
    let outside = tempfile::tempdir().unwrap();
    std::os::unix::fs::symlink(outside.path(), ws.p("link")).unwrap();
    ws.write("l.yaml", "stages:\n  a:\n    run: echo x > ${out}\n    outs: [link/x]\n");
    let r = ws.hangar(&["run", "l.yaml", "--json"]);
    assert_eq!(r.code, 1, "{}", r.stdout);
    assert!(r.stdout.contains("outside the workspace"), "{}", r.stdout);
    assert!(!outside.path().join("x").exists());
}

#[test]
fn a_second_run_on_the_same_cache_fails_fast() {
    let ws = Ws::new();
    ws.write("p.yaml", "stages:\n  slow:\n    run: sleep 5 && echo done > ${out}\n    outs: [o.txt]\n");
    let mut first = ws.spawn(&["run", "p.yaml"]);
    ws.wait_for("cache/logs");
    let t = Instant::now();
    let r = ws.hangar(&["run", "p.yaml"]);
    assert!(t.elapsed() < Duration::from_secs(2), "must not wait for the lock");
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("in use by another hangar process"), "{}", r.stderr);
    assert!(!r.stderr.to_lowercase().contains("sled"), "{}", r.stderr);
    assert!(first.wait().unwrap().success());
    assert_eq!(ws.read("o.txt"), "done\n");
}

#[test]
fn sigkill_mid_run_then_rerun_completes_with_correct_outputs() {
    for delay_ms in [300u64, 700, 1100] {
        let ws = Ws::new();
        for i in 0..12 {
            ws.write(&format!("in/{i}.txt"), &format!("{i}\n"));
        }
        // Each job writes its output in two halves with a pause: a partial file must never
        // be taken for a finished one.
        ws.write(
            "p.yaml",
            "inputs:\n  n: { glob: \"in/*.txt\" }\nstages:\n  work:\n    foreach: n\n    \
             run: 'printf \"start \" > ${out}; sleep 0.15; cat ${item} >> ${out}'\n    outs: [\"out/${item.name}\"]\n  \
             all:\n    deps: [work]\n    run: cat ${deps} > ${out}\n    outs: [all.txt]\n",
        );
        let mut child = ws.spawn(&["run", "p.yaml", "--jobs", "2"]);
        std::thread::sleep(Duration::from_millis(delay_ms));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        let r = ws.run_ok("p.yaml", &["--jobs", "2"]);
        assert_eq!(r.json["jobs"]["total"], 13);
        for i in 0..12 {
            assert_eq!(ws.read(&format!("out/{i}.txt")), format!("start {i}\n"), "after kill at {delay_ms} ms");
        }
        let mut names: Vec<String> = (0..12).map(|i| format!("{i}.txt")).collect();
        names.sort();
        let all: String = names.iter().map(|n| format!("start {}\n", n.trim_end_matches(".txt"))).collect();
        assert_eq!(ws.read("all.txt"), all);
        let again = ws.run_ok("p.yaml", &[]);
        assert_eq!(again.ran(), 0);
        let v = ws.hangar(&["verify", "--json"]);
        assert_eq!(v.json["ok"], true, "{}", v.stdout);
    }
}

#[test]
fn stages_fan_out_over_files_an_upstream_job_produced_at_run_time() {
    let ws = Ws::new();
    ws.write("seeds.txt", "3\n");
    ws.write(
        "p.yaml",
        "stages:\n  gen:\n    deps: [seeds.txt]\n    run: 'for i in $(seq $(cat seeds.txt)); do echo v$i > ${out}/v$i.obj; done; echo x > ${out}/notes.md'\n    outs: [gen/]\n  \
         each:\n    foreach: { stage: gen, glob: \"*.obj\" }\n    run: 'cat ${in} ${in} > ${out}'\n    outs: [\"each/${item.stem}.txt\"]\n  \
         sum:\n    deps: [each]\n    run: cat ${deps} > ${out}\n    outs: [sum.txt]\n",
    );
    let st = ws.hangar(&["status", "p.yaml", "--json"]);
    assert_eq!(st.json["stages"]["each"]["pending_expansion"], true, "{}", st.stdout);
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.stage("each", "ran"), 3, "{}", r.stdout);
    assert_eq!(ws.read("sum.txt"), "v1\nv1\nv2\nv2\nv3\nv3\n");
    ws.write("seeds.txt", "4\n");
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.stage("gen", "ran"), 1);
    assert_eq!(r.stage("each", "ran"), 1, "only the new variant's job runs: {}", r.stdout);
    assert_eq!(r.stage("each", "cached"), 3);
    assert_eq!(r.stage("sum", "ran"), 1);
}

#[test]
fn failures_show_stderr_and_keep_going_runs_the_rest() {
    let ws = Ws::new();
    ws.write(
        "p.yaml",
        "inputs:\n  v: { values: [1, 2, 3] }\nstages:\n  a:\n    foreach: v\n    \
         run: 'if [ ${item} = 2 ]; then echo \"boom on two\" >&2; exit 3; fi; echo ${item} > ${out}'\n    outs: [\"a/${item}.txt\"]\n  \
         b:\n    deps: [a]\n    run: cat ${deps} > ${out}\n    outs: [b.txt]\n  \
         c:\n    run: echo independent > ${out}\n    outs: [c.txt]\n",
    );
    let r = ws.hangar(&["run", "p.yaml", "--json", "--keep-going", "--jobs", "1"]);
    assert_eq!(r.code, 1);
    assert_eq!(r.json["jobs"]["failed"], 1);
    assert_eq!(r.stage("b", "skipped"), 1);
    assert_eq!(r.stage("c", "ran"), 1);
    assert_eq!(r.stage("a", "ran"), 2);
    let msg = r.json["failures"][0]["message"].as_str().unwrap();
    assert!(msg.contains("boom on two") && msg.contains("status 3"), "{msg}");
    let log = r.json["failures"][0]["log"].as_str().unwrap();
    assert!(std::fs::read_to_string(log).unwrap().contains("boom on two"));
    let human = ws.hangar(&["run", "p.yaml"]);
    assert_eq!(human.code, 1);
    assert!(human.stderr.contains("boom on two"), "{}", human.stderr);
}

#[test]
fn retries_and_timeouts() {
    let ws = Ws::new();
    ws.write(
        "p.yaml",
        "stages:\n  flaky:\n    retries: 2\n    run: 'n=$(cat count 2>/dev/null || echo 0); n=$((n+1)); echo $n > count; [ $n -ge 3 ] && echo ok > ${out}'\n    outs: [f.txt]\n  \
         hang:\n    timeout: 0.5s\n    run: 'sleep 30 & sleep 30; echo late > ${out}'\n    outs: [h.txt]\n",
    );
    let t = Instant::now();
    let r = ws.hangar(&["run", "p.yaml", "--json", "--keep-going"]);
    assert!(t.elapsed() < Duration::from_secs(10), "timeout must kill the process group");
    assert_eq!(r.code, 1);
    assert_eq!(r.stage("flaky", "ran"), 1, "{}", r.stdout);
    assert_eq!(ws.read("count"), "3\n");
    assert_eq!(r.stage("hang", "failed"), 1);
    assert!(r.json["failures"][0]["message"].as_str().unwrap().contains("timed out"));
    assert!(!ws.p("h.txt").exists());
}

#[test]
fn a_two_cpu_job_takes_two_slots() {
    let ws = Ws::new();
    ws.write(
        "p.yaml",
        "inputs:\n  v: { values: [a, b] }\nstages:\n  wide:\n    foreach: v\n    resources: { cpus: 2 }\n    \
         run: 'date +%s.%N > ${out}; sleep 0.4; date +%s.%N >> ${out}'\n    outs: [\"w/${item}\"]\n",
    );
    ws.run_ok("p.yaml", &["--jobs", "2"]);
    let span = |f: &str| -> (f64, f64) {
        let t: Vec<f64> = ws.read(f).lines().map(|l| l.parse().unwrap()).collect();
        (t[0], t[1])
    };
    let (a0, a1) = span("w/a");
    let (b0, b1) = span("w/b");
    assert!(a1 <= b0 || b1 <= a0, "2-cpu jobs overlapped on 2 slots: {a0}-{a1} vs {b0}-{b1}");
}

#[test]
fn force_matrix_dry_run_and_builtin() {
    let ws = Ws::new();
    ws.write(
        "p.yaml",
        r#"stages:
  grid:
    matrix: { x: [1, 2], y: [a, b] }
    run: echo ${matrix.x}${matrix.y} > ${out}
    outs: ["g/${matrix.x}-${matrix.y}"]
  cat:
    deps: [grid]
    uses: concat
    with: { header: "grid of ${stage}" }
    outs: [all.txt]
"#,
    );
    let dry = ws.hangar(&["run", "p.yaml", "--dry-run", "--json"]);
    assert_eq!(dry.code, 0);
    assert_eq!(dry.json["jobs"]["would_run"], 5);
    assert!(!ws.p("g").exists(), "a dry run writes nothing");
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.stage("grid", "ran"), 4);
    assert_eq!(ws.read("all.txt"), "grid of cat\n1a\n1b\n2a\n2b\n");
    let f = ws.run_ok("p.yaml", &["--force", "grid"]);
    assert_eq!(f.stage("grid", "ran"), 4);
    assert_eq!(f.stage("cat", "cached"), 1, "forced re-run with identical outputs: early cutoff");
    assert_eq!(ws.hangar(&["run", "p.yaml", "--force", "gird"]).code, 2);
}

#[test]
fn gc_frees_unreferenced_objects_and_verify_finds_corruption() {
    let ws = fanout_ws(2);
    ws.run_ok("p.yaml", &[]);
    ws.write("data/item0.txt", "changed\n");
    ws.run_ok("p.yaml", &[]);
    let dry = ws.hangar(&["gc", "--dry-run", "--json"]);
    assert!(dry.json["objects_removed"].as_u64().unwrap() >= 2, "{}", dry.stdout);
    let g = ws.hangar(&["gc", "--json"]);
    assert_eq!(g.json["objects_removed"], dry.json["objects_removed"]);
    assert!(g.json["bytes_freed"].as_u64().unwrap() > 0);
    assert_eq!(ws.hangar(&["gc", "--json"]).json["objects_removed"], 0);
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 0, "gc keeps what the latest run uses");
    let v = ws.hangar(&["verify", "--json"]);
    assert_eq!(v.code, 0);
    // Corrupt one object behind hangar's back.
    let obj = walk(&ws.p("cache/objects")).into_iter().next().unwrap();
    let mut perms = std::fs::metadata(&obj).unwrap().permissions();
    #[allow(clippy::permissions_set_readonly_false)]
    perms.set_readonly(false);
    std::fs::set_permissions(&obj, perms).unwrap();
    std::fs::write(&obj, "garbage").unwrap();
    let v = ws.hangar(&["verify", "--json"]);
    assert_eq!(v.code, 1);
    assert_eq!(v.json["corrupt"].as_array().unwrap().len(), 1);
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = vec![];
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        if e.path().is_dir() {
            out.extend(walk(&e.path()));
        } else {
            out.push(e.path());
        }
    }
    out.sort();
    out
}

#[test]
fn dag_renders_every_format() {
    let ws = fanout_ws(1);
    let dot = ws.hangar(&["dag", "p.yaml", "--format", "dot"]);
    assert!(dot.stdout.contains("\"upper\" -> \"total\""), "{}", dot.stdout);
    let m = ws.hangar(&["dag", "p.yaml", "--format", "mermaid"]);
    assert!(m.stdout.starts_with("flowchart LR") && m.stdout.contains("upper --> total"), "{}", m.stdout);
    let t = ws.hangar(&["dag", "p.yaml"]);
    assert!(t.stdout.contains("total (uses concat)  <- upper"), "{}", t.stdout);
}

#[test]
fn sigterm_stops_the_jobs_in_flight_and_exits_130() {
    let ws = Ws::new();
    ws.write("p.yaml", "stages:\n  long:\n    run: 'echo $$ > pid; sleep 30; echo late > ${out}'\n    outs: [o.txt]\n");
    let mut child = ws.spawn(&["run", "p.yaml"]);
    let t = Instant::now();
    ws.wait_for("pid");
    std::thread::sleep(Duration::from_millis(100));
    let job_pid: i32 = ws.read("pid").trim().parse().unwrap();
    // SAFETY: plain syscall on a pid we started.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = child.wait().unwrap();
    assert!(t.elapsed() < Duration::from_secs(10));
    assert_eq!(status.code(), Some(130));
    // SAFETY: signal 0 only probes whether the process exists.
    assert_ne!(unsafe { libc::kill(job_pid, 0) }, 0, "the job's process must be gone");
    assert!(!ws.p("o.txt").exists());
    // Nothing half-done is trusted: the next run runs the job.
    ws.write("p.yaml", "stages:\n  long:\n    run: 'echo done > ${out}'\n    outs: [o.txt]\n");
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 1);
}

#[test]
fn log_lists_runs_and_the_lockfile_traces_outputs_to_keys() {
    let ws = fanout_ws(2);
    ws.run_ok("p.yaml", &[]);
    ws.write("data/item0.txt", "changed\n");
    ws.run_ok("p.yaml", &[]);
    let log = ws.hangar(&["log", "--json"]);
    let runs = log.json["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[0]["jobs"]["ran"], 3, "newest first: {}", log.stdout);
    assert_eq!(runs[1]["jobs"]["ran"], 5);
    let lock: serde_json::Value = serde_json::from_str(&ws.read("hangar.lock")).unwrap();
    let job = &lock["p.yaml"]["stages"]["upper"]["upper[data/item0.txt]"];
    assert_eq!(job["key"].as_str().unwrap().len(), 64);
    let h = job["outputs"]["out/upper/item0.txt"].as_str().unwrap();
    assert_eq!(h, blake3::hash(b"CHANGED\n").to_hex().as_str());
    assert!(lock["p.yaml"]["stages"]["total"]["total"]["outputs"]["out/total.txt"].is_string());
}

#[test]
fn inputs_may_live_outside_the_workspace_but_outs_may_not() {
    let data = tempfile::tempdir().unwrap();
    std::fs::write(data.path().join("a.txt"), "alpha\n").unwrap();
    std::fs::write(data.path().join("b.txt"), "beta\n").unwrap();
    let ws = Ws::new();
    // Both spellings: relative through `..`, and absolute.
    let rel = format!("../{}", data.path().file_name().unwrap().to_string_lossy());
    let abs = data.path().display().to_string();
    ws.write(
        "p.yaml",
        &format!(
            "params: {{ data: \"{rel}\" }}\ninputs:\n  shared: {{ glob: \"${{params.data}}/*.txt\" }}\nstages:\n  copy:\n    foreach: shared\n    run: cp ${{item}} ${{out}}\n    outs: [\"out/${{item.name}}\"]\n  \
             both:\n    deps: [\"{abs}/a.txt\", \"${{params.data}}/b.txt\"]\n    run: cat ${{deps}} > ${{out}}\n    outs: [both.txt]\n"
        ),
    );
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 3, "{}", r.stdout);
    assert_eq!(ws.read("out/b.txt"), "beta\n");
    assert_eq!(ws.read("both.txt"), "alpha\nbeta\n");
    std::fs::write(data.path().join("b.txt"), "BETA\n").unwrap();
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!((r.stage("copy", "ran"), r.stage("both", "ran")), (1, 1));
}

#[test]
fn only_runs_the_named_stages_and_their_upstream_and_forgets_nothing_else() {
    let ws = Ws::new();
    ws.write("a.txt", "a1\n");
    ws.write("c.txt", "c1\n");
    ws.write(
        "p.yaml",
        "stages:
  a:
    run: cat a.txt > ${out}
    outs: [out/a.txt]
  b:
    deps: [out/a.txt]
    run: cat ${deps} > ${out}
    outs: [out/b.txt]
  c:
    run: cat c.txt > ${out}
    outs: [out/c.txt]
",
    );
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 3);
    ws.write("a.txt", "a2\n");
    ws.write("c.txt", "c2\n");
    // b depends on a through the file a produces: --only b runs both, not c.
    let r = ws.run_ok("p.yaml", &["--only", "b"]);
    assert_eq!((r.stage("a", "ran"), r.stage("b", "ran")), (1, 1), "{}", r.stdout);
    assert!(r.json["stages"].get("c").is_none(), "{}", r.stdout);
    assert_eq!(ws.read("out/b.txt"), "a2\n");
    assert_eq!(ws.read("out/c.txt"), "c1\n", "c is left as it was");
    // c is still known (stale, not missing), to status, gc and the lockfile.
    let st = ws.hangar(&["status", "p.yaml", "--json"]);
    assert_eq!(st.json["stages"]["c"]["stale"], 1, "{}", st.stdout);
    let gc = ws.hangar(&["gc", "--dry-run", "--json"]);
    assert_eq!(gc.json["jobs_kept"], 3, "a and b (new), c (untouched): {}", gc.stdout);
    assert!(ws.read("hangar.lock").contains("out/c.txt"));
    let bad = ws.hangar(&["run", "p.yaml", "--only", "bb", "--json"]);
    assert_eq!(bad.code, 2);
    assert!(bad.json["error"]["message"].as_str().unwrap().contains("did you mean `b`"), "{}", bad.stdout);
    assert_eq!(ws.run_ok("p.yaml", &[]).ran(), 1, "only c was left to run");
}

/// `hangar bench orchestrator` at a small size: each scenario runs exactly the jobs it
/// should (the bench refuses to print figures otherwise), and a no-op leaves the lockfile.
#[test]
fn the_orchestrator_bench_runs_each_scenarios_jobs() {
    let ws = Ws::new();
    let r = ws.hangar(&["bench", "orchestrator", "--items", "30", "--json"]);
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(
        r.json["jobs_run"],
        serde_json::json!({"cold": 31, "noop": 0, "noop_again": 0, "changed_one": 2, "added_one": 2, "added_again": 2, "noop_settled": 0, "changed_settled": 2, "added_settled": 2})
    );
    assert!(r.json["noop_s"].as_f64().is_some_and(|s| s > 0.0), "{}", r.stdout);
    // The split of a change: its two jobs' own seconds, within the run's; none for a no-op.
    let jobs_s = |phase: &str| r.json["jobs_s"][phase].as_f64().unwrap();
    assert_eq!(jobs_s("noop"), 0.0, "{}", r.stdout);
    let changed = r.json["changed_one_s"].as_f64().unwrap();
    assert!(jobs_s("changed_one") > 0.0 && jobs_s("changed_one") <= changed, "{}", r.stdout);
}

/// A shell job's stdin is empty (hangar's go-ahead line is read before the script runs),
/// so a command reading stdin ends instead of waiting.
#[test]
fn a_jobs_stdin_is_empty() {
    let ws = Ws::new();
    ws.write(
        "p.yaml",
        "stages:\n  a:\n    run: cat > ${out}; echo done >> ${out}\n    outs: [a.txt]\n    timeout: 20s\n",
    );
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 1);
    assert_eq!(ws.read("a.txt"), "done\n");
}
