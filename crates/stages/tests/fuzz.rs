//! Property-based fuzzing of the pipeline loader with Hangar's built-in kinds (issue 15):
//! random and mutated pipelines seeded from pipelines/, through the shared harness
//! (crates/util/tests/support/fuzz.rs: fixed seed, `HANGAR_FUZZ_CASES` cases, a time bound,
//! 2 MiB stacks), and outs built from the pieces that reach workspace state.

#[path = "../../util/tests/support/fuzz.rs"]
mod support;
use proptest::prelude::*;
use std::path::Path;
use support::{fuzz, read_all, repo, runner};

#[test]
fn fuzz_pipeline_loader() {
    let mut seeds = read_all(&repo().join("pipelines"), "yaml");
    seeds.push("stages:\n  a:\n    run: echo ${params.x} > ${out}\n    outs: [o.txt]\nparams: { x: 1 }\n".into());
    fuzz("pipeline", seeds, |s| {
        let registry = hangar_stages::registry();
        let _ = hangar_engine::pipeline::parse(s, Path::new("fuzz.yaml"), "fuzz.yaml".into(), &registry);
    });
}

/// Outs built from the pieces that reach workspace state (`.`, `..`, `.git`, `cache`, the
/// pipeline file, an input folder, references): the loader either refuses one or accepts an
/// out that, with any names for its references, touches none of them (issue 33's
/// ownership class).
#[test]
fn fuzz_outs_never_cover_inputs_or_workspace_state() {
    let piece = prop::sample::select(vec![
        ".",
        "..",
        "./",
        "/",
        ".git",
        "git",
        "cache",
        "caches",
        "p.yaml",
        "hangar.lock",
        ".hangar.yaml",
        "in",
        "in2",
        "a.txt",
        "${item.name}",
        "${item.stem}",
        "${params.d}",
        "*",
        "build",
        "x",
        "",
    ]);
    let out = prop::collection::vec(piece, 1..5).prop_map(|v| v.concat());
    let mut runner = runner();
    let registry = hangar_stages::registry();
    runner
        .run(&out, |out| {
            let src = format!(
                "params: {{ d: build }}\ninputs:\n  i: {{ glob: \"in/*.txt\" }}\nstages:\n  s:\n    foreach: i\n    run: echo > ${{out}}\n    outs: [{}]\n",
                serde_json::to_string(&out).unwrap()
            );
            let Ok(p) = hangar_engine::pipeline::parse(&src, Path::new("p.yaml"), "p.yaml".into(), &registry) else {
                return Ok(());
            };
            // Accepted: its literal pieces stay clear of them all (a reference that names
            // `.git` at run time is refused when its job's outputs are placed).
            let text: String = p.stages[0].outs[0]
                .parts
                .iter()
                .map(|part| match part {
                    hangar_engine::pipeline::template::Part::Lit(s) => s.clone(),
                    hangar_engine::pipeline::template::Part::Var(_) => "a".to_string(),
                })
                .collect();
            let norm: Vec<&str> = text.split('/').filter(|c| !c.is_empty() && *c != ".").collect();
            let first = norm.first().copied().unwrap_or("");
            prop_assert!(!norm.is_empty(), "{out:?} accepted: it is the workspace");
            prop_assert!(!norm.contains(&".."), "{out:?} accepted: {text}");
            prop_assert!(!matches!(first, ".git" | "cache"), "{out:?} accepted: {text}");
            let single = norm.len() == 1;
            prop_assert!(!(single && matches!(first, "p.yaml" | "hangar.lock" | ".hangar.yaml")), "{out:?}: {text}");
            prop_assert!(!(first == "in" && (single || norm[1].ends_with(".txt"))), "{out:?} covers the inputs: {text}");
            Ok(())
        })
        .unwrap();
}
