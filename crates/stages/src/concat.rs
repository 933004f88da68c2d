//! `uses: concat`: writes its input files, in dependency order, one after another into
//! its single out (with an optional header line). Small, but it proves the built-in path:
//! arguments, inputs, staging, caching.

use hangar_engine::exec::builtin::{Builtin, BuiltinCtx, BuiltinError};
use std::io::Write;

pub struct Concat;

impl Builtin for Concat {
    fn name(&self) -> &'static str {
        "concat"
    }

    fn version(&self) -> &'static str {
        "1"
    }

    fn run(&self, ctx: &mut BuiltinCtx) -> Result<(), BuiltinError> {
        let [(out, staged)] = ctx.outs.as_slice() else {
            return Err(BuiltinError("`concat` writes exactly one out; declare one in `outs`".into()));
        };
        if let Some(obj) = ctx.with.as_object() {
            if let Some(k) = obj.keys().find(|k| *k != "header") {
                return Err(BuiltinError(format!("`concat` takes only `with: {{ header: TEXT }}`; `{k}` is unknown")));
            }
        }
        let mut f = std::io::BufWriter::new(std::fs::File::create(staged)?);
        if let Some(h) = ctx.with.get("header").and_then(|h| h.as_str()) {
            writeln!(f, "{h}")?;
        }
        for dep in ctx.deps {
            let mut src = std::fs::File::open(ctx.workspace.join(dep))
                .map_err(|e| BuiltinError(format!("cannot read `{dep}`: {e}")))?;
            std::io::copy(&mut src, &mut f)?;
        }
        f.flush()?;
        writeln!(ctx.log, "{}: wrote {} input(s) into {out}", ctx.job, ctx.deps.len())?;
        Ok(())
    }
}
