//! The rules stage end to end: variants -> mesh settings and scripts, and (where gmsh is
//! provisioned, as `.ci/run` does) the emitted Gmsh script actually meshes the CAD export
//! with wing faces smaller than fuselage faces by the rules' ratio.

mod common;
use common::Ws;
use std::path::Path;

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

fn settings_ws(rules: &str) -> Ws {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let ws = Ws::new();
    copy_dir(&root.join("examples/specs"), &ws.p("examples/specs"));
    std::fs::create_dir_all(ws.p("examples/aircraft")).unwrap();
    std::fs::copy(root.join("examples/aircraft/turboprop.yaml"), ws.p("examples/aircraft/turboprop.yaml")).unwrap();
    ws.write("rules/set.yaml", rules);
    ws.write(
        "p.yaml",
        r#"inputs:
  aircraft: { glob: "examples/aircraft/*.yaml" }
stages:
  variants:
    foreach: aircraft
    uses: variants
    with: { aircraft: "${item}", spec: examples/specs/aircraft.yaml, count: 0, seed: 1, density: 0.5 }
    outs: ["v/${item.stem}/"]
  settings:
    foreach: { stage: variants, glob: "*.cad.json" }
    uses: rules
    with: { cad: "${in}", db: rules, mach: 0.65, altitude_m: 0 }
    outs: ["s/${item.stem}/"]
"#,
    );
    ws
}

#[test]
fn the_rules_stage_writes_settings_and_scripts_per_variant() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let ws = settings_ws(&std::fs::read_to_string(root.join("examples/rules/fun3d-des.yaml")).unwrap());
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.stage("settings", "ran"), 1);
    for f in ["mesh_settings.json", "mesh_settings.csv", "pointwise.glf", "gmsh.geo", "cad.igs"] {
        assert!(ws.p(&format!("s/turboprop-v000/{f}")).is_file(), "{f}");
    }
    let j: serde_json::Value = serde_json::from_str(&ws.read("s/turboprop-v000/mesh_settings.json")).unwrap();
    let text = j.to_string();
    assert!(text.contains("fun3d-des-sea-level"), "the paper's rule set is chosen for Mach 0.65 at sea level");
    // Editing the rules database (a folder argument) re-runs the settings, not the variants.
    ws.write(
        "rules/set.yaml",
        &ws.read("rules/set.yaml").replace("edge_length: 0.05 * scale", "edge_length: 0.06 * scale"),
    );
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!((r.stage("variants", "ran"), r.stage("settings", "ran")), (0, 1));
}

#[test]
fn the_gmsh_script_meshes_wings_finer_than_the_fuselage_by_the_rules_ratio() {
    let Ok(py) = std::env::var("HANGAR_GMSH_PYTHON") else {
        assert!(std::env::var_os("CI").is_none(), "CI must provide gmsh: .ci/run sets HANGAR_GMSH_PYTHON");
        eprintln!("HANGAR_GMSH_PYTHON unset: gmsh meshing skipped (.ci/run sets it)");
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // The paper's rule set with coarser sizes, quick to mesh (wing : fuselage 0.4 : 1.0 m;
    // the fuselage size must stay well below its diameter, or the geometry, not the rule,
    // limits the edges): the script's mechanism is what is tested.
    let rules = std::fs::read_to_string(root.join("examples/rules/fun3d-des.yaml"))
        .unwrap()
        .replace("edge_length: 0.05 * scale", "edge_length: 0.4 * scale")
        .replace("edge_length: 0.2 * scale", "edge_length: 0.6 * scale");
    let ws = settings_ws(&rules);
    ws.run_ok("p.yaml", &[]);
    let script = r#"
import sys, math, gmsh
gmsh.initialize()
gmsh.option.setNumber("General.Terminal", 0)
gmsh.open(sys.argv[1])
gmsh.model.mesh.generate(2)
for dim, tag in gmsh.model.getPhysicalGroups(2):
    name = gmsh.model.getPhysicalName(dim, tag)
    total, count = 0.0, 0
    for s in gmsh.model.getEntitiesForPhysicalGroup(dim, tag):
        types, elems, nodes = gmsh.model.mesh.getElements(2, s)
        for t, ns in zip(types, nodes):
            k = gmsh.model.mesh.getElementProperties(t)[3]
            for e in range(len(ns) // k):
                ids = ns[e * k:(e + 1) * k]
                pts = [gmsh.model.mesh.getNode(i)[0] for i in ids]
                for a in range(k):
                    p, q = pts[a], pts[(a + 1) % k]
                    total += math.dist(p, q)
                    count += 1
    print(name, total / max(count, 1), count)
gmsh.finalize()
"#;
    let geo = ws.p("s/turboprop-v000/gmsh.geo");
    let out = std::process::Command::new(py).arg("-c").arg(script).arg(&geo).output().unwrap();
    assert!(out.status.success(), "gmsh failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let mean = |part: &str| -> f64 {
        text.lines()
            .find(|l| l.starts_with(&format!("{part} ")))
            .unwrap_or_else(|| panic!("no {part} group in {text}"))
            .split_whitespace()
            .nth(1)
            .unwrap()
            .parse()
            .unwrap()
    };
    let (wing, fuselage) = (mean("wing"), mean("fuselage"));
    let ratio = wing / fuselage;
    println!("mean edge: wing {wing:.3} m, fuselage {fuselage:.3} m, ratio {ratio:.2} (rules: 0.40)");
    assert!(wing < fuselage, "{text}");
    assert!((0.2..0.8).contains(&ratio), "ratio {ratio} vs the rules' 0.4 (within a factor 2): {text}");
    assert!((0.3..0.5).contains(&wing), "wing edges follow the rule's 0.4 m: {text}");
}
