//! The geometry kernel against the ten real OpenVSP models in ../shared/data: every geom's
//! box against the box OpenVSP stored in the file, and mesh sanity.

use hangar::geom::build::{build, Tess};
use hangar::geom::vsp3;
use hangar::mesh::Bounds;
use std::path::PathBuf;

fn data_dir() -> Option<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/autosurf-base");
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
            let rounded_tip =
                g.type_name == "Wing" && matches!(g.params.or("EndCap", "CapUMaxOption", 1.0).round() as i32, 2 | 3);
            let six = g.xsecs.iter().any(|x| x.curve.curve_type == 8);
            // Lofted bodies and rounded wing tips: the spec's tolerance (the stored box is a
            // control net; caps are not modelled). Everything else: 1 %.
            let (tol_ex, tol_sh) = if lofted || rounded_tip || six { (0.01, 0.06) } else { (0.01, 0.01) };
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
