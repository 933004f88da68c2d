//! Built-in stages' `with:` arguments are checked when the pipeline loads: a mistyped
//! argument, a rendered value or a matrix combination is an error at its file:line:column,
//! deferred per-job values are left to the job (which checks with the same messages), and
//! every shipped pipeline loads. (Through the binary: the root's tests/stage_args.rs.)

use hangar_engine::pipeline;

#[path = "support/pipeline_text.rs"]
mod pipeline_text;
use pipeline_text::{default_yaml, edit, parse, position, repo};

#[test]
fn a_wrong_literal_type_is_an_error_at_the_value_naming_the_field() {
    let text = edit(&default_yaml(), "      epochs: \"${params.train.epochs}\"", "      epochs: many");
    let (line, key_column) = position(&text, "epochs: many");
    let e = parse(&text).unwrap_err();
    assert_eq!(e.field, "stages.train.with.epochs");
    let pos = e.pos.expect("located");
    assert_eq!((pos.line, pos.column), (line, key_column + "epochs: ".len()), "{e}");
    assert!(e.message.contains("must be a whole number >= 0, not \"many\""), "{e}");

    // A flag, and an element of a list argument.
    let text = edit(
        &default_yaml(),
        "with: { checkpoint: build/model, split: val }",
        "with: { checkpoint: build/model, split: value }",
    );
    let e = parse(&text).unwrap_err();
    assert_eq!(e.field, "stages.predict_calibration.with.split");
    assert!(e.message.contains("unknown variant `value`"), "{e}");
    let text =
        edit(&default_yaml(), "      meshes: [build/variants, build/remesh]", "      meshes: [build/variants, 3]");
    let e = parse(&text).unwrap_err();
    assert_eq!(e.field, "stages.cadmap.with.meshes[1]");
    assert_eq!(e.pos.map(|p| p.line), Some(position(&text, "meshes: [build/variants, 3]").0));
}

#[test]
fn values_the_loader_renders_are_checked_rendered() {
    // A param read by an argument: checked as the job would render it.
    let text = edit(&default_yaml(), "epochs: 20,", "epochs: twenty,");
    let e = parse(&text).unwrap_err();
    assert_eq!(e.field, "stages.train.with.epochs");
    assert!(e.message.contains("\"twenty\""), "{e}");

    // A matrix value, per combination.
    let text = edit(
        &default_yaml(),
        "      seed: \"${params.train.seed}\"\n    outs: [build/model/]",
        "      seed: \"${params.train.seed}\"\n      model: \"${matrix.model}\"\n    matrix: { model: [gat, gcn, gatt] }\n    outs: [\"build/model-${matrix.model}/\"]",
    );
    let e = parse(&text).unwrap_err();
    assert_eq!(e.field, "stages.train.with.model");
    assert!(e.message.contains("unknown variant `gatt`") && e.message.contains("(matrix model: gatt)"), "{e}");
    parse(&text.replace("gatt]", "gat-noaug]")).unwrap();
}

#[test]
fn per_job_values_are_left_to_the_job_but_their_keys_are_checked() {
    let src = "inputs:\n  a: { values: [1, 2] }\nstages:\n  v:\n    foreach: a\n    uses: variants\n    \
               with: { aircraft: \"x-${item}.yaml\", spec: \"${item}\", count: \"${item}\", density: \"${item}\" }\n    \
               outs: [\"o/${item}/\"]\n  t:\n    uses: train\n    deps: [v]\n    \
               with: { holdout: \"${deps}\", epochs: \"${job}\" }\n    outs: [m/]\n";
    parse(src).unwrap();
    // Deferred required arguments need not be there at load... but an unknown key is an error.
    let e = parse(&src.replace("count: \"${item}\"", "cont: \"${item}\"")).unwrap_err();
    assert_eq!(e.field, "stages.v.with.cont");
    assert_eq!(e.help.as_deref(), Some("did you mean `count`?"), "{e}");
    // A literal error beside a deferred value is still found.
    let e = parse(&src.replace("density: \"${item}\"", "density: \"${item}\", seed: -1")).unwrap_err();
    assert_eq!(e.field, "stages.v.with.seed");
    // A missing argument no deferred value could stand for.
    let e = parse(&src.replace("holdout: \"${deps}\", ", "")).unwrap_err();
    assert_eq!(e.field, "stages.t.with");
    assert!(e.message.contains("`train` needs the argument `holdout`"), "{e}");
}

#[test]
fn a_kind_without_arguments_refuses_any() {
    let e = parse("stages:\n  t:\n    uses: tables\n    with: { x: 1 }\n    outs: [t/]\n").unwrap_err();
    assert_eq!(e.field, "stages.t.with.x");
    assert!(e.help.as_deref().is_some_and(|h| h.contains("`tables` takes no arguments")), "{e} / {:?}", e.help);
}

#[test]
fn the_job_checks_with_the_same_messages() {
    let ws = tempfile::tempdir().unwrap();
    let with = serde_json::json!({"holdout": ["canard"], "epoch": 3});
    let mut log = Vec::new();
    let mut ctx = hangar_engine::exec::builtin::BuiltinCtx {
        job: "train",
        workspace: ws.path(),
        with: &with,
        deps: &[],
        outs: vec![("build/model/".into(), ws.path().join("build/model"))],
        log: &mut log,
        env: &[],
        timeout: None,
        cancel: Default::default(),
    };
    let e = hangar_stages::registry().get("train").unwrap().run(&mut ctx).unwrap_err().to_string();
    assert!(e.contains("`with.epoch`: unknown argument `epoch`") && e.contains("did you mean `epochs`?"), "{e}");
}

#[test]
fn every_shipped_pipeline_loads() {
    let registry = hangar_stages::registry();
    let mut n = 0;
    for entry in std::fs::read_dir(repo().join("pipelines")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|x| x == "yaml" || x == "yml") {
            pipeline::load(&path, &repo(), &registry).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 3, "pipelines/ has the default and the autosurf pipelines");
}
