//! `uses: concat`: writes its input files, in dependency order, one after another into
//! its single out (with an optional header line). Small, but it proves the built-in path:
//! arguments, inputs, staging, caching.

use crate::{err, StageError};
use hangar_engine::exec::builtin::{BuiltinCtx, TypedBuiltin};
use std::io::Write;

pub struct Concat;

/// `with:` of `concat`.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConcatArgs {
    /// A line written before the inputs.
    #[serde(default)]
    pub header: Option<String>,
}

impl TypedBuiltin for Concat {
    type Args = ConcatArgs;
    type Error = StageError;

    fn name(&self) -> &'static str {
        "concat"
    }

    fn version(&self) -> &'static str {
        "1"
    }

    fn run(&self, args: ConcatArgs, ctx: &mut BuiltinCtx) -> Result<(), StageError> {
        let [(out, staged)] = ctx.outs.as_slice() else {
            return Err(err("`concat` writes exactly one out; declare one in `outs`"));
        };
        let mut f = std::io::BufWriter::new(std::fs::File::create(staged)?);
        if let Some(h) = &args.header {
            writeln!(f, "{h}")?;
        }
        for dep in ctx.deps {
            let mut src = std::fs::File::open(ctx.workspace.join(dep))
                .map_err(|source| StageError::Input { dep: dep.clone(), source })?;
            std::io::copy(&mut src, &mut f)?;
        }
        f.flush()?;
        writeln!(ctx.log, "{}: wrote {} input(s) into {out}", ctx.job, ctx.deps.len())?;
        Ok(())
    }
}
