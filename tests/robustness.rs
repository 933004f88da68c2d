//! Bad input: a located error, never a panic, a stack overflow or NaN with exit 0 (issue
//! 15, "Bad input"). Each test drives the real binary, so an abort (stack overflow, exit
//! 134) or a panic (exit 101) fails it, as would a run that exits 0. (The mutation fuzzer
//! of the aircraft readers is crates/geometry/tests/mutated_aircraft.rs; the proptest
//! fuzzers are each crate's tests/fuzz.rs.)

mod common;
use common::Ws;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

fn hangar_in(ws: &Ws, args: &[&str]) -> (i32, String, String, Duration) {
    let t = Instant::now();
    let out = ws.cmd(args).output().unwrap();
    let code = out.status.code().unwrap_or(-1);
    (
        code,
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        t.elapsed(),
    )
}

/// Exit 2 with `needles` in stderr, and no panic.
fn refused(ws: &Ws, args: &[&str], needles: &[&str]) -> String {
    let (code, out, err, _) = hangar_in(ws, args);
    let err = format!("{out}{err}");
    assert_eq!(code, 2, "{args:?}: expected a clean error (exit 2), got {code}:\n{err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: `{n}` not in:\n{err}");
    }
    err
}

fn airliner() -> String {
    std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/aircraft/airliner.yaml")).unwrap()
}

/// A small `.vsp3` fuselage (the subset `geom::vsp3` needs), with `x` as its X location.
fn vsp3_with_x(x: &str) -> String {
    let xsec = |loc: f64, ty: i32| {
        format!(
            "<XSec><ParmContainer><XSec><XLocPercent Value=\"{loc}\"/></XSec></ParmContainer>\
             <XSec><Type>0</Type><XSecCurve><ParmContainer><XSecCurve><Circle_Diameter Value=\"2\"/></XSecCurve></ParmContainer>\
             <XSecCurve><Type>{ty}</Type></XSecCurve></XSecCurve></XSec></XSec>"
        )
    };
    format!(
        "<?xml version=\"1.0\"?><Vsp_Geometry><Vehicle><Geom><ParmContainer><ID>G1</ID><Name>body</Name>\
         <XForm><X_Rel_Location Value=\"{x}\"/><Y_Rel_Location Value=\"0\"/><Z_Rel_Location Value=\"0\"/></XForm>\
         <Design><Length Value=\"10\"/></Design></ParmContainer><GeomBase><TypeName>Fuselage</TypeName></GeomBase>\
         <FuselageGeom><XSecSurf>{}{}{}</XSecSurf></FuselageGeom></Geom></Vehicle></Vsp_Geometry>",
        xsec(0.0, 0),
        xsec(0.5, 1),
        xsec(1.0, 0)
    )
}

#[test]
fn deep_nesting_is_a_located_error_not_a_stack_overflow() {
    let ws = Ws::new();
    // A `.vsp3` with 10^6 nested elements.
    let n = 1_000_000;
    ws.write("deep.vsp3", &format!("<Vsp_Geometry>{}{}</Vsp_Geometry>", "<a>".repeat(n), "</a>".repeat(n)));
    refused(&ws, &["mesh", "deep.vsp3", "-o", "deep.obj"], &["deep.vsp3", "nested more than 128 deep at byte"]);
    // Rules expressions: 20,000 parentheses, 200,000 unary minus signs.
    let rules =
        std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/rules/fun3d-des.yaml"))
            .unwrap();
    for (name, expr) in [
        ("parens", format!("{}1.1{}", "(".repeat(20_000), ")".repeat(20_000))),
        ("minus", format!("{}1.1", "-".repeat(200_000))),
    ] {
        let src = rules.replacen("growth_rate: 1.1", &format!("growth_rate: \"{expr}\""), 1);
        assert_ne!(src, rules);
        ws.write(&format!("rules-{name}/a.yaml"), &src);
        refused(
            &ws,
            &["rules", "check", "--db", &format!("rules-{name}")],
            &["growth_rate", "nests more than 100 deep"],
        );
    }
    // YAML: 100,000 nested `[` in pipeline params (was 90 s to reject) and in an aircraft.
    let deep = format!("{}1{}", "[".repeat(100_000), "]".repeat(100_000));
    ws.write("p.yaml", &format!("params:\n  x: {deep}\nstages:\n  a: {{ run: echo }}\n"));
    let t = Instant::now();
    refused(&ws, &["dag", "p.yaml"], &["p.yaml:2:", "nest more than 64 deep"]);
    assert!(t.elapsed() < Duration::from_secs(10), "took {:?}", t.elapsed());
    ws.write("deep.yaml", &format!("name: x\ngeoms: {deep}\n"));
    refused(&ws, &["mesh", "deep.yaml", "-o", "deep.obj"], &["deep.yaml:2:", "nest more than 64 deep"]);
    let block = format!("name: x\ngeoms:\n{}x\n", "- ".repeat(100_000));
    ws.write("block.yaml", &block);
    refused(&ws, &["mesh", "block.yaml", "-o", "deep.obj"], &["block.yaml:3:", "nest more than 64 deep"]);
    assert!(!ws.p("deep.obj").exists());
}

#[test]
fn non_finite_and_out_of_range_values_are_refused_where_they_are() {
    let ws = Ws::new();
    ws.write("ok.vsp3", &vsp3_with_x("1.5"));
    let (code, _, err, _) = hangar_in(&ws, &["mesh", "ok.vsp3", "-o", "ok.obj"]);
    assert_eq!(code, 0, "the test model itself is valid: {err}");
    for bad in ["NaN", "nan", "1e999", "-inf", "1e308"] {
        ws.write("bad.vsp3", &vsp3_with_x(bad));
        let what = if bad == "1e308" { "out of range" } else { "is not a finite number" };
        refused(
            &ws,
            &["mesh", "bad.vsp3", "-o", "bad.obj"],
            &["Vsp_Geometry/Vehicle/Geom[0]/ParmContainer/XForm/X_Rel_Location", &format!("`{bad}`"), what],
        );
        assert!(!ws.p("bad.obj").exists(), "{bad}: no mesh is written");
    }
    // Finite but outside OpenVSP's limits (a negative length, a 95 degree sweep).
    ws.write("neg.vsp3", &vsp3_with_x("0").replace("<Length Value=\"10\"/>", "<Length Value=\"-5\"/>"));
    refused(
        &ws,
        &["mesh", "neg.vsp3", "-o", "bad.obj"],
        &["ParmContainer/Design/Length: `-5` is outside OpenVSP's limits [1e-8, 1e12]"],
    );
    let src = airliner();
    for (from, to, needle) in [
        ("Length: 38", "Length: -5", "`Design.Length: -5` is outside OpenVSP's limits [1e-8, 1e12]"),
        ("Sweep: 27", "Sweep: 95", "`XSec.Sweep: 95` is outside OpenVSP's limits [-89, 89]"),
    ] {
        let line = src.lines().position(|l| l.contains(from)).unwrap() + 1;
        ws.write("lim.yaml", &src.replacen(from, to, 1));
        refused(&ws, &["mesh", "lim.yaml", "-o", "bad.obj"], &[&format!("lim.yaml:{line}:"), needle]);
    }
    let line = src.lines().position(|l| l.contains("Length: 38")).expect("the airliner's length") + 1;
    for bad in [".nan", ".inf", "-.inf", "1e999", "1e300"] {
        ws.write("bad.yaml", &src.replacen("Length: 38", &format!("Length: {bad}"), 1));
        let what = if bad == "1e300" { "out of range" } else { "is not a finite number" };
        refused(&ws, &["mesh", "bad.yaml", "-o", "bad.obj"], &[&format!("bad.yaml:{line}:"), "Design.Length", what]);
        assert!(!ws.p("bad.obj").exists(), "{bad}: no mesh is written");
    }
}

#[test]
fn pipeline_mistakes_are_located_errors() {
    let ws = Ws::new();
    // A duplicate stage name: the second silently replaced the first.
    ws.write("dup.yaml", "stages:\n  a:\n    run: echo 1\n  b:\n    run: echo 2\n  a:\n    run: echo 3\n");
    refused(&ws, &["dag", "dup.yaml"], &["dup.yaml:6:3", "stage `a` is defined twice (first at line 2)"]);
    ws.write("dupkey.yaml", "stages:\n  a:\n    run: echo 1\n    run: echo 2\n");
    refused(&ws, &["dag", "dupkey.yaml"], &["dupkey.yaml:4:5", "`run` is defined twice"]);
    // A map param in a command: found at load, with its line.
    ws.write(
        "map.yaml",
        "params:\n  m: { a: 1, b: 2 }\nstages:\n  s:\n    run: echo ${params.m} > ${out}\n    outs: [o.txt]\n",
    );
    refused(&ws, &["dag", "map.yaml"], &["map.yaml:5:", "`${params.m}` is a map", "`${params.m.a}`"]);
    refused(&ws, &["run", "map.yaml"], &["map.yaml:5:"]);
    // Numbers a duration or a size cannot hold (found by crates/stages/tests/fuzz.rs: a panic in
    // Duration::from_secs_f64).
    for (field, bad) in
        [("timeout", "1e400"), ("timeout", ".nan"), ("timeout", "1e300h"), ("resources", "{ mem: 1e400G }")]
    {
        ws.write("num.yaml", &format!("stages:\n  a:\n    run: echo\n    {field}: {bad}\n"));
        refused(&ws, &["dag", "num.yaml"], &["num.yaml:4:", &format!("stages.a.{field}")]);
    }
    // A byte that is not UTF-8: its offset, line and column.
    std::fs::write(ws.p("bin.yaml"), b"stages:\n  a:\n    run: echo \xff\n").unwrap();
    refused(&ws, &["dag", "bin.yaml"], &["bin.yaml:3:15", "byte 27 (line 3, column 15) is not valid UTF-8"]);
    let mut bytes = airliner().into_bytes();
    bytes.extend_from_slice(b"# \xc3\n");
    std::fs::write(ws.p("bin-aircraft.yaml"), &bytes).unwrap();
    refused(&ws, &["mesh", "bin-aircraft.yaml", "-o", "x.obj"], &["bin-aircraft.yaml", "is not valid UTF-8"]);
}

#[test]
fn rules_and_tables_refuse_what_they_cannot_represent() {
    let ws = Ws::new();
    let rules =
        std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/rules/fun3d-des.yaml"))
            .unwrap();
    for bad in ["1e400", "\"2 * 1e400\"", ".nan", ".inf"] {
        ws.write("r/a.yaml", &rules.replacen("growth_rate: 1.1", &format!("growth_rate: {bad}"), 1));
        refused(&ws, &["rules", "check", "--db", "r"], &["r/a.yaml:", "growth_rate", "not a finite number"]);
    }
    // A first data row with a non-numeric cell is data (an error), not a header.
    ws.write("p.csv", "0.5,abc\n0.25,0.75\n");
    ws.write("l.csv", "0\n1\n");
    refused(
        &ws,
        &["conformal", "calibrate", "--probs", "p.csv", "--labels", "l.csv"],
        &["line 1 (data row 1): column 2"],
    );
    ws.write("p.csv", "0.5,0.5\n0.25,0.75\n");
    ws.write("l.csv", "0\n3\n");
    refused(&ws, &["conformal", "calibrate", "--probs", "p.csv", "--labels", "l.csv"], &["2 classes: 0 to 1"]);
}

/// The default pipeline's aircraft set in a scratch workspace: its variants stage only.
fn aircraft_ws() -> Ws {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let ws = Ws::new();
    let default = std::fs::read_to_string(root.join("pipelines/default.yaml")).unwrap();
    let start = default.find("  remesh:").unwrap();
    let p = default[..start].replace("variants: 2", "variants: 0").replace("density: 1.0", "density: 0.2");
    let p = p.replace("metrics: [build/model/metrics.json, build/evaluation/evaluation.json]", "");
    ws.write("pipelines/default.yaml", &p);
    ws.write("examples/aircraft/airliner.yaml", &airliner());
    ws.write(
        "examples/specs/aircraft.yaml",
        "- Model: airliner.yaml\n  Parts: { Fuselage: [0], Wing: [1], Stabalizers: [2, 3], Engine: [4, 5] }\n",
    );
    ws
}

#[test]
fn every_aircraft_given_is_used_or_named() {
    let ws = aircraft_ws();
    let (code, out, err, _) = hangar_in(&ws, &["run", "pipelines/default.yaml", "--json"]);
    assert_eq!(code, 0, "{out}\n{err}");
    assert!(!err.contains("warning"), "{err}");
    // A `.vsp3` dropped beside the YAML models (README, "Adding an aircraft"): taken by the
    // default pipeline, and without its spec entry an error naming both files.
    ws.write("examples/aircraft/body.vsp3", &vsp3_with_x("0"));
    refused(
        &ws,
        &["run", "pipelines/default.yaml"],
        &[
            "aircraft `examples/aircraft/body.vsp3`",
            "no entry in the variant spec `examples/specs/aircraft.yaml`",
            "- Model: body.vsp3",
        ],
    );
    let spec = ws.read("examples/specs/aircraft.yaml");
    ws.write(
        "examples/specs/aircraft.yaml",
        &format!("{spec}- Model: body.vsp3\n  Parts: {{ Fuselage: [0] }}\n- Model: gone.yaml\n"),
    );
    let (code, out, err, _) = hangar_in(&ws, &["run", "pipelines/default.yaml", "--json"]);
    assert_eq!(code, 0, "{out}\n{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["stages"]["variants"]["total"], 2, "the .vsp3 is an item: {out}");
    assert!(ws.p("build/variants/body/body-v000.obj").is_file());
    // A spec entry without a file is named.
    assert!(err.contains("has an entry for `gone.yaml`") && err.contains("input set `aircraft`"), "{err}");
    // An aircraft file the input set's patterns leave out is named too.
    let p = ws.read("pipelines/default.yaml");
    ws.write("pipelines/default.yaml", &p.replace(", \"examples/aircraft/*.vsp3\"", ""));
    let (code, _, err, _) = hangar_in(&ws, &["run", "pipelines/default.yaml", "--dry-run"]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("`examples/aircraft/body.vsp3` looks like an aircraft but input set `aircraft`"), "{err}");
}

/// A stdout whose reader is gone (`| head -0`) or a full device (`> /dev/full`).
fn with_stdout(ws: &Ws, args: &[&str], stdout: Stdio) -> (i32, String) {
    let out = ws.cmd(args).stdout(stdout).stderr(Stdio::piped()).output().unwrap();
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stderr).into_owned())
}

fn closed_pipe() -> Stdio {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    writer.into()
}

#[test]
fn a_closed_stdout_ends_quietly_and_a_full_one_is_an_error() {
    let ws = Ws::new();
    ws.write("p.yaml", "stages:\n  a:\n    run: echo hi > ${out}\n    outs: [a.txt]\n");
    ws.write("airliner.yaml", &airliner());
    assert_eq!(hangar_in(&ws, &["run", "p.yaml"]).0, 0);
    let commands: [&[&str]; 5] = [
        &["log"],
        &["dag", "p.yaml"],
        &["inspect", "airliner.yaml", "--params"],
        &["run", "p.yaml", "--json"],
        &["status", "p.yaml"],
    ];
    for args in commands {
        // Exit quietly with the command's own code (0 here): the reader had enough.
        let (code, err) = with_stdout(&ws, args, closed_pipe());
        assert_eq!(code, 0, "{args:?} into a closed pipe: {err}");
        assert!(!err.contains("panicked") && !err.contains("error"), "{args:?}: {err}");
        if Path::new("/dev/full").exists() {
            let full = std::fs::OpenOptions::new().write(true).open("/dev/full").unwrap();
            let (code, err) = with_stdout(&ws, args, full.into());
            assert_eq!(code, 2, "{args:?} > /dev/full: {err}");
            assert!(err.contains("cannot write to standard output") && !err.contains("panicked"), "{args:?}: {err}");
        }
    }
}

#[test]
fn a_key_given_twice_is_an_error_in_every_yaml_file() {
    let ws = Ws::new();
    let src = airliner();
    let line = src.lines().position(|l| l.contains("Length: 38")).unwrap() + 1;
    ws.write("twice.yaml", &src.replacen("Length: 38", "Length: 38, Length: 40", 1));
    refused(
        &ws,
        &["mesh", "twice.yaml", "-o", "t.obj"],
        &[&format!("twice.yaml:{line}:"), "key `Length` is given twice"],
    );
    let rules =
        std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/rules/fun3d-des.yaml"))
            .unwrap();
    ws.write("r/a.yaml", &rules.replacen("growth_rate: 1.1", "growth_rate: 1.1\n    growth_rate: 1.3", 1));
    refused(&ws, &["rules", "check", "--db", "r"], &["r/a.yaml:", "key `growth_rate` is given twice"]);
}

#[test]
fn a_variant_spec_with_a_non_finite_length_is_refused_before_the_run() {
    let ws = aircraft_ws();
    let spec = ws.read("examples/specs/aircraft.yaml");
    ws.write("examples/specs/aircraft.yaml", &format!("{spec}  PhysicalLength: .inf\n"));
    refused(
        &ws,
        &["run", "pipelines/default.yaml"],
        &["examples/specs/aircraft.yaml", "`PhysicalLength: inf` must be a positive, finite length"],
    );
}
