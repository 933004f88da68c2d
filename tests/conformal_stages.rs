//! The calibrate, cadmap and evaluate stages on a bundled aircraft's variants, with
//! predictions made up from the true labels (a classifier that is right most of the time
//! and confuses parts): the tables are produced and consistent. (That conformal voting
//! leaves no more surfaces under-refined than top-1 voting is an empirical claim of the
//! paper, checked on the default pipeline's trained model, not a property of the rule:
//! with these made-up predictions it does not always hold.)

mod common;
use common::Ws;
use std::path::Path;

/// splitmix64, seeded.
struct Rng(u64);
impl Rng {
    fn f(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn fake_predictions(mesh: &Path, dir: &Path, rng: &mut Rng) {
    let m = hangar::mesh::read_obj(mesh).unwrap();
    let parts = ["fuselage", "stabilizer", "engine", "wing"];
    let (mut probs, mut labels) = (String::new(), String::new());
    for &g in &m.face_group {
        let truth = parts.iter().position(|p| *p == m.groups[g as usize]).unwrap();
        // Mostly right; a fifth of the faces put most mass on a wrong class.
        let wrong = rng.f() < 0.2;
        let top = if wrong { (truth + 1 + (rng.f() * 3.0) as usize) % 4 } else { truth };
        let mut p = [0.0f64; 4];
        for (c, v) in p.iter_mut().enumerate() {
            *v = 0.05
                + 0.1 * rng.f()
                + if c == top {
                    1.5
                } else if c == truth {
                    0.6
                } else {
                    0.0
                };
        }
        let s: f64 = p.iter().sum();
        probs.push_str(&p.map(|v| format!("{:.6}", v / s)).join(","));
        probs.push('\n');
        labels.push_str(&format!("{truth}\n"));
    }
    let stem = mesh.file_stem().unwrap().to_string_lossy();
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join(format!("{stem}.probs.csv")), probs).unwrap();
    std::fs::write(dir.join(format!("{stem}.labels.csv")), labels).unwrap();
}

#[test]
fn calibrate_cadmap_evaluate_produce_consistent_tables() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let ws = Ws::new();
    let entries = hangar::variants::spec::read(&root.join("examples/specs/aircraft.yaml")).unwrap();
    let ac = root.join("examples/aircraft/turboprop.yaml");
    let e = hangar::variants::spec::for_aircraft(&entries, &ac).unwrap();
    hangar::variants::run(&ac, e, 5, 3, &hangar::geom::build::Tess::density(0.4), &ws.p("v/turboprop")).unwrap();
    std::fs::create_dir_all(ws.p("rules")).unwrap();
    std::fs::copy(root.join("examples/rules/fun3d-des.yaml"), ws.p("rules/fun3d-des.yaml")).unwrap();
    let mut rng = Rng(11);
    for i in 0..6 {
        let dir = if i < 3 { "pred/cal" } else { "pred/test" };
        fake_predictions(&ws.p(&format!("v/turboprop/turboprop-v00{i}.obj")), &ws.p(dir), &mut rng);
    }
    ws.write(
        "p.yaml",
        "stages:\n  calibrate:\n    uses: calibrate\n    deps: [pred/cal]\n    with: { predictions: pred/cal, alpha: 0.1 }\n    outs: [cal/]\n  \
         cadmap:\n    uses: cadmap\n    deps: [pred/test, v, calibrate]\n    \
         with: { predictions: pred/test, meshes: [v], cad: v, calibration: cal/calibration.json, db: rules, mach: 0.65, altitude_m: 0 }\n    outs: [map/]\n  \
         evaluate:\n    uses: evaluate\n    deps: [cadmap, pred/test, calibrate]\n    with: { predictions: pred/test, cadmap: map, calibration: cal/calibration.json, model: fake }\n    outs: [eval/]\n",
    );
    let r = ws.run_ok("p.yaml", &[]);
    assert_eq!(r.ran(), 3, "{}", r.stdout);
    let cal: serde_json::Value = serde_json::from_str(&ws.read("cal/calibration.json")).unwrap();
    assert_eq!(cal["alpha"], 0.1);
    assert!(cal["threshold"].as_f64().is_some());
    let map: serde_json::Value = serde_json::from_str(&ws.read("map/turboprop-v003.surfaces.json")).unwrap();
    let s0 = &map["surfaces"][0];
    assert!(s0["top1"]["faces"].as_u64().unwrap() > 0 && !s0["conformal"].is_null(), "{s0}");
    let ev: serde_json::Value = serde_json::from_str(&ws.read("eval/evaluation.json")).unwrap();
    let without = &ev["surfaces"]["without_conformal"];
    let with = &ev["surfaces"]["with_conformal"];
    for t in [with, without] {
        let sum: u64 = ["correct", "under_refined", "over_refined", "wrong_same_level", "unlabelled"]
            .iter()
            .map(|k| t[k].as_u64().unwrap())
            .sum();
        assert_eq!(sum, t["surfaces"].as_u64().unwrap(), "{t}");
    }
    let md = ws.read("eval/evaluation.md");
    assert!(md.contains("| fake |") && md.contains("| fake + conformal |"), "{md}");
}
