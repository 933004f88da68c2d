//! Rule files: their errors (line, column, suggestion) and the files the stage emits.

use super::*;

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
