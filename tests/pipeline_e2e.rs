//! The default pipeline end to end, at test size (1 variant per aircraft, one remesh
//! target, 2 epochs), through the real binary in temp workspaces: a cold run makes every
//! artefact, a re-run does nothing, adding an aircraft runs exactly its branch and the
//! aggregate stages, an `alpha` edit re-runs only what reads it, a `remesh.py` edit re-runs
//! the remesh jobs (and downstream only where outputs changed), the report opens in
//! headless Chromium, and two cold workspaces produce byte-identical outputs.

mod common;
use common::{copy_tree, load_in_chromium, Run, Ws};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const AIRCRAFT: [&str; 4] = ["airliner", "canard", "fighter", "turboprop"];

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// One pymeshlab environment for every test (as in tests/remesh.rs).
fn envs() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("hangar-test-envs")
}

/// A workspace holding the bundled examples, stages and the default pipeline at test size.
fn workspace() -> Ws {
    let ws = Ws::new();
    for d in ["examples/aircraft", "examples/specs", "examples/rules", "stages"] {
        copy_tree(&repo().join(d), &ws.p(d));
    }
    let mut src = std::fs::read_to_string(repo().join("pipelines/default.yaml")).unwrap();
    for (from, to) in [
        ("  variants: 2\n", "  variants: 1\n"),
        ("  density: 1.0\n", "  density: 0.5\n"),
        ("  remesh_targets_pct: [0.6, 1.0]\n", "  remesh_targets_pct: [1.0]\n"),
        ("epochs: 20,", "epochs: 2,"),
    ] {
        assert!(src.contains(from), "pipelines/default.yaml no longer has `{}`", from.trim());
        src = src.replace(from, to);
    }
    ws.write("pipelines/default.yaml", &src);
    ws
}

fn run(ws: &Ws, extra: &[&str]) -> Run {
    let mut args = vec!["run", "pipelines/default.yaml", "--json"];
    args.extend_from_slice(extra);
    let out = ws.cmd(&args).env("HANGAR_ENV_DIR", envs()).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let json = serde_json::from_str(stdout.trim()).unwrap_or(Value::Null);
    let r = Run { code: out.status.code().unwrap_or(-1), stdout, stderr, json };
    assert_eq!(r.code, 0, "hangar run failed:\n{}\n{}", r.stdout, r.stderr);
    r
}

/// `(stage, ran, cached)` for every stage, to compare with what a change should run.
fn ran_per_stage(r: &Run) -> BTreeMap<String, (u64, u64)> {
    r.json["stages"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), (v["ran"].as_u64().unwrap(), v["cached"].as_u64().unwrap())))
        .collect()
}

fn json(ws: &Ws, rel: &str) -> Value {
    serde_json::from_str(&ws.read(rel)).unwrap_or_else(|e| panic!("{rel} is not JSON: {e}"))
}

/// Every output hash per (stage, job, file) from `hangar.lock`.
fn lock_hashes(ws: &Ws) -> BTreeMap<(String, String, String), String> {
    let lock = json(ws, "hangar.lock");
    let mut out = BTreeMap::new();
    for (stage, jobs) in lock["pipelines/default.yaml"]["stages"].as_object().unwrap() {
        for (job, j) in jobs.as_object().unwrap() {
            for (file, h) in j["outputs"].as_object().unwrap() {
                out.insert((stage.clone(), job.clone(), file.clone()), h.as_str().unwrap().to_string());
            }
        }
    }
    out
}

fn check_artefacts(ws: &Ws) {
    for a in AIRCRAFT {
        for v in ["v000", "v001"] {
            let stem = format!("{a}-{v}");
            let mesh = hangar::mesh::read_obj(&ws.p(&format!("build/variants/{a}/{stem}.obj"))).unwrap();
            assert!(mesh.triangles.len() > 1000, "{stem}: {} faces", mesh.triangles.len());
            for g in &mesh.groups {
                assert!(hangar::part::Part::NAMES.contains(&g.as_str()), "{stem}: group `{g}` is not a part");
            }
            let cad = json(ws, &format!("build/variants/{a}/{stem}.cad.json"));
            assert!(!cad["surfaces"].as_array().unwrap().is_empty());
            let igs = ws.read(&format!("build/variants/{a}/{stem}.igs"));
            assert_eq!(igs.lines().next().unwrap().as_bytes().get(72), Some(&b'S'), "{stem}.igs: IGES start section");
            json(ws, &format!("build/variants/{a}/{stem}.params.json"));

            let re = hangar::mesh::read_obj(&ws.p(&format!("build/remesh/{stem}/{stem}-r1.0.obj"))).unwrap();
            assert!(re.triangles.len() > 500 && re.groups.len() >= 3, "{stem}-r1.0: {:?}", re.groups);
            let q = json(ws, &format!("build/remesh/{stem}/{stem}-r1.0.quality.json"));
            assert!(q.to_string().contains("edge_mean_rel"), "{q}");

            let settings = json(ws, &format!("build/mesh-settings/{stem}/mesh_settings.json"));
            assert!(settings.to_string().contains("surfaces"), "{stem}: {settings}");
            for f in ["mesh_settings.csv", "gmsh.geo", "pointwise.glf", "cad.igs"] {
                assert!(ws.p(&format!("build/mesh-settings/{stem}/{f}")).metadata().unwrap().len() > 0, "{stem}/{f}");
            }
            assert!(ws.read(&format!("build/part-stats/{stem}.txt")).contains(&format!("{stem} wing")));
        }
    }
    let metrics = json(ws, "build/model/metrics.json");
    assert_eq!(metrics["epochs"].as_array().unwrap().len(), 2);
    let config = json(ws, "build/model/config.json");
    assert_eq!(config["model"]["preset"], "small");
    // safetensors: an 8-byte little-endian header length, then that much JSON.
    let st = std::fs::read(ws.p("build/model/model.safetensors")).unwrap();
    let n = u64::from_le_bytes(st[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&st[8..8 + n]).unwrap();
    assert!(header.as_object().unwrap().len() > 10, "tensors in the checkpoint");
    let split = json(ws, "build/model/split.json");
    assert_eq!(split["holdout"], serde_json::json!(["turboprop"]));
    assert!(!split["train"].to_string().contains("turboprop"), "split by base aircraft: {split}");

    for dir in ["build/predict/calibration", "build/predict/test"] {
        let summary = json(ws, &format!("{dir}/summary.json"));
        for m in summary["meshes"].as_array().unwrap() {
            let stem = m["stem"].as_str().unwrap();
            assert!(stem.starts_with("turboprop-"), "only held-out meshes are predicted: {stem}");
            let probs = ws.read(&format!("{dir}/{stem}.probs.csv"));
            for row in probs.lines().take(50) {
                let s: f64 = row.split(',').map(|x| x.parse::<f64>().unwrap()).sum();
                assert!((s - 1.0).abs() < 1e-4, "{stem}: probabilities sum to {s}");
            }
        }
    }
    let calibration = json(ws, "build/calibration/calibration.json");
    assert_eq!(calibration["alpha"], 0.05, "{calibration}");
    let eval = json(ws, "build/evaluation/evaluation.json");
    let acc = eval["faces"]["accuracy"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&acc));
    assert!(eval["surfaces"]["with_conformal"]["surfaces"].as_u64().unwrap() > 0);
    let cadmap: Vec<_> = std::fs::read_dir(ws.p("build/cadmap")).unwrap().flatten().collect();
    assert_eq!(cadmap.len(), 2, "one surfaces file per test mesh");
    assert!(ws.read("build/summary.txt").starts_with("mesh part faces\n"));
}

/// Opens the report in headless Chromium (when installed; `.ci/run` installs it and sets
/// HANGAR_TEST_CHROMIUM=1, making its absence a failure) and reads back the DOM: the page's
/// own check marks `<body data-report="ok">` when it loaded with no script or image error.
fn check_in_chromium(index: &Path) {
    let Some(dom) = load_in_chromium(index) else { return };
    for id in ["stages", "training-train", "faces-evaluate", "surfaces-evaluate", "confusion-evaluate"] {
        assert!(dom.contains(&format!("<table id=\"{id}\"")), "no table `{id}` in the loaded page");
    }
    assert!(dom.contains("GAT (small) + conformal"), "the surface table's conformal row");
}

#[test]
fn the_default_pipeline_runs_cold_then_incrementally() {
    let ws = workspace();
    let cold = run(&ws, &[]);
    for (stage, v) in cold.json["stages"].as_object().unwrap() {
        assert_eq!(v["ran"], v["total"], "{stage}: every job runs cold: {v}");
    }
    assert_eq!(cold.stage("variants", "ran"), 4);
    assert_eq!(cold.stage("remesh", "ran"), 8);
    check_artefacts(&ws);

    // The run record: `hangar log` shows the metrics the pipeline lists.
    let log = ws.hangar(&["log", "--json"]);
    let best = &log.json["runs"][0]["metrics"]["build/model/metrics.json"]["best_val_acc"];
    assert!(best.as_f64().is_some_and(|a| a > 0.0), "{}", log.stdout);

    check_report(&ws);
    check_report_notes_an_unreadable_artefact(&ws);

    let again = run(&ws, &[]);
    assert_eq!(again.ran(), 0, "{}", again.stdout);

    let first = add_an_aircraft(&ws);
    let first_eval = ws.read("build/evaluation/evaluation.json");
    check_an_alpha_edit_and_compare(&ws, &first);

    // The first run's files back from the cache; the file's alpha then finds them in place.
    let co = ws.hangar(&["checkout", &first]);
    assert_eq!(co.code, 0, "{}", co.stderr);
    assert_eq!(ws.read("build/evaluation/evaluation.json"), first_eval);
    assert_eq!(run(&ws, &[]).ran(), 0);

    check_a_remesh_script_edit(&ws);
}

/// The report of a cold run: every section drawn, its renders, the mesh settings linked,
/// and the page in a browser.
fn check_report(ws: &Ws) {
    let rep = ws.hangar(&["report", "pipelines/default.yaml", "--json"]);
    assert_eq!(rep.code, 0, "{}\n{}", rep.stdout, rep.stderr);
    assert_eq!(rep.json["notes"], serde_json::json!([]), "every section drawn");
    assert_eq!(rep.json["images"], 8, "2 test meshes x (true, predicted) + 2 CAD models x (true, voted)");
    let page = ws.read("report/index.html");
    assert!(page.contains("<svg") && page.contains("build/mesh-settings/fighter-v001/gmsh.geo"));
    check_in_chromium(&ws.p("report/index.html"));
}

/// An unreadable artefact becomes a note naming the job and file; the page is still
/// written. The artefact is put back afterwards.
fn check_report_notes_an_unreadable_artefact(ws: &Ws) {
    let metrics = ws.read("build/model/metrics.json");
    ws.write("build/model/metrics.json", "{ not json");
    let damaged = ws.hangar(&["report", "pipelines/default.yaml", "--json"]);
    assert_eq!(damaged.code, 0, "{}\n{}", damaged.stdout, damaged.stderr);
    let notes = damaged.json["notes"].to_string();
    assert!(notes.contains("training curves of train: build/model/metrics.json:"), "{notes}");
    assert!(ws.read("report/index.html").contains("id=\"faces-evaluate\""), "the other sections are drawn");
    ws.write("build/model/metrics.json", &metrics);
}

/// A new aircraft (the fighter under another name, with its own spec entry) runs exactly
/// its branch and the aggregate stages. Returns that run's id.
fn add_an_aircraft(ws: &Ws) -> String {
    ws.write(
        "examples/aircraft/interceptor.yaml",
        &ws.read("examples/aircraft/fighter.yaml").replace("name: fighter", "name: interceptor"),
    );
    let spec = ws.read("examples/specs/aircraft.yaml");
    let start = spec.find("- Model: fighter.yaml").unwrap();
    let len = spec[start + 1..].find("\n- Model:").map_or(spec.len() - start, |i| i + 1);
    let entry = spec[start..start + len].replace("fighter.yaml", "interceptor.yaml");
    ws.write("examples/specs/aircraft.yaml", &format!("{}\n{}\n", spec.trim_end(), entry.trim_end()));
    let added_run = run(ws, &[]);
    let added = ran_per_stage(&added_run);
    let expect: BTreeMap<String, (u64, u64)> = [
        ("variants", (1, 4)),
        ("remesh", (2, 8)),
        ("mesh_settings", (2, 8)),
        ("part_stats", (2, 8)),
        ("summary", (1, 0)),
        ("train", (1, 0)),
        ("predict_calibration", (1, 0)),
        ("predict_test", (1, 0)),
        ("calibrate", (1, 0)),
        ("cadmap", (1, 0)),
        ("evaluate", (1, 0)),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    assert_eq!(added, expect, "(ran, cached) per stage after adding one aircraft");
    added_run.json["run_id"].as_str().unwrap().to_string()
}

/// alpha feeds the calibration, and through it the conformal votes (cadmap, which also
/// emits the predicted surfaces' mesh settings) and the evaluation; nothing else. Then the
/// run `first` and this one (`alpha-0.1`) told apart from their job keys, and side by side
/// on one page.
fn check_an_alpha_edit_and_compare(ws: &Ws, first: &str) {
    let alpha = ran_per_stage(&run(ws, &["--set", "alpha=0.1", "--name", "alpha-0.1"]));
    let ran: Vec<&str> = alpha.iter().filter(|(_, v)| v.0 > 0).map(|(k, _)| k.as_str()).collect();
    assert_eq!(ran, ["cadmap", "calibrate", "evaluate"], "{alpha:?}");
    assert_eq!(json(ws, "build/calibration/calibration.json")["alpha"], 0.1);

    let diff = ws.hangar(&["compare", "--stages", first, "alpha-0.1", "--json"]);
    let differ: Vec<&str> =
        diff.json["stages"].as_array().unwrap().iter().map(|s| s["stage"].as_str().unwrap()).collect();
    assert_eq!(differ, ["calibrate", "cadmap", "evaluate"], "{}", diff.stdout);
    let why = diff.json["stages"][0]["changed"][0]["reasons"].to_string();
    assert!(why.contains("param `alpha` changed"), "{why}");
    let cmp =
        ws.hangar(&["report", "pipelines/default.yaml", "--compare", first, "alpha-0.1", "--out", "cmp", "--json"]);
    assert_eq!(cmp.code, 0, "{}\n{}", cmp.stdout, cmp.stderr);
    assert_eq!(cmp.json["notes"], serde_json::json!([]), "every section drawn");
    let page = ws.read("cmp/index.html");
    assert!(
        page.contains("alpha=0.1") && page.matches("stroke-width=\"2\"").count() >= 4,
        "two runs' curves in two charts"
    );
    if let Some(dom) = load_in_chromium(&ws.p("cmp/index.html")) {
        for id in ["compare-runs", "compare-metrics", "compare-training-train", "compare-evaluation-evaluate"] {
            assert!(dom.contains(&format!("<table id=\"{id}\"")), "no table `{id}` in the loaded page");
        }
    }
}

/// An edit of the remesh script re-runs every remesh job; downstream jobs run only if a
/// remesh output changed (a comment changes none: early cutoff).
fn check_a_remesh_script_edit(ws: &Ws) {
    let before = lock_hashes(ws);
    let script = ws.read("stages/remesh.py");
    ws.write("stages/remesh.py", &format!("{script}\n# an edit that changes no output\n"));
    let edited = ran_per_stage(&run(ws, &[]));
    assert_eq!(edited["remesh"], (10, 0), "{edited:?}");
    let after = lock_hashes(ws);
    let changed = before.iter().any(|(k, h)| k.0 == "remesh" && after.get(k) != Some(h));
    assert_eq!(edited["train"].0, u64::from(changed), "train re-runs iff a remesh output changed: {edited:?}");
    for stage in ["variants", "mesh_settings", "part_stats", "summary"] {
        assert_eq!(edited[stage].0, 0, "{stage} is not downstream of remesh: {edited:?}");
    }
}

/// Every stage of the default pipeline is deterministic: two cold runs in fresh workspaces
/// (own caches) give byte-identical outputs, the trained weights included (seeded init,
/// dropout and augmentation; sums in a fixed order; no wall times in outputs).
#[test]
fn two_cold_workspaces_produce_identical_outputs() {
    let (a, b) = (workspace(), workspace());
    run(&a, &[]);
    run(&b, &[]);
    let (ha, hb) = (lock_hashes(&a), lock_hashes(&b));
    assert_eq!(ha.len(), hb.len());
    let differ: Vec<_> = ha.iter().filter(|(k, h)| hb.get(*k) != Some(h)).map(|(k, _)| k).collect();
    assert!(differ.is_empty(), "outputs that differ between two cold runs: {differ:?}");
    let stages: std::collections::BTreeSet<&str> = ha.keys().map(|k| k.0.as_str()).collect();
    assert_eq!(stages.len(), 11, "every stage compared: {stages:?}");
}

/// The paper's pipeline on the reference data, its first stages (`--only remesh
/// mesh_settings`: variants come with them) at test size: the base models only, one remesh
/// target. Training it is for a GPU.
#[test]
fn the_autosurf_pipelines_first_stages_run_on_the_reference_data() {
    let data = repo().join("../shared/data/autosurf-base");
    if !data.is_dir() {
        eprintln!("note: ../shared/data/autosurf-base is missing; skipped (.ci/run requires it)");
        return;
    }
    let data = data.canonicalize().unwrap();
    let bases = std::fs::read_dir(&data)
        .unwrap()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "vsp3"))
        .count() as u64;
    let ws = Ws::new();
    copy_tree(&repo().join("stages"), &ws.p("stages"));
    copy_tree(&repo().join("examples/rules"), &ws.p("examples/rules"));
    let mut src = std::fs::read_to_string(repo().join("pipelines/autosurf.yaml")).unwrap();
    for (from, to) in [
        ("  data: ../shared/data/autosurf-base\n".to_string(), format!("  data: {}\n", data.display())),
        ("  variants: 20\n".into(), "  variants: 0\n".into()),
        ("  remesh_targets_pct: [0.4, 0.6, 0.8, 1.0]\n".into(), "  remesh_targets_pct: [1.0]\n".into()),
    ] {
        assert!(src.contains(&from), "pipelines/autosurf.yaml no longer has `{}`", from.trim());
        src = src.replace(&from, &to);
    }
    ws.write("pipelines/default.yaml", &src);
    let r = run(&ws, &["--only", "remesh", "mesh_settings"]);
    for stage in ["variants", "remesh", "mesh_settings"] {
        assert_eq!(r.stage(stage, "ran"), bases, "{stage}: one job per base model: {}", r.stdout);
    }
    assert!(r.json["stages"].get("train").is_none(), "--only leaves train out: {}", r.stdout);
    for e in std::fs::read_dir(ws.p("build/autosurf/remesh")).unwrap().flatten() {
        let stem = e.file_name().to_string_lossy().into_owned();
        let m = hangar::mesh::read_obj(&e.path().join(format!("{stem}-r1.0.obj"))).unwrap();
        assert!(m.triangles.len() > 1000 && m.groups.len() >= 3, "{stem}: {:?}", m.groups);
        json(&ws, &format!("build/autosurf/mesh-settings/{stem}/mesh_settings.json"));
    }
    assert_eq!(run(&ws, &["--only", "remesh", "mesh_settings"]).ran(), 0);
}
