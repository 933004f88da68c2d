//! `uses: variants`: one aircraft (the job's item, `with.aircraft`) into `count` variants
//! plus the base, written into the job's single directory out.
//!
//! ```yaml
//! variants:
//!   foreach: aircraft
//!   uses: variants
//!   with: { aircraft: "${item}", spec: examples/aircraft/specs.yaml, count: 20, seed: 7 }
//!   outs: ["build/variants/${item.stem}/"]
//! ```

use crate::{err, StageError};
use hangar_engine::exec::builtin::{args, BuiltinCtx, TypedBuiltin};
use hangar_geometry::geom::build::Tess;
use hangar_geometry::variants::{self, spec};
use std::path::Path;

pub struct Variants;

/// `with:` of `variants`.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariantsArgs {
    /// The aircraft file (workspace-relative), usually `${item}`.
    pub aircraft: String,
    /// The variant spec listing the aircraft's entry.
    pub spec: String,
    /// Variants besides the base; default 20.
    #[serde(default, deserialize_with = "args::opt")]
    pub count: Option<u64>,
    /// Seed of the variants' draws; default 0.
    #[serde(default, deserialize_with = "args::opt")]
    pub seed: Option<u64>,
    /// Tessellation density; default 1.
    #[serde(default, deserialize_with = "args::opt")]
    pub density: Option<f64>,
}

impl TypedBuiltin for Variants {
    type Args = VariantsArgs;
    type Error = StageError;

    fn name(&self) -> &'static str {
        "variants"
    }

    fn version(&self) -> &'static str {
        // 2: part groups in the reference's class order (fuselage, stabilizer, engine, wing).
        // 3: ROUND and EDGE wing tips modelled (they were closed flat).
        "3"
    }

    fn run(&self, args: VariantsArgs, ctx: &mut BuiltinCtx) -> Result<(), StageError> {
        let aircraft = ctx.workspace.join(&args.aircraft);
        let spec_path = ctx.workspace.join(&args.spec);
        let count = args.count.unwrap_or(20);
        let seed = args.seed.unwrap_or(0);
        let density = args.density.unwrap_or(1.0);
        // Checked here, not clamped: a density past the range was silently made 20.
        if !(density.is_finite() && (0.1..=20.0).contains(&density)) {
            return Err(err(format!("`with.density`: {density} is outside 0.1-20")));
        }
        if count > 10_000 {
            return Err(err(format!("`with.count`: {count} is more than 10000 variants")));
        }
        let [(out, dir)] = ctx.outs.as_slice() else {
            return Err(err("`variants` writes one directory out, e.g. outs: [\"build/variants/${item.stem}/\"]"));
        };
        let entries = spec::read(&spec_path)?;
        let entry = spec::for_aircraft(&entries, &aircraft)?;
        let cancel = ctx.cancel.clone();
        let stop = move || cancel.is_cancelled();
        let written = variants::run_until(&aircraft, entry, count as usize, seed, &Tess::density(density), dir, &stop)?;
        writeln!(ctx.log, "{}: {} variant(s) into {out}", ctx.job, written.len())?;
        Ok(())
    }

    /// A spec lists many aircraft; a job reads only its aircraft's entry, so only that entry
    /// is in its key: adding an aircraft to the spec re-runs no other aircraft's variants.
    fn input_part(&self, args: &VariantsArgs, arg: &str, abs: &Path) -> Option<Vec<u8>> {
        if args.spec.trim_start_matches("./") != arg {
            return None;
        }
        let entries = spec::read(abs).ok()?;
        let entry = spec::for_aircraft(&entries, Path::new(&args.aircraft)).ok()?;
        serde_json::to_vec(entry).ok()
    }
}

/// What [`preflight`] found: errors stop the run before anything starts; warnings are
/// printed and the run goes on.
#[derive(Debug, Default)]
pub struct Preflight {
    pub errors: Vec<String>,
    pub warnings: Vec<String>,
}

/// Aircraft extensions the geometry reader takes (`geom::load`).
const AIRCRAFT_EXTS: [&str; 3] = ["vsp3", "yaml", "yml"];

/// Checks every `uses: variants` stage that fans out over an input set against its spec,
/// before any job runs, so that nothing a user gives is silently ignored:
/// - an aircraft file of the set without a spec entry is an error naming both files (its
///   job could only fail);
/// - a spec entry matching no file of the set is a warning naming the entry and the set;
/// - an aircraft file (`.vsp3`, `.yaml`, `.yml`) beside the set's files that its patterns
///   leave out (a `.vsp3` dropped next to `*.yaml` models) is a warning naming the pattern.
///
/// Stages whose spec or aircraft come from other stages' outputs are left to their jobs.
pub fn preflight(p: &hangar_engine::pipeline::Pipeline, workspace: &Path) -> Preflight {
    let mut out = Preflight::default();
    for stage in &p.stages {
        check_stage(p, stage, workspace, &mut out);
    }
    out
}

/// [`preflight`] of one stage: nothing unless it is a `variants` stage over an input
/// set whose spec is a file already there.
fn check_stage(
    p: &hangar_engine::pipeline::Pipeline,
    stage: &hangar_engine::pipeline::Stage,
    workspace: &Path,
    out: &mut Preflight,
) {
    use hangar_engine::pipeline::{Action, Foreach, InputSet};
    let (Action::Builtin { kind, with }, Some(Foreach::Input(set))) = (&stage.action, &stage.foreach) else {
        return;
    };
    if kind != "variants" || with.get("aircraft").and_then(|v| v.as_str()) != Some("${item}") {
        return;
    }
    let Some(spec_rel) = with.get("spec").and_then(|v| v.as_str()).and_then(|s| render_params(p, s)) else {
        return;
    };
    let spec_path = workspace.join(&spec_rel);
    if !spec_path.is_file() {
        return; // made by another stage, or missing: the job says so
    }
    let Ok(items) = hangar_engine::jobs::input_items(p, set, workspace) else { return };
    let files: Vec<String> = items
        .iter()
        .filter_map(|i| match i {
            hangar_engine::jobs::Item::File(f) => Some(f.clone()),
            _ => None,
        })
        .collect();
    let entries = match spec::read(&spec_path) {
        Ok(e) => e,
        Err(e) => {
            out.errors.push(format!("stage `{}`: {e}", stage.name));
            return;
        }
    };
    let at = format!("{}: stage `{}`", p.file.display(), stage.name);
    let used = used_entries(&entries, &files, &at, set, &spec_rel, &mut out.errors);
    let patterns = match &p.inputs.get(set.as_str()) {
        Some(InputSet::Glob(pats)) => pats.clone(),
        _ => vec![],
    };
    let set_desc = if patterns.is_empty() { format!("`{set}`") } else { format!("`{set}` ({})", patterns.join(", ")) };
    for (e, u) in entries.iter().zip(&used) {
        if !u && e.model != "*" {
            out.warnings.push(format!(
                "{at}: the variant spec `{spec_rel}` has an entry for `{}`, but input set {set_desc} has no such file; \
                 the entry is not used",
                e.model
            ));
        }
    }
    for f in left_out_aircraft(workspace, &patterns, &files) {
        out.warnings.push(format!(
            "{at}: `{f}` looks like an aircraft but input set {set_desc} does not take it; \
             add a pattern for it (e.g. `*.{}`) or move it away",
            Path::new(&f).extension().map(|x| x.to_string_lossy().into_owned()).unwrap_or_default()
        ));
    }
}

/// Which spec entries some aircraft file of the set uses; a file without an entry is an
/// error in `errors`.
fn used_entries(
    entries: &[spec::SpecEntry],
    files: &[String],
    at: &str,
    set: &str,
    spec_rel: &str,
    errors: &mut Vec<String>,
) -> Vec<bool> {
    let mut used = vec![false; entries.len()];
    for f in files {
        match spec::for_aircraft(entries, Path::new(f)) {
            Ok(e) => {
                if let Some(i) = entries.iter().position(|x| std::ptr::eq(x, e)) {
                    used[i] = true;
                }
            }
            Err(_) => {
                let name = Path::new(f).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                errors.push(format!(
                    "{at}: aircraft `{f}` (input set `{set}`) has no entry in the variant spec `{spec_rel}`; \
                     add `- Model: {name}` with its parts and parameters (README, \"Adding an aircraft\"), \
                     or move the file out of the input set"
                ));
            }
        }
    }
    used
}

/// Aircraft files beside the set's files that no pattern takes: those in each pattern's
/// (wildcard-free) folder, folders sorted, files sorted within each.
fn left_out_aircraft(workspace: &Path, patterns: &[String], files: &[String]) -> Vec<String> {
    let mut dirs: Vec<std::path::PathBuf> = patterns
        .iter()
        .filter_map(|pat| {
            let dir = Path::new(pat).parent()?;
            (!dir.to_string_lossy().contains(['*', '?', '['])).then(|| dir.to_path_buf())
        })
        .collect();
    dirs.sort();
    dirs.dedup();
    let mut all = Vec::new();
    for dir in dirs {
        let Ok(rd) = std::fs::read_dir(workspace.join(&dir)) else { continue };
        let mut left_out: Vec<String> = rd
            .flatten()
            .map(|e| dir.join(e.file_name()).to_string_lossy().into_owned())
            .filter(|f| {
                let ext = Path::new(f).extension().map(|x| x.to_string_lossy().to_ascii_lowercase());
                ext.is_some_and(|x| AIRCRAFT_EXTS.contains(&x.as_str()))
                    && workspace.join(f).is_file()
                    && !files.iter().any(|g| hangar_engine::jobs::normalize(g) == hangar_engine::jobs::normalize(f))
            })
            .collect();
        left_out.sort();
        all.extend(left_out);
    }
    all
}

/// `s` with its `${params...}` references rendered; `None` when it uses anything else.
fn render_params(p: &hangar_engine::pipeline::Pipeline, s: &str) -> Option<String> {
    use hangar_engine::pipeline::template::{lookup_path, render_value, Mode, Template, TemplateError};
    let t = Template::parse(s).ok()?;
    t.render(Mode::Plain, &mut |r| match (r.root.as_str(), lookup_path(&p.params, &r.path)) {
        ("params", Some(v)) => render_value(v).map_err(TemplateError::Scalar),
        _ => Err(TemplateError::ParamsOnly(r.clone())),
    })
    .ok()
}
