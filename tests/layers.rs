//! The layering of ARCHITECTURE.md, read from the crates' manifests: the engine and the
//! domain never depend on each other, only `hangar-stages` joins them, and nothing
//! depends on the binary's crate.

use std::collections::BTreeSet;
use std::path::Path;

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
