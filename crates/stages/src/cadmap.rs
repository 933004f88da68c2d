//! `uses: cadmap`: every predicted mesh's faces assigned to the nearest CAD surface of its
//! variant (kd-tree) and voted into a part per surface, with top-1 votes and, when a
//! calibration is given, with conformal prediction sets.
//!
//! `with: { predictions: DIR, meshes: [DIR...], cad: DIR, calibration: FILE?, db: RULES,
//! mach: 0.65, altitude_m: 0 }`; the rules database gives the refinement order the
//! conservative vote uses. Writes `<stem>.surfaces.json` per mesh:
//! `{mesh, variant, surfaces: [{id, geom, true_part, top1: {label, votes, faces, decision},
//! conformal: {...} | null}]}` with labels as part names.

use super::predictions::{read_dir, top1_sets};
use hangar_cad::cad::{assign_nearest, vote, SurfacePoints};
use hangar_cad::rules::db::{Part, Query, RuleDb};
use hangar_cad::rules::flow::FlowCondition;
use hangar_engine::exec::builtin::{Builtin, BuiltinCtx, BuiltinError};
use hangar_geometry::variants::PARTS;
use hangar_seg::data::variant_of_stem;
use std::collections::HashMap;
use std::path::PathBuf;

pub struct Cadmap;

fn err(m: impl Into<String>) -> BuiltinError {
    BuiltinError(m.into())
}

/// Refinement rank per class (higher = finer) from the rules database.
pub fn refinement_ranks(ctx: &BuiltinCtx) -> Result<Vec<u32>, BuiltinError> {
    let w = ctx.with;
    let db: Vec<PathBuf> = match w.get("db") {
        Some(serde_json::Value::Array(a)) => {
            a.iter().filter_map(|v| v.as_str()).map(|s| ctx.workspace.join(s)).collect()
        }
        Some(serde_json::Value::String(s)) => vec![ctx.workspace.join(s)],
        _ => return Err(err("needs `with.db` (the rules database: the refinement order comes from it)")),
    };
    let num = |k: &str, d: f64| {
        w.get(k).and_then(|v| v.as_f64().or_else(|| v.as_str().and_then(|s| s.parse().ok()))).unwrap_or(d)
    };
    let flow = FlowCondition {
        mach: num("mach", 0.65),
        altitude_m: num("altitude_m", 0.0),
        length_m: num("length_m", 30.0),
        yplus: 1.0,
    };
    let db = RuleDb::load(&db).map_err(|e| err(e.to_string()))?;
    let sel = db.select(&Query { solver: None, model: None, flow }).map_err(|e| err(e.to_string()))?;
    let settings = sel.set.evaluate(&flow).map_err(|e| err(e.to_string()))?;
    PARTS
        .iter()
        .map(|p| {
            let part = Part::parse(p).map_err(|e| err(e.to_string()))?;
            Ok((PARTS.len() - settings.rank(part).min(PARTS.len())) as u32)
        })
        .collect()
}

/// Files under the given folders, by file name.
fn index(ctx: &BuiltinCtx, roots: &[String], suffix: &str) -> Result<HashMap<String, PathBuf>, BuiltinError> {
    let mut m = HashMap::new();
    for r in roots {
        let root = ctx.workspace.join(r);
        for f in hangar_engine::fingerprint::walk_files(&root).map_err(|e| err(format!("{}: {e}", root.display())))? {
            if let Some(name) = f.rsplit('/').next().and_then(|n| n.strip_suffix(suffix)) {
                m.insert(name.to_string(), root.join(&f));
            }
        }
    }
    Ok(m)
}

fn strings(v: Option<&serde_json::Value>) -> Vec<String> {
    match v {
        Some(serde_json::Value::Array(a)) => a.iter().filter_map(|x| x.as_str().map(str::to_string)).collect(),
        Some(serde_json::Value::String(s)) => vec![s.clone()],
        _ => vec![],
    }
}

impl Builtin for Cadmap {
    fn name(&self) -> &'static str {
        "cadmap"
    }

    fn version(&self) -> &'static str {
        // 2: a majority decides only when unique. 3: `truth`, the vote of the true labels.
        // 4: several majorities: the most refined of them and the two leading classes.
        "4"
    }

    fn run(&self, ctx: &mut BuiltinCtx) -> Result<(), BuiltinError> {
        let w = ctx.with;
        let preds_dir =
            w.get("predictions").and_then(|v| v.as_str()).ok_or_else(|| err("`cadmap` needs `with.predictions`"))?;
        let preds = read_dir(&ctx.workspace.join(preds_dir))?;
        let meshes = index(ctx, &strings(w.get("meshes")), ".obj")?;
        let cads = index(ctx, &strings(w.get("cad")), ".cad.json")?;
        let calibration: Option<hangar_cad::conformal::Calibration> =
            match w.get("calibration").and_then(|v| v.as_str()) {
                None => None,
                Some(p) => {
                    let path = ctx.workspace.join(p);
                    let bytes = std::fs::read(&path).map_err(|e| err(format!("{}: {e}", path.display())))?;
                    Some(serde_json::from_slice(&bytes).map_err(|e| err(format!("{}: {e}", path.display())))?)
                }
            };
        let ranks = refinement_ranks(ctx)?;
        let [(_, out)] = ctx.outs.as_slice() else { return Err(err("`cadmap` writes one directory out")) };
        std::fs::create_dir_all(out)?;
        for p in &preds {
            let variant = variant_of_stem(&p.stem);
            let mesh_path =
                meshes.get(&p.stem).ok_or_else(|| err(format!("no mesh `{}.obj` under `meshes`", p.stem)))?;
            let cad_path =
                cads.get(variant).ok_or_else(|| err(format!("no CAD file `{variant}.cad.json` under `cad`")))?;
            let mesh = hangar_geometry::mesh::read_obj(mesh_path).map_err(|e| err(e.to_string()))?;
            if mesh.triangles.len() != p.probs.len() {
                return Err(err(format!(
                    "{}: {} faces but {} prediction rows",
                    mesh_path.display(),
                    mesh.triangles.len(),
                    p.probs.len()
                )));
            }
            let cad: serde_json::Value = serde_json::from_slice(&std::fs::read(cad_path)?)
                .map_err(|e| err(format!("{}: {e}", cad_path.display())))?;
            let surfaces = cad["surfaces"].as_array().cloned().unwrap_or_default();
            let grids: Vec<Vec<[f64; 3]>> = surfaces
                .iter()
                .map(|s| {
                    s["grid"]
                        .as_array()
                        .map(|a| {
                            a.iter().filter_map(|q| Some([q[0].as_f64()?, q[1].as_f64()?, q[2].as_f64()?])).collect()
                        })
                        .unwrap_or_default()
                })
                .collect();
            let sp = SurfacePoints::from_grids(&grids).map_err(|e| err(e.to_string()))?;
            let centroids: Vec<[f64; 3]> = mesh
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|v| mesh.positions[v as usize]);
                    [(a[0] + b[0] + c[0]) / 3.0, (a[1] + b[1] + c[1]) / 3.0, (a[2] + b[2] + c[2]) / 3.0]
                })
                .collect();
            let assigned = assign_nearest(&centroids, &sp).map_err(|e| err(e.to_string()))?;
            let top1 = vote(&assigned, &top1_sets(&p.probs), grids.len(), &ranks).map_err(|e| err(e.to_string()))?;
            let conf = match &calibration {
                Some(c) => {
                    let sets = hangar_cad::conformal::prediction_sets(c, &p.probs).map_err(|e| err(e.to_string()))?;
                    Some(vote(&assigned, &sets, grids.len(), &ranks).map_err(|e| err(e.to_string()))?)
                }
                None => None,
            };
            // The same vote from the faces' true labels: what a perfect segmenter gives. A
            // surface whose truth is not its own part has no faces of its part nearest it
            // (a wing's root cap buried in the fuselage): the mesh cannot show its part.
            let truth_sets: Vec<Vec<bool>> =
                p.labels.iter().map(|&l| (0..PARTS.len()).map(|c| l == c as i64).collect()).collect();
            let truth = vote(&assigned, &truth_sets, grids.len(), &ranks).map_err(|e| err(e.to_string()))?;
            let named = |v: &hangar_cad::cad::SurfaceVote| serde_json::json!({ "label": v.label.map(|l| PARTS[l]), "votes": v.votes, "faces": v.faces, "decision": v.decision });
            let rows: Vec<serde_json::Value> = surfaces
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    serde_json::json!({
                        "id": s["id"], "geom": s["geom"], "true_part": s["part"],
                        "top1": named(&top1[i]),
                        "truth": named(&truth[i]),
                        "conformal": conf.as_ref().map(|c| named(&c[i])),
                    })
                })
                .collect();
            let doc =
                serde_json::json!({ "mesh": p.stem, "variant": variant, "refinement_rank": ranks, "surfaces": rows });
            std::fs::write(
                out.join(format!("{}.surfaces.json", p.stem)),
                serde_json::to_vec_pretty(&doc).unwrap_or_default(),
            )?;
        }
        writeln!(ctx.log, "{}: {} meshes mapped onto their CAD surfaces", ctx.job, preds.len())?;
        Ok(())
    }
}
