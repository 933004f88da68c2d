//! Recorded job keys: a small pipeline that exercises every key component (an input item,
//! a file a command names, path deps on upstream outputs, on a glob and on a folder,
//! params, a matrix, an environment, a fan-out over an input set and over a stage, a
//! built-in kind with a file argument) must keep exactly these keys. A key that moves
//! invalidates every cache in the field, so a change here is a decision (bump
//! `KEY_VERSION`), never a side effect of a refactor.

mod common;
use common::Ws;
use std::collections::BTreeMap;

const PIPELINE: &str = r#"params:
  scale: 2
  cfg: { depth: 3 }
inputs:
  items: { glob: "data/*.txt" }
  names: { values: [alpha, beta] }
stages:
  upper:
    foreach: items
    run: tr a-z A-Z < ${item} > ${out}
    outs: ["out/upper/${item.stem}.txt"]
  count:
    foreach: items
    matrix: { k: [1, 2] }
    env: { vars: { SCALE: "${params.scale}" } }
    run: sh scripts/count.sh ${item} ${matrix.k} > ${out}
    outs: ["out/count/${item.stem}-${matrix.k}.txt"]
  greet:
    foreach: names
    run: echo hello ${item} ${params.cfg.depth} > ${out}
    outs: ["out/greet/${item}.txt"]
  gen:
    deps: [seeds.txt]
    run: 'for i in $(seq $(cat seeds.txt)); do echo v$i > ${out}/v$i.obj; done; echo x > ${out}/notes.md'
    outs: [gen/]
  each:
    foreach: { stage: gen, glob: "*.obj" }
    run: 'cat ${in} ${in} > ${out}'
    outs: ["each/${item.stem}.txt"]
  pick:
    deps: [out/upper/item0.txt, "data/*.txt", extra/]
    run: cat ${deps} > ${out}
    outs: [pick.txt]
  total:
    deps: [upper, each]
    uses: concat
    with: { header: hdr.txt }
    outs: [out/total.txt]
  banner:
    deps: [seeds.txt]
    uses: concat
    with: { header: hdr.txt }
    outs: [banner.txt]
"#;

fn workspace() -> Ws {
    let ws = Ws::new();
    ws.write("data/item0.txt", "line one of 0\nline two\n");
    ws.write("data/item1.txt", "line one of 1\n");
    ws.write("scripts/count.sh", "echo $(( $(wc -l < $1) * $2 * $SCALE ))\n");
    ws.write("seeds.txt", "2\n");
    ws.write("extra/a.txt", "a\n");
    ws.write("extra/sub/b.txt", "b\n");
    ws.write("hdr.txt", "header\n");
    ws.write("p.yaml", PIPELINE);
    ws
}

/// Every job's key from `hangar.lock`.
fn keys(ws: &Ws) -> BTreeMap<String, String> {
    let lock: serde_json::Value = serde_json::from_str(&ws.read("hangar.lock")).unwrap();
    let mut out = BTreeMap::new();
    for jobs in lock["p.yaml"]["stages"].as_object().unwrap().values() {
        for (job, entry) in jobs.as_object().unwrap() {
            out.insert(job.clone(), entry["key"].as_str().unwrap().to_string());
        }
    }
    out
}

const RECORDED: &[(&str, &str)] = &[
    ("banner", "aea5b58c6c834d269b19d0d8f577028c5e41f945fd94b2cb46780cb6c34a745d"),
    ("count[data/item0.txt,k=1]", "ef41589e2c6d8e9aca38f15076a27587de7ea3d319ed01d73eae82b1fad4e6bc"),
    ("count[data/item0.txt,k=2]", "2183f4f8fc284d7f8d8c8ac30774ede64263d4fc3a5ad2ece972de396e96a980"),
    ("count[data/item1.txt,k=1]", "ad1fe94d2a88b79286c4ca2d592ca48ae3243b94c85d1c62fc2d5e96d54814a9"),
    ("count[data/item1.txt,k=2]", "472bbaef8da4a4f87530ebb4062683c775411bc3dcfa082c102ef955a26b2454"),
    ("each[gen/v1.obj]", "b16f9d14562c88c22054545cc6eb5099c6aa7d4d8875f562ca2876e4177eab59"),
    ("each[gen/v2.obj]", "b9e78ef0c94943168522dab6eeb8a3278c5edc79bbb0ef16e7c6f8cecd32d57c"),
    ("gen", "fb4d6c6756489dfdf8f4147983f9d9d1c6c1c74ebdd6e3917d0ac74d0029891d"),
    ("greet[alpha]", "5c45da712418cb24839211d8f4187f0ad5fb2fbe482e986d52c250b47381030f"),
    ("greet[beta]", "57e9c9719a6452ecd0cf73e989df36955b6cd4e7d7442b088f34c3fe28f297e6"),
    ("pick", "16349bdabf5897eeb2422b851c0ca466e1f2dc8c80d35bd702dc6398bfd5c1e6"),
    ("total", "a76d5f5a73c0d752736724ce397314e052f068f1577ca605152ff52258f7f19d"),
    ("upper[data/item0.txt]", "eb52114ccc3146c9299a75bcacc07ac9160079a332edb48e768fbec655c2b1b0"),
    ("upper[data/item1.txt]", "8c931ee5c84a9c74f51d1c02b83fc60d21cffb4bd29fe8f40c5861a5a210a39c"),
];

#[test]
fn job_keys_are_the_recorded_ones() {
    let ws = workspace();
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 14, "{}", r.stdout);
    let got = keys(&ws);
    if std::env::var_os("HANGAR_PRINT_KEYS").is_some() {
        for (job, key) in &got {
            println!("    (\"{job}\", \"{key}\"),");
        }
    }
    let want: BTreeMap<String, String> = RECORDED.iter().map(|(j, k)| (j.to_string(), k.to_string())).collect();
    assert_eq!(got, want, "job keys moved: every cache in the field would be invalidated");
}

const RECORDED_REASONS: &[(&str, &[&str])] = &[
    ("banner", &["input `hdr.txt` changed"]),
    (
        "count[data/item0.txt,k=1]",
        &["the environment changed", "input `scripts/count.sh` changed", "param `scale` changed"],
    ),
    (
        "count[data/item0.txt,k=2]",
        &["the environment changed", "input `scripts/count.sh` changed", "param `scale` changed"],
    ),
    (
        "count[data/item1.txt,k=1]",
        &[
            "the environment changed",
            "input `data/item1.txt` changed",
            "input `scripts/count.sh` changed",
            "param `scale` changed",
        ],
    ),
    (
        "count[data/item1.txt,k=2]",
        &[
            "the environment changed",
            "input `data/item1.txt` changed",
            "input `scripts/count.sh` changed",
            "param `scale` changed",
        ],
    ),
    ("greet[alpha]", &["the command changed", "param `cfg.depth` changed"]),
    ("greet[beta]", &["the command changed", "param `cfg.depth` changed"]),
    ("pick", &["input `data/item1.txt` changed", "input `extra/sub/b.txt` changed"]),
    ("total", &["upstream `upper` would run first"]),
    ("upper[data/item1.txt]", &["input `data/item1.txt` changed"]),
];

/// A dry run after edits names what changed, component by component (the status text
/// reads the components back, so it must survive the move too).
#[test]
fn dry_run_reasons_name_the_changed_components() {
    let ws = workspace();
    ws.run_ok("p.yaml", &[]);
    ws.write("data/item1.txt", "line one of 1, edited\n");
    ws.write("scripts/count.sh", "echo $(( $(wc -l < $1) * $2 * $SCALE + 0 ))\n");
    ws.write("extra/sub/b.txt", "b, edited\n");
    ws.write("hdr.txt", "new header\n");
    ws.write("p.yaml", &PIPELINE.replace("scale: 2", "scale: 3").replace("depth: 3", "depth: 4"));
    let dry = ws.hangar(&["run", "p.yaml", "--dry-run", "--json"]);
    assert_eq!(dry.code, 0, "{}\n{}", dry.stdout, dry.stderr);
    let mut got: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for j in dry.json["would_run"].as_array().unwrap_or_else(|| panic!("no would_run in {}", dry.stdout)) {
        let reasons = j["reasons"].as_array().unwrap().iter().map(|r| r.as_str().unwrap().to_string()).collect();
        got.insert(j["job"].as_str().unwrap().to_string(), reasons);
    }
    if std::env::var_os("HANGAR_PRINT_KEYS").is_some() {
        for (job, reasons) in &got {
            println!("    (\"{job}\", &{reasons:?}),");
        }
    }
    let want: BTreeMap<String, Vec<String>> =
        RECORDED_REASONS.iter().map(|(j, rs)| (j.to_string(), rs.iter().map(|r| r.to_string()).collect())).collect();
    assert_eq!(got, want);
}
