//! Property-based fuzzing of every reader of user text (issue 15): the pipeline loader, the
//! `.vsp3` reader, the YAML aircraft reader, the rules expression parser (and rule sets),
//! and the conformal CSV reader get random and mutated inputs seeded from the real files
//! (examples/, pipelines/, ../shared/data/autosurf-base). Each case must return (Ok or Err)
//! without a panic, within a time bound, on a thread with the default 2 MiB stack: deep
//! nesting has to be an error, not a stack overflow. A model a reader accepts is also built
//! and written: the OBJ writer may refuse it, but never writes a non-finite coordinate.
//!
//! proptest drives it with a fixed seed (deterministic runs, shrinking of a failing input).
//! `HANGAR_FUZZ_CASES` sets the cases per target (default 2000: about 20 s in all in a
//! debug build on 2 cores); `HANGAR_FUZZ_SEED` another seed for longer local runs.

use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config, RngAlgorithm, RngSeed, TestCaseError, TestRunner};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Slowest acceptable case (debug build): a hang or a quadratic blow-up fails the test.
const CASE_LIMIT: Duration = Duration::from_secs(10);
/// Cases slower than this are reported (and saved under `HANGAR_FUZZ_SAVE`, a folder).
const SLOW: Duration = Duration::from_secs(1);

fn cases() -> u32 {
    std::env::var("HANGAR_FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(2000)
}

fn runner() -> TestRunner {
    let seed = std::env::var("HANGAR_FUZZ_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0x4841_4e47_4152);
    TestRunner::new(Config {
        cases: cases(),
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(seed),
        failure_persistence: None,
        max_shrink_iters: 64,
        ..Config::default()
    })
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn read_all(dir: &Path, ext: &str) -> Vec<String> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| rd.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == ext)).collect())
        .unwrap_or_default();
    files.sort();
    files.iter().filter_map(|p| std::fs::read_to_string(p).ok()).collect()
}

/// Text pieces that break parsers: structure, nesting openers, hostile numbers, odd bytes.
const TOKENS: &[&str] = &[
    "[",
    "]",
    "{",
    "}",
    ":",
    ": ",
    "- ",
    ",",
    "\n",
    "\n  ",
    "\t",
    "\"",
    "'",
    "#",
    "&a ",
    "*a",
    "!!str ",
    "? ",
    "|\n",
    "<",
    ">",
    "</",
    "<a>",
    "</a>",
    "<Geom>",
    "</Geom>",
    "<XSec>",
    "&amp;",
    "&#0;",
    "<![CDATA[",
    "]]>",
    "(",
    ")",
    "-",
    "+",
    "*",
    "^",
    "/",
    "sqrt(",
    "min(",
    "${",
    "${params.",
    "${item}",
    "}}",
    "NaN",
    "nan",
    ".nan",
    ".inf",
    "-.inf",
    "inf",
    "1e999",
    "1e308",
    "-1e308",
    "1e-320",
    "-0",
    "0",
    "99999999999999999999",
    "abc",
    "\u{0}",
    "\u{feff}",
    "é",
    "\u{10ffff}",
];

/// Openers repeated many times: the deep-nesting cases.
const NESTERS: &[&str] = &["[", "{a: ", "- ", "<a>", "(", "-", "abs(", "[[", "<a><b>"];

#[derive(Debug, Clone)]
enum Mutation {
    Truncate(Index),
    Delete(Index, usize),
    Insert(Index, usize),
    /// A nesting opener repeated `count` times (up to 100,000).
    Nest(Index, usize, usize),
    /// The next number after the position replaced by a hostile one.
    Number(Index, usize),
    /// A copy of a slice inserted at another place.
    Splice(Index, Index, usize),
    Byte(Index, u8),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        any::<Index>().prop_map(Mutation::Truncate),
        (any::<Index>(), 1usize..400).prop_map(|(i, n)| Mutation::Delete(i, n)),
        (any::<Index>(), 0..TOKENS.len()).prop_map(|(i, t)| Mutation::Insert(i, t)),
        (any::<Index>(), 0..NESTERS.len(), prop_oneof![1usize..300, 1000usize..100_000])
            .prop_map(|(i, t, n)| Mutation::Nest(i, t, n)),
        (any::<Index>(), 0..TOKENS.len()).prop_map(|(i, t)| Mutation::Number(i, t)),
        (any::<Index>(), any::<Index>(), 1usize..2000).prop_map(|(a, b, n)| Mutation::Splice(a, b, n)),
        (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::Byte(i, b)),
    ]
}

/// The largest char boundary at or before `i`.
fn floor(s: &str, i: usize) -> usize {
    (0..=i.min(s.len())).rev().find(|&j| s.is_char_boundary(j)).unwrap_or(0)
}

fn apply(src: &str, muts: &[Mutation]) -> String {
    let mut s = src.to_string();
    for m in muts {
        let at = |i: &Index, s: &str| floor(s, i.index(s.len() + 1));
        match m {
            Mutation::Truncate(i) => {
                let a = at(i, &s);
                s.truncate(a);
            }
            Mutation::Delete(i, n) => {
                let a = at(i, &s);
                let b = floor(&s, a + n);
                s.replace_range(a..b, "");
            }
            Mutation::Insert(i, t) => {
                let a = at(i, &s);
                s.insert_str(a, TOKENS[*t]);
            }
            Mutation::Nest(i, t, n) => {
                let a = at(i, &s);
                s.insert_str(a, &NESTERS[*t].repeat(*n));
            }
            Mutation::Number(i, t) => {
                let a = at(i, &s);
                if let Some(k) = s[a..].find(|c: char| c.is_ascii_digit()) {
                    let start = a + k;
                    let len = s[start..].find(|c: char| !(c.is_ascii_digit() || c == '.' || c == 'e')).unwrap_or(0);
                    s.replace_range(start..start + len.max(1), TOKENS[*t]);
                }
            }
            Mutation::Splice(from, to, n) => {
                let a = at(from, &s);
                let b = floor(&s, a + n);
                let piece = s[a..b].to_string();
                let c = at(to, &s);
                s.insert_str(c, &piece);
            }
            Mutation::Byte(i, b) => {
                let a = at(i, &s);
                let c = char::from(*b);
                let end = s[a..].chars().next().map(|ch| a + ch.len_utf8()).unwrap_or(a);
                s.replace_range(a..end, &c.to_string());
            }
        }
    }
    s
}

/// An input: a mutated seed, or plain random text (bytes mapped to chars).
fn input(seeds: Vec<String>) -> impl Strategy<Value = String> {
    let n = seeds.len();
    prop_oneof![
        8 => (0..n, prop::collection::vec(mutation(), 1..5)).prop_map(move |(i, m)| apply(&seeds[i], &m)),
        1 => prop::collection::vec(any::<u8>(), 0..600).prop_map(|b| b.into_iter().map(char::from).collect()),
        1 => prop::collection::vec(0..TOKENS.len(), 0..80).prop_map(|t| t.into_iter().map(|i| TOKENS[i]).collect()),
    ]
}

/// Runs `f` on a fresh thread with the default 2 MiB stack: Err on a panic or past the
/// time limit (the thread is then left behind; the test fails anyway).
fn bounded(what: &str, text: &str, f: fn(&str)) -> Result<(), TestCaseError> {
    let (tx, rx) = mpsc::channel();
    let owned = text.to_string();
    let started = Instant::now();
    std::thread::Builder::new()
        .name(format!("fuzz-{what}"))
        .stack_size(2 << 20)
        .spawn(move || {
            let r = std::panic::catch_unwind(|| f(&owned));
            let _ = tx.send(r.is_ok());
        })
        .expect("spawn");
    let head: String = text.chars().take(300).collect();
    let r = rx.recv_timeout(CASE_LIMIT);
    if started.elapsed() > SLOW {
        eprintln!("{what}: slow case ({:.1?}), {} bytes: {head:?}", started.elapsed(), text.len());
        if let Ok(dir) = std::env::var("HANGAR_FUZZ_SAVE") {
            let _ = std::fs::write(Path::new(&dir).join(format!("slow-{}.txt", text.len())), text);
        }
    }
    match r {
        Ok(true) => Ok(()),
        Ok(false) | Err(mpsc::RecvTimeoutError::Disconnected) => {
            Err(TestCaseError::fail(format!("{what} panicked on an input of {} bytes starting {head:?}", text.len())))
        }
        Err(mpsc::RecvTimeoutError::Timeout) => Err(TestCaseError::fail(format!(
            "{what} took over {:?} ({:?}) on an input of {} bytes starting {head:?}",
            CASE_LIMIT,
            started.elapsed(),
            text.len()
        ))),
    }
}

fn fuzz(what: &str, seeds: Vec<String>, f: fn(&str)) {
    assert!(!seeds.is_empty(), "{what}: no seed inputs");
    // The seeds themselves first.
    for s in &seeds {
        bounded(what, s, f).unwrap_or_else(|e| panic!("{e}"));
    }
    let t = Instant::now();
    let r = runner().run(&input(seeds), |s| bounded(what, &s, f));
    eprintln!("{what}: {} cases in {:.1?}", cases(), t.elapsed());
    if let Err(e) = r {
        panic!("{what}: {e}");
    }
}

/// A model a reader accepted: built coarsely and written; a non-finite vertex must be a
/// writer error, never bytes.
fn build_and_write(m: &hangar::geom::model::Model) {
    let b = hangar::geom::build::build(m, &hangar::geom::build::Tess::density(0.2));
    let mesh = b.mesh();
    let mut out = Vec::new();
    match mesh.write_obj(&mut out) {
        Ok(()) => {
            let text = String::from_utf8(out).unwrap();
            for line in text.lines().filter(|l| l.starts_with("v ")) {
                let finite = line[2..].split(' ').all(|x| x.parse::<f64>().is_ok_and(f64::is_finite));
                assert!(finite, "a non-finite coordinate was written: {line}");
            }
        }
        Err(e) => assert!(mesh.first_non_finite().is_some(), "only non-finite meshes are refused: {e}"),
    }
}

#[test]
fn fuzz_pipeline_loader() {
    let mut seeds = read_all(&root().join("pipelines"), "yaml");
    seeds.push("stages:\n  a:\n    run: echo ${params.x} > ${out}\n    outs: [o.txt]\nparams: { x: 1 }\n".into());
    fuzz("pipeline", seeds, |s| {
        let registry = hangar::stages::registry();
        let _ = hangar::pipeline::parse(s, Path::new("fuzz.yaml"), "fuzz.yaml".into(), &registry);
    });
}

#[test]
fn fuzz_vsp3_reader() {
    let base = root().join("../shared/data/autosurf-base");
    let mut seeds: Vec<String> =
        ["fl52.vsp3", "A-10.vsp3"].iter().filter_map(|n| std::fs::read_to_string(base.join(n)).ok()).collect();
    // Without the reference data: a small model of the subset.
    seeds.push(
        "<Vsp_Geometry><Vehicle><Geom><ParmContainer><ID>G</ID><Name>b</Name><XForm><X_Rel_Location Value=\"1\"/>\
         <Y_Rel_Location Value=\"0\"/><Z_Rel_Location Value=\"0\"/></XForm><Design><Length Value=\"10\"/></Design>\
         </ParmContainer><GeomBase><TypeName>Pod</TypeName></GeomBase></Geom></Vehicle></Vsp_Geometry>"
            .into(),
    );
    fuzz("vsp3", seeds, |s| {
        if let Ok(v) = hangar::geom::vsp3::parse(s, "fuzz") {
            build_and_write(&v.model);
        }
    });
}

#[test]
fn fuzz_yaml_aircraft_reader() {
    fuzz("yaml aircraft", read_all(&root().join("examples/aircraft"), "yaml"), |s| {
        if let Ok(m) = hangar::geom::yaml::parse(s, "fuzz.yaml") {
            build_and_write(&m);
        }
    });
}

#[test]
fn fuzz_rules_expressions_and_rule_sets() {
    let sets = read_all(&root().join("examples/rules"), "yaml");
    // The expressions of the bundled rule sets, and the files themselves.
    let mut exprs: Vec<String> = sets
        .iter()
        .flat_map(|s| s.lines())
        .filter_map(|l| l.split_once(": ").map(|(_, v)| v.trim().trim_matches('"').to_string()))
        .filter(|v| v.chars().any(|c| "+-*/^(".contains(c)))
        .collect();
    exprs.push("max(1e-6, min(2, sqrt(2) ^ -2 ^ 0.5)) / (1 - -1)".into());
    fuzz("expression", exprs, |s| {
        if let Ok(e) = hangar::rules::expr::parse(s) {
            let vars: indexmap::IndexMap<String, f64> = e.variables().into_iter().map(|(n, _)| (n, 1.5)).collect();
            if let Ok(v) = e.eval(&vars) {
                assert!(v.is_finite(), "evaluation gave {v}");
            }
        }
    });
    fuzz("rule set", sets, |s| {
        if let Ok(set) = hangar::rules::db::parse_rule_set(s, "fuzz.yaml") {
            let _ = set.check();
        }
    });
}

#[test]
fn fuzz_conformal_csv_reader() {
    let seeds = vec![
        "p0,p1,p2\n0.2,0.3,0.5\n0.1,0.1,0.8\n\n1,0,0\n".to_string(),
        "2.500000000000000000e-01 7.500000000000000000e-01\n5.0e-01 5.0e-01\n".to_string(),
        "label\n0\n2\n1.000000000000000000e+00\n".to_string(),
        "\u{feff}0,1\r\n1,0\r\n".to_string(),
    ];
    fuzz("conformal csv", seeds, |s| {
        let p = Path::new("fuzz.csv");
        let probs = hangar::conformal::csv::parse_probs(s, p);
        let labels = hangar::conformal::csv::parse_labels(s, p);
        if let (Ok(probs), Ok(labels)) = (probs, labels) {
            let n = probs.len().min(labels.len());
            let _ = hangar::conformal::calibrate(&probs[..n], &labels[..n], &Default::default());
        }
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
    let registry = hangar::stages::registry();
    runner
        .run(&out, |out| {
            let src = format!(
                "params: {{ d: build }}\ninputs:\n  i: {{ glob: \"in/*.txt\" }}\nstages:\n  s:\n    foreach: i\n    run: echo > ${{out}}\n    outs: [{}]\n",
                serde_json::to_string(&out).unwrap()
            );
            let Ok(p) = hangar::pipeline::parse(&src, Path::new("p.yaml"), "p.yaml".into(), &registry) else {
                return Ok(());
            };
            // Accepted: its literal pieces stay clear of them all (a reference that names
            // `.git` at run time is refused when its job's outputs are placed).
            let text: String = p.stages[0].outs[0]
                .parts
                .iter()
                .map(|part| match part {
                    hangar::pipeline::template::Part::Lit(s) => s.clone(),
                    hangar::pipeline::template::Part::Var(_) => "a".to_string(),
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
