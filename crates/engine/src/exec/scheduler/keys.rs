//! Job keys: a pure function from a job's typed key components (each already hashed) to
//! its key, and the names under which `status` reports the components.
//!
//! The key is blake3 over [`KEY_VERSION`], then each component as its name, a NUL and its
//! 32-byte hash, in the order they were gathered. The names are part of the key *and* are
//! stored in the index beside the latest key of every job, so [`KeyComponent::name`] must
//! keep producing exactly the strings older indexes hold (`input:<path>`,
//! `dep:<job>:<path>`, `param:<name>`, `cmd`, `kind`, `env`, `python-env`, `outs`).
//! Changing any of this moves every key: bump [`KEY_VERSION`] and say so.

use crate::fingerprint::Hash;

/// Bumped when the way job keys are computed changes: every key changes with it.
pub const KEY_VERSION: &str = "hangar-job-v1";

/// One named part of a job key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum KeyComponent {
    /// A workspace file the job reads that no job produces (an input item, a path dep, a
    /// file its command or its built-in arguments name, a requirements file).
    Input { path: String },
    /// An output of upstream job `job`, by its recorded content hash.
    Dep { job: String, path: String },
    /// A param the stage reads, by its JSON value.
    Param { name: String },
    /// The rendered shell command.
    Cmd,
    /// A built-in kind: its name, its version and its rendered arguments.
    Kind,
    /// The rendered environment variables.
    Env,
    /// The managed Python environment (interpreter version and requirements).
    PythonEnv,
    /// The declared outs.
    Outs,
    /// Stored entries only, never part of a key: every output of upstream stage `stage`
    /// as one digest, for a job reading more than [`DEPS_NAMED`] upstream outputs.
    DepsOf { stage: String },
    /// A name read back from an index that this build does not produce.
    Other(String),
}

impl KeyComponent {
    /// The name hashed into the key and stored in the index.
    pub fn name(&self) -> String {
        match self {
            KeyComponent::Input { path } => format!("input:{path}"),
            KeyComponent::Dep { job, path } => format!("dep:{job}:{path}"),
            KeyComponent::Param { name } => format!("param:{name}"),
            KeyComponent::Cmd => "cmd".into(),
            KeyComponent::Kind => "kind".into(),
            KeyComponent::Env => "env".into(),
            KeyComponent::PythonEnv => "python-env".into(),
            KeyComponent::Outs => "outs".into(),
            KeyComponent::DepsOf { stage } => format!("deps:{stage}"),
            KeyComponent::Other(name) => name.clone(),
        }
    }

    /// Appends [`KeyComponent::name`]'s bytes to `buf` without making the string (an
    /// aggregate's key has one component per upstream output: 10^5 of them).
    fn put_name(&self, buf: &mut Vec<u8>) {
        let (prefix, parts): (&str, [&str; 3]) = match self {
            KeyComponent::Input { path } => ("input:", [path, "", ""]),
            KeyComponent::Dep { job, path } => ("dep:", [job, ":", path]),
            KeyComponent::Param { name } => ("param:", [name, "", ""]),
            KeyComponent::DepsOf { stage } => ("deps:", [stage, "", ""]),
            KeyComponent::Other(name) => ("", [name, "", ""]),
            KeyComponent::Cmd => ("cmd", ["", "", ""]),
            KeyComponent::Kind => ("kind", ["", "", ""]),
            KeyComponent::Env => ("env", ["", "", ""]),
            KeyComponent::PythonEnv => ("python-env", ["", "", ""]),
            KeyComponent::Outs => ("outs", ["", "", ""]),
        };
        buf.extend_from_slice(prefix.as_bytes());
        for p in parts {
            buf.extend_from_slice(p.as_bytes());
        }
    }

    /// A stored name back as a component. Job ids may hold `:` only inside brackets and
    /// paths never start with one, so a dep's path is what follows its last `:`.
    pub fn parse(name: &str) -> KeyComponent {
        if let Some(path) = name.strip_prefix("input:") {
            KeyComponent::Input { path: path.into() }
        } else if let Some(p) = name.strip_prefix("param:") {
            KeyComponent::Param { name: p.into() }
        } else if let Some(stage) = name.strip_prefix("deps:") {
            KeyComponent::DepsOf { stage: stage.into() }
        } else if let Some(rest) = name.strip_prefix("dep:") {
            match rest.rsplit_once(':') {
                Some((job, path)) => KeyComponent::Dep { job: job.into(), path: path.into() },
                None => KeyComponent::Dep { job: String::new(), path: rest.into() },
            }
        } else {
            match name {
                "cmd" => KeyComponent::Cmd,
                "kind" => KeyComponent::Kind,
                "env" => KeyComponent::Env,
                "python-env" => KeyComponent::PythonEnv,
                "outs" => KeyComponent::Outs,
                other => KeyComponent::Other(other.into()),
            }
        }
    }

    /// What the component is, for a reason like "input `a.txt` changed".
    pub fn describe(&self) -> String {
        match self {
            KeyComponent::Input { path } => format!("input `{path}`"),
            KeyComponent::Param { name } => format!("param `{name}`"),
            KeyComponent::Dep { job, path } if job.is_empty() => format!("upstream output `{path}`"),
            KeyComponent::Dep { job, path } => format!("upstream output `{path}` (of `{job}`)"),
            KeyComponent::Cmd => "the command".into(),
            KeyComponent::Kind => "the built-in kind, its version or its arguments".into(),
            KeyComponent::Env => "the environment".into(),
            KeyComponent::Outs => "the declared outs".into(),
            KeyComponent::DepsOf { stage } => format!("upstream outputs of `{stage}`"),
            // Never given a description: `status` has always shown the bare name.
            KeyComponent::PythonEnv => "python-env".into(),
            KeyComponent::Other(name) => name.clone(),
        }
    }
}

/// The key of a job made of `components`, as 64 hex digits.
pub fn derive(components: &[(KeyComponent, Hash)]) -> String {
    // Laid out whole, then hashed at once: fed piece by piece (six small updates a
    // component) blake3 compressed one block at a time, 22 ms for an aggregate over 10^5
    // outputs; whole, it hashes many chunks at once.
    let mut buf = Vec::with_capacity(KEY_VERSION.len() + components.len() * 100);
    buf.extend_from_slice(KEY_VERSION.as_bytes());
    for (c, v) in components {
        put_component(&mut buf, c, v);
    }
    blake3::hash(&buf).to_hex().to_string()
}

/// A component as a key or a group digest hashes it: its name, a NUL, its hash.
fn put_component(buf: &mut Vec<u8>, c: &KeyComponent, h: &Hash) {
    c.put_name(buf);
    buf.push(0);
    buf.extend_from_slice(h.as_bytes());
}

/// Upstream outputs a stored entry names one by one; a job reading more has one digest per
/// upstream stage instead ([`KeyComponent::DepsOf`]). An aggregate over 10^5 jobs stored
/// 10^5 names in its latest entry (6 MB, read on every run and written on every change);
/// `status` then says which stage's outputs changed rather than which file.
pub const DEPS_NAMED: usize = 256;

/// The components as the index stores them: (name, hash in hex), upstream outputs grouped
/// by stage past [`DEPS_NAMED`]. Only explanations read them; the key is [`derive`]'s.
pub fn stored(components: &[(KeyComponent, Hash)]) -> Vec<(String, String)> {
    let deps = components.iter().filter(|(c, _)| matches!(c, KeyComponent::Dep { .. })).count();
    if deps <= DEPS_NAMED {
        return components.iter().map(|(c, h)| (c.name(), h.to_hex().to_string())).collect();
    }
    let mut out = Vec::new();
    // Each group's components laid out whole, then hashed (see `derive`).
    let mut groups: Vec<(&str, Vec<u8>)> = Vec::new();
    for (c, h) in components {
        let KeyComponent::Dep { job, .. } = c else {
            out.push((c.name(), h.to_hex().to_string()));
            continue;
        };
        let stage = job.split('[').next().unwrap_or(job);
        let i = match groups.iter().position(|(s, _)| *s == stage) {
            Some(i) => i,
            None => {
                groups.push((stage, Vec::new()));
                groups.len() - 1
            }
        };
        put_component(&mut groups[i].1, c, h);
    }
    out.extend(groups.into_iter().map(|(stage, g)| {
        (KeyComponent::DepsOf { stage: stage.to_string() }.name(), blake3::hash(&g).to_hex().to_string())
    }));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fingerprint::hash_bytes;

    #[test]
    fn a_name_is_hashed_as_the_string_it_is() {
        let all = [
            KeyComponent::Input { path: "data/a.txt".into() },
            KeyComponent::Dep { job: "up[x=1]".into(), path: "out/a.txt".into() },
            KeyComponent::Param { name: "train.lr".into() },
            KeyComponent::Cmd,
            KeyComponent::Kind,
            KeyComponent::Env,
            KeyComponent::PythonEnv,
            KeyComponent::Outs,
            KeyComponent::DepsOf { stage: "up".into() },
            KeyComponent::Other("legacy:thing".into()),
        ];
        for c in all {
            let mut put = Vec::new();
            c.put_name(&mut put);
            assert_eq!(put, c.name().as_bytes(), "{c:?}");
        }
    }

    fn h(s: &str) -> Hash {
        hash_bytes(s.as_bytes())
    }

    /// A job's components: an input, an upstream output, a param, the command, the
    /// environment and the outs.
    fn base() -> Vec<(KeyComponent, Hash)> {
        vec![
            (KeyComponent::Input { path: "data/a.txt".into() }, h("a")),
            (KeyComponent::Dep { job: "up[x]".into(), path: "out/x.txt".into() }, h("x")),
            (KeyComponent::Param { name: "scale".into() }, h("2")),
            (KeyComponent::Cmd, h("tr a-z A-Z")),
            (KeyComponent::Env, h("[]")),
            (KeyComponent::Outs, h("out/a.txt")),
        ]
    }

    #[test]
    fn the_encoding_is_todays() {
        // Written out by hand: version, then name NUL hash per component.
        let comps = base();
        let mut bytes = KEY_VERSION.as_bytes().to_vec();
        for (name, v) in [
            ("input:data/a.txt", h("a")),
            ("dep:up[x]:out/x.txt", h("x")),
            ("param:scale", h("2")),
            ("cmd", h("tr a-z A-Z")),
            ("env", h("[]")),
            ("outs", h("out/a.txt")),
        ] {
            bytes.extend_from_slice(name.as_bytes());
            bytes.push(0);
            bytes.extend_from_slice(v.as_bytes());
        }
        assert_eq!(derive(&comps), blake3::hash(&bytes).to_hex().to_string());
        assert_eq!(KEY_VERSION, "hangar-job-v1");
    }

    #[test]
    fn many_upstream_outputs_are_stored_as_one_digest_per_stage() {
        let dep =
            |i: usize, v: &str| (KeyComponent::Dep { job: format!("up[{i}]"), path: format!("out/{i}.txt") }, h(v));
        let mut comps: Vec<_> = (0..=DEPS_NAMED).map(|i| dep(i, "same")).collect();
        comps.push((KeyComponent::Cmd, h("cat")));
        let s = stored(&comps);
        assert_eq!(s.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(), ["cmd", "deps:up"]);
        comps[7] = dep(7, "other");
        let changed = stored(&comps);
        assert_ne!(changed[1].1, s[1].1, "one output's change changes the digest");
        // The digest is of the stage's components as a key lays them out: name NUL hash.
        let mut bytes = Vec::new();
        for (c, v) in comps.iter().filter(|(c, _)| matches!(c, KeyComponent::Dep { .. })) {
            bytes.extend_from_slice(c.name().as_bytes());
            bytes.push(0);
            bytes.extend_from_slice(v.as_bytes());
        }
        assert_eq!(changed[1].1, blake3::hash(&bytes).to_hex().to_string());
        assert_eq!(KeyComponent::parse(&changed[1].0).describe(), "upstream outputs of `up`");
        // A few stay named one by one.
        assert_eq!(stored(&comps[..3]).len(), 3);
    }

    #[test]
    fn names_round_trip_through_the_index() {
        let mut comps = base();
        comps.push((KeyComponent::Kind, h("concat@1")));
        comps.push((KeyComponent::PythonEnv, h("py")));
        for (c, _) in &comps {
            assert_eq!(&KeyComponent::parse(&c.name()), c, "{}", c.name());
        }
        assert_eq!(KeyComponent::parse("later-thing"), KeyComponent::Other("later-thing".into()));
        assert_eq!(stored(&comps)[0], ("input:data/a.txt".to_string(), h("a").to_hex().to_string()));
    }

    #[test]
    fn changing_any_component_changes_the_key() {
        let key = derive(&base());
        for i in 0..base().len() {
            let mut comps = base();
            comps[i].1 = h("something else");
            assert_ne!(derive(&comps), key, "hash of {} not in the key", comps[i].0.name());
        }
        let renamed = |c: KeyComponent| {
            let mut comps = base();
            comps[0].0 = c;
            derive(&comps)
        };
        assert_ne!(renamed(KeyComponent::Input { path: "data/b.txt".into() }), key, "the input's path counts");
        assert_ne!(renamed(KeyComponent::Param { name: "data/a.txt".into() }), key, "the component kind counts");
        let mut comps = base();
        comps[1].0 = KeyComponent::Dep { job: "up[y]".into(), path: "out/x.txt".into() };
        assert_ne!(derive(&comps), key, "the producing job counts");
        let mut comps = base();
        comps.push((KeyComponent::Input { path: "scripts/run.sh".into() }, h("sh")));
        assert_ne!(derive(&comps), key, "an added input counts");
        let mut comps = base();
        comps.swap(0, 1);
        assert_ne!(derive(&comps), key, "the order counts: deps arrive in dependency order");
    }

    #[test]
    fn unrelated_changes_do_not() {
        let key = derive(&base());
        assert_eq!(derive(&base()), key, "deterministic");
        // Only a component's hash is taken of its content: the same bytes, wherever they
        // come from, give the same key.
        let mut again = base();
        again[0].1 = hash_bytes(b"a");
        assert_eq!(derive(&again), key);
        // Describing or storing components leaves them as they were.
        let comps = base();
        assert_eq!(stored(&comps).len(), comps.len());
        assert!(comps.iter().all(|(c, _)| !c.describe().is_empty()));
        assert_eq!(derive(&comps), key);
    }

    #[test]
    fn descriptions_are_the_status_words() {
        let d = |n: &str| KeyComponent::parse(n).describe();
        assert_eq!(d("input:a.txt"), "input `a.txt`");
        assert_eq!(d("param:cfg.depth"), "param `cfg.depth`");
        assert_eq!(d("dep:up[a:b]:out/x.txt"), "upstream output `out/x.txt` (of `up[a:b]`)");
        assert_eq!(d("dep:nojob"), "upstream output `nojob`");
        assert_eq!(d("cmd"), "the command");
        assert_eq!(d("kind"), "the built-in kind, its version or its arguments");
        assert_eq!(d("env"), "the environment");
        assert_eq!(d("outs"), "the declared outs");
        assert_eq!(d("python-env"), "python-env");
    }
}
