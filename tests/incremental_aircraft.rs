//! The aircraft branch of the default pipeline (variants -> per-mesh stats -> summary) on
//! the bundled aircraft, in a temp workspace: a first run makes everything, adding an
//! aircraft runs only its branch and the summary, editing the spec re-runs the variants it
//! changes. (Remeshing, which needs the pymeshlab environment, is tested in remesh.rs.)

mod common;
use common::Ws;
use std::path::Path;

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        if e.path().is_file() {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

#[test]
fn adding_an_aircraft_runs_only_its_branch_and_the_aggregate() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let ws = Ws::new();
    copy_dir(&root.join("examples/aircraft"), &ws.p("examples/aircraft"));
    copy_dir(&root.join("examples/specs"), &ws.p("examples/specs"));
    // The default pipeline without its remesh stage, at a lower density.
    let default = std::fs::read_to_string(root.join("pipelines/default.yaml")).unwrap();
    let start = default.find("  remesh:").unwrap();
    let end = default.find("  part_stats:").unwrap();
    let src = format!("{}{}", &default[..start], &default[end..]).replace("density: 1.0", "density: 0.4");
    assert!(!src.contains("uses: remesh"));
    ws.write("pipelines/default.yaml", &src);

    let r = ws.run_ok("pipelines/default.yaml", &[]);
    let n = std::fs::read_dir(ws.p("examples/aircraft")).unwrap().count() as u64;
    assert_eq!(r.stage("variants", "ran"), n);
    assert_eq!(r.stage("part_stats", "ran"), 3 * n, "count 2 + the base, per aircraft");
    let summary = ws.read("build/summary.txt");
    assert!(summary.contains("fighter-v002 stabilizer"), "{summary}");

    // A new aircraft: a copy of the airliner under another name, with its spec entry.
    ws.write(
        "examples/aircraft/stretch.yaml",
        &ws.read("examples/aircraft/airliner.yaml").replace("name: airliner", "name: stretch"),
    );
    let spec = ws.read("examples/specs/aircraft.yaml");
    let entry =
        spec.split("- Model: fighter.yaml").next().unwrap().replace("- Model: airliner.yaml", "- Model: stretch.yaml");
    let entry = entry.lines().filter(|l| !l.starts_with('#')).collect::<Vec<_>>().join("\n");
    ws.write("examples/specs/aircraft.yaml", &format!("{spec}\n{entry}\n"));
    let st = ws.hangar(&["status", "pipelines/default.yaml", "--json"]);
    assert_eq!(st.json["stages"]["variants"]["missing"], 1, "{}", st.stdout);
    let r = ws.run_ok("pipelines/default.yaml", &[]);
    // A variants job's key holds only its aircraft's entry of the shared spec file: the
    // new entry re-runs no other aircraft's variants.
    assert_eq!(r.stage("variants", "ran"), 1, "{}", r.stdout);
    assert_eq!(r.stage("variants", "cached"), n);
    assert_eq!(r.stage("part_stats", "ran"), 3, "only the new aircraft's meshes: {}", r.stdout);
    assert_eq!(r.stage("part_stats", "cached"), 3 * n);
    assert_eq!(r.stage("summary", "ran"), 1);
    assert!(ws.read("build/summary.txt").contains("stretch-v001 wing"));

    // Changing one aircraft's spec range re-runs that aircraft's meshes only.
    let spec = ws.read("examples/specs/aircraft.yaml").replace("Range: [15, 19]", "Range: [15, 20]");
    ws.write("examples/specs/aircraft.yaml", &spec);
    let r = ws.run_ok("pipelines/default.yaml", &[]);
    assert_eq!(r.stage("variants", "ran"), 1, "only the fighter's entry changed: {}", r.stdout);
    assert_eq!(r.stage("part_stats", "ran"), 2, "fighter v1 and v2 change, v0 (the base) does not: {}", r.stdout);
    let again = ws.run_ok("pipelines/default.yaml", &[]);
    assert_eq!(again.ran(), 0, "{}", again.stdout);
}

#[test]
fn the_default_pipeline_validates_in_the_repository() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cache = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hangar"))
        .current_dir(root)
        .args(["dag", "pipelines/default.yaml", "--cache-dir"])
        .arg(cache.path())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for stage in ["variants", "remesh", "part_stats", "summary"] {
        assert!(text.contains(stage), "{text}");
    }
}

#[test]
fn the_autosurf_pipeline_validates_on_the_reference_data() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    if !root.join("../shared/data/autosurf-base").is_dir() {
        return;
    }
    let cache = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hangar"))
        .current_dir(root)
        .args(["run", "pipelines/autosurf.yaml", "--dry-run", "--json", "--cache-dir"])
        .arg(cache.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["stages"]["variants"]["total"], 10, "one variants job per base model");
    // PointNet++, PointMLP, the GCN baseline, the model and the model without
    // augmentation, ten seeds each.
    assert_eq!(v["stages"]["train"]["total"], 50, "five models x ten seeds");
    assert_eq!(v["stages"]["evaluate"]["total"], 50);
    assert_eq!(v["stages"]["tables"]["total"], 1);
}
