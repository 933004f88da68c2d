//! The geometry kernel against the ten real OpenVSP models in ../shared/data: every geom's
//! box against the box OpenVSP stored in the file, and mesh sanity.

use hangar_geometry::geom::build::{build, Tess};
use hangar_geometry::geom::vsp3;
use hangar_geometry::mesh::Bounds;
use std::path::PathBuf;

fn data_dir() -> Option<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/autosurf-base");
    d.is_dir().then_some(d)
}

fn models() -> Vec<PathBuf> {
    let Some(d) = data_dir() else {
        eprintln!("../shared/data/autosurf-base is absent: skipping (.ci/run requires it)");
        return vec![];
    };
    let mut v: Vec<PathBuf> = std::fs::read_dir(d)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "vsp3"))
        .collect();
    v.sort();
    v
}

/// (excess, shortfall) of `got` against `want`, as fractions of want's largest length.
fn box_error(got: &Bounds, want: &Bounds) -> (f64, f64) {
    let l = want.largest().max(1e-12);
    let mut excess: f64 = 0.0;
    let mut short: f64 = 0.0;
    for k in 0..3 {
        excess = excess.max((want.min[k] - got.min[k]) / l).max((got.max[k] - want.max[k]) / l);
        short = short.max((got.min[k] - want.min[k]) / l).max((want.max[k] - got.max[k]) / l);
    }
    (excess, short)
}

#[test]
fn every_geom_matches_the_box_openvsp_stored() {
    let mut failures = Vec::new();
    let mut rows = 0;
    println!("{:<10} {:<28} {:<9} {:>8} {:>8}  tolerance", "model", "geom", "type", "excess%", "short%");
    for path in models() {
        let v = vsp3::read(&path).unwrap();
        let built = build(&v.model, &Tess::default());
        for gm in &built.geoms {
            let g = &v.model.geoms[gm.geom];
            let Some(want) = v.stored_bounds[gm.geom] else { continue };
            let (ex, sh) = box_error(&gm.control_bounds, &want);
            let lofted = matches!(g.type_name.as_str(), "Fuselage" | "Stack");
            let six = g.xsecs.iter().any(|x| x.curve.curve_type == 8);
            // Lofted bodies: the spec's tolerance (the stored box is a control net).
            // Everything else, ROUND and EDGE wing tips included: 1 %.
            let (tol_ex, tol_sh) = if lofted || six { (0.01, 0.06) } else { (0.01, 0.01) };
            let ok = ex <= tol_ex && sh <= tol_sh;
            rows += 1;
            println!(
                "{:<10} {:<28} {:<9} {:>8.2} {:>8.2}  {}{}",
                v.model.name,
                gm.group.chars().take(28).collect::<String>(),
                g.type_name,
                ex * 100.0,
                sh * 100.0,
                if tol_sh > 0.01 { "+1/-6 %" } else { "1 %" },
                if ok { "" } else { "  FAIL" }
            );
            if !ok {
                failures.push(format!("{} {}", v.model.name, gm.group));
            }
        }
    }
    if data_dir().is_some() {
        assert_eq!(rows, 61, "every geom with a surface is compared (62 minus the Blank)");
    }
    assert!(failures.is_empty(), "geoms outside tolerance: {failures:?}");
}

/// Each aircraft whole: the box of its control nets against the union of the boxes
/// OpenVSP stored, within 1 % of the aircraft's largest length either way.
#[test]
fn every_aircraft_matches_the_union_of_the_stored_boxes() {
    let mut failures = Vec::new();
    for path in models() {
        let v = vsp3::read(&path).unwrap();
        let built = build(&v.model, &Tess::default());
        let (mut got, mut want) = (Bounds::empty(), Bounds::empty());
        for gm in &built.geoms {
            let Some(stored) = v.stored_bounds[gm.geom] else { continue };
            for b in [&gm.control_bounds.min, &gm.control_bounds.max] {
                got.add(*b);
            }
            for b in [&stored.min, &stored.max] {
                want.add(*b);
            }
        }
        let (ex, sh) = box_error(&got, &want);
        println!("{:<10} excess {:>5.2} %  short {:>5.2} %", v.model.name, ex * 100.0, sh * 100.0);
        if ex > 0.01 || sh > 0.01 {
            failures.push(format!("{} ({:.2} % / {:.2} %)", v.model.name, ex * 100.0, sh * 100.0));
        }
    }
    assert!(failures.is_empty(), "aircraft outside 1 %: {failures:?}");
}

#[test]
fn closed_components_are_watertight_and_outward() {
    for path in models() {
        let v = vsp3::read(&path).unwrap();
        let built = build(&v.model, &Tess::default());
        for gm in built.geoms.iter().filter(|g| g.closed) {
            // Each symmetric copy is its own closed shell; check the geom as a whole.
            let r = gm.mesh.check();
            assert_eq!(r.boundary_edges, 0, "{} {}: {r:?}", v.model.name, gm.group);
            assert_eq!(r.non_manifold_edges, 0, "{} {}: {r:?}", v.model.name, gm.group);
            assert_eq!(r.degenerate_faces, 0, "{} {}: {r:?}", v.model.name, gm.group);
            assert!(r.signed_volume > 0.0, "{} {}: {r:?}", v.model.name, gm.group);
        }
    }
}

fn model(name: &str) -> Option<hangar_geometry::geom::model::Model> {
    let d = data_dir()?;
    Some(vsp3::read(&d.join(name)).unwrap().model)
}

#[test]
fn a10_ellipse_params_on_an_edit_curve_resolve_through_the_alias_with_a_note() {
    let Some(m) = model("A-10.vsp3") else { return };
    // Addressed literally, they do not exist: the curve is an edit curve.
    let err = m.param("MainBody", "XSecCurve_1", "Ellipse_Width").unwrap_err();
    assert!(matches!(err, hangar_geometry::geom::model::ParamError::NoParam { .. }), "{err}");
    let a = m.resolve("MainBody", "XSecCurve_1", "Ellipse_Width").unwrap();
    assert_eq!(a.name, "Width");
    assert!(a.note.as_deref().unwrap().contains("edit curve"));
    assert!((m.get(&a) - 1.419).abs() < 0.01);
    assert_eq!(m.resolve("MainBody", "XSecCurve_1", "Ellipse_Height").unwrap().name, "Height");
    // No alias for a name that is simply wrong.
    assert!(m.resolve("MainBody", "XSecCurve_1", "Elipse_Width").is_err());
}

#[test]
fn fl13_tip_chord_range_is_flagged_as_suspicious_and_rounding_is_not() {
    use hangar_geometry::geom::model::{audit_range, RangeCheck};
    let Some(m) = model("FL_13.vsp3") else { return };
    let a = m.resolve("WingGeom", "XSec_2", "Tip_Chord").unwrap();
    let base = m.get(&a);
    assert!((base - 0.1275).abs() < 1e-3);
    assert!(matches!(audit_range(base, 1.0, 2.5), RangeCheck::Suspicious { factor } if factor > 7.0));
    // f02's Ellipse_Width 3.7267 against [3.73, ...]: rounding, not a typo.
    assert!(matches!(audit_range(3.7267, 3.73, 6.0), RangeCheck::Outside { .. }));
    assert_eq!(audit_range(1.0, 0.5, 2.0), RangeCheck::Inside);
}

#[test]
fn setting_a_root_chord_moves_the_previous_tip_chord_and_the_mesh() {
    use hangar_geometry::geom::build::{build, Tess};
    let Some(mut m) = model("FL55.vsp3") else { return };
    let root = m.resolve("Wing", "XSec_1", "Root_Chord").unwrap();
    let tip0 = m.resolve("Wing", "XSec_0", "Tip_Chord").unwrap();
    assert_eq!(m.get(&root), m.get(&tip0), "the file keeps them equal");
    let before = build(&m, &Tess::default()).geoms.into_iter().find(|g| g.group == "Wing").unwrap().mesh.bounds();
    let new = m.get(&root) * 1.5;
    m.set(&root, new).unwrap();
    assert_eq!(m.get(&tip0), new, "the root airfoil chord follows");
    let after = build(&m, &Tess::default()).geoms.into_iter().find(|g| g.group == "Wing").unwrap().mesh.bounds();
    assert!(after.size()[0] > before.size()[0], "a longer root chord lengthens the wing in x");
    // And a tip chord pushes the next section's root chord.
    let tip1 = m.resolve("Wing", "XSec_1", "Tip_Chord").unwrap();
    m.set(&tip1, 0.7).unwrap();
    assert_eq!(m.get(&m.resolve("Wing", "XSec_2", "Root_Chord").unwrap()), 0.7);
}

#[test]
fn duplicate_names_are_ambiguous_and_padded_names_match_exactly_first() {
    let Some(m) = model("FL32.vsp3") else { return };
    let err = m.find_geom("Main Wing").unwrap_err().to_string();
    assert!(err.contains("ambiguous") && err.contains("2 geoms"), "{err}");
    assert!(m.find_geom("Ventral fins").is_err());
    // The stored name has a trailing space; both spellings find it.
    let exact = m.find_geom("Wing root ").unwrap();
    assert_eq!(m.geoms[exact].name, "Wing root ");
    assert_eq!(m.find_geom("Wing root").unwrap(), exact);
    assert_eq!(m.find_geom("Pylon(tail").map(|i| m.geoms[i].type_name.clone()).unwrap(), "Pod");
    let Some(f) = model("fl27.vsp3") else { return };
    let two = f.find_geom("vertical  stabilizer").unwrap();
    assert_eq!(f.geoms[two].name, "vertical  stabilizer");
    assert_ne!(f.find_geom("vertical  stabilizer top").unwrap(), two);
}

#[test]
fn bundled_example_aircraft_are_closed_and_labelled() {
    use hangar_geometry::geom::build::{build, Tess};
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/aircraft");
    let mut n = 0;
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.extension().is_none_or(|x| x != "yaml") {
            continue;
        }
        n += 1;
        let m = hangar_geometry::geom::load(&p).unwrap();
        let parts: std::collections::BTreeSet<String> = m.geoms.iter().filter_map(|g| g.part.clone()).collect();
        assert_eq!(
            parts.into_iter().collect::<Vec<_>>(),
            ["engine", "fuselage", "stabilizer", "wing"],
            "{}",
            p.display()
        );
        let b = build(&m, &Tess::default());
        assert_eq!(b.geoms.len(), m.geoms.len(), "{}: {:?}", p.display(), b.warnings);
        for g in &b.geoms {
            let r = g.mesh.check();
            assert!(
                r.boundary_edges == 0 && r.non_manifold_edges == 0 && r.degenerate_faces == 0 && r.signed_volume > 0.0,
                "{} {}: {r:?}",
                p.display(),
                g.group
            );
        }
    }
    assert!(n >= 4, "at least four bundled aircraft");
}

#[test]
fn a_missing_parameter_or_broken_xml_is_an_error_with_the_element_path() {
    let Some(d) = data_dir() else { return };
    let src = std::fs::read_to_string(d.join("fl52.vsp3")).unwrap();
    // Drop the first wing section span.
    let i = src.find("<Span Value=").unwrap();
    let j = i + src[i..].find("/>").unwrap() + 2;
    let broken = format!("{}{}", &src[..i], &src[j..]);
    let err = vsp3::parse(&broken, "fl52").unwrap_err();
    assert!(
        err.contains("Vsp_Geometry/Vehicle/Geom[0]/WingGeom/XSecSurf/XSec[0]/ParmContainer/XSec")
            && err.contains("`Span`"),
        "{err}"
    );
    let err = vsp3::parse(&src[..src.len() / 2], "fl52").unwrap_err();
    assert!(err.contains("never closed") || err.contains("malformed"), "{err}");
    let err = vsp3::parse("<Other/>", "x").unwrap_err();
    assert!(err.contains("not an OpenVSP file"), "{err}");
}
