//! Built-in stages' `with:` arguments are checked when the pipeline loads: a misspelt
//! argument stops `hangar run` before any stage runs, at its file:line:column, as the
//! loader reports it. (The loader's checks of every kind's arguments, without the binary:
//! crates/stages/tests/stage_args.rs.)

mod common;

use common::Ws;

#[path = "../crates/stages/tests/support/pipeline_text.rs"]
mod pipeline_text;
use pipeline_text::{default_yaml, edit, parse, position};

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
