//! The layering of ARCHITECTURE.md, read from the crates' manifests: the engine and the
//! domain never depend on each other, only `hangar-stages` joins them, and nothing
//! depends on the binary's crate.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The `hangar-*` names under `[dependencies]` (not dev- or build-dependencies).
fn hangar_deps(manifest: &Path) -> BTreeSet<String> {
    let text = std::fs::read_to_string(manifest).unwrap();
    let mut in_deps = false;
    let mut out = BTreeSet::new();
    for line in text.lines() {
        let t = line.trim();
        if t.starts_with('[') {
            in_deps = t == "[dependencies]";
            continue;
        }
        if in_deps {
            let name = t.split(['.', '=', ' ']).next().unwrap_or_default();
            if name.starts_with("hangar") {
                out.insert(name.to_string());
            }
        }
    }
    out
}

#[test]
fn each_crate_depends_only_on_the_layers_below_it() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let allowed: &[(&str, &[&str])] = &[
        ("util", &[]),
        ("engine", &["hangar-util"]),
        ("geometry", &["hangar-util"]),
        ("cad", &["hangar-util"]),
        ("seg", &["hangar-util", "hangar-geometry"]),
        ("stages", &["hangar-util", "hangar-engine", "hangar-geometry", "hangar-seg", "hangar-cad"]),
    ];
    let mut seen = BTreeSet::new();
    for entry in std::fs::read_dir(root.join("crates")).unwrap() {
        let dir = entry.unwrap().path();
        let name = dir.file_name().unwrap().to_string_lossy().into_owned();
        let (_, ok) = allowed
            .iter()
            .find(|(n, _)| *n == name)
            .unwrap_or_else(|| panic!("crates/{name} is not in this test's table: add it with the layers it may use"));
        let deps = hangar_deps(&dir.join("Cargo.toml"));
        let extra: Vec<&String> = deps.iter().filter(|d| !ok.contains(&d.as_str())).collect();
        assert!(extra.is_empty(), "crates/{name} depends on {extra:?}, against ARCHITECTURE.md's layers");
        seen.insert(name);
    }
    assert_eq!(seen.len(), allowed.len(), "a crate of the table is missing: {seen:?}");
    // The engine's manifest names no domain crate, and no domain crate names the engine.
    let engine = hangar_deps(&root.join("crates/engine/Cargo.toml"));
    assert!(engine.iter().all(|d| d == "hangar-util"), "{engine:?}");
    for domain in ["geometry", "cad", "seg"] {
        assert!(!hangar_deps(&root.join(format!("crates/{domain}/Cargo.toml"))).contains("hangar-engine"));
    }
}

/// Every file ARCHITECTURE.md names (a backticked path with an extension) exists: under
/// the crate whose section names it (`### crates/engine (…)`: its `src/`), the root's
/// `src/`, or the repository root. A map that names rooms that are gone misleads.
#[test]
fn every_file_the_architecture_map_names_exists() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("ARCHITECTURE.md")).unwrap();
    let is_path = |t: &str| {
        t.contains('/')
            && !t.contains(['<', '>', '*', ' ', '$', '{', ':', '…', '~'])
            && [".rs", ".md", ".sh", ".py", ".yaml", ".txt", ".toml"].iter().any(|e| t.ends_with(e))
    };
    let mut base = root.join("src");
    let mut missing = Vec::new();
    let mut checked = 0;
    for line in text.lines() {
        if let Some(h) = line.strip_prefix("### ") {
            let dir = h.split_whitespace().next().unwrap_or("");
            base = if dir.starts_with("crates/") { root.join(dir).join("src") } else { root.join("src") };
            continue;
        }
        for (i, t) in line.split('`').enumerate() {
            if i % 2 == 0 || !is_path(t) {
                continue;
            }
            // `a.rs`, `b.rs` in one span: a `tests.rs` beside a room is named as such.
            checked += 1;
            // Short forms: `seg/fused.rs` (a crate and its file), `scheduler/probe.rs` (a
            // room's tail, in any crate).
            let (head, rest) = t.split_once('/').unwrap_or(("", t));
            let short = [root.join("crates").join(head).join("src").join(rest)];
            let tail = || {
                std::fs::read_dir(root.join("crates"))
                    .unwrap()
                    .flatten()
                    .any(|c| walk(&c.path().join("src")).iter().any(|f| f.ends_with(t)))
            };
            let direct = [base.join(t), root.join("src").join(t), root.join(t)];
            if !direct.iter().chain(&short).any(|p| p.exists()) && !tail() {
                missing.push(t.to_string());
            }
        }
    }
    assert!(checked >= 80, "the map's paths were found: {checked}");
    missing.sort();
    missing.dedup();
    assert!(missing.is_empty(), "ARCHITECTURE.md names files that do not exist: {missing:?}");
}

/// Every file under `dir`, recursively.
fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// Rust sources under `dir`, recursively.
fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    out.extend(walk(dir).into_iter().filter(|p| p.extension().is_some_and(|x| x == "rs")));
}

/// What to do about an error is data (`hangar_util::hint::Hint`, `CliError::with_hint`),
/// rendered by the CLI as a `help:` line and as `--json`'s `error.hint`: no message in the
/// sources writes the `help:` line itself, so none can be matched with it or shown
/// without it. The one renderer is `crates/util/src/hint.rs`.
#[test]
fn no_message_embeds_its_help_line() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = vec![];
    rust_files(&root.join("src"), &mut files);
    for c in std::fs::read_dir(root.join("crates")).unwrap().flatten() {
        rust_files(&c.path().join("src"), &mut files);
    }
    let renderer = root.join("crates/util/src/hint.rs");
    let needle = ["\\n", "  help:"].concat();
    let offenders: Vec<String> = files
        .iter()
        .filter(|f| **f != renderer)
        .flat_map(|f| {
            let text = std::fs::read_to_string(f).unwrap();
            let rel = f.strip_prefix(root).unwrap().display().to_string();
            text.lines()
                .enumerate()
                .filter(|(_, l)| l.contains(&needle))
                .map(|(i, _)| format!("{rel}:{}", i + 1))
                .collect::<Vec<_>>()
        })
        .collect();
    assert!(files.len() > 100, "the sources were found");
    assert!(offenders.is_empty(), "messages with their own help line (give the hint as data): {offenders:?}");
}

/// Whether `word` occurs in `text` as a whole identifier (`path`: only as a step of a
/// path, `word::…` or `…::word`).
fn has_word(text: &str, word: &str, path: bool) -> bool {
    text.match_indices(word).any(|(i, _)| {
        let ident = |c: char| c.is_alphanumeric() || c == '_';
        let (before, after) = (&text[..i], &text[i + word.len()..]);
        let whole = !before.ends_with(ident) && !after.starts_with(ident);
        whole && (!path || before.ends_with("::") || after.starts_with("::"))
    })
}

/// The engine's public face is what other crates use: each `pub mod` of hangar-engine is
/// named outside it (as `name::…`, `…::name`, or in a `use hangar_engine::…` line).
/// A module only the engine uses is `pub(crate)`; this keeps it so as modules come and go.
#[test]
fn every_public_engine_module_is_used_outside_the_engine() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = outside_the_engine(root);
    let uses: Vec<&str> = text.lines().filter(|l| l.contains("hangar_engine::") || l.contains("hangar::")).collect();
    let mut engine = vec![];
    rust_files(&root.join("crates/engine/src"), &mut engine);
    let mut unused = vec![];
    for f in &engine {
        for line in std::fs::read_to_string(f).unwrap().lines() {
            let Some(name) = line.strip_prefix("pub mod ").and_then(|r| r.strip_suffix(';')) else { continue };
            let named = has_word(&text, name, true) || uses.iter().any(|l| has_word(l, name, false));
            if !named {
                unused.push(format!("{}: {name}", f.strip_prefix(root).unwrap().display()));
            }
        }
    }
    assert!(engine.len() > 50, "the engine's sources were found");
    assert!(unused.is_empty(), "public engine modules no other crate uses (make them pub(crate)): {unused:?}");
}

/// And item by item: a `pub` function, constant or static at the top of a public engine
/// module is named outside the engine; a `pub` type, trait or alias is named outside it or
/// shown by a public signature of the engine (a field's, a variant's, a function's or an
/// associated type: other crates reach it through that, and the compiler's
/// `private_interfaces` keeps those public). Anything else is `pub(crate)`.
#[test]
fn every_public_engine_item_is_used_outside_the_engine_or_shown_by_a_public_one() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = outside_the_engine(root);
    let uses: Vec<&str> = text.lines().filter(|l| l.contains("hangar_engine::") || l.contains("hangar::")).collect();
    // Named as a path (`module::name`, `name::…`), or imported by a `use` of the engine.
    let named = |name: &str| has_word(&text, name, true) || uses.iter().any(|l| has_word(l, name, false));
    let files = public_engine_modules(&root.join("crates/engine/src"));
    let sources: Vec<(PathBuf, String)> = files.iter().map(|f| (f.clone(), engine_source(f))).collect();
    let signatures: String =
        sources.iter().flat_map(|(_, s)| s.lines().filter(|l| is_signature(l)).map(|l| format!("{l}\n"))).collect();
    let mut unused = vec![];
    for (f, src) in &sources {
        for line in src.lines() {
            let Some((kind, name)) = public_item(line) else { continue };
            let shown = matches!(kind, "struct" | "enum" | "trait" | "type")
                && signatures.lines().any(|l| !l.contains(&format!("{kind} {name}")) && has_word(l, name, false));
            if !named(name) && !shown {
                unused.push(format!("{}: {kind} {name}", f.strip_prefix(root).unwrap().display()));
            }
        }
    }
    assert!(sources.len() > 20, "the engine's public modules were found");
    assert!(unused.is_empty(), "public engine items no other crate uses (make them pub(crate)): {unused:?}");
}

/// Whether a line can show a type to other crates: a public item or field, an associated
/// type or an impl header, an enum variant (`Name(..),`, `Name {`), not an expression.
fn is_signature(line: &str) -> bool {
    let l = line.trim_start();
    let expression = ["Ok(", "Err(", "Some(", "None", "Self"].iter().any(|p| l.starts_with(p))
        || l.contains("=>")
        || l.contains(" = ")
        || l.ends_with(';');
    let variant = l.starts_with(|c: char| c.is_ascii_uppercase()) && !expression;
    ["pub ", "type ", "impl"].iter().any(|p| l.starts_with(p)) || variant
}

/// Every Rust source outside the engine (the root's, the other crates'), as one text.
fn outside_the_engine(root: &Path) -> String {
    let mut outside = vec![];
    for dir in ["src", "tests", "benches"] {
        if root.join(dir).exists() {
            rust_files(&root.join(dir), &mut outside);
        }
    }
    for c in std::fs::read_dir(root.join("crates")).unwrap().flatten() {
        if c.file_name() != "engine" {
            rust_files(&c.path(), &mut outside);
        }
    }
    outside.iter().map(|f| std::fs::read_to_string(f).unwrap() + "\n").collect()
}

/// A source without its inline test module (what the crate itself compiles; a test
/// module in a file of its own, `#[cfg(test)] mod tests;`, is only a line).
fn engine_source(f: &Path) -> String {
    let s = std::fs::read_to_string(f).unwrap();
    match s.find("#[cfg(test)]\nmod tests {") {
        Some(i) => s[..i].to_string(),
        None => s,
    }
}

/// The engine's module files reachable from `lib.rs` through `pub mod` alone.
fn public_engine_modules(src: &Path) -> Vec<PathBuf> {
    let mut found = vec![];
    let mut todo = vec![src.join("lib.rs")];
    while let Some(f) = todo.pop() {
        let body = engine_source(&f);
        let stem = f.file_stem().unwrap().to_str().unwrap();
        let dir = if stem == "lib" || stem == "mod" { f.parent().unwrap().to_path_buf() } else { f.with_extension("") };
        for line in body.lines() {
            let Some(name) = line.strip_prefix("pub mod ").and_then(|r| r.strip_suffix(';')) else { continue };
            let file = [dir.join(format!("{name}.rs")), dir.join(name).join("mod.rs")].into_iter().find(|p| p.exists());
            todo.extend(file);
        }
        found.push(f);
    }
    found
}

/// `(kind, name)` of a line that opens a top-level `pub` item other than a module.
fn public_item(line: &str) -> Option<(&str, &str)> {
    let rest = line.strip_prefix("pub ")?;
    let rest = rest.strip_prefix("async ").unwrap_or(rest);
    let (kind, rest) = rest.split_once(' ')?;
    let kinds = ["fn", "struct", "enum", "const", "type", "trait", "static"];
    let name = rest.split(|c: char| !(c.is_alphanumeric() || c == '_')).next()?;
    (kinds.contains(&kind) && !name.is_empty()).then_some((kind, name))
}
