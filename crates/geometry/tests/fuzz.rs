//! Property-based fuzzing of the aircraft readers (issue 15): the `.vsp3` reader and the
//! YAML aircraft reader get random and mutated inputs seeded from the bundled aircraft and
//! the real models of ../shared/data/autosurf-base (when present), through the shared
//! harness (crates/util/tests/support/fuzz.rs: fixed seed, `HANGAR_FUZZ_CASES` cases, a
//! time bound, 2 MiB stacks). A model a reader accepts is also built and written: the OBJ
//! writer may refuse it, but never writes a non-finite coordinate.

#[path = "../../util/tests/support/fuzz.rs"]
mod support;
use support::{fuzz, read_all, repo};

/// A model a reader accepted: built coarsely and written; a non-finite vertex must be a
/// writer error, never bytes.
fn build_and_write(m: &hangar_geometry::geom::model::Model) {
    let b = hangar_geometry::geom::build::build(m, &hangar_geometry::geom::build::Tess::density(0.2));
    let mesh = b.mesh();
    let mut out = Vec::new();
    match mesh.write_obj(&mut out) {
        Ok(()) => {
            let text = String::from_utf8(out).unwrap();
            for line in text.lines().filter(|l| l.starts_with("v ")) {
                let finite = line[2..].split(' ').all(|x| x.parse::<f64>().is_ok_and(f64::is_finite));
                assert!(finite, "a non-finite coordinate was written: {line}");
            }
        }
        Err(e) => assert!(mesh.first_non_finite().is_some(), "only non-finite meshes are refused: {e}"),
    }
}

#[test]
fn fuzz_vsp3_reader() {
    let base = repo().join("../shared/data/autosurf-base");
    let mut seeds: Vec<String> =
        ["fl52.vsp3", "A-10.vsp3"].iter().filter_map(|n| std::fs::read_to_string(base.join(n)).ok()).collect();
    // Without the reference data: a small model of the subset.
    seeds.push(
        "<Vsp_Geometry><Vehicle><Geom><ParmContainer><ID>G</ID><Name>b</Name><XForm><X_Rel_Location Value=\"1\"/>\
         <Y_Rel_Location Value=\"0\"/><Z_Rel_Location Value=\"0\"/></XForm><Design><Length Value=\"10\"/></Design>\
         </ParmContainer><GeomBase><TypeName>Pod</TypeName></GeomBase></Geom></Vehicle></Vsp_Geometry>"
            .into(),
    );
    fuzz("vsp3", seeds, |s| {
        if let Ok(v) = hangar_geometry::geom::vsp3::parse(s, "fuzz") {
            build_and_write(&v.model);
        }
    });
}

#[test]
fn fuzz_yaml_aircraft_reader() {
    fuzz("yaml aircraft", read_all(&repo().join("examples/aircraft"), "yaml"), |s| {
        if let Ok(m) = hangar_geometry::geom::yaml::parse(s, "fuzz.yaml") {
            build_and_write(&m);
        }
    });
}
