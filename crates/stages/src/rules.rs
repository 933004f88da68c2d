//! `uses: rules`: a variant's CAD surfaces and their part labels into mesh settings and
//! meshing scripts (JSON, CSV, Pointwise Glyph, Gmsh), from the rules database, for a flow
//! condition, in the aircraft's physical scale. The CAD export is rewritten in metres
//! (`cad.igs` beside the scripts) so the scripts' sizes and the geometry agree.
//!
//! Until the CAD-voting stage lands, labels are the surfaces' true parts (decision
//! `given`); `labels:` will take the voted ones.

use crate::artefacts::read_json;
use crate::cadmap::CadFile;
use crate::{err, StageError};
use hangar_cad::rules::db::{Query, RuleDb};
use hangar_cad::rules::emit::{emit, LabelledCad, SurfaceLabel};
use hangar_cad::rules::flow::FlowCondition;
use hangar_engine::exec::builtin::{args, BuiltinCtx, TypedBuiltin};
use hangar_geometry::geom::iges::{self, IgesSurface};

pub struct Rules;

/// `with:` of `rules`.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RulesArgs {
    /// A variant's `.cad.json` (workspace-relative), usually `${in}`.
    pub cad: String,
    /// Rule files or folders of them: one path or a list.
    #[serde(deserialize_with = "args::list")]
    pub db: Vec<String>,
    /// Flow Mach number.
    #[serde(deserialize_with = "args::scalar")]
    pub mach: f64,
    /// Altitude in metres; default 0.
    #[serde(default, deserialize_with = "args::opt")]
    pub altitude_m: Option<f64>,
    /// Target y+ of the first cell; default 1.
    #[serde(default, deserialize_with = "args::opt")]
    pub yplus: Option<f64>,
    /// The aircraft's length in metres (its normalised coordinates are scaled by it);
    /// default 30.
    #[serde(default, deserialize_with = "args::opt")]
    pub length_m: Option<f64>,
    /// Select rule sets for this solver.
    #[serde(default)]
    pub solver: Option<String>,
    /// Select rule sets for this turbulence model.
    #[serde(default)]
    pub model: Option<String>,
}

impl TypedBuiltin for Rules {
    type Args = RulesArgs;
    type Error = StageError;

    fn name(&self) -> &'static str {
        "rules"
    }

    fn version(&self) -> &'static str {
        // 2: the rule file is named relative to the workspace.
        "2"
    }

    fn run(&self, args: RulesArgs, ctx: &mut BuiltinCtx) -> Result<(), StageError> {
        let cad_path = ctx.workspace.join(&args.cad);
        let db: Vec<std::path::PathBuf> = args.db.iter().map(|s| ctx.workspace.join(s)).collect();
        let flow = FlowCondition {
            mach: args.mach,
            altitude_m: args.altitude_m.unwrap_or(0.0),
            length_m: args.length_m.unwrap_or(30.0),
            yplus: args.yplus.unwrap_or(1.0),
        };
        let [(_, dir)] = ctx.outs.as_slice() else { return Err(err("`rules` writes one directory out")) };
        let cad: CadFile = read_json(&cad_path)?;
        let surfaces = &cad.surfaces;
        let mut labels = Vec::new();
        let mut grids: Vec<(String, Vec<Vec<[f64; 3]>>)> = Vec::new();
        for s in surfaces {
            let (rows, cols) = (s.rows, s.cols);
            let pts: Vec<[f64; 3]> = s.grid.iter().map(|p| p.map(|x| x * flow.length_m)).collect();
            if rows * cols != pts.len() || rows < 2 || cols < 2 {
                return Err(err(format!(
                    "{}: surface {} has a {rows} x {cols} grid but {} points",
                    cad_path.display(),
                    serde_json::Value::from(s.id.as_str()),
                    pts.len()
                )));
            }
            grids.push((s.id.clone(), pts.chunks(cols).map(|r| r.to_vec()).collect()));
            labels.push(SurfaceLabel {
                id: s.id.clone(),
                source_geom: s.geom.clone(),
                part: s.part.clone(),
                decision: "given".into(),
            });
        }
        std::fs::create_dir_all(dir)?;
        let stem = cad_path
            .file_name()
            .map(|s| s.to_string_lossy().trim_end_matches(".cad.json").to_string())
            .unwrap_or_default();
        let igs: Vec<IgesSurface> = grids.iter().map(|(id, g)| IgesSurface { label: id, grid: g }).collect();
        std::fs::write(dir.join("cad.igs"), iges::write(&igs, &stem))?;
        let mut db = RuleDb::load(&db)?;
        // Outputs name the rule file relative to the workspace: the same inputs give the same
        // bytes wherever the workspace lives.
        for set in db.sets.iter_mut() {
            if let Ok(rel) = std::path::Path::new(&set.file).strip_prefix(ctx.workspace) {
                set.file = rel.to_string_lossy().into_owned();
            }
        }
        let sel = db.select(&Query { solver: args.solver.clone(), model: args.model.clone(), flow })?;
        let settings = sel.set.evaluate(&flow)?;
        emit(&settings, &LabelledCad { surfaces: labels, iges: "cad.igs".into(), length_m: flow.length_m }, dir)?;
        writeln!(ctx.log, "{}: {} surfaces, rule set `{}`", ctx.job, surfaces.len(), sel.set.info().name)?;
        Ok(())
    }
}
