//! What a stage's outs may cover, checked at load: an out is replaced whole when its job
//! publishes, so an out that holds the pipeline's inputs, the pipeline file itself or the
//! workspace's own state (`.git/`, `hangar.lock`, the cache) would destroy them. Each is an
//! error naming the out and what it would replace. An out's references (`${item}`) are
//! read as "any name": the check holds for every job the stage can make.

use super::error::PipelineError;
use super::template::{Part, Template};
use super::{Ctx, InputSet, Stage, WithHelp};
use indexmap::IndexMap;

/// The out with each reference as `*`, and whether it names a folder.
fn as_pattern(t: &Template) -> String {
    t.parts
        .iter()
        .map(|p| match p {
            Part::Lit(s) => s.as_str(),
            Part::Var(_) => "*",
        })
        .collect::<String>()
}

/// `p` without a leading `./` and trailing `/`.
fn tidy(p: &str) -> &str {
    let mut p = p.trim_end_matches('/');
    while let Some(rest) = p.strip_prefix("./") {
        p = rest.trim_start_matches('/');
    }
    if p == "." {
        ""
    } else {
        p
    }
}

/// Whether some string matches both component patterns `a` and `b` (`*` any run, `?` one
/// character; a class `[..]` or alternation `{..}` is read as `*`, which can only refuse
/// more): the classic intersection test of two wildcard patterns.
fn could_meet(a: &str, b: &str) -> bool {
    fn simplify(p: &str) -> Vec<char> {
        let mut out = Vec::new();
        let mut depth = 0;
        for c in p.chars() {
            match c {
                '[' | '{' => {
                    if depth == 0 {
                        out.push('*');
                    }
                    depth += 1;
                }
                ']' | '}' if depth > 0 => depth -= 1,
                _ if depth > 0 => {}
                c => out.push(c),
            }
        }
        out
    }
    let (a, b) = (simplify(a), simplify(b));
    // meet[i][j]: a[i..] and b[j..] share a string.
    let mut meet = vec![vec![false; b.len() + 1]; a.len() + 1];
    for i in (0..=a.len()).rev() {
        for j in (0..=b.len()).rev() {
            meet[i][j] = match (a.get(i), b.get(j)) {
                (None, None) => true,
                (Some('*'), _) => meet[i + 1][j] || (j < b.len() && meet[i][j + 1]),
                (_, Some('*')) => meet[i][j + 1] || (i < a.len() && meet[i + 1][j]),
                (Some(x), Some(y)) => (*x == '?' || *y == '?' || x == y) && meet[i + 1][j + 1],
                _ => false,
            };
        }
    }
    meet[0][0]
}

/// Whether the out (references as `*`) can be a path the pattern `path` names, or a folder
/// above one: what its job would replace. `**` in `path` matches any depth.
fn covers(out: &str, path: &str) -> bool {
    let comps = |p: &str| -> Vec<String> {
        tidy(p).split('/').filter(|c| !c.is_empty() && *c != ".").map(str::to_string).collect()
    };
    let (o, p) = (comps(out), comps(path));
    for (k, oc) in o.iter().enumerate() {
        match p.get(k) {
            Some(pc) if pc == "**" => return true,
            Some(pc) if could_meet(oc, pc) => {}
            _ => return false,
        }
    }
    true
}

/// Whether out `t` can be `path`, a folder above it, or a path inside folder `path`.
pub(super) fn writes(t: &Template, path: &str) -> bool {
    let out = as_pattern(t);
    let path = tidy(path);
    !path.is_empty() && (covers(&out, path) || covers(path, &out))
}

/// Refuses an out that covers an input (a file or a glob's folder), the pipeline file
/// (`pipeline_rel`, workspace-relative, when it is inside the workspace), or workspace
/// state (`cache::protected_out`).
pub(super) fn check(
    ctx: &Ctx,
    pipeline_rel: &str,
    inputs: &IndexMap<String, InputSet>,
    stages: &[Stage],
) -> Result<(), PipelineError> {
    for s in stages {
        for (i, t) in s.outs.iter().enumerate() {
            let field = format!("stages.{}.outs[{i}]", s.name);
            let out = as_pattern(t);
            let out = tidy(&out);
            if out.is_empty() {
                return Err(ctx.err(field, "an out cannot be the workspace itself; name a folder or file inside it"));
            }
            if let Some(why) = crate::cache::protected_out(out) {
                return Err(ctx.err(field, format!("hangar never writes out `{out}`, {why}")));
            }
            for special in crate::cache::WORKSPACE_STATE {
                if covers(out, special) {
                    return Err(
                        ctx.err(field, format!("out `{out}` would replace `{special}`, the workspace's own state"))
                    );
                }
            }
            if !pipeline_rel.is_empty()
                && !std::path::Path::new(pipeline_rel).is_absolute()
                && covers(out, pipeline_rel)
            {
                return Err(ctx.err(field, format!("out `{out}` would replace the pipeline file `{pipeline_rel}`")));
            }
            for (name, set) in inputs {
                let patterns = match set {
                    InputSet::Glob(p) | InputSet::Files(p) => p,
                    InputSet::Values(_) => continue,
                };
                for p in patterns {
                    // Inputs outside the workspace are out of every out's reach.
                    if p.starts_with('/') || tidy(p).starts_with("..") {
                        continue;
                    }
                    if covers(out, p) {
                        return Err(ctx
                            .err(field, format!("out `{out}` would replace input `{p}` (inputs.{name}): a job's out is replaced whole when it runs"))
                            .help(Some("write the job's outputs to a folder of their own, such as `build/`".into())));
                    }
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{could_meet, covers};

    #[test]
    fn two_wildcard_patterns_meet_when_one_string_matches_both() {
        assert!(could_meet("*", "*.txt"));
        assert!(could_meet("copy-*", "*.txt"));
        assert!(!could_meet("*.csv", "*.txt"));
        assert!(could_meet("a?c", "*c"));
        assert!(!could_meet("summary.txt", "*.csv"));
        assert!(could_meet("[ab].txt", "a.txt"));
    }

    #[test]
    fn an_out_covers_the_paths_it_or_a_file_below_it_can_be() {
        assert!(covers("in", "in/*.txt"));
        assert!(covers("in/*", "in/*.txt"));
        assert!(covers("in/summary.txt", "in/*.txt"), "an input glob would take it in");
        assert!(!covers("data/summary.txt", "data/*.csv"));
        assert!(!covers("build/*", "examples/aircraft/*.vsp3"));
        assert!(!covers("inputs", "in/a.obj"));
        assert!(covers("*", "p.yaml"));
        assert!(covers("data", "data/**/*.csv"));
        assert!(!covers("build/x/y", "build/*.txt"), "deeper than the pattern");
    }
}
