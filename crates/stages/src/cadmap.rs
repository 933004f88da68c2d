//! `uses: cadmap`: every predicted mesh's faces assigned to the nearest CAD surface of its
//! variant (kd-tree) and voted into a part per surface, with top-1 votes and, when a
//! calibration is given, with conformal prediction sets.
//!
//! `with:` ([`CadmapArgs`]): `{ predictions: DIR, meshes: [DIR...], cad: DIR, calibration:
//! FILE?, db: RULES, mach: 0.65, altitude_m: 0 }`; the rules database gives the refinement
//! order the conservative vote uses. Writes `<stem>.surfaces.json` ([`SurfacesFile`]) per
//! mesh: `{mesh, variant, refinement_rank, surfaces: [{id, geom, true_part, top1, truth,
//! conformal | null, conformal_strict | null}]}`, each vote `{label, votes, faces,
//! decision}` with labels as part names; `evaluate` reads it. Top-1 and truth votes use
//! the paper's rule (with one-hot sets both rules agree); the prediction sets are voted by
//! the paper's rule (`conformal`) and by the strict one (`conformal_strict`), see
//! [`hangar_cad::cad::VoteRule`].

use super::predictions::{read_dir, top1_sets, MeshPrediction};
use crate::artefacts::{nullable, read_json, write_json};
use crate::{err, StageError};
use hangar_cad::cad::{assign_nearest, vote, Decision, SurfacePoints, SurfaceVote, VoteRule};
use hangar_cad::rules::db::{Query, RuleDb};
use hangar_cad::rules::flow::FlowCondition;
use hangar_engine::exec::builtin::{args, BuiltinCtx, TypedBuiltin};
use hangar_seg::data::variant_of_stem;
use hangar_util::part::Part;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub struct Cadmap;

/// `with:` of `cadmap`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CadmapArgs {
    /// A `predict` stage's folder (workspace-relative).
    pub predictions: String,
    /// Folders holding the predicted meshes' `.obj` files: one or a list.
    #[serde(deserialize_with = "args::list")]
    pub meshes: Vec<String>,
    /// Folders holding the variants' `.cad.json` files: one or a list.
    #[serde(deserialize_with = "args::list")]
    pub cad: Vec<String>,
    /// A `calibrate` stage's `calibration.json`: vote with conformal sets too.
    #[serde(default)]
    pub calibration: Option<String>,
    /// The rules database (files or folders): the refinement order comes from it.
    #[serde(deserialize_with = "args::list")]
    pub db: Vec<String>,
    /// The flow condition that selects the rule set; default 0.65.
    #[serde(default, deserialize_with = "args::opt")]
    pub mach: Option<f64>,
    /// Default 0.
    #[serde(default, deserialize_with = "args::opt")]
    pub altitude_m: Option<f64>,
    /// Default 30.
    #[serde(default, deserialize_with = "args::opt")]
    pub length_m: Option<f64>,
}

/// `<stem>.surfaces.json`: one predicted mesh's CAD surfaces and their votes (read by
/// `evaluate`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfacesFile {
    /// The mesh's stem.
    pub mesh: String,
    /// Its variant (the mesh's stem without the remesh suffix).
    pub variant: String,
    /// Refinement rank per class (higher = finer), in `Part` order.
    pub refinement_rank: Vec<u32>,
    pub surfaces: Vec<SurfaceRow>,
}

/// One CAD surface of a [`SurfacesFile`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceRow {
    pub id: String,
    /// The geometry component it came from.
    pub geom: String,
    /// Its part, as the variant generator labelled it.
    pub true_part: String,
    /// The vote of the faces' top-1 classes.
    pub top1: Vote,
    /// The vote of the faces' true classes (what a perfect segmenter gives).
    pub truth: Vote,
    /// The vote of the faces' conformal sets by the paper's rule; `null` without a
    /// calibration.
    #[serde(deserialize_with = "nullable")]
    pub conformal: Option<Vote>,
    /// The same sets by the strict rule; `null` without a calibration.
    #[serde(deserialize_with = "nullable")]
    pub conformal_strict: Option<Vote>,
}

/// A surface's vote, classes by part name.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vote {
    /// The elected part; `null` when no face was assigned.
    #[serde(deserialize_with = "nullable")]
    pub label: Option<String>,
    /// Votes per class.
    pub votes: Vec<u32>,
    /// Faces assigned to the surface.
    pub faces: u32,
    pub decision: VoteDecision,
}

/// How a [`Vote`] was decided (`hangar_cad::cad::Decision`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VoteDecision {
    Majority,
    Conservative,
    NoVotes,
    NoFaces,
}

impl From<&SurfaceVote> for Vote {
    fn from(v: &SurfaceVote) -> Vote {
        Vote {
            label: v.label.map(|l| Part::NAMES[l].to_string()),
            votes: v.votes.clone(),
            faces: v.faces,
            decision: match v.decision {
                Decision::Majority => VoteDecision::Majority,
                Decision::Conservative => VoteDecision::Conservative,
                Decision::NoVotes => VoteDecision::NoVotes,
                Decision::NoFaces => VoteDecision::NoFaces,
            },
        }
    }
}

/// The fields of a variant's `.cad.json` that `cadmap` and `rules` read (written by
/// `hangar_geometry::variants`).
#[derive(Deserialize)]
pub(crate) struct CadFile {
    pub surfaces: Vec<CadSurface>,
}

#[derive(Deserialize)]
pub(crate) struct CadSurface {
    pub id: String,
    pub geom: String,
    pub part: String,
    pub rows: usize,
    pub cols: usize,
    /// Row-major sampled points (normalised coordinates).
    pub grid: Vec<[f64; 3]>,
}

/// Refinement rank per class (higher = finer) from the rules database.
pub fn refinement_ranks(workspace: &Path, args: &CadmapArgs) -> Result<Vec<u32>, StageError> {
    let db: Vec<PathBuf> = args.db.iter().map(|s| workspace.join(s)).collect();
    let flow = FlowCondition {
        mach: args.mach.unwrap_or(0.65),
        altitude_m: args.altitude_m.unwrap_or(0.0),
        length_m: args.length_m.unwrap_or(30.0),
        yplus: 1.0,
    };
    let db = RuleDb::load(&db)?;
    let sel = db.select(&Query { solver: None, model: None, flow })?;
    let settings = sel.set.evaluate(&flow)?;
    Part::NAMES
        .iter()
        .map(|p| {
            let part = Part::parse(p)?;
            Ok((Part::NAMES.len() - settings.rank(part).min(Part::NAMES.len())) as u32)
        })
        .collect()
}

/// Files under the given folders, by file name.
fn index(workspace: &Path, roots: &[String], suffix: &str) -> Result<HashMap<String, PathBuf>, StageError> {
    let mut m = HashMap::new();
    for r in roots {
        let root = workspace.join(r);
        for f in hangar_engine::fingerprint::walk_files(&root).map_err(StageError::file(&root))? {
            if let Some(name) = f.rsplit('/').next().and_then(|n| n.strip_suffix(suffix)) {
                m.insert(name.to_string(), root.join(&f));
            }
        }
    }
    Ok(m)
}

impl TypedBuiltin for Cadmap {
    type Args = CadmapArgs;
    type Error = StageError;

    fn name(&self) -> &'static str {
        "cadmap"
    }

    fn version(&self) -> &'static str {
        // 2: a majority decides only when unique. 3: `truth`, the vote of the true labels.
        // 4: several majorities: the most refined of them and the two leading classes.
        // 5: `conformal` by the paper's rule, `conformal_strict` by 4's. 6: a set holds its
        // top class unless the calibration keeps empty sets.
        "6"
    }

    fn run(&self, args: CadmapArgs, ctx: &mut BuiltinCtx) -> Result<(), StageError> {
        let preds = read_dir(&ctx.workspace.join(&args.predictions))?;
        let meshes = index(ctx.workspace, &args.meshes, ".obj")?;
        let cads = index(ctx.workspace, &args.cad, ".cad.json")?;
        let calibration: Option<hangar_cad::conformal::Calibration> = match &args.calibration {
            None => None,
            Some(p) => Some(read_json(&ctx.workspace.join(p))?),
        };
        let ranks = refinement_ranks(ctx.workspace, &args)?;
        let [(_, out)] = ctx.outs.as_slice() else { return Err(err("`cadmap` writes one directory out")) };
        std::fs::create_dir_all(out)?;
        let steps = ctx.steps();
        for (i, p) in preds.iter().enumerate() {
            ctx.cancel.check()?;
            steps.report(i, preds.len(), "mesh");
            let variant = variant_of_stem(&p.stem);
            let mesh_path =
                meshes.get(&p.stem).ok_or_else(|| err(format!("no mesh `{}.obj` under `meshes`", p.stem)))?;
            let cad_path =
                cads.get(variant).ok_or_else(|| err(format!("no CAD file `{variant}.cad.json` under `cad`")))?;
            let mesh = hangar_geometry::mesh::read_obj(mesh_path)?;
            if mesh.triangles.len() != p.probs.len() {
                return Err(err(format!(
                    "{}: {} faces but {} prediction rows",
                    mesh_path.display(),
                    mesh.triangles.len(),
                    p.probs.len()
                )));
            }
            let cad: CadFile = read_json(cad_path)?;
            let doc = map_mesh(p, &mesh, cad, calibration.as_ref(), &ranks)?;
            write_json(&out.join(format!("{}.surfaces.json", p.stem)), &doc)?;
        }
        writeln!(ctx.log, "{}: {} meshes mapped onto their CAD surfaces", ctx.job, preds.len())?;
        Ok(())
    }
}

/// One predicted mesh's faces assigned to the nearest surface of its CAD model and voted
/// (top-1, truth, and the calibration's sets by both rules).
fn map_mesh(
    p: &MeshPrediction,
    mesh: &hangar_geometry::mesh::TriMesh,
    cad: CadFile,
    calibration: Option<&hangar_cad::conformal::Calibration>,
    ranks: &[u32],
) -> Result<SurfacesFile, StageError> {
    let grids: Vec<Vec<[f64; 3]>> = cad.surfaces.iter().map(|s| s.grid.clone()).collect();
    let sp = SurfacePoints::from_grids(&grids)?;
    let centroids: Vec<[f64; 3]> = mesh
        .triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|v| mesh.positions[v as usize]);
            [(a[0] + b[0] + c[0]) / 3.0, (a[1] + b[1] + c[1]) / 3.0, (a[2] + b[2] + c[2]) / 3.0]
        })
        .collect();
    let assigned = assign_nearest(&centroids, &sp)?;
    let top1 = vote(&assigned, &top1_sets(&p.probs), grids.len(), ranks, VoteRule::Paper)?;
    let (conf, strict) = match calibration {
        Some(c) => {
            let sets = hangar_cad::conformal::prediction_sets(c, &p.probs)?;
            (
                Some(vote(&assigned, &sets, grids.len(), ranks, VoteRule::Paper)?),
                Some(vote(&assigned, &sets, grids.len(), ranks, VoteRule::Strict)?),
            )
        }
        None => (None, None),
    };
    // The same vote from the faces' true labels: what a perfect segmenter gives. A
    // surface whose truth is not its own part has no faces of its part nearest it
    // (a wing's root cap buried in the fuselage): the mesh cannot show its part.
    let truth_sets: Vec<Vec<bool>> =
        p.labels.iter().map(|&l| (0..Part::NAMES.len()).map(|c| l == c as i64).collect()).collect();
    let truth = vote(&assigned, &truth_sets, grids.len(), ranks, VoteRule::Paper)?;
    let surfaces = cad
        .surfaces
        .into_iter()
        .enumerate()
        .map(|(i, s)| SurfaceRow {
            id: s.id,
            geom: s.geom,
            true_part: s.part,
            top1: Vote::from(&top1[i]),
            truth: Vote::from(&truth[i]),
            conformal: conf.as_ref().map(|c| Vote::from(&c[i])),
            conformal_strict: strict.as_ref().map(|c| Vote::from(&c[i])),
        })
        .collect();
    Ok(SurfacesFile {
        mesh: p.stem.clone(),
        variant: variant_of_stem(&p.stem).to_string(),
        refinement_rank: ranks.to_vec(),
        surfaces,
    })
}
