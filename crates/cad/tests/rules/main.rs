//! The `rules` stage's domain code: expression language, standard atmosphere, wall spacing
//! from y+, the bundled rules database, rule-file errors and the emitted files.

use hangar_cad::rules::atmosphere::Atmosphere;
use hangar_cad::rules::db::{parse_rule_set, RuleDb};
use hangar_cad::rules::emit::{self, CSV_COLUMNS};
use hangar_cad::rules::expr::{self, ExprErrorKind};
use hangar_cad::rules::flow::skin_friction;
use hangar_cad::rules::{FlowCondition, LabelledCad, MeshSettings, Part, Query, RulesError, SurfaceLabel};
use indexmap::IndexMap;
use std::path::{Path, PathBuf};
use std::process::Command;

mod files;

fn rules_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/rules")
}

fn bundled() -> RuleDb {
    RuleDb::load(&[rules_dir()]).unwrap()
}

fn paper_src() -> String {
    std::fs::read_to_string(rules_dir().join("fun3d-des.yaml")).unwrap()
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs()
}

// ---------------------------------------------------------------------------------------
// Expression language

fn ev(src: &str, vars: &[(&str, f64)]) -> Result<f64, expr::ExprError> {
    let scope: IndexMap<String, f64> = vars.iter().map(|(k, v)| (k.to_string(), *v)).collect();
    expr::eval_str(src, &scope)
}

#[test]
fn expression_precedence_and_associativity() {
    assert_eq!(ev("2 + 3 * 4", &[]).unwrap(), 14.0);
    assert_eq!(ev("2 * 3 + 4", &[]).unwrap(), 10.0);
    assert_eq!(ev("(2 + 3) * 4", &[]).unwrap(), 20.0);
    assert_eq!(ev("12 / 3 / 2", &[]).unwrap(), 2.0);
    assert_eq!(ev("7 - 2 - 1", &[]).unwrap(), 4.0);
    // Power: right-associative, above multiplication and unary minus.
    assert_eq!(ev("2 ^ 3 ^ 2", &[]).unwrap(), 512.0);
    assert_eq!(ev("2 * 3 ^ 2", &[]).unwrap(), 18.0);
    assert_eq!(ev("-3 ^ 2", &[]).unwrap(), -9.0);
    assert_eq!(ev("(-3) ^ 2", &[]).unwrap(), 9.0);
    assert_eq!(ev("2 ^ -2", &[]).unwrap(), 0.25);
    assert_eq!(ev("-(1 + 2) * -2", &[]).unwrap(), 6.0);
    assert_eq!(ev("1e-6 * 4.7", &[]).unwrap(), 4.7e-6);
}

#[test]
fn expression_functions_and_variables() {
    assert_eq!(ev("sqrt(16) + abs(-2)", &[]).unwrap(), 6.0);
    assert!(close(ev("ln(exp(2.5))", &[]).unwrap(), 2.5, 1e-12));
    assert_eq!(ev("log10(1000)", &[]).unwrap(), 3.0);
    assert_eq!(ev("pow(2, 10)", &[]).unwrap(), 1024.0);
    assert_eq!(ev("min(3, 1, 2) + max(3, 1, 2)", &[]).unwrap(), 4.0);
    assert_eq!(ev("mach * a", &[("mach", 0.5), ("a", 340.0)]).unwrap(), 170.0);
    // Schlichting's Cf written as an expression equals the library's.
    let cf = ev("(2 * log10(reynolds) - 0.65) ^ -2.3", &[("reynolds", 4.5e8)]).unwrap();
    assert!(close(cf, skin_friction(4.5e8).unwrap(), 1e-12));
}

#[test]
fn expression_errors_name_the_column() {
    let e = ev("1 + mahc * 2", &[("mach", 0.65)]).unwrap_err();
    assert_eq!(e.column, 5);
    assert_eq!(e.kind, ExprErrorKind::UnknownVariable { name: "mahc".into(), suggestion: Some("mach".into()) });
    assert_eq!(e.to_string(), "unknown variable `mahc` (did you mean `mach`?) at column 5");

    let e = expr::parse("2 * (3 + 4").unwrap_err();
    assert_eq!((e.column, e.kind), (5, ExprErrorKind::UnclosedParen));
    let e = expr::parse("2 + * 3").unwrap_err();
    assert_eq!(e.column, 5);
    let e = expr::parse("2 3").unwrap_err();
    assert_eq!(e.column, 3);
    let e = expr::parse("2 $ 3").unwrap_err();
    assert_eq!((e.column, e.kind), (3, ExprErrorKind::UnexpectedChar('$')));
    let e = expr::parse("1 +").unwrap_err();
    assert_eq!((e.column, e.kind), (4, ExprErrorKind::UnexpectedEnd));
    let e = expr::parse("sqr(2)").unwrap_err();
    assert!(e.to_string().contains("unknown function `sqr` (did you mean `sqrt`?)"), "{e}");
    // Nothing but arithmetic: no way to reach a shell or other code.
    assert!(expr::parse("exec(\"rm\")").is_err());
    assert!(expr::parse("system(1)").is_err());
}

#[test]
fn division_by_zero_and_non_finite_results_are_errors() {
    // Decided: an error at the operator's column, never inf or NaN in a mesh setting.
    let e = ev("1 / (mach - mach)", &[("mach", 0.65)]).unwrap_err();
    assert_eq!((e.column, e.kind), (3, ExprErrorKind::DivisionByZero));
    let e = ev("sqrt(-1)", &[]).unwrap_err();
    assert_eq!(e.column, 1);
    assert!(matches!(e.kind, ExprErrorKind::NotFinite(_)));
    assert!(ev("ln(0)", &[]).is_err());
    assert!(ev("10 ^ 400", &[]).is_err());
    assert!(ev("0 ^ -1", &[]).is_err());
}

// ---------------------------------------------------------------------------------------
// Standard atmosphere

#[test]
fn isa_sea_level_matches_the_published_table() {
    let a = Atmosphere::at(0.0).unwrap();
    assert!(close(a.temperature, 288.15, 1e-9), "T {}", a.temperature);
    assert!(close(a.pressure, 101_325.0, 1e-9), "p {}", a.pressure);
    assert!(close(a.density, 1.225, 1e-4), "rho {}", a.density);
    assert!(close(a.speed_of_sound, 340.29, 1e-4), "a {}", a.speed_of_sound);
    assert!(close(a.viscosity, 1.789e-5, 1e-3), "mu {}", a.viscosity);
    assert!(close(a.kinematic_viscosity(), 1.4607e-5, 1e-3), "nu {}", a.kinematic_viscosity());
}

#[test]
fn isa_at_11_and_20_km_and_between() {
    let a = Atmosphere::at(11_000.0).unwrap();
    assert!(close(a.temperature, 216.65, 1e-9), "T {}", a.temperature);
    assert!(close(a.pressure, 22_632.0, 1e-4), "p {}", a.pressure);
    assert!(close(a.density, 0.3639, 1e-3), "rho {}", a.density);
    assert!(close(a.speed_of_sound, 295.07, 1e-4), "a {}", a.speed_of_sound);
    assert!(close(a.viscosity, 1.4216e-5, 1e-3), "mu {}", a.viscosity);
    // The isothermal layer: constant temperature, pressure falling exponentially.
    let b = Atmosphere::at(20_000.0).unwrap();
    assert!(close(b.temperature, 216.65, 1e-9));
    assert!(close(b.pressure, 5474.9, 1e-3), "p {}", b.pressure);
    assert!(close(b.density, 0.08803, 1e-3), "rho {}", b.density);
    let c = Atmosphere::at(5_000.0).unwrap();
    assert!(close(c.temperature, 255.65, 1e-9));
    assert!(close(c.pressure, 54_020.0, 1e-3), "p {}", c.pressure);
    assert!(close(c.density, 0.7361, 1e-3), "rho {}", c.density);
    // Continuous at the tropopause.
    let below = Atmosphere::at(10_999.999).unwrap();
    assert!(close(below.pressure, a.pressure, 1e-6));
}

#[test]
fn isa_outside_its_range_is_an_error() {
    for h in [25_000.0, -3_000.0, f64::NAN] {
        let e = Atmosphere::at(h).unwrap_err();
        assert!(matches!(e, RulesError::Condition(_)), "{e}");
    }
}

// ---------------------------------------------------------------------------------------
// Wall spacing from y+

#[test]
fn wall_spacing_for_y_plus_1_is_of_the_papers_order() {
    let flow = FlowCondition::paper();
    let d = flow.derive().unwrap();
    let paper = 4.7e-6;
    // The 1/7-power local form, for comparison: Cf = 0.026 / Re^(1/7).
    let cf_power = 0.026 / d.reynolds.powf(1.0 / 7.0);
    let y_power = flow.yplus * d.nu / (d.velocity * (0.5 * cf_power).sqrt());
    println!(
        "paper condition (sea level, Mach 0.65, L = 30 m): U = {:.2} m/s, Re = {:.4e}, nu = {:.4e} m^2/s",
        d.velocity, d.reynolds, d.nu
    );
    println!("Schlichting Cf = {:.4e} -> y(y+ = 1) = {:.3e} m", d.cf, d.wall_spacing);
    println!("0.026/Re^(1/7) Cf = {cf_power:.4e} -> y(y+ = 1) = {y_power:.3e} m");
    println!("paper: {paper:.3e} m (ratio paper / Schlichting = {:.2})", paper / d.wall_spacing);
    assert!(close(d.velocity, 0.65 * 340.294, 1e-4));
    assert!(close(d.reynolds, 4.543e8, 2e-3), "Re {}", d.reynolds);
    // Same order of magnitude as the paper's figure.
    assert!(d.wall_spacing > paper / 10.0 && d.wall_spacing < paper * 10.0, "{}", d.wall_spacing);
    assert!(y_power > paper / 10.0 && y_power < paper * 10.0);
    // y = y+ nu / u_tau, u_tau = sqrt(tau_w / rho), tau_w = 0.5 Cf rho U^2.
    let tau_w = 0.5 * d.cf * d.rho * d.velocity.powi(2);
    assert!(close(d.wall_spacing, d.nu / (tau_w / d.rho).sqrt(), 1e-12));
    // Linear in the target y+.
    let d2 = FlowCondition { yplus: 2.0, ..flow }.derive().unwrap();
    assert!(close(d2.wall_spacing, 2.0 * d.wall_spacing, 1e-12));
}

// ---------------------------------------------------------------------------------------
// The bundled database

#[test]
fn the_paper_rule_set_gives_the_papers_numbers() {
    let db = bundled();
    let q = Query { solver: Some("FUN3D".into()), model: Some("des".into()), flow: FlowCondition::paper() };
    let sel = db.select(&q).unwrap();
    assert_eq!(sel.set.name, "fun3d-des-sea-level");
    let s = sel.set.evaluate(&q.flow).unwrap();
    for (part, h) in [(Part::Wing, 0.05), (Part::Stabilizer, 0.2), (Part::Fuselage, 1.0)] {
        let p = s.part(part);
        assert!(close(p.edge_length, h, 1e-12), "{part}: {}", p.edge_length);
        assert!(close(p.initial_wall_spacing, 4.7e-6, 1e-12));
        assert_eq!((p.growth_rate, p.collision_buffer), (1.1, 2.0));
        assert_eq!(p.surface_cells.name(), "quad_dominant");
        assert_eq!(p.volume_cells.name(), "hex_dominant");
    }
    // The engine rule is explicit (and documented as assumed in the file).
    assert!(s.parts.contains_key(&Part::Engine));
    assert!(paper_src().contains("engine: ASSUMED"));
    assert_eq!(s.refinement_order, vec![Part::Wing, Part::Stabilizer, Part::Engine, Part::Fuselage]);
    // Sizes scale with the aircraft; the y+ rule scales the spacing proportionally.
    let big = sel.set.evaluate(&FlowCondition { length_m: 60.0, yplus: 0.5, ..q.flow }).unwrap();
    assert!(close(big.part(Part::Wing).edge_length, 0.1, 1e-12));
    assert!(close(big.part(Part::Wing).initial_wall_spacing, 2.35e-6, 1e-12));
}

#[test]
fn every_bundled_file_checks() {
    let db = bundled();
    assert!(db.sets.len() >= 3);
    for s in &db.sets {
        s.check().unwrap_or_else(|e| panic!("{}: {e}", s.file));
    }
}

#[test]
fn selection_inside_a_range() {
    let db = bundled();
    let pick = |mach: f64, altitude_m: f64, model: Option<&str>| {
        let flow = FlowCondition { mach, altitude_m, length_m: 30.0, yplus: 1.0 };
        db.select(&Query { solver: None, model: model.map(String::from), flow }).map(|s| s.set.name.clone())
    };
    assert_eq!(pick(0.65, 0.0, None).unwrap(), "fun3d-des-sea-level");
    assert_eq!(pick(0.8, 11_000.0, None).unwrap(), "fun3d-sa-cruise");
    assert_eq!(pick(0.85, 12_500.0, Some("SA")).unwrap(), "fun3d-sa-cruise");
    assert_eq!(pick(0.25, 1_000.0, Some("sa")).unwrap(), "fun3d-sa-low-speed");
    // The cruise set's wall spacing follows the flow (higher altitude: thicker).
    let flow = FlowCondition { mach: 0.8, altitude_m: 11_000.0, length_m: 30.0, yplus: 1.0 };
    let s = db.get("fun3d-sa-cruise").unwrap().evaluate(&flow).unwrap();
    assert!(close(s.part(Part::Wing).initial_wall_spacing, s.derived.wall_spacing, 1e-12));
}

#[test]
fn selection_outside_every_range_names_the_nearest() {
    let db = bundled();
    let flow = FlowCondition { mach: 0.95, altitude_m: 0.0, length_m: 30.0, yplus: 1.0 };
    match db.select(&Query { solver: None, model: None, flow }) {
        Err(RulesError::NoRuleSet { message, nearest }) => {
            assert_eq!(nearest[0], "fun3d-des-sea-level", "{message}");
            assert!(message.contains("nearest: `fun3d-des-sea-level`"), "{message}");
            assert!(message.contains("Mach 0.95"), "{message}");
        }
        other => panic!("{other:?}"),
    }
    // Mach in range but too high: the cruise set is nearest.
    let flow = FlowCondition { mach: 0.8, altitude_m: 15_000.0, length_m: 30.0, yplus: 1.0 };
    let Err(RulesError::NoRuleSet { nearest, .. }) = db.select(&Query { solver: None, model: None, flow }) else {
        panic!()
    };
    assert_eq!(nearest[0], "fun3d-sa-cruise");
    // Reynolds number outside the low-speed set's range (a 0.5 m model).
    let flow = FlowCondition { mach: 0.25, altitude_m: 0.0, length_m: 0.5, yplus: 1.0 };
    let Err(RulesError::NoRuleSet { nearest, message }) =
        db.select(&Query { solver: None, model: Some("sa".into()), flow })
    else {
        panic!()
    };
    assert_eq!(nearest[0], "fun3d-sa-low-speed", "{message}");
}

#[test]
fn selection_by_unknown_solver_or_model_suggests() {
    let db = bundled();
    let flow = FlowCondition::paper();
    let e = db.select(&Query { solver: Some("fun3".into()), model: None, flow });
    let msg = e.unwrap_err().to_string();
    assert!(msg.contains("solver `fun3`") && msg.contains("did you mean `fun3d`"), "{msg}");
    let e = db.select(&Query { solver: Some("fun3d".into()), model: Some("dess".into()), flow }).unwrap_err();
    assert!(e.to_string().contains("did you mean `des`"), "{e}");
}

#[test]
fn overlapping_sets_choose_the_nearest_centre() {
    let wide = paper_src()
        .replace("name: fun3d-des-sea-level", "name: wide")
        .replace("mach: [0.55, 0.75]", "mach: [0.3, 0.9]")
        .replace("altitude_m: [0, 1000]", "altitude_m: [0, 10000]");
    let db = RuleDb::from_sets(vec![
        parse_rule_set(&wide, "wide.yaml").unwrap(),
        parse_rule_set(&paper_src(), "paper.yaml").unwrap(),
    ])
    .unwrap();
    let sel = db.select(&Query { solver: None, model: None, flow: FlowCondition::paper() }).unwrap();
    assert_eq!(sel.set.name, "fun3d-des-sea-level");
    assert_eq!(sel.also_matching.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), ["wide"]);
    // Two sets of one name are an error.
    let twice = vec![parse_rule_set(&paper_src(), "a.yaml").unwrap(), parse_rule_set(&paper_src(), "b.yaml").unwrap()];
    let e = RuleDb::from_sets(twice).unwrap_err().to_string();
    assert!(e.contains("b.yaml") && e.contains("already used by a.yaml"), "{e}");
}
