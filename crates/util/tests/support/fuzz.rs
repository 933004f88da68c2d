//! The harness of the property-based fuzzers of every reader of user text (issue 15), shared
//! by the crates that own the readers (`crates/{geometry,cad,stages}/tests/fuzz.rs` include
//! this file with `#[path]`): random and mutated inputs seeded from the real files
//! (examples/, pipelines/, ../shared/data/autosurf-base). Each case must return (Ok or Err)
//! without a panic, within a time bound, on a thread with the default 2 MiB stack: deep
//! nesting has to be an error, not a stack overflow.
//!
//! proptest drives it with a fixed seed (deterministic runs, shrinking of a failing input).
//! `HANGAR_FUZZ_CASES` sets the cases per target (default 2000: about 20 s for all targets
//! in a debug build on 2 cores); `HANGAR_FUZZ_SEED` another seed for longer local runs.

use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config, RngAlgorithm, RngSeed, TestCaseError, TestRunner};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Slowest acceptable case (debug build): a hang or a quadratic blow-up fails the test.
pub const CASE_LIMIT: Duration = Duration::from_secs(10);
/// Cases slower than this are reported (and saved under `HANGAR_FUZZ_SAVE`, a folder).
const SLOW: Duration = Duration::from_secs(1);

pub fn cases() -> u32 {
    std::env::var("HANGAR_FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(2000)
}

pub fn runner() -> TestRunner {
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

/// The workspace root: every including crate sits two levels below it.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The text of every `*.ext` file in `dir`, by name (none when `dir` is absent).
pub fn read_all(dir: &Path, ext: &str) -> Vec<String> {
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

/// `f` on each seed, then on [`cases`] inputs drawn from them by the fixed-seed runner;
/// panics with the first failure (shrunk).
pub fn fuzz(what: &str, seeds: Vec<String>, f: fn(&str)) {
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
