//! Parametric variants of a base aircraft, each written as a part-labelled mesh (OBJ, one
//! group per part), its CAD surfaces (JSON with sampled grids, and IGES), and the sampled
//! parameter values (JSON). Deterministic from (seed, model, variant index).
//!
//! Sampling follows the reference: each parameter ~ normal(base, (hi - lo) / 6) clipped to
//! [lo, hi], then clamped to OpenVSP's limits; a draw whose value or geometry is invalid
//! is redrawn (bounded tries). Variant 0 is the base model. Overlapping components are
//! left as separate closed shells: the remesh stage unites them (docs/decisions/variants.md).

pub mod spec;

use crate::geom::build::{build, Built, Tess};
use crate::geom::iges::{self, IgesSurface};
use crate::geom::model::{audit_range, Address, Model, RangeCheck};
use crate::mesh::{Bounds, TriMesh, Vec3};
use hangar_util::part::{canonical_name as canonical_part, Part};
use serde::{Deserialize, Serialize};
use spec::{SpecEntry, SpecParam};
use std::path::Path;

/// How many redraws a variant gets before it is an error.
pub const MAX_TRIES: usize = 25;
/// Stride used to subsample patch grids for the CAD outputs.
const CAD_STRIDE: usize = 2;
/// The reference's physical aircraft length for the rules stage when the spec gives none.
pub const DEFAULT_PHYSICAL_LENGTH_M: f64 = 30.0;

#[derive(Debug, thiserror::Error)]
pub enum VariantError {
    #[error("{0}")]
    Spec(String),
    #[error(transparent)]
    Geom(#[from] crate::geom::GeomError),
    #[error("variant {index} of `{model}`: no valid draw in {tries} tries; last problem: {reason}")]
    NoValidDraw { model: String, index: usize, tries: usize, reason: String },
    #[error("{0}")]
    Io(String),
    /// The geometry has non-finite points: nothing is written.
    #[error("{0}")]
    NonFinite(String),
    /// The caller asked [`run_until`] to stop.
    #[error("stopped on request")]
    Stopped,
}

/// A resolved spec parameter.
#[derive(Debug, Clone)]
struct Knob {
    addr: Address,
    label: String,
    lo: f64,
    hi: f64,
    base: f64,
}

/// A spec resolved against one model: what is sampled, and each geom's part.
pub struct Plan {
    knobs: Vec<Knob>,
    pub geom_parts: Vec<Option<String>>,
    pub warnings: Vec<String>,
    pub physical_length_m: f64,
    pub orientation: Option<Vec<String>>,
    pub spec_parts: Vec<String>,
}

/// Resolves `spec` against `model`: errors name any parameter that does not resolve
/// (unless optional).
pub fn plan(model: &Model, spec: &SpecEntry) -> Result<Plan, VariantError> {
    let mut warnings = Vec::new();
    let mut knobs = Vec::new();
    for p in &spec.params {
        if let Some(k) = resolve_knob(model, spec, p, &mut warnings)? {
            knobs.push(k);
        }
    }
    let direct = geom_parts(model, spec, &mut warnings);
    let spec_parts = spec.parts.keys().map(|p| canonical_part(p)).collect();
    Ok(Plan {
        knobs,
        geom_parts: direct,
        warnings,
        physical_length_m: spec.physical_length_m.unwrap_or(DEFAULT_PHYSICAL_LENGTH_M),
        orientation: spec.orientation.clone(),
        spec_parts,
    })
}

/// One spec parameter resolved into a knob: `None` when it is skipped (optional and
/// unresolved, or a suspicious range not trusted), with a warning saying why.
fn resolve_knob(
    model: &Model,
    spec: &SpecEntry,
    p: &SpecParam,
    warnings: &mut Vec<String>,
) -> Result<Option<Knob>, VariantError> {
    let label = format!("{} / {} / {}", p.geom, p.group, p.name);
    let addr = match model.resolve(&p.geom, &p.group, &p.name) {
        Ok(a) => a,
        Err(e) if p.optional => {
            warnings.push(format!("optional parameter {label} skipped: {e}"));
            return Ok(None);
        }
        Err(e) => {
            return Err(VariantError::Spec(format!(
                "model `{}`: parameter {label} does not resolve: {e} (mark it \"Optional\": true to skip it)",
                spec.model
            )))
        }
    };
    if let Some(n) = &addr.note {
        warnings.push(format!("{label}: {n}"));
    }
    let base = model.get(&addr);
    let [lo, hi] = p.range;
    match audit_range(base, lo, hi) {
        RangeCheck::Suspicious { factor } if !spec.trust_ranges => {
            warnings.push(format!(
                "{label}: range [{lo}, {hi}] is {factor:.1}x away from the base value {base}; probably a typo, so it is not sampled (set \"TrustRanges\": true to sample it as written)"
            ));
            return Ok(None);
        }
        RangeCheck::Outside { .. } => warnings
            .push(format!("{label}: base value {base} lies outside [{lo}, {hi}]; variants are drawn inside the range")),
        _ => {}
    }
    Ok(Some(Knob { addr, label, lo, hi, base }))
}

/// Each geom's part: YAML `part:`, else the spec's user-set mapping, else the nearest
/// ancestor's (with a warning).
fn geom_parts(model: &Model, spec: &SpecEntry, warnings: &mut Vec<String>) -> Vec<Option<String>> {
    let mut direct: Vec<Option<String>> = model
        .geoms
        .iter()
        .map(|g| {
            g.part.clone().or_else(|| {
                spec.parts
                    .iter()
                    .find(|(_, sets)| g.user_sets.iter().any(|s| sets.contains(s)))
                    .map(|(p, _)| canonical_part(p))
            })
        })
        .collect();
    for i in 0..model.geoms.len() {
        if direct[i].is_some() {
            continue;
        }
        let mut cur = model.geoms[i].parent.clone();
        let mut hops = 0;
        while let (Some(pid), true) = (cur.clone(), hops < model.geoms.len()) {
            hops += 1;
            match model.geoms.iter().position(|g| g.id == pid) {
                Some(pi) => {
                    if let Some(p) = model.geoms[pi].part.clone().or_else(|| direct[pi].clone()) {
                        warnings.push(format!(
                            "geom `{}` is in no part; it takes its parent's part `{p}`",
                            model.geoms[i].name
                        ));
                        direct[i] = Some(p);
                        break;
                    }
                    cur = model.geoms[pi].parent.clone();
                }
                None => break,
            }
        }
    }
    direct
}

/// Variant sampling's view of the crate's SplitMix64 ([`hangar_util::rng`]).
pub struct Rng(hangar_util::rng::SplitMix64);

impl Rng {
    /// Seeded from (seed, model, variant index) alone, so other models and counts never
    /// shift a variant's draws.
    pub fn for_variant(seed: u64, model: &str, index: usize) -> Rng {
        let h = blake3::hash(format!("hangar-variant-v1\0{seed}\0{model}\0{index}").as_bytes());
        Rng(hangar_util::rng::SplitMix64::new(u64::from_le_bytes(h.as_bytes()[..8].try_into().expect("32-byte hash"))))
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
    /// Uniform in (0, 1).
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        hangar_util::rng::box_muller(u1, u2)
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct SampledParam {
    pub param: String,
    pub value: f64,
    pub base: f64,
    pub range: [f64; 2],
}

/// One generated variant.
pub struct Variant {
    pub index: usize,
    pub model: Model,
    pub params: Vec<SampledParam>,
    pub attempts: usize,
    pub rejected: Vec<String>,
    pub built: Built,
}

/// Checks a built variant: finite, and every closed component with positive volume.
fn geometry_problem(b: &Built, model: &Model) -> Option<String> {
    for g in &b.geoms {
        if g.mesh.positions.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
            return Some(format!("geom `{}` has non-finite points", model.geoms[g.geom].name));
        }
        if g.closed && !g.mesh.triangles.is_empty() && g.mesh.check().signed_volume <= 0.0 {
            return Some(format!(
                "geom `{}` has no volume (a collapsed or inverted section)",
                model.geoms[g.geom].name
            ));
        }
    }
    None
}

/// Generates variant `index` (0 = the base model).
pub fn generate(
    base: &Model,
    plan: &Plan,
    seed: u64,
    model_key: &str,
    index: usize,
    tess: &Tess,
) -> Result<Variant, VariantError> {
    if index == 0 {
        let built = build(base, tess);
        if let Some(g) = built.geoms.iter().find(|g| g.mesh.first_non_finite().is_some()) {
            return Err(VariantError::NonFinite(format!(
                "`{model_key}`: geom `{}` has non-finite points (a parameter overflows the geometry); fix the aircraft file",
                base.geoms[g.geom].name
            )));
        }
        let params = plan
            .knobs
            .iter()
            .map(|k| SampledParam { param: k.label.clone(), value: k.base, base: k.base, range: [k.lo, k.hi] })
            .collect();
        return Ok(Variant { index, model: base.clone(), params, attempts: 1, rejected: vec![], built });
    }
    let mut rng = Rng::for_variant(seed, model_key, index);
    let mut rejected = Vec::new();
    for attempt in 1..=MAX_TRIES {
        let mut m = base.clone();
        let mut params = Vec::with_capacity(plan.knobs.len());
        let mut problem = None;
        for k in &plan.knobs {
            let sd = (k.hi - k.lo) / 6.0;
            let mut v = (k.base + sd * rng.normal()).clamp(k.lo, k.hi);
            if let Some((lo, hi)) = crate::geom::model::limits(&k.addr.group, &k.addr.name) {
                if v < lo || v > hi {
                    if problem.is_none() {
                        problem = Some(format!("{} = {v} breaks the geometry (allowed {lo} .. {hi})", k.label));
                    }
                    v = v.clamp(lo, hi);
                }
            }
            if m.set(&k.addr, v).is_err() && problem.is_none() {
                problem = Some(format!("{} cannot be set", k.label));
            }
            params.push(SampledParam { param: k.label.clone(), value: v, base: k.base, range: [k.lo, k.hi] });
        }
        let built = build(&m, tess);
        if problem.is_none() {
            problem = geometry_problem(&built, &m);
        }
        match problem {
            None => return Ok(Variant { index, model: m, params, attempts: attempt, rejected, built }),
            Some(p) => rejected.push(p),
        }
    }
    Err(VariantError::NoValidDraw {
        model: model_key.to_string(),
        index,
        tries: MAX_TRIES,
        reason: rejected.last().cloned().unwrap_or_default(),
    })
}

/// The unit-box normalisation of the reference: subtract the minimum corner, divide by the
/// largest extent, centre in [0, 1]^3.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Normalisation {
    pub min: Vec3,
    pub scale: f64,
    pub offset: Vec3,
}

impl Normalisation {
    pub fn of(b: &Bounds) -> Normalisation {
        let l = b.largest().max(1e-12);
        let s = b.size();
        Normalisation {
            min: b.min,
            scale: 1.0 / l,
            offset: [(1.0 - s[0] / l) / 2.0, (1.0 - s[1] / l) / 2.0, (1.0 - s[2] / l) / 2.0],
        }
    }
    pub fn apply(&self, p: Vec3) -> Vec3 {
        [
            (p[0] - self.min[0]) * self.scale + self.offset[0],
            (p[1] - self.min[1]) * self.scale + self.offset[1],
            (p[2] - self.min[2]) * self.scale + self.offset[2],
        ]
    }
}

/// `<stem>.cad.json`: a variant's CAD surfaces as sampled grids, in the mesh's unit box
/// (read by the `cadmap` and `rules` stages and the report).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CadFile {
    /// The base aircraft's file name.
    pub model: String,
    /// The variant index (0: the base model).
    pub variant: usize,
    pub units: String,
    pub surfaces: Vec<CadSurface>,
}

/// One surface of a [`CadFile`]: a lofted segment's patch or a cap.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CadSurface {
    /// `S<n>`, also the IGES label.
    pub id: String,
    /// The geometry component it came from.
    pub geom: String,
    /// Its part label.
    pub part: String,
    pub patch: String,
    pub definition: String,
    pub rows: usize,
    pub cols: usize,
    /// Row-major sampled points (normalised coordinates).
    pub grid: Vec<[f64; 3]>,
}

fn subsample(grid: &[Vec<Vec3>], stride: usize) -> Vec<Vec<Vec3>> {
    let pick = |n: usize| -> Vec<usize> {
        let mut v: Vec<usize> = (0..n).step_by(stride.max(1)).collect();
        if v.last() != Some(&(n - 1)) {
            v.push(n - 1);
        }
        v
    };
    if grid.is_empty() || grid[0].is_empty() {
        return vec![];
    }
    let rows = pick(grid.len());
    let cols = pick(grid[0].len());
    rows.iter().map(|&r| cols.iter().map(|&c| grid[r][c]).collect()).collect()
}

fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

/// What `write` produced.
#[derive(Debug, Clone, Serialize)]
pub struct Written {
    pub mesh: String,
    pub faces_per_part: Vec<(String, usize)>,
    pub surfaces: usize,
}

/// Writes a variant's four files as `<dir>/<stem>.obj`, `.cad.json`, `.igs`,
/// `.params.json`, each atomically.
pub fn write(
    v: &Variant,
    plan: &Plan,
    base_name: &str,
    seed: u64,
    dir: &Path,
    stem: &str,
) -> Result<Written, VariantError> {
    let io = |e: std::io::Error| VariantError::Io(format!("{}: {e}", dir.display()));
    std::fs::create_dir_all(dir).map_err(io)?;
    let (mut labelled, omitted) = labelled_mesh(v, plan);
    let norm = Normalisation::of(&labelled.bounds());
    for p in labelled.positions.iter_mut() {
        *p = norm.apply(*p);
    }
    let faces_per_part: Vec<(String, usize)> = labelled
        .groups
        .iter()
        .enumerate()
        .map(|(gi, g)| (g.clone(), labelled.face_group.iter().filter(|&&f| f as usize == gi).count()))
        .collect();
    let CadOutput { surfaces, grids } = cad_surfaces(v, plan, &norm);
    let put = |name: String, bytes: &[u8]| -> Result<(), VariantError> {
        let path = dir.join(name);
        hangar_util::atomic::write(&path, bytes).map_err(io)
    };
    let bad_grid = grids.iter().any(|(_, g)| g.iter().flatten().any(|p| !p.iter().all(|c| c.is_finite())));
    if labelled.first_non_finite().is_some() || bad_grid || !norm.scale.is_finite() {
        return Err(VariantError::NonFinite(format!(
            "variant {} of `{base_name}`: non-finite coordinates after normalisation; nothing written to {}",
            v.index,
            dir.display()
        )));
    }
    let mut obj = Vec::new();
    labelled.write_obj(&mut obj).map_err(io)?;
    put(format!("{stem}.obj"), &obj)?;
    let iges_surfaces: Vec<IgesSurface> = grids.iter().map(|(id, g)| IgesSurface { label: id, grid: g }).collect();
    put(format!("{stem}.igs"), iges::write(&iges_surfaces, stem).as_bytes())?;
    let n_surfaces = surfaces.len();
    put(format!("{stem}.cad.json"), cad_json(base_name, v.index, surfaces)?.as_bytes())?;
    let meta = serde_json::json!({
        "model": base_name,
        "variant": v.index,
        "seed": seed,
        "params": v.params,
        "attempts": v.attempts,
        "rejected_draws": v.rejected,
        "warnings": plan.warnings.iter().chain(v.built.warnings.iter()).collect::<Vec<_>>(),
        "omitted_geoms": omitted,
        "parts": faces_per_part,
        "normalisation": norm,
        "physical_length_m": plan.physical_length_m,
        "orientation": plan.orientation,
    });
    put(format!("{stem}.params.json"), serde_json::to_string_pretty(&meta).unwrap_or_default().as_bytes())?;
    Ok(Written { mesh: format!("{stem}.obj"), faces_per_part, surfaces: n_surfaces })
}

/// The `.cad.json` text of variant `index` of `base_name`.
fn cad_json(base_name: &str, index: usize, surfaces: Vec<CadSurface>) -> Result<String, VariantError> {
    let cad = CadFile { model: base_name.to_string(), variant: index, units: "normalised (unit box)".into(), surfaces };
    // Through a Value, whose maps sort their keys: the bytes the format has always had.
    serde_json::to_value(&cad).and_then(|v| serde_json::to_string(&v)).map_err(|e| VariantError::Io(e.to_string()))
}

/// The variant's geoms in one mesh with one group per part (every part's group present,
/// in `Part::NAMES` order), and the names of the geoms in no part, left out.
fn labelled_mesh(v: &Variant, plan: &Plan) -> (TriMesh, Vec<String>) {
    let mut labelled = TriMesh::default();
    for p in Part::NAMES {
        labelled.group(p);
    }
    let mut omitted = Vec::new();
    for g in &v.built.geoms {
        match &plan.geom_parts[g.geom] {
            Some(part) => {
                let mut m = g.mesh.clone();
                m.groups = vec![part.clone()];
                for fg in m.face_group.iter_mut() {
                    *fg = 0;
                }
                labelled.append(&m);
            }
            None => omitted.push(v.model.geoms[g.geom].name.clone()),
        }
    }
    (labelled, omitted)
}

/// A variant's CAD surfaces for the JSON file, and the same grids (with their ids) for IGES.
struct CadOutput {
    surfaces: Vec<CadSurface>,
    grids: Vec<(String, Vec<Vec<Vec3>>)>,
}

/// The CAD surfaces of the variant's labelled geoms in the mesh's normalised frame, each
/// patch subsampled (those under 2 x 2 dropped).
fn cad_surfaces(v: &Variant, plan: &Plan, norm: &Normalisation) -> CadOutput {
    let mut surfaces = Vec::new();
    let mut grids = Vec::new();
    for g in &v.built.geoms {
        let Some(part) = &plan.geom_parts[g.geom] else { continue };
        for patch in &g.patches {
            let grid: Vec<Vec<Vec3>> = subsample(&patch.grid, CAD_STRIDE)
                .into_iter()
                .map(|r| r.into_iter().map(|p| norm.apply(p)).collect())
                .collect();
            if grid.len() < 2 || grid[0].len() < 2 {
                continue;
            }
            grids.push((format!("S{}", surfaces.len()), grid.clone()));
            surfaces.push(CadSurface {
                id: format!("S{}", surfaces.len()),
                geom: v.model.geoms[g.geom].name.clone(),
                part: part.to_string(),
                patch: patch.name.clone(),
                definition: "B-spline surface, degree 1 x 1, control points = grid (IGES entity 128)".into(),
                rows: grid.len(),
                cols: grid[0].len(),
                grid: grid.iter().flatten().map(|p| [round6(p[0]), round6(p[1]), round6(p[2])]).collect(),
            });
        }
    }
    CadOutput { surfaces, grids }
}

/// Generates and writes variants 0..count of one aircraft into `dir`.
pub fn run(
    aircraft: &Path,
    spec: &SpecEntry,
    count: usize,
    seed: u64,
    tess: &Tess,
    dir: &Path,
) -> Result<Vec<Written>, VariantError> {
    run_until(aircraft, spec, count, seed, tess, dir, &|| false)
}

/// [`run`], asking `stop` before each variant: when it says yes, the run ends with
/// [`VariantError::Stopped`] (the variants written so far stay on disk).
pub fn run_until(
    aircraft: &Path,
    spec: &SpecEntry,
    count: usize,
    seed: u64,
    tess: &Tess,
    dir: &Path,
    stop: &dyn Fn() -> bool,
) -> Result<Vec<Written>, VariantError> {
    let model = crate::geom::load(aircraft)?;
    let plan = plan(&model, spec)?;
    let key = aircraft.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let stem_base = aircraft.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let mut out = Vec::new();
    for index in 0..=count {
        if stop() {
            return Err(VariantError::Stopped);
        }
        let v = generate(&model, &plan, seed, &key, index, tess)?;
        out.push(write(&v, &plan, &key, seed, dir, &format!("{stem_base}-v{index:03}"))?);
    }
    Ok(out)
}
