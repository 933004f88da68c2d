//! What a job's key is made of: its item, its deps (upstream outputs by their recorded
//! hashes, workspace files by their content), the files its command or built-in arguments
//! name, the params it reads, its rendered action and environment, its Python environment
//! and its outs, each hashed into a typed [`KeyComponent`] in a fixed order.
//!
//! Called only once everything the job reads is final, so an upstream job that reproduced
//! identical bytes leaves this job's key unchanged (early cutoff).

use super::dispatch::PythonEnvs;
use super::error::{JobError, UndeclaredProducer};
use super::keys::KeyComponent;
use super::plan::{dep_covers, is_glob, vars, JobId, Plan};
use crate::exec::builtin::Registry;
use crate::fingerprint::{hash_bytes, walk_files, Fingerprinter, Hash, StatEntry};
use crate::jobs::{normalize, Item};
use crate::pipeline::template::{lookup_path, Mode, TemplateError};
use crate::pipeline::{Action, Dep};
use std::path::Path;

/// What gathering reads besides the plan.
pub struct KeyInputs<'x> {
    pub ws: &'x Path,
    pub fingerprints: &'x Fingerprinter,
    pub registry: &'x Registry,
    pub python: &'x PythonEnvs,
}

/// A job's key components, and its input files in dependency order (for `${deps}`).
pub struct Gathered {
    pub components: Vec<(KeyComponent, Hash)>,
    pub deps: Vec<String>,
}

/// Upstream jobs of a stage dep from which their outputs are read on several threads.
const GATHER_PARALLEL_FROM: usize = 4096;

fn input(path: &str) -> KeyComponent {
    KeyComponent::Input { path: path.to_string() }
}

impl KeyInputs<'_> {
    /// The components of job `j`; `known` are stat entries to ask before the index (the
    /// job's, from the run memo).
    pub fn gather(&self, plan: &Plan, j: JobId, known: &[(String, StatEntry)]) -> Result<Gathered, JobError> {
        let hash_disk = |path: &str| -> Result<Hash, JobError> {
            self.fingerprints
                .file_knowing(known, path, &crate::near::path(self.ws, path))
                .map_err(|source| JobError::Input { path: path.to_string(), source })
        };
        let p = plan.p;
        let n = plan.node(j);
        let s = &p.stages[n.stage.0];
        let mut comps: Vec<(KeyComponent, Hash)> = Vec::new();
        let mut deps: Vec<String> = Vec::new();
        self.read_components(plan, j, &mut comps, &mut deps, &hash_disk)?;
        for script in &plan.scripts[n.stage.0] {
            comps.push((input(script), hash_disk(script)?));
        }
        for name in &s.params {
            let segs: Vec<String> = name.split('.').map(str::to_string).collect();
            let v = lookup_path(&p.params, &segs).ok_or_else(|| JobError::NoParam(name.clone()))?;
            comps.push((
                KeyComponent::Param { name: name.clone() },
                hash_bytes(&serde_json::to_vec(v).unwrap_or_default()),
            ));
        }
        let vars = vars(p, n, &n.outs, &deps, ".hangar-deps");
        match &s.action {
            Action::Shell(t) => comps.push((KeyComponent::Cmd, hash_bytes(vars.render(t, Mode::Shell)?.as_bytes()))),
            Action::Builtin { kind, with } => {
                let b = self.registry.get(kind).ok_or_else(|| JobError::UnknownKind(kind.clone()))?;
                let w = vars.render_with(with)?;
                comps.push((KeyComponent::Kind, hash_bytes(format!("{kind}@{}:{w}", b.version()).as_bytes())));
                self.named_files(plan, j, b.as_ref(), &w, &mut comps, &hash_disk)?;
            }
        }
        if !s.env.is_empty() {
            let env: Vec<(String, String)> = s
                .env
                .iter()
                .map(|(k, t)| Ok((k.clone(), vars.render(t, Mode::Plain)?)))
                .collect::<Result<_, TemplateError>>()?;
            comps.push((KeyComponent::Env, hash_bytes(&serde_json::to_vec(&env).unwrap_or_default())));
        }
        if let Some(req) = &s.python_env {
            comps.push((input(req), hash_disk(req)?));
            comps.push((KeyComponent::PythonEnv, Hash::from_hex(self.python.hash(self.ws, req)?)?));
        }
        comps.push((KeyComponent::Outs, hash_bytes(n.outs.join("\n").as_bytes())));
        Ok(Gathered { components: comps, deps })
    }

    /// What job `j` reads, in key order: its item (an upstream output by its recorded
    /// hash, or a workspace file by its content), then each dep (a stage's outputs by job
    /// id, or a path: the producing jobs' outputs under it, else the workspace files it
    /// names); `deps` gets their paths in that order (for `${deps}`).
    fn read_components(
        &self,
        plan: &Plan,
        j: JobId,
        comps: &mut Vec<(KeyComponent, Hash)>,
        deps: &mut Vec<String>,
        hash_disk: &dyn Fn(&str) -> Result<Hash, JobError>,
    ) -> Result<(), JobError> {
        let (p, n) = (plan.p, plan.node(j));
        let s = &p.stages[n.stage.0];
        let from_outputs =
            |k: JobId, filter: &dyn Fn(&str) -> bool, comps: &mut Vec<(KeyComponent, Hash)>, deps: &mut Vec<String>| {
                let up = plan.node(k);
                for o in up.outputs.iter().filter(|o| filter(&o.path)) {
                    comps.push((KeyComponent::Dep { job: up.id.clone(), path: o.path.clone() }, o.hash()));
                    deps.push(o.path.clone());
                }
            };
        if let Item::File(path) = &n.item {
            match n.source {
                Some(k) => {
                    let up = plan.node(k);
                    let o = up
                        .outputs
                        .iter()
                        .find(|o| &o.path == path)
                        .ok_or_else(|| JobError::Vanished { path: path.clone(), job: up.id.clone() })?;
                    comps.push((KeyComponent::Dep { job: up.id.clone(), path: path.clone() }, o.hash()));
                }
                None => comps.push((input(path), hash_disk(path)?)),
            }
        }
        let mut path_deps = n.path_deps.iter();
        for d in &s.deps {
            match d {
                Dep::Stage(name) => {
                    let up = p.stage(name).expect("validated").index;
                    // By job id, not creation order: jobs of a `foreach: <stage>` stage are
                    // created as their upstream jobs finish, in whatever order that is.
                    let mut jobs = plan.stages[up].jobs.clone();
                    jobs.sort_by(|a, b| plan.node(*a).id.cmp(&plan.node(*b).id));
                    // An aggregate's 10^5 upstream outputs are read on every core: reading
                    // each job's id and outputs mostly waits on memory (72 ms on one).
                    let (threads, _) = super::probe::threads_for(false);
                    let outputs = super::probe::in_chunks(jobs, threads, GATHER_PARALLEL_FROM, |chunk| {
                        // Sized for one output a job (the common case), so a part is not
                        // grown by doubling to twice its size.
                        let (mut c, mut d) = (Vec::with_capacity(chunk.len()), Vec::with_capacity(chunk.len()));
                        for k in chunk {
                            from_outputs(k, &|_| true, &mut c, &mut d);
                        }
                        vec![(c, d)]
                    });
                    let total: usize = outputs.iter().map(|(c, _)| c.len()).sum();
                    comps.reserve(total);
                    deps.reserve(total);
                    for (c, d) in outputs {
                        comps.extend(c);
                        deps.extend(d);
                    }
                }
                Dep::Path(_) => {
                    let (path, producers) = path_deps.next().expect("one rendered path per path dep");
                    if !producers.is_empty() {
                        for &k in producers {
                            from_outputs(k, &|o| dep_covers(path, o), comps, deps);
                        }
                        continue;
                    }
                    for f in self.files_of(path, &n.id)? {
                        comps.push((input(&f), hash_disk(&f)?));
                        deps.push(f);
                    }
                }
            }
        }
        Ok(())
    }

    /// The files a built-in's arguments `w` name (a spec, a rules database) are inputs:
    /// their content is in the key, as for the files a shell command names. A file the
    /// key already has, an out of the plan, or a path that may not be read is skipped. A
    /// path in or over what another job makes must name a job this one depends on
    /// ([`JobError::UndeclaredProducer`]): else it may run first, and its key would not
    /// follow the file.
    fn named_files(
        &self,
        plan: &Plan,
        j: JobId,
        b: &dyn crate::exec::builtin::Builtin,
        w: &serde_json::Value,
        comps: &mut Vec<(KeyComponent, Hash)>,
        hash_disk: &dyn Fn(&str) -> Result<Hash, JobError>,
    ) -> Result<(), JobError> {
        let mut named = Vec::new();
        json_strings(w, "", &mut named);
        named.sort_by(|a, b| a.1.cmp(&b.1).then(a.0.cmp(&b.0)));
        named.dedup_by(|a, b| a.1 == b.1);
        for (field, f) in named {
            let f = normalize(&f);
            check_producers(plan, j, &f, &field)?;
            // On the encoded names, as it always was: which arguments count is part of
            // the key.
            let suffix = format!(":{f}");
            let known = comps.iter().any(|(c, _)| c.name().ends_with(&suffix));
            if known || crate::pipeline::check_read_path(&f).is_err() || plan.outs_map.contains_key(&f) {
                continue;
            }
            // Files may lie outside the workspace (`${params.data}/spec.json`); folders
            // are walked only inside it.
            let inside = crate::pipeline::check_rel_path(&f).is_ok();
            let abs = self.ws.join(&f);
            if abs.is_file() {
                let h = match b.input_part(w, &f, &abs) {
                    Some(part) => hash_bytes(&part),
                    None => hash_disk(&f)?,
                };
                comps.push((input(&f), h));
            } else if abs.is_dir() && inside && !f.is_empty() {
                // A folder argument (a rules database): every file in it.
                let files = walk_files(&abs).map_err(|source| JobError::Folder { path: f.clone(), source })?;
                for rel in files {
                    let p = format!("{}/{rel}", f.trim_end_matches('/'));
                    comps.push((input(&p), hash_disk(&p)?));
                }
            }
        }
        Ok(())
    }

    /// The workspace files a path dep no job produces names: the file, every file under
    /// a folder, or the files matching a glob (sorted).
    fn files_of(&self, path: &str, job: &str) -> Result<Vec<String>, JobError> {
        if is_glob(path) {
            let mut v: Vec<String> = glob::glob(&self.ws.join(path).to_string_lossy())?
                .flatten()
                .filter(|p| p.is_file())
                .map(|p| p.strip_prefix(self.ws).unwrap_or(&p).to_string_lossy().into_owned())
                .collect();
            v.sort();
            return Ok(v);
        }
        let abs = self.ws.join(path);
        if abs.is_dir() {
            let base = path.trim_end_matches('/');
            Ok(walk_files(&abs)
                .map_err(|source| JobError::Folder { path: path.to_string(), source })?
                .into_iter()
                .map(|f| format!("{base}/{f}"))
                .collect())
        } else if abs.is_file() {
            Ok(vec![path.to_string()])
        } else {
            Err(JobError::MissingDep { path: path.to_string(), job: job.to_string() })
        }
    }
}

/// Every job that makes `f` or something under it must be one `j` reads from: itself, its
/// item's source, a job of a stage it depends on, or a producer of a path dep covering `f`.
fn check_producers(plan: &Plan, j: JobId, f: &str, field: &str) -> Result<(), JobError> {
    let key = f.trim_end_matches('/');
    let above = Path::new(key).ancestors().filter_map(|a| plan.outs_map.get(a.to_string_lossy().as_ref()));
    let prefix = format!("{key}/");
    let below = plan.outs_map.range(prefix.clone()..).take_while(|(o, _)| o.starts_with(&prefix)).map(|(_, k)| k);
    let n = plan.node(j);
    let s = &plan.p.stages[n.stage.0];
    for &k in above.chain(below) {
        let up = plan.node(k);
        let by_stage = s
            .deps
            .iter()
            .any(|d| matches!(d, Dep::Stage(name) if plan.p.stage(name).is_some_and(|x| x.index == up.stage.0)));
        let by_path = n.path_deps.iter().any(|(path, producers)| producers.contains(&k) && dep_covers(path, f));
        if k != j && n.source != Some(k) && !by_stage && !by_path {
            let stage = plan.p.stages[up.stage.0].name.clone();
            return Err(JobError::UndeclaredProducer(Box::new(UndeclaredProducer {
                job: n.id.clone(),
                job_stage: s.name.clone(),
                path: f.to_string(),
                field: field.to_string(),
                producer: up.id.clone(),
                stage,
            })));
        }
    }
    Ok(())
}

/// Every string in `v` with its field path (`a.b[2]`) under `at`.
fn json_strings(v: &serde_json::Value, at: &str, out: &mut Vec<(String, String)>) {
    match v {
        serde_json::Value::String(s) => out.push((at.to_string(), s.clone())),
        serde_json::Value::Array(a) => {
            a.iter().enumerate().for_each(|(i, x)| json_strings(x, &format!("{at}[{i}]"), out))
        }
        serde_json::Value::Object(o) => o
            .iter()
            .for_each(|(k, x)| json_strings(x, &if at.is_empty() { k.clone() } else { format!("{at}.{k}") }, out)),
        _ => {}
    }
}
