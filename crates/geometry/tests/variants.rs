//! The variants stage on the ten real models and the bundled aircraft.

use hangar_geometry::geom::build::Tess;
use hangar_geometry::variants::{self, spec, Rng};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn data() -> Option<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/autosurf-base");
    d.is_dir().then_some(d)
}

fn real_models() -> Vec<PathBuf> {
    let Some(d) = data() else { return vec![] };
    let mut v: Vec<PathBuf> = std::fs::read_dir(d)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "vsp3"))
        .collect();
    v.sort();
    v
}

/// Faces per part of a generated variant, without writing it.
fn part_faces(v: &variants::Variant, plan: &variants::Plan) -> BTreeMap<String, usize> {
    let mut m = BTreeMap::new();
    for g in &v.built.geoms {
        if let Some(p) = &plan.geom_parts[g.geom] {
            *m.entry(p.clone()).or_insert(0) += g.mesh.triangles.len();
        }
    }
    m
}

#[test]
fn ten_real_models_give_twenty_variants_with_every_spec_part() {
    let Some(d) = data() else { return };
    let entries = spec::read(&d.join("Data_Breakdown.json")).unwrap();
    let tess = Tess::density(0.5);
    for path in real_models() {
        let e = spec::for_aircraft(&entries, &path).unwrap();
        let model = hangar_geometry::geom::load(&path).unwrap();
        let plan = variants::plan(&model, e).unwrap_or_else(|err| panic!("{}: {err}", path.display()));
        let key = path.file_name().unwrap().to_string_lossy().into_owned();
        let wanted: Vec<String> = e
            .parts
            .iter()
            .filter(|(_, sets)| !sets.is_empty())
            .map(|(p, _)| hangar_util::part::canonical_name(p))
            .collect();
        for index in 0..=20 {
            let v =
                variants::generate(&model, &plan, 7, &key, index, &tess).unwrap_or_else(|err| panic!("{key}: {err}"));
            let faces = part_faces(&v, &plan);
            for p in &wanted {
                assert!(faces.get(p).copied().unwrap_or(0) > 0, "{key} v{index}: part {p} is empty ({faces:?})");
            }
            if index > 0 {
                assert!(v
                    .params
                    .iter()
                    .all(|s| s.value >= s.range[0] - 1e-12 && s.value <= s.range[1] + 1e-12 || s.value == s.base));
            }
        }
    }
}

#[test]
fn random_values_inside_the_ranges_never_panic_or_give_nan() {
    let Some(d) = data() else { return };
    let entries = spec::read(&d.join("Data_Breakdown.json")).unwrap();
    let mut rng = Rng::for_variant(99, "property", 0);
    for path in real_models() {
        let e = spec::for_aircraft(&entries, &path).unwrap();
        let base = hangar_geometry::geom::load(&path).unwrap();
        for _ in 0..8 {
            let mut m = base.clone();
            for p in &e.params {
                if let Ok(a) = m.resolve(&p.geom, &p.group, &p.name) {
                    let v = p.range[0] + (p.range[1] - p.range[0]) * rng.uniform();
                    m.set(&a, v).unwrap();
                }
            }
            let b = hangar_geometry::geom::build::build(&m, &Tess::density(0.3));
            for g in &b.geoms {
                assert!(
                    g.mesh.positions.iter().flatten().all(|c| c.is_finite()),
                    "{} {}: non-finite point",
                    path.display(),
                    g.group
                );
            }
        }
    }
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| (e.file_name().to_string_lossy().into_owned(), std::fs::read(e.path()).unwrap()))
        .collect()
}

#[test]
fn same_seed_model_index_is_byte_identical_and_other_models_do_not_matter() {
    let Some(d) = data() else { return };
    let all = spec::read(&d.join("Data_Breakdown.json")).unwrap();
    let a10 = d.join("A-10.vsp3");
    let tmp = tempfile::tempdir().unwrap();
    let tess = Tess::density(0.5);
    let e = spec::for_aircraft(&all, &a10).unwrap();
    variants::run(&a10, e, 3, 7, &tess, &tmp.path().join("one")).unwrap();
    variants::run(&a10, e, 3, 7, &tess, &tmp.path().join("two")).unwrap();
    let one = files(&tmp.path().join("one"));
    assert_eq!(one.len(), 16, "4 variants x 4 files");
    assert_eq!(one, files(&tmp.path().join("two")));
    // A spec that lists only this model, in another file, gives the same bytes; so does a
    // larger count (the first variants do not move).
    let only = tmp.path().join("only.json");
    let text = std::fs::read_to_string(d.join("Data_Breakdown.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let a10_entry: Vec<&serde_json::Value> =
        v.as_array().unwrap().iter().filter(|m| m["Model"] == "A-10.vsp3").collect();
    std::fs::write(&only, serde_json::to_string(&a10_entry).unwrap()).unwrap();
    let only_entries = spec::read(&only).unwrap();
    variants::run(&a10, &only_entries[0], 5, 7, &tess, &tmp.path().join("three")).unwrap();
    let three = files(&tmp.path().join("three"));
    for (k, bytes) in &one {
        assert_eq!(three.get(k), Some(bytes), "{k} changed when the spec or the count changed");
    }
    // A different seed changes the perturbed variants but not the base.
    variants::run(&a10, e, 1, 8, &tess, &tmp.path().join("four")).unwrap();
    let four = files(&tmp.path().join("four"));
    assert_eq!(four["A-10-v000.obj"], one["A-10-v000.obj"]);
    assert_ne!(four["A-10-v001.obj"], one["A-10-v001.obj"]);
}

#[test]
fn outputs_are_labelled_obj_cad_json_and_iges_with_matching_surfaces() {
    let tmp = tempfile::tempdir().unwrap();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/aircraft");
    let entries = spec::read(&root.join("../specs/aircraft.yaml")).unwrap();
    for name in ["airliner.yaml", "fighter.yaml", "turboprop.yaml", "canard.yaml"] {
        let ac = root.join(name);
        let e =
            spec::for_aircraft(&entries, &ac).unwrap_or_else(|err| panic!("every bundled aircraft has a spec: {err}"));
        let out = tmp.path().join(name);
        let w = variants::run(&ac, e, 2, 3, &Tess::density(0.5), &out).unwrap();
        assert_eq!(w.len(), 3);
        let stem = name.trim_end_matches(".yaml");
        let obj = std::fs::read_to_string(out.join(format!("{stem}-v001.obj"))).unwrap();
        for part in ["fuselage", "wing", "stabilizer", "engine"] {
            assert!(obj.contains(&format!("\ng {part}\nf ")), "{name}: group {part} missing or empty");
        }
        // Normalised into the unit box.
        let coords: Vec<f64> = obj
            .lines()
            .filter(|l| l.starts_with("v "))
            .flat_map(|l| l[2..].split(' ').map(|x| x.parse::<f64>().unwrap()).collect::<Vec<_>>())
            .collect();
        assert!(coords.iter().all(|c| *c >= -1e-9 && *c <= 1.0 + 1e-9));
        assert!(coords.iter().any(|c| (*c - 1.0).abs() < 1e-9) && coords.iter().any(|c| c.abs() < 1e-9));
        let cad: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(format!("{stem}-v001.cad.json"))).unwrap()).unwrap();
        let n = cad["surfaces"].as_array().unwrap().len();
        assert!(n > 10, "{name}: {n} surfaces");
        let s0 = &cad["surfaces"][0];
        assert_eq!(
            s0["grid"].as_array().unwrap().len() as u64,
            s0["rows"].as_u64().unwrap() * s0["cols"].as_u64().unwrap()
        );
        let iges = std::fs::read_to_string(out.join(format!("{stem}-v001.igs"))).unwrap();
        assert_eq!(hangar_geometry::geom::iges::count_entities(&iges).unwrap(), vec![(128, n)]);
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(format!("{stem}-v001.params.json"))).unwrap())
                .unwrap();
        assert_eq!(meta["physical_length_m"], 30.0);
        assert_eq!(meta["params"].as_array().unwrap().len(), e.params.len());
    }
}

/// An independent reader: gmsh's OpenCASCADE IGES import, where the project's test setup
/// (`.ci/run`) provisioned it (HANGAR_GMSH_PYTHON names a Python with the gmsh module).
#[test]
fn iges_export_reads_back_in_gmsh_with_the_same_surface_count() {
    let Ok(py) = std::env::var("HANGAR_GMSH_PYTHON") else {
        assert!(std::env::var_os("CI").is_none(), "CI must provide gmsh: .ci/run sets HANGAR_GMSH_PYTHON");
        eprintln!("HANGAR_GMSH_PYTHON unset: gmsh read-back skipped (.ci/run sets it)");
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/aircraft");
    let entries = spec::read(&root.join("../specs/aircraft.yaml")).unwrap();
    let ac = root.join("turboprop.yaml");
    variants::run(&ac, spec::for_aircraft(&entries, &ac).unwrap(), 0, 1, &Tess::density(0.5), tmp.path()).unwrap();
    let cad: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("turboprop-v000.cad.json")).unwrap()).unwrap();
    let n = cad["surfaces"].as_array().unwrap().len();
    let script = "import sys, gmsh\ngmsh.initialize()\ngmsh.option.setNumber('General.Terminal', 0)\ngmsh.model.occ.importShapes(sys.argv[1])\ngmsh.model.occ.synchronize()\nprint(len(gmsh.model.getEntities(2)))\ngmsh.finalize()\n";
    let out = std::process::Command::new(py)
        .arg("-c")
        .arg(script)
        .arg(tmp.path().join("turboprop-v000.igs"))
        .output()
        .unwrap();
    assert!(out.status.success(), "gmsh failed: {}", String::from_utf8_lossy(&out.stderr));
    let got: usize = String::from_utf8_lossy(&out.stdout).trim().lines().last().unwrap().trim().parse().unwrap();
    assert_eq!(got, n, "gmsh reads as many surfaces as were written");
}

#[test]
fn unresolved_spec_parameters_are_errors_unless_optional() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/aircraft");
    let model = hangar_geometry::geom::load(&root.join("airliner.yaml")).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("s.yaml");
    std::fs::write(
        &bad,
        "- Model: airliner.yaml\n  Params:\n    - { Geom: wing, GroupName: XSec_1, Name: Sweeep, Range: [1, 2] }\n",
    )
    .unwrap();
    let e = spec::read(&bad).unwrap();
    let err = variants::plan(&model, &e[0]).err().unwrap().to_string();
    assert!(err.contains("wing / XSec_1 / Sweeep") && err.contains("did you mean `Sweep`"), "{err}");
    std::fs::write(&bad, "- Model: airliner.yaml\n  Params:\n    - { Geom: wingg, GroupName: XSec_1, Name: Sweep, Range: [1, 2], Optional: true }\n").unwrap();
    let e = spec::read(&bad).unwrap();
    let p = variants::plan(&model, &e[0]).unwrap();
    assert!(p.warnings.iter().any(|w| w.contains("skipped")));
    std::fs::write(&bad, "- Model: airliner.yaml\n  Parms: []\n").unwrap();
    let err = spec::read(&bad).unwrap_err().to_string();
    assert!(err.contains("s.yaml:2:") && err.contains("Parms"), "{err}");
}

#[test]
fn fl13_suspicious_range_keeps_the_base_value_and_says_so() {
    let Some(d) = data() else { return };
    let entries = spec::read(&d.join("Data_Breakdown.json")).unwrap();
    let path = d.join("FL_13.vsp3");
    let model = hangar_geometry::geom::load(&path).unwrap();
    let plan = variants::plan(&model, spec::for_aircraft(&entries, &path).unwrap()).unwrap();
    assert!(
        plan.warnings.iter().any(|w| w.contains("WingGeom / XSec_2 / Tip_Chord") && w.contains("typo")),
        "{:?}",
        plan.warnings
    );
    let v = variants::generate(&model, &plan, 7, "FL_13.vsp3", 3, &Tess::density(0.3)).unwrap();
    assert!(v.params.iter().all(|p| p.param != "WingGeom / XSec_2 / Tip_Chord"));
}
