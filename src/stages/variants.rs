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

use crate::exec::builtin::{Builtin, BuiltinCtx, BuiltinError};
use crate::geom::build::Tess;
use crate::variants::{self, spec};
use std::path::Path;

pub struct Variants;

fn arg<'a>(ctx: &'a BuiltinCtx, key: &str) -> Option<&'a serde_json::Value> {
    ctx.with.get(key)
}

fn number(ctx: &BuiltinCtx, key: &str, default: f64) -> Result<f64, BuiltinError> {
    match arg(ctx, key) {
        None => Ok(default),
        Some(v) => v
            .as_f64()
            .or_else(|| v.as_str().and_then(|s| s.trim().parse().ok()))
            .ok_or_else(|| BuiltinError(format!("`variants`: `with.{key}` must be a number, not {v}"))),
    }
}

impl Builtin for Variants {
    fn name(&self) -> &'static str {
        "variants"
    }

    fn version(&self) -> &'static str {
        // 2: part groups in the reference's class order (fuselage, stabilizer, engine, wing).
        "2"
    }

    fn run(&self, ctx: &mut BuiltinCtx) -> Result<(), BuiltinError> {
        let known = ["aircraft", "spec", "count", "seed", "density"];
        if let Some(obj) = ctx.with.as_object() {
            if let Some(k) = obj.keys().find(|k| !known.contains(&k.as_str())) {
                return Err(BuiltinError(format!("`variants` has no argument `{k}` (it takes {})", known.join(", "))));
            }
        }
        let text = |key: &str| -> Result<String, BuiltinError> {
            arg(ctx, key)
                .and_then(|v| v.as_str())
                .map(str::to_string)
                .ok_or_else(|| BuiltinError(format!("`variants` needs `with.{key}` (a path)")))
        };
        let aircraft = ctx.workspace.join(text("aircraft")?);
        let spec_path = ctx.workspace.join(text("spec")?);
        let count = number(ctx, "count", 20.0)?;
        let seed = number(ctx, "seed", 0.0)?;
        if count < 0.0 || count.fract() != 0.0 || seed < 0.0 || seed.fract() != 0.0 {
            return Err(BuiltinError("`variants`: `count` and `seed` are whole numbers >= 0".into()));
        }
        let density = number(ctx, "density", 1.0)?;
        let [(out, dir)] = ctx.outs.as_slice() else {
            return Err(BuiltinError(
                "`variants` writes one directory out, e.g. outs: [\"build/variants/${item.stem}/\"]".into(),
            ));
        };
        let entries = spec::read(&spec_path).map_err(BuiltinError)?;
        let entry = spec::for_aircraft(&entries, &aircraft).map_err(BuiltinError)?;
        let written = variants::run(&aircraft, entry, count as usize, seed as u64, &Tess::density(density), dir)
            .map_err(|e| BuiltinError(e.to_string()))?;
        writeln!(ctx.log, "{}: {} variant(s) into {out}", ctx.job, written.len())?;
        Ok(())
    }

    /// A spec lists many aircraft; a job reads only its aircraft's entry, so only that entry
    /// is in its key: adding an aircraft to the spec re-runs no other aircraft's variants.
    fn input_part(&self, with: &serde_json::Value, arg: &str, abs: &Path) -> Option<Vec<u8>> {
        if with.get("spec")?.as_str()?.trim_start_matches("./") != arg {
            return None;
        }
        let aircraft = with.get("aircraft")?.as_str()?;
        let entries = spec::read(abs).ok()?;
        let entry = spec::for_aircraft(&entries, Path::new(aircraft)).ok()?;
        serde_json::to_vec(entry).ok()
    }
}
