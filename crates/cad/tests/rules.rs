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

// ---------------------------------------------------------------------------------------
// Rule-file errors

/// Line (1-based) of the first line containing `needle`.
fn line_of(src: &str, needle: &str) -> usize {
    src.lines().position(|l| l.contains(needle)).unwrap() + 1
}

fn load_err(src: &str) -> String {
    parse_rule_set(src, "r.yaml").unwrap_err().to_string()
}

#[test]
fn unknown_key_names_the_line_and_suggests() {
    let src = paper_src().replacen("    growth_rate: 1.1", "    growth_rat: 1.1", 1);
    let e = load_err(&src);
    let line = line_of(&src, "growth_rat:");
    assert!(e.starts_with(&format!("r.yaml:{line}:")), "{e}");
    assert!(e.contains("unknown field `growth_rat`") && e.contains("did you mean `growth_rate`"), "{e}");

    let src = paper_src().replace("model: des", "modle: des");
    let e = load_err(&src);
    assert!(e.starts_with(&format!("r.yaml:{}:", line_of(&src, "modle:"))), "{e}");
    assert!(e.contains("did you mean `model`"), "{e}");

    let src = paper_src().replacen("surface_cells: quad_dominant", "surface_cells: quads", 1);
    let e = load_err(&src);
    assert!(e.starts_with(&format!("r.yaml:{}:", line_of(&src, "quads"))), "{e}");
    assert!(e.contains("unknown variant `quads`"), "{e}");
}

#[test]
fn missing_and_unknown_parts() {
    let src = paper_src();
    let (i, j) = (src.find("  engine:").unwrap(), src.find("  fuselage:").unwrap());
    let without_engine = format!("{}{}", &src[..i], &src[j..]);
    let e = load_err(&without_engine);
    assert!(e.starts_with(&format!("r.yaml:{}:", line_of(&without_engine, "parts:"))), "{e}");
    assert!(e.contains("lacks `engine`"), "{e}");

    let src = paper_src().replace("  engine:", "  engines:");
    let e = load_err(&src);
    assert!(e.starts_with(&format!("r.yaml:{}:", line_of(&src, "  engines:"))), "{e}");
    assert!(e.contains("unknown part `engines` (did you mean `engine`?)"), "{e}");

    let src = paper_src().replace("[wing, stabilizer, engine, fuselage]", "[wing, stabilizer, fuselage]");
    let e = load_err(&src);
    assert!(e.starts_with(&format!("r.yaml:{}:", line_of(&src, "refinement_order:"))), "{e}");
    assert!(e.contains("missing: engine"), "{e}");
}

#[test]
fn non_positive_sizes_are_errors_with_the_line() {
    let src = paper_src().replace("edge_length: 1.0 * scale", "edge_length: 1.0 * scale - 2");
    let set = parse_rule_set(&src, "r.yaml").unwrap();
    let e = set.evaluate(&FlowCondition::paper()).unwrap_err().to_string();
    let line = line_of(&src, "1.0 * scale - 2");
    assert!(e.starts_with(&format!("r.yaml:{line}:")), "{e}");
    assert!(e.contains("parts.fuselage.edge_length") && e.contains("must be positive"), "{e}");
    assert!(set.check().is_err());

    let src = paper_src().replacen("initial_wall_spacing: 4.7e-6 * yplus", "initial_wall_spacing: 0", 1);
    let e = parse_rule_set(&src, "r.yaml").unwrap().check().unwrap_err().to_string();
    assert!(e.starts_with(&format!("r.yaml:{}:", line_of(&src, "initial_wall_spacing: 0"))), "{e}");

    let src = paper_src().replacen("growth_rate: 1.1", "growth_rate: 0.9", 1);
    let e = parse_rule_set(&src, "r.yaml").unwrap().check().unwrap_err().to_string();
    assert!(e.contains("at least 1"), "{e}");
}

#[test]
fn expression_errors_in_files_name_line_and_column() {
    let src = paper_src().replace("0.05 * scale", "0.05 * scal");
    let e = load_err(&src);
    let line = line_of(&src, "0.05 * scal");
    // The file column of `scal`: after "    edge_length: 0.05 * ".
    let col = src.lines().nth(line - 1).unwrap().find("scal").unwrap() + 1;
    assert!(e.starts_with(&format!("r.yaml:{line}:{col}: `parts.wing.edge_length`")), "{e}");
    assert!(e.contains("unknown variable `scal` (did you mean `scale`?) at column 8 of `0.05 * scal`"), "{e}");

    let src = paper_src().replace("0.2 * scale", "0.2 * (scale");
    let e = load_err(&src);
    assert!(e.starts_with(&format!("r.yaml:{}:", line_of(&src, "(scale"))), "{e}");
    assert!(e.contains("is never closed"), "{e}");

    let src = paper_src().replace("scale: length_m / 30", "scale: length_m / (mach - mach)");
    let e = parse_rule_set(&src, "r.yaml").unwrap().evaluate(&FlowCondition::paper()).unwrap_err();
    let RulesError::Expr { line, key, error, .. } = &e else { panic!("{e}") };
    assert_eq!(
        (*line, key.as_str(), &error.kind),
        (Some(line_of(&src, "scale:")), "vars.scale", &ExprErrorKind::DivisionByZero)
    );
}

#[test]
fn settings_may_use_each_other_but_not_in_a_cycle() {
    let src = paper_src().replacen("    collision_buffer: 2.0", "    collision_buffer: 20 * edge_length", 1);
    let s = parse_rule_set(&src, "r.yaml").unwrap().evaluate(&FlowCondition::paper()).unwrap();
    assert!(close(s.part(Part::Wing).collision_buffer, 1.0, 1e-12));

    let src = paper_src().replacen("    growth_rate: 1.1", "    growth_rate: collision_buffer / 2", 1).replacen(
        "    collision_buffer: 2.0",
        "    collision_buffer: growth_rate * 2",
        1,
    );
    let e = load_err(&src);
    assert!(e.contains("cycle"), "{e}");
    assert!(e.starts_with("r.yaml:"), "{e}");
    // A setting cannot use itself.
    let src = paper_src().replacen("    growth_rate: 1.1", "    growth_rate: growth_rate", 1);
    assert!(load_err(&src).contains("unknown variable `growth_rate`"));
}

#[test]
fn yaml_syntax_and_range_errors_name_the_line() {
    let src = paper_src().replace("  mach: [0.55, 0.75]", "  mach: [0.55, 0.75");
    let e = load_err(&src);
    assert!(e.starts_with("r.yaml:"), "{e}");
    assert!(e.split(':').nth(1).unwrap().parse::<usize>().is_ok(), "{e}");

    let src = paper_src().replace("altitude_m: [0, 1000]", "altitude_m: [0, 30000]");
    let e = load_err(&src);
    assert!(e.starts_with(&format!("r.yaml:{}:", line_of(&src, "altitude_m: [0, 30000]"))), "{e}");

    let src = paper_src().replace("mach: [0.55, 0.75]", "mach: [0.75, 0.55]");
    assert!(load_err(&src).contains("low <= high"));

    let src = paper_src().replace("scale: length_m / 30", "mach: 2");
    assert!(load_err(&src).contains("`mach` is a built-in name"));
}

#[test]
fn load_reports_missing_files() {
    let e = RuleDb::load(&[PathBuf::from("/nonexistent/rules.yaml")]).unwrap_err();
    assert!(matches!(e, RulesError::Io { .. }), "{e}");
}

// ---------------------------------------------------------------------------------------
// Emitted files

fn label(id: &str, geom: &str, part: &str, decision: &str) -> SurfaceLabel {
    SurfaceLabel { id: id.into(), source_geom: geom.into(), part: part.into(), decision: decision.into() }
}

fn labels() -> Vec<SurfaceLabel> {
    vec![
        label("S0", "Fuselage", "fuselage", "majority"),
        label("S1", "Wing, main", "wing", "majority"),
        label("S2", "Wing \"left\"", "wing", "conservative"),
        label("S3", "HTail", "stabilizer", "majority"),
        label("S4", "Nacelle", "engine", "given"),
        label("S5", "Fuselage", "fuselage", "conservative"),
        label("S 6 {x}", "VTail", "stabilizer", "majority"),
        label("S7", "Pylon", "wing", "majority"),
    ]
}

fn paper_settings() -> MeshSettings {
    let db = bundled();
    db.get("fun3d-des-sea-level").unwrap().evaluate(&FlowCondition::paper()).unwrap()
}

fn cad() -> LabelledCad {
    LabelledCad { surfaces: labels(), iges: PathBuf::from("../cad/model.igs"), length_m: 30.0 }
}

#[test]
fn json_has_the_header_and_every_surface_with_units() {
    let dir = tempfile::tempdir().unwrap();
    let files = emit::emit(&paper_settings(), &cad(), dir.path()).unwrap();
    let text = std::fs::read_to_string(&files.json).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    // Header first, surfaces last.
    assert!(text.find("\"rule_set\"").unwrap() < text.find("\"derived\"").unwrap());
    assert!(text.find("\"derived\"").unwrap() < text.find("\"surfaces\"").unwrap());
    assert_eq!(v["parts"]["wing"]["edge_length"]["value"], 0.05);
    assert_eq!(v["parts"]["engine"]["initial_wall_spacing"]["value"], 4.7e-6);
    assert_eq!(v["rule_set"]["name"], "fun3d-des-sea-level");
    assert_eq!(v["rule_set"]["solver"], "fun3d");
    assert_eq!(v["flow"]["mach"]["value"], 0.65);
    assert_eq!(v["flow"]["length_m"]["unit"], "m");
    for (k, unit) in
        [("reynolds", "1"), ("rho", "kg/m^3"), ("mu", "Pa s"), ("a", "m/s"), ("velocity", "m/s"), ("cf", "1")]
    {
        assert_eq!(v["derived"][k]["unit"], unit, "{k}");
        assert!(v["derived"][k]["value"].as_f64().unwrap() > 0.0, "{k}");
    }
    assert!(close(v["derived"]["rho"]["value"].as_f64().unwrap(), 1.225, 1e-4));
    assert_eq!(v["refinement_order"], serde_json::json!(["wing", "stabilizer", "engine", "fuselage"]));
    let surfaces = v["surfaces"].as_array().unwrap();
    assert_eq!(surfaces.len(), 8);
    let s2 = &surfaces[2];
    assert_eq!(
        (s2["id"].as_str(), s2["part"].as_str(), s2["decision"].as_str()),
        (Some("S2"), Some("wing"), Some("conservative"))
    );
    assert_eq!(s2["settings"]["edge_length"], serde_json::json!({ "value": 0.05, "unit": "m" }));
    assert_eq!(s2["settings"]["initial_wall_spacing"]["unit"], "m");
    assert_eq!(s2["settings"]["growth_rate"], serde_json::json!({ "value": 1.1, "unit": "1" }));
    assert_eq!(s2["settings"]["collision_buffer"]["unit"], "1");
    assert_eq!(s2["settings"]["surface_cells"], "quad_dominant");
    assert_eq!(surfaces[0]["settings"]["edge_length"]["value"], 1.0);
    assert_eq!(surfaces[0]["refinement_rank"], 3);
    // Nothing but the four files: the temporary siblings were renamed away.
    let mut names: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names, ["gmsh.geo", "mesh_settings.csv", "mesh_settings.json", "pointwise.glf"]);
}

#[test]
fn csv_has_one_row_per_surface() {
    let csv = emit::settings_csv(&paper_settings(), &cad()).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], CSV_COLUMNS.join(","));
    assert!(lines[0].contains("edge_length_m") && lines[0].contains("initial_wall_spacing_m"));
    assert_eq!(lines.len(), 9);
    assert_eq!(lines[1], "0,S0,Fuselage,fuselage,majority,3,1,quad_dominant,hex_dominant,4.7e-6,1.1,2");
    assert_eq!(lines[2], "1,S1,\"Wing, main\",wing,majority,0,0.05,quad_dominant,hex_dominant,4.7e-6,1.1,2");
    assert_eq!(lines[3], "2,S2,\"Wing \"\"left\"\"\",wing,conservative,0,0.05,quad_dominant,hex_dominant,4.7e-6,1.1,2");
    assert!(lines[5].starts_with("4,S4,Nacelle,engine,given,2,0.2,"));
}

#[test]
fn labels_are_checked() {
    let s = paper_settings();
    let mut c = cad();
    c.surfaces[3].part = "stabiliser".into();
    let e = emit::settings_csv(&s, &c).unwrap_err().to_string();
    assert!(e.contains("surface 3 (`S3`)") && e.contains("did you mean `stabilizer`"), "{e}");
    let mut c = cad();
    c.surfaces[1].decision = "majorty".into();
    assert!(emit::settings_json(&s, &c).unwrap_err().to_string().contains("did you mean `majority`"));
    let mut c = cad();
    c.surfaces[5].id = "S0".into();
    assert!(emit::gmsh_script(&s, &c).unwrap_err().to_string().contains("also surface 0"));
    let mut c = cad();
    c.length_m = 1.0;
    assert!(emit::glyph_script(&s, &c).is_err());
    let mut c = cad();
    c.surfaces.clear();
    assert!(emit::gmsh_script(&s, &c).is_err());
}

#[test]
fn gmsh_script_sizes_every_surface_coarsest_first() {
    let s = paper_settings();
    let geo = emit::gmsh_script(&s, &cad()).unwrap();
    assert!(geo.contains("SetFactory(\"OpenCASCADE\");"));
    assert!(geo.contains("Merge \"../cad/model.igs\";"));
    assert!(geo.find("SetFactory").unwrap() < geo.find("Merge").unwrap());
    assert!(geo.contains("Mesh.MeshSizeFromPoints = 1;"));
    assert!(geo.contains("Mesh.MeshSizeMin = 0.05;") && geo.contains("Mesh.MeshSizeMax = 1;"));
    let mut sized: Vec<(usize, f64)> = vec![];
    for l in geo.lines().filter(|l| l.starts_with("MeshSize{")) {
        let tag: usize = l.split("Surface{").nth(1).unwrap().split('}').next().unwrap().parse().unwrap();
        let h: f64 = l.split("} } = ").nth(1).unwrap().split(';').next().unwrap().parse().unwrap();
        sized.push((tag, h));
    }
    // Every surface exactly once (Gmsh tags are IGES index + 1), with its part's size.
    let mut tags: Vec<usize> = sized.iter().map(|t| t.0).collect();
    tags.sort();
    assert_eq!(tags, (1..=8).collect::<Vec<_>>());
    for (tag, h) in &sized {
        let part = Part::from_name(&labels()[tag - 1].part).unwrap();
        assert_eq!(*h, s.part(part).edge_length, "surface {tag}");
    }
    // Coarsest first, so the finest size is the last one set on shared points.
    assert!(sized.windows(2).all(|w| w[0].1 >= w[1].1), "{sized:?}");
    let order: Vec<usize> = ["\"fuselage\"", "\"engine\"", "\"stabilizer\"", "\"wing\""]
        .iter()
        .map(|p| geo.find(&format!("Physical Surface({p}")).unwrap())
        .collect();
    assert!(order.windows(2).all(|w| w[0] < w[1]));
    assert!(geo.contains("Physical Surface(\"wing\", 1) = {2, 3, 8};"), "{geo}");
    assert!(geo.contains("If (recombine) Recombine Surface{2, 3, 8}; EndIf"));
}

#[test]
fn glyph_script_lists_the_settings() {
    let glf = emit::glyph_script(&paper_settings(), &cad()).unwrap();
    assert!(glf.contains("UNTESTED AGAINST POINTWISE"));
    assert!(glf.contains("package require PWI_Glyph"));
    assert!(glf.contains("pw::Application begin DatabaseImport"));
    assert!(glf.contains("{wing 0.05 TriangleQuad 4.7e-6 1.1 2 AllAndConvertWallDoms}"), "{glf}");
    assert!(glf.contains("{0 S0 fuselage majority}"));
}

/// Runs `script` with tclsh; None (with a note) where tclsh is not installed.
fn tclsh(script: &str, args: &[&str]) -> Option<std::process::Output> {
    let dir = tempfile::tempdir().unwrap();
    let runner = dir.path().join("runner.tcl");
    std::fs::write(&runner, script).unwrap();
    match Command::new("tclsh").arg(&runner).args(args).output() {
        Ok(o) => Some(o),
        Err(e) => {
            println!("note: skipping the Tcl check: cannot run tclsh ({e})");
            None
        }
    }
}

const TCL_COMPLETE: &str = r#"
set f [open [lindex $argv 0]]
set text [read $f]
close $f
puts [info complete $text]
"#;

/// Runs the Glyph script against stand-ins for Pointwise's commands (an `unknown` handler
/// that records every call), so Tcl errors in the script's own logic show up too.
const TCL_MOCK: &str = r#"
set script [lindex $argv 0]
set n [lindex $argv 1]
package provide PWI_Glyph 2.4
set ::calls {}
set ::next 0
proc mockobj {} { return "::mock[incr ::next]" }
proc unknown {args} {
    lappend ::calls $args
    set method [lindex $args 1]
    if {[lindex $args 0] eq "pw::Database" && $method eq "getAll"} {
        set out {}
        for {set i 0} {$i < $::n} {incr i} { lappend out [mockobj] }
        return $out
    }
    if {$method eq "isSurface"} { return 1 }
    if {[string match *Count $method]} { return 1 }
    if {$method eq "createOnDatabase"} {
        set out {}
        foreach e [lindex $args end] { lappend out [mockobj] }
        return $out
    }
    return [mockobj]
}
if {[catch {source $script} msg]} { puts "ERROR: $msg"; exit 1 }
hangarApplyVolumeSettings ::block
foreach s $hangarSurfaces { puts "ID=[lindex $s 1]" }
foreach c $::calls { puts "CALL $c" }
"#;

#[test]
fn glyph_script_is_complete_tcl_and_runs_against_stand_ins() {
    let dir = tempfile::tempdir().unwrap();
    let files = emit::emit(&paper_settings(), &cad(), dir.path()).unwrap();
    let glf = files.glyph.to_str().unwrap();
    let Some(o) = tclsh(TCL_COMPLETE, &[glf]) else { return };
    assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), "1", "{}", String::from_utf8_lossy(&o.stderr));

    let Some(o) = tclsh(TCL_MOCK, &[glf, "8"]) else { return };
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}\n{}", String::from_utf8_lossy(&o.stderr));
    // The IGES path is resolved against the script's folder.
    let iges = dir.path().join("../cad/model.igs");
    assert!(out.contains(&format!("initialize -strict -type Automatic {}", iges.display())), "{out}");
    assert!(out.contains("CALL pw::Connector setCalculateDimensionSpacing 0.05"), "{out}");
    assert!(out.contains("CALL pw::Connector setCalculateDimensionSpacing 1"), "{out}");
    assert!(out.contains("setValue 4.7e-6"), "{out}");
    assert!(out.contains("setUnstructuredSolverAttribute IsoCellType TriangleQuad"), "{out}");
    assert!(out.contains("CALL ::block setUnstructuredSolverAttribute TRexGrowthRate 1.1"), "{out}");
    assert!(out.contains("CALL ::block setUnstructuredSolverAttribute TRexCollisionBuffer 2"), "{out}");
    // Every surface went into exactly one createOnDatabase call.
    let created: usize = out
        .lines()
        .filter(|l| l.contains("createOnDatabase"))
        .map(|l| l.split("-reject unused ").nth(1).unwrap().split_whitespace().count())
        .sum();
    assert_eq!(created, 8, "{out}");
    // Odd ids survive Tcl quoting.
    assert!(out.contains("ID=S 6 {x}"), "{out}");

    // A file with a different number of surfaces is refused.
    let Some(o) = tclsh(TCL_MOCK, &[glf, "7"]) else { return };
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(!o.status.success() && out.contains("holds 7 surfaces, the labels 8"), "{out}");
}
