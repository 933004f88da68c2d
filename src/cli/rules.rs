//! `hangar rules`: list and check the expert meshing-rules database, evaluate the rule set
//! for a flow condition and, given labelled CAD surfaces, write the settings files and the
//! meshing-tool scripts.

use super::CliError;
use clap::Subcommand;
use hangar_cad::rules::{self, FlowCondition, LabelledCad, MeshSettings, Query, RuleDb, RulesError, SurfaceLabel};
use std::path::{Component, Path, PathBuf};

const DEFAULT_DB: &str = "examples/rules";

#[derive(Subcommand, Debug)]
pub enum RulesCommand {
    /// List the rule sets and the flow conditions they cover.
    Show {
        /// Rule files or folders of them.
        #[arg(long, num_args = 1.., default_value = DEFAULT_DB)]
        db: Vec<PathBuf>,
    },
    /// Validate rule files: every file is loaded and evaluated across its range.
    Check {
        #[arg(long, num_args = 1.., default_value = DEFAULT_DB)]
        db: Vec<PathBuf>,
    },
    /// Select and evaluate the rule set for a flow condition; with --labels, write
    /// mesh_settings.json/.csv, pointwise.glf and gmsh.geo into --out.
    Settings {
        #[arg(long, num_args = 1.., default_value = DEFAULT_DB)]
        db: Vec<PathBuf>,
        #[arg(long)]
        mach: f64,
        /// Altitude, m (ISA).
        #[arg(long, allow_negative_numbers = true)]
        altitude: f64,
        /// The aircraft's physical length, m (settings are in this scale).
        #[arg(long, default_value_t = 30.0)]
        length: f64,
        /// Target y+ of the first cell.
        #[arg(long, default_value_t = 1.0)]
        yplus: f64,
        #[arg(long)]
        solver: Option<String>,
        /// Turbulence model / simulation type (e.g. des, sa).
        #[arg(long)]
        model: Option<String>,
        /// JSON array of labelled CAD surfaces ({id, source_geom, part, decision}).
        #[arg(long, requires_all = ["iges", "out"])]
        labels: Option<PathBuf>,
        /// IGES file of the surfaces, in label order.
        #[arg(long)]
        iges: Option<PathBuf>,
        #[arg(short, long)]
        out: Option<PathBuf>,
    },
}

fn usage(message: String) -> CliError {
    CliError { code: 2, kind: "usage", message, hint: None, detail: None }
}

impl From<RulesError> for CliError {
    fn from(e: RulesError) -> Self {
        let detail = match &e {
            RulesError::NoRuleSet { nearest, .. } => Some(serde_json::json!({ "nearest": nearest })),
            RulesError::Invalid { file, line, column, .. } => {
                Some(serde_json::json!({ "file": file, "line": line, "column": column }))
            }
            RulesError::Expr { file, line, column, key, text, error } => Some(serde_json::json!({
                "file": file, "line": line, "column": column, "key": key, "expression": text,
                "expression_column": error.column,
            })),
            _ => None,
        };
        let kind = if matches!(e, RulesError::Io { .. }) { "io" } else { "rules" };
        CliError { code: 2, kind, message: e.to_string(), hint: None, detail }
    }
}

/// Runs a `rules` subcommand; returns the exit code (2 when `check` finds invalid files).
pub fn run(cmd: RulesCommand, json: bool) -> Result<i32, CliError> {
    match cmd {
        RulesCommand::Show { db } => show(&db, json),
        RulesCommand::Check { db } => check(&db, json),
        RulesCommand::Settings { db, mach, altitude, length, yplus, solver, model, labels, iges, out } => {
            let flow = FlowCondition { mach, altitude_m: altitude, length_m: length, yplus };
            let target = match (labels, iges, out) {
                (Some(l), Some(i), Some(o)) => Some((l, i, o)),
                (None, _, _) => None,
                _ => return Err(usage("--labels needs --iges and --out".into())),
            };
            settings(&db, Query { solver, model, flow }, target, json)
        }
    }
}

fn show(db: &[PathBuf], json: bool) -> Result<i32, CliError> {
    let db = RuleDb::load(db)?;
    if json {
        let sets: Vec<serde_json::Value> = db
            .sets
            .iter()
            .map(|s| {
                serde_json::json!({
                    "name": s.name, "file": s.file, "solver": s.solver, "model": s.model,
                    "simulation": s.simulation, "description": s.description,
                    "condition": s.condition, "refinement_order": s.refinement_order,
                })
            })
            .collect();
        outln!("{}", serde_json::json!({ "rule_sets": sets }));
        return Ok(0);
    }
    for s in &db.sets {
        outln!("{}  ({}/{})  {}  [{}]", s.name, s.solver, s.model, s.condition, s.file);
        if let Some(d) = &s.description {
            outln!("    {d}");
        }
        let order: Vec<&str> = s.refinement_order.iter().map(|p| p.name()).collect();
        outln!("    refinement order (finest first): {}", order.join(" > "));
    }
    Ok(0)
}

fn check(db: &[PathBuf], json: bool) -> Result<i32, CliError> {
    let files = rules::db::expand_paths(db)?;
    let mut results: Vec<(String, Result<String, String>)> = vec![];
    let mut names: Vec<(String, String)> = vec![];
    for f in &files {
        let file = f.display().to_string();
        let r = rules::load_rule_set(f).and_then(|s| s.check().map(|()| s));
        let r = match r {
            Ok(s) => match names.iter().find(|(n, _)| *n == s.name) {
                Some((_, other)) => Err(format!("{file}: rule set name `{}` is already used by {other}", s.name)),
                None => {
                    names.push((s.name.clone(), file.clone()));
                    Ok(s.name)
                }
            },
            Err(e) => Err(e.to_string()),
        };
        results.push((file, r));
    }
    let bad = results.iter().filter(|r| r.1.is_err()).count();
    if json {
        let files: Vec<serde_json::Value> = results
            .iter()
            .map(|(f, r)| match r {
                Ok(name) => serde_json::json!({ "file": f, "ok": true, "name": name }),
                Err(e) => serde_json::json!({ "file": f, "ok": false, "error": e }),
            })
            .collect();
        outln!("{}", serde_json::json!({ "ok": bad == 0, "files": files }));
    } else {
        for (f, r) in &results {
            match r {
                Ok(name) => outln!("ok     {f} ({name})"),
                Err(e) => outln!("error  {e}"),
            }
        }
        outln!("{} file(s), {bad} invalid", results.len());
    }
    Ok(if bad == 0 { 0 } else { 2 })
}

fn settings(
    db: &[PathBuf],
    q: Query,
    target: Option<(PathBuf, PathBuf, PathBuf)>,
    json: bool,
) -> Result<i32, CliError> {
    let db = RuleDb::load(db)?;
    let sel = db.select(&q)?;
    let s = sel.set.evaluate(&q.flow)?;
    let also: Vec<&str> = sel.also_matching.iter().map(|s| s.name.as_str()).collect();
    let files = match target {
        None => None,
        Some((labels, iges, out)) => {
            let surfaces = read_labels(&labels)?;
            if !iges.is_file() {
                return Err(usage(format!("IGES file {} not found", iges.display())));
            }
            // The scripts resolve a relative IGES path against their own folder.
            let cad = LabelledCad { surfaces, iges: relative_to(&iges, &out)?, length_m: q.flow.length_m };
            Some(super::output::write_into(&out, &[&labels, &iges], || Ok(rules::emit(&s, &cad, &out)?))?)
        }
    };
    if json {
        outln!("{}", serde_json::json!({ "settings": s, "also_matching": also, "files": files }));
    } else {
        print_settings(&s, &also);
        if let Some(f) = &files {
            for p in [&f.json, &f.csv, &f.glyph, &f.gmsh] {
                outln!("wrote {}", p.display());
            }
        }
    }
    Ok(0)
}

fn read_labels(path: &Path) -> Result<Vec<SurfaceLabel>, CliError> {
    let text = hangar_util::text::read_text(path).map_err(|e| CliError {
        code: 2,
        kind: "io",
        message: format!("{}: {e}", path.display()),
        hint: None,
        detail: None,
    })?;
    let mut de = serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let at = e.path().to_string();
        usage(format!("{}: `{at}`: {}", path.display(), e.into_inner()))
    })
}

/// `target` as a path relative to the folder `base` (both taken from the current
/// directory when relative), falling back to the absolute path.
fn relative_to(target: &Path, base: &Path) -> Result<PathBuf, CliError> {
    let cwd = std::env::current_dir().map_err(|e| CliError {
        code: 2,
        kind: "io",
        message: format!("current directory: {e}"),
        hint: None,
        detail: None,
    })?;
    let t = normalise(&cwd.join(target));
    let b = normalise(&cwd.join(base));
    let (tc, bc): (Vec<Component>, Vec<Component>) = (t.components().collect(), b.components().collect());
    if tc.first() != bc.first() {
        return Ok(t);
    }
    let common = tc.iter().zip(&bc).take_while(|(a, b)| a == b).count();
    let mut rel = PathBuf::new();
    for _ in common..bc.len() {
        rel.push("..");
    }
    for c in &tc[common..] {
        rel.push(c.as_os_str());
    }
    Ok(rel)
}

/// Removes `.` and resolves `..` lexically.
fn normalise(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            c => out.push(c.as_os_str()),
        }
    }
    out
}

fn print_settings(s: &MeshSettings, also: &[&str]) {
    let r = &s.rule_set;
    outln!("rule set {} ({}): {} / {}", r.name, r.file, r.solver, r.model);
    if !also.is_empty() {
        outln!("  (also covering this condition: {}; chosen: nearest range centre)", also.join(", "));
    }
    let f = &s.flow;
    outln!("flow: Mach {}, altitude {} m (ISA), length {} m, target y+ {}", f.mach, f.altitude_m, f.length_m, f.yplus);
    let d = &s.derived;
    outln!(
        "derived: T {:.2} K, p {:.0} Pa, rho {:.4} kg/m^3, mu {:.4e} Pa s, a {:.2} m/s, U {:.2} m/s, Re {:.4e}, Cf {:.4e}, y(y+) {:.3e} m",
        d.temperature, d.pressure, d.rho, d.mu, d.a, d.velocity, d.reynolds, d.cf, d.wall_spacing
    );
    outln!(
        "{:<11} {:>14} {:>14} {:>13} {:>22} {:>11} {:>16}",
        "part",
        "edge_length_m",
        "surface_cells",
        "volume_cells",
        "initial_wall_spacing_m",
        "growth_rate",
        "collision_buffer"
    );
    for (p, ps) in &s.parts {
        outln!(
            "{:<11} {:>14} {:>14} {:>13} {:>22.4e} {:>11} {:>16}",
            p.name(),
            ps.edge_length,
            ps.surface_cells.name(),
            ps.volume_cells.name(),
            ps.initial_wall_spacing,
            ps.growth_rate,
            ps.collision_buffer
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn db() -> Vec<PathBuf> {
        vec![Path::new(env!("CARGO_MANIFEST_DIR")).join(DEFAULT_DB)]
    }

    fn settings_cmd(mach: f64, labels: Option<PathBuf>, iges: Option<PathBuf>, out: Option<PathBuf>) -> RulesCommand {
        RulesCommand::Settings {
            db: db(),
            mach,
            altitude: 0.0,
            length: 30.0,
            yplus: 1.0,
            solver: Some("fun3d".into()),
            model: Some("des".into()),
            labels,
            iges,
            out,
        }
    }

    #[test]
    fn show_and_check_the_bundled_database() {
        assert_eq!(run(RulesCommand::Show { db: db() }, true).unwrap(), 0);
        assert_eq!(run(RulesCommand::Show { db: db() }, false).unwrap(), 0);
        assert_eq!(run(RulesCommand::Check { db: db() }, false).unwrap(), 0);
    }

    #[test]
    fn check_reports_a_bad_file_with_code_2() {
        let dir = tempfile::tempdir().unwrap();
        let src = std::fs::read_to_string(db()[0].join("fun3d-des.yaml")).unwrap();
        std::fs::write(dir.path().join("bad.yaml"), src.replace("growth_rate: 1.1", "growth_rat: 1.1")).unwrap();
        assert_eq!(run(RulesCommand::Check { db: vec![dir.path().to_path_buf()] }, true).unwrap(), 2);
    }

    #[test]
    fn settings_writes_the_four_files() {
        let dir = tempfile::tempdir().unwrap();
        let labels = dir.path().join("labels.json");
        std::fs::write(
            &labels,
            r#"[{"id":"S0","source_geom":"Wing","part":"wing","decision":"majority"},
                {"id":"S1","source_geom":"Fuse","part":"fuselage","decision":"conservative"}]"#,
        )
        .unwrap();
        let iges = dir.path().join("cad/model.igs");
        std::fs::create_dir_all(iges.parent().unwrap()).unwrap();
        std::fs::write(&iges, "").unwrap();
        let out = dir.path().join("out");
        let code = run(settings_cmd(0.65, Some(labels), Some(iges), Some(out.clone())), false).unwrap();
        assert_eq!(code, 0);
        for f in ["mesh_settings.json", "mesh_settings.csv", "pointwise.glf", "gmsh.geo"] {
            assert!(out.join(f).is_file(), "{f}");
        }
        let geo = std::fs::read_to_string(out.join("gmsh.geo")).unwrap();
        assert!(geo.contains("Merge \"../cad/model.igs\";"), "{geo}");
    }

    #[test]
    fn settings_without_labels_prints_only() {
        assert_eq!(run(settings_cmd(0.65, None, None, None), true).unwrap(), 0);
    }

    #[test]
    fn bad_input_is_code_2() {
        let e = run(settings_cmd(0.95, None, None, None), true).unwrap_err();
        assert_eq!((e.code, e.kind), (2, "rules"));
        assert!(e.message.contains("nearest: `fun3d-des-sea-level`"), "{}", e.message);
        assert_eq!(e.detail.unwrap()["nearest"][0], "fun3d-des-sea-level");

        let dir = tempfile::tempdir().unwrap();
        let labels = dir.path().join("labels.json");
        std::fs::write(&labels, r#"[{"id":"S0","source_geom":"W","part":"wign","decision":"given"}]"#).unwrap();
        let iges = dir.path().join("m.igs");
        std::fs::write(&iges, "").unwrap();
        let e =
            run(settings_cmd(0.65, Some(labels.clone()), Some(iges), Some(dir.path().join("o"))), true).unwrap_err();
        assert_eq!(e.code, 2);
        assert!(e.message.contains("did you mean `wing`"), "{}", e.message);

        let e = run(settings_cmd(0.65, Some(labels), Some(dir.path().join("none.igs")), Some(dir.path().into())), true)
            .unwrap_err();
        assert_eq!((e.code, e.kind), (2, "usage"));
    }

    #[test]
    fn relative_paths_are_from_the_output_folder() {
        let r = relative_to(Path::new("/a/b/cad/x.igs"), Path::new("/a/b/out/mesh")).unwrap();
        assert_eq!(r, PathBuf::from("../../cad/x.igs"));
        let r = relative_to(Path::new("/a/x.igs"), Path::new("/a/./")).unwrap();
        assert_eq!(r, PathBuf::from("x.igs"));
    }
}
