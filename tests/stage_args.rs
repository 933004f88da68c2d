//! Built-in stages' `with:` arguments are checked when the pipeline loads: a misspelt
//! argument stops `hangar run` before any stage runs, at its file:line:column, as the
//! loader reports it. (The loader's checks of every kind's arguments, without the binary:
//! crates/stages/tests/stage_args.rs.)

mod common;

use common::Ws;
use hangar::pipeline::{self, error::PipelineError};
use std::path::Path;

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn default_yaml() -> String {
    std::fs::read_to_string(repo().join("pipelines/default.yaml")).unwrap()
}

/// Replaces the one occurrence of `from` in `text`.
fn edit(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "`{from}` must occur once");
    text.replacen(from, to, 1)
}

fn parse(source: &str) -> Result<pipeline::Pipeline, PipelineError> {
    pipeline::parse(source, Path::new("p.yaml"), "p.yaml".into(), &hangar::stages::registry())
}

/// 1-based line and column of the first `needle` in `text`.
fn position(text: &str, needle: &str) -> (usize, usize) {
    let at = text.find(needle).unwrap_or_else(|| panic!("no `{needle}`"));
    let line = text[..at].matches('\n').count() + 1;
    let column = at - text[..at].rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, column)
}

#[test]
fn a_misspelt_argument_fails_at_load_at_its_key_and_nothing_runs() {
    let text =
        edit(&default_yaml(), "      epochs: \"${params.train.epochs}\"", "      epoch: \"${params.train.epochs}\"");
    let (line, column) = position(&text, "epoch: \"${params.train.epochs}\"");
    let e = parse(&text).unwrap_err();
    assert_eq!(e.field, "stages.train.with.epoch");
    let pos = e.pos.expect("located");
    assert_eq!((pos.line, pos.column), (line, column), "{e}");
    let shown = e.to_string();
    assert!(shown.starts_with(&format!("p.yaml:{line}:{column}: ")), "{shown}");
    assert!(shown.contains("unknown argument `epoch`"), "{shown}");
    assert_eq!(e.help.as_deref(), Some("did you mean `epochs`?"), "{shown}");

    // Through the binary: refused with the same place, before any job (no build folder, no cache).
    let ws = Ws::new();
    ws.write("p.yaml", &text);
    let r = ws.hangar(&["run", "p.yaml"]);
    assert_eq!(r.code, 2, "{}\n{}", r.stdout, r.stderr);
    assert!(r.stderr.contains(&format!("p.yaml:{line}:{column}")), "{}", r.stderr);
    assert!(r.stderr.contains("did you mean `epochs`?"), "{}", r.stderr);
    assert!(!ws.p("build").exists(), "nothing ran");
}
