//! A stage of a pipeline file checked and built: its `foreach`, matrix, action (`run:` or
//! `uses:` with its `with:` checked by the kind), outs, deps, env, params, resources and
//! time limit, every `${...}` reference resolved against what the stage can see. Each
//! error names the file, line and field.

use super::*;

/// The names a stage may refer to, and its place in the file: what every part of a
/// stage's validation shares.
pub(super) struct StageCtx<'a> {
    pub(super) ctx: &'a Ctx<'a>,
    pub(super) params: &'a Value,
    pub(super) inputs: &'a IndexMap<String, InputSet>,
    pub(super) stage_names: &'a [String],
    pub(super) name: &'a str,
}

/// Checks a stage's templates' references and gathers the params they read.
pub(super) struct Refs<'a> {
    ctx: &'a Ctx<'a>,
    params: &'a Value,
    has_item: bool,
    matrix: &'a IndexMap<String, Vec<Value>>,
    n_outs: usize,
    /// Dotted param paths read.
    reads: Vec<String>,
}

#[allow(clippy::too_many_arguments)]
pub(super) fn stage(
    ctx: &Ctx,
    params: &Value,
    inputs: &IndexMap<String, InputSet>,
    stage_names: &[String],
    kinds: &dyn KindCatalog,
    index: usize,
    name: String,
    rs: RawStage,
) -> Result<Stage, PipelineError> {
    let valid_name = !name.is_empty() && name.chars().all(|c| c.is_alphanumeric() || c == '_' || c == '-');
    if !valid_name {
        return Err(ctx.err(format!("stages.{name}"), "stage names use letters, digits, `_` and `-`"));
    }
    let sc = StageCtx { ctx, params, inputs, stage_names, name: &name };
    let foreach = stage_foreach(&sc, rs.foreach.as_ref())?;
    check_matrix(&sc, &rs.matrix)?;
    let mut refs =
        Refs { ctx, params, has_item: foreach.is_some(), matrix: &rs.matrix, n_outs: rs.outs.len(), reads: Vec::new() };
    let action = stage_action(&sc, &rs, kinds, &mut refs)?;
    let outs = stage_outs(&sc, &rs.outs, &mut refs)?;
    let deps = stage_deps(&sc, &rs.deps, &mut refs)?;
    let (env, python_env) = stage_env(&sc, rs.env.as_ref(), &mut refs)?;
    let params_read = stage_params(&sc, &rs.params, refs.reads)?;
    let resources = stage_resources(&sc, rs.resources.as_ref())?;
    let timeout = match &rs.timeout {
        None => None,
        Some(v) => Some(parse_duration(v).map_err(|m| ctx.err(sc.f("timeout"), m))?),
    };
    Ok(Stage {
        name,
        index,
        description: rs.description,
        action,
        foreach,
        matrix: rs.matrix.into_iter().collect(),
        deps,
        outs,
        params: params_read,
        env,
        python_env,
        resources,
        retries: rs.retries,
        timeout,
    })
}

/// `foreach: NAME` or `foreach: { stage: NAME, glob: PATTERN }`.
pub(super) fn stage_foreach(sc: &StageCtx, foreach: Option<&Value>) -> Result<Option<Foreach>, PipelineError> {
    let ctx = sc.ctx;
    let field = sc.f("foreach");
    let suggest = |w: &str| sc.suggest_stage(w);
    let resolve = |target: &str, glob_pat: Option<String>| {
        resolve_foreach(ctx, &field, target, glob_pat, sc.inputs, sc.stage_names, sc.name, &suggest)
    };
    match foreach {
        None => Ok(None),
        Some(Value::String(s)) => Ok(Some(resolve(s, None)?)),
        Some(Value::Mapping(m)) => {
            let mut stage = None;
            let mut glob_pat = None;
            for (k, v) in m {
                match (k.as_str(), v.as_str()) {
                    (Some("stage"), Some(s)) => stage = Some(s.to_string()),
                    (Some("glob"), Some(g)) => {
                        glob::Pattern::new(g)
                            .map_err(|e| ctx.err(sc.f("foreach.glob"), format!("bad glob `{g}`: {e}")))?;
                        glob_pat = Some(g.to_string())
                    }
                    (Some(k), _) => {
                        return Err(ctx
                            .err(sc.f(&format!("foreach.{k}")), format!("unknown or non-string field `{k}`"))
                            .help(did_you_mean(k, ["stage", "glob"]).map(|s| format!("did you mean `{s}`?"))))
                    }
                    _ => return Err(ctx.err(field.clone(), "keys must be strings")),
                }
            }
            let s = stage.ok_or_else(|| ctx.err(field.clone(), "`foreach` as a map needs `stage: NAME`"))?;
            Ok(Some(resolve(&s, glob_pat)?))
        }
        Some(_) => Err(ctx.err(field.clone(), "`foreach` names an input set or a stage")),
    }
}

/// Every matrix axis has a value (a matrix combines with any fan-out).
pub(super) fn check_matrix(sc: &StageCtx, matrix: &IndexMap<String, Vec<Value>>) -> Result<(), PipelineError> {
    for (k, vals) in matrix {
        if vals.is_empty() {
            return Err(sc.ctx.err(sc.f(&format!("matrix.{k}")), "a matrix axis needs at least one value"));
        }
    }
    Ok(())
}

/// `run:` (a checked shell command) or `uses:` (a known kind, its `with:` checked).
pub(super) fn stage_action(
    sc: &StageCtx,
    rs: &RawStage,
    kinds: &dyn KindCatalog,
    refs: &mut Refs,
) -> Result<Action, PipelineError> {
    let ctx = sc.ctx;
    let action = match (&rs.run, &rs.uses) {
        (Some(cmd), None) => {
            let t = Template::parse(cmd).map_err(|m| ctx.err(sc.f("run"), m))?;
            refs.check(sc.f("run"), &t, CMD_ROOTS)?;
            t.shell_quoting().map_err(|e| ctx.err(sc.f("run"), e.message).help(Some(e.help)))?;
            Action::Shell(t)
        }
        (None, Some(kind)) => {
            if !kinds.has_kind(kind) {
                let names = kinds.kind_names();
                let help = did_you_mean(kind, names.iter().map(String::as_str))
                    .map(|s| format!("did you mean `{s}`?"))
                    .or_else(|| Some(format!("built-in kinds: {}", names.join(", "))));
                return Err(ctx.err(sc.f("uses"), format!("unknown built-in stage kind `{kind}`")).help(help));
            }
            let with = rs.with.clone().unwrap_or(Value::Mapping(Default::default()));
            let mut strings = Vec::new();
            collect_strings(&with, &sc.f("with"), &mut strings);
            for (field, s) in strings {
                let t = Template::parse(&s).map_err(|m| ctx.err(field.clone(), m))?;
                refs.check(field, &t, CMD_ROOTS)?;
            }
            with_check::check(sc, kinds, kind, &with, refs.matrix)?;
            Action::Builtin { kind: kind.clone(), with }
        }
        (Some(_), Some(_)) => return Err(ctx.err(sc.f("uses"), "a stage has either `run` or `uses`, not both")),
        (None, None) => {
            return Err(ctx
                .err(format!("stages.{}", sc.name), "a stage needs `run: <shell command>` or `uses: <built-in kind>`"))
        }
    };
    if rs.with.is_some() && rs.uses.is_none() {
        return Err(ctx.err(sc.f("with"), "`with` gives arguments to a built-in kind; this stage has no `uses`"));
    }
    Ok(action)
}

/// Outs: templates of workspace-relative paths.
pub(super) fn stage_outs(sc: &StageCtx, raw: &[String], refs: &mut Refs) -> Result<Vec<Template>, PipelineError> {
    let ctx = sc.ctx;
    let mut outs = Vec::new();
    for (i, o) in raw.iter().enumerate() {
        let field = sc.f(&format!("outs[{i}]"));
        let t = Template::parse(o).map_err(|m| ctx.err(field.clone(), m))?;
        refs.check(field.clone(), &t, PATH_ROOTS)?;
        let literal: String = t
            .parts
            .iter()
            .map(|p| match p {
                template::Part::Lit(s) => s.as_str(),
                template::Part::Var(_) => "x",
            })
            .collect();
        check_rel_path(&literal).map_err(|m| ctx.err(field, m))?;
        outs.push(t);
    }
    Ok(outs)
}

/// Deps: a stage's name, or a path template.
pub(super) fn stage_deps(sc: &StageCtx, raw: &[String], refs: &mut Refs) -> Result<Vec<Dep>, PipelineError> {
    let (ctx, name) = (sc.ctx, sc.name);
    let mut deps = Vec::new();
    for (i, d) in raw.iter().enumerate() {
        let field = sc.f(&format!("deps[{i}]"));
        if sc.stage_names.iter().any(|s| s == d) {
            if d == name {
                return Err(ctx.err(field, format!("stage `{name}` depends on itself: {name} -> {name}")));
            }
            deps.push(Dep::Stage(d.clone()));
            continue;
        }
        let t = Template::parse(d).map_err(|m| ctx.err(field.clone(), m))?;
        refs.check(field.clone(), &t, PATH_ROOTS)?;
        check_read_path(d).map_err(|m| ctx.err(field, m))?;
        deps.push(Dep::Path(t));
    }
    Ok(deps)
}

/// A job's environment: `env.vars` (templates) and `env.python` (a requirements file).
#[allow(clippy::type_complexity)]
pub(super) fn stage_env(
    sc: &StageCtx,
    raw: Option<&schema::RawEnv>,
    refs: &mut Refs,
) -> Result<(Vec<(String, Template)>, Option<String>), PipelineError> {
    let ctx = sc.ctx;
    let mut env = Vec::new();
    if let Some(e) = raw {
        for (k, v) in &e.vars {
            let field = sc.f(&format!("env.vars.{k}"));
            let t = Template::parse(v).map_err(|m| ctx.err(field.clone(), m))?;
            refs.check(field, &t, CMD_ROOTS)?;
            env.push((k.clone(), t));
        }
    }
    let python_env = match raw.and_then(|e| e.python.clone()) {
        None => None,
        Some(req) => {
            let field = sc.f("env.python");
            check_rel_path(&req).map_err(|m| ctx.err(field.clone(), m))?;
            Some(req)
        }
    };
    Ok((env, python_env))
}

/// The declared `params:` (each defined) joined to those the templates read; sorted, unique.
pub(super) fn stage_params(
    sc: &StageCtx,
    declared: &[String],
    mut reads: Vec<String>,
) -> Result<Vec<String>, PipelineError> {
    for (i, p) in declared.iter().enumerate() {
        let segs: Vec<String> = p.split('.').map(str::to_string).collect();
        if lookup_path(sc.params, &segs).is_none() {
            return Err(sc.ctx.err(
                sc.f(&format!("params[{i}]")),
                format!("stage reads param `{p}`, which `params` does not define"),
            ));
        }
        reads.push(p.clone());
    }
    reads.sort();
    reads.dedup();
    Ok(reads)
}

pub(super) fn stage_resources(sc: &StageCtx, raw: Option<&schema::RawResources>) -> Result<Resources, PipelineError> {
    let mut resources = Resources::default();
    if let Some(r) = raw {
        if let Some(c) = r.cpus {
            if c == 0 {
                return Err(sc.ctx.err(sc.f("resources.cpus"), "`cpus` must be at least 1"));
            }
            resources.cpus = c;
        }
        if let Some(m) = &r.mem {
            resources.mem_mb = parse_mem(m).map_err(|msg| sc.ctx.err(sc.f("resources.mem"), msg))?;
        }
        resources.gpus = r.gpus.unwrap_or(0);
    }
    Ok(resources)
}

#[allow(clippy::too_many_arguments)]
pub(super) fn resolve_foreach(
    ctx: &Ctx,
    field: &str,
    target: &str,
    glob_pat: Option<String>,
    inputs: &IndexMap<String, InputSet>,
    stage_names: &[String],
    me: &str,
    suggest: &dyn Fn(&str) -> Option<String>,
) -> Result<Foreach, PipelineError> {
    let is_input = inputs.contains_key(target);
    let is_stage = stage_names.iter().any(|s| s == target);
    match (is_input, is_stage) {
        (true, true) => Err(ctx.err(field, format!("`{target}` is both an input set and a stage; rename one"))),
        (true, false) if glob_pat.is_none() => Ok(Foreach::Input(target.to_string())),
        (true, false) => Err(ctx.err(field, "`glob` filters a stage's outputs; an input set has its own `glob`")),
        (false, true) if target == me => {
            Err(ctx.err(field, format!("stage `{me}` fans out over itself: {me} -> {me}")))
        }
        (false, true) => Ok(Foreach::Stage { stage: target.to_string(), glob: glob_pat }),
        (false, false) => {
            Err(ctx.err(field, format!("`foreach: {target}` names no input set and no stage")).help(suggest(target)))
        }
    }
}

pub(super) fn check_var(
    ctx: &Ctx,
    field: &str,
    v: &VarRef,
    params: &Value,
    has_item: bool,
    matrix: &IndexMap<String, Vec<Value>>,
    reads: &mut Vec<String>,
) -> Result<(), PipelineError> {
    match v.root.as_str() {
        "params" => {
            if v.path.is_empty() || lookup_path(params, &v.path).is_none() {
                let last = v.path.last().cloned().unwrap_or_default();
                let parent = lookup_path(params, &v.path[..v.path.len().saturating_sub(1)]);
                let keys: Vec<String> = match parent {
                    Some(Value::Mapping(m)) => m.keys().filter_map(|k| k.as_str().map(str::to_string)).collect(),
                    _ => vec![],
                };
                let help = did_you_mean(&last, keys.iter().map(String::as_str)).map(|s| format!("did you mean `{s}`?"));
                return Err(ctx.err(field, format!("`${{{}}}`: no such param", v.dotted())).help(help));
            }
            // A map (or a list of maps) has no text: refuse it here, located, not when a
            // job renders its command.
            if let Some(value) = lookup_path(params, &v.path) {
                if let Err(e) = template::render_value(value) {
                    let keys: Vec<String> = match value {
                        Value::Mapping(m) => m.keys().filter_map(|k| k.as_str().map(str::to_string)).collect(),
                        _ => vec![],
                    };
                    let help = (!keys.is_empty()).then(|| {
                        let dotted = v.dotted();
                        keys.iter().map(|k| format!("`${{{dotted}.{k}}}`")).collect::<Vec<_>>().join(", ")
                    });
                    return Err(ctx
                        .err(field, format!("`${{{}}}` {e}", v.dotted()))
                        .help(help.map(|h| format!("use one of {h}"))));
                }
            }
            reads.push(v.path.join("."));
        }
        "item" | "in" if !has_item => {
            return Err(ctx.err(field, format!("`${{{}}}` is only defined in a stage with `foreach`", v.dotted())))
        }
        "matrix" => {
            let key = v.path.first().filter(|_| v.path.len() == 1);
            if !key.is_some_and(|k| matrix.contains_key(k)) {
                return Err(ctx.err(field, format!("`${{{}}}` names no axis of this stage's `matrix`", v.dotted())));
            }
        }
        _ => {}
    }
    Ok(())
}

pub(super) fn collect_strings(v: &Value, field: &str, out: &mut Vec<(String, String)>) {
    match v {
        Value::String(s) => out.push((field.to_string(), s.clone())),
        Value::Sequence(items) => {
            for (i, x) in items.iter().enumerate() {
                collect_strings(x, &format!("{field}[{i}]"), out)
            }
        }
        Value::Mapping(m) => {
            for (k, x) in m {
                let key = k.as_str().map(str::to_string).unwrap_or_else(|| format!("{k:?}"));
                collect_strings(x, &format!("{field}.{key}"), out)
            }
        }
        _ => {}
    }
}

/// The longest timeout accepted: a year (Duration::from_secs_f64 panics past its range).
pub(super) const MAX_TIMEOUT_S: f64 = 366.0 * 86400.0;

pub(super) fn seconds(n: f64) -> Result<Duration, String> {
    if !(n.is_finite() && n > 0.0) {
        return Err("a timeout must be a positive, finite duration".into());
    }
    if n > MAX_TIMEOUT_S {
        return Err(format!("a timeout of {n} s is more than a year; leave `timeout` out for none"));
    }
    Ok(Duration::from_secs_f64(n))
}

pub(super) fn parse_duration(v: &Value) -> Result<Duration, String> {
    if let Some(n) = v.as_f64() {
        if n > 0.0 || !n.is_finite() {
            return seconds(n);
        }
    }
    let s = v.as_str().ok_or("a timeout is seconds or a duration like `90s`, `5m`, `2h`")?.trim();
    let (num, unit) = s.split_at(s.find(|c: char| c.is_alphabetic()).unwrap_or(s.len()));
    let n: f64 = num.trim().parse().map_err(|_| format!("`{s}` is not a duration (e.g. `90s`, `5m`, `2h`)"))?;
    let mult = match unit {
        "" | "s" => 1.0,
        "ms" => 0.001,
        "m" | "min" => 60.0,
        "h" => 3600.0,
        _ => return Err(format!("unknown unit `{unit}` in `{s}` (use ms, s, m or h)")),
    };
    if n <= 0.0 {
        return Err("a timeout must be positive".into());
    }
    seconds(n * mult)
}

pub(super) fn parse_mem(v: &Value) -> Result<u64, String> {
    if let Some(n) = v.as_u64() {
        return Ok(n);
    }
    let s = v.as_str().ok_or("memory is megabytes or a size like `512M`, `4G`")?.trim();
    let (num, unit) = s.split_at(s.find(|c: char| c.is_alphabetic()).unwrap_or(s.len()));
    let n: f64 = num.trim().parse().map_err(|_| format!("`{s}` is not a size (e.g. `512M`, `4G`)"))?;
    let mult = match unit.to_ascii_uppercase().as_str() {
        "" | "M" | "MB" => 1.0,
        "G" | "GB" => 1024.0,
        "K" | "KB" => 1.0 / 1024.0,
        _ => return Err(format!("unknown unit `{unit}` in `{s}` (use K, M or G)")),
    };
    let mb = (n * mult).ceil();
    // `as u64` would turn NaN and negatives into 0 and saturate huge sizes silently.
    if !(mb.is_finite() && mb >= 0.0 && mb < u64::MAX as f64) {
        return Err(format!("`{s}` is not a size Hangar can reserve (e.g. `512M`, `4G`)"));
    }
    Ok(mb as u64)
}

impl StageCtx<'_> {
    /// `stages.<name>.<sub>`.
    pub(super) fn f(&self, sub: &str) -> String {
        format!("stages.{}.{sub}", self.name)
    }

    fn suggest_stage(&self, w: &str) -> Option<String> {
        did_you_mean(w, self.stage_names.iter().map(String::as_str).chain(self.inputs.keys().map(String::as_str)))
            .map(|s| format!("did you mean `{s}`?"))
    }
}

impl Refs<'_> {
    /// Every reference of `t` (at `field`) has one of the `allowed` roots and resolves.
    fn check(&mut self, field: String, t: &Template, allowed: &[&str]) -> Result<(), PipelineError> {
        let ctx = self.ctx;
        for v in t.vars() {
            if !allowed.contains(&v.root.as_str()) {
                let help = did_you_mean(&v.root, allowed.iter().copied()).map(|s| format!("did you mean `${{{s}}}`?"));
                return Err(ctx
                    .err(field, format!("`${{{}}}` cannot be used here (allowed: {})", v.dotted(), allowed.join(", ")))
                    .help(help));
            }
            check_var(ctx, &field, v, self.params, self.has_item, self.matrix, &mut self.reads)?;
        }
        t.check_outs_index(self.n_outs).map_err(|m| ctx.err(field, m))
    }
}
