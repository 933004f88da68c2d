//! No input makes the aircraft readers or the geometry builder panic: a deterministic
//! mutation fuzzer over real and bundled files (cargo-fuzz needs a nightly toolchain, which
//! this project cannot assume; this runs in every `cargo test`). The real `.vsp3` models in
//! ../shared/data are mutated as well when they are present.

use hangar_geometry::geom::build::{build, Tess};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;

/// xorshift64*: small, seeded, reproducible.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545F4914F6CDD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn mutate(src: &str, rng: &mut Rng) -> String {
    let mut s = src.to_string();
    for _ in 0..1 + rng.below(4) {
        let len = s.len().max(1);
        let at = rng.below(len);
        let at = (0..=at).rev().find(|&i| s.is_char_boundary(i)).unwrap_or(0);
        match rng.below(6) {
            0 => s.truncate(at),
            1 => {
                let end = (at + rng.below(400)).min(s.len());
                let end = (end..=s.len()).find(|&i| s.is_char_boundary(i)).unwrap_or(s.len());
                s.replace_range(at..end, "");
            }
            2 => s.insert_str(at, ["<", ">", "\"", "</Geom>", "<XSec>", "&", "\u{0}"][rng.below(7)]),
            3 => {
                // A numeric value turned into something hostile.
                if let Some(i) = s[at..].find("Value=\"") {
                    let start = at + i + 7;
                    if let Some(j) = s[start..].find('"') {
                        let bad = ["nan", "inf", "-1e308", "1e308", "abc", "", "-0", "1e-320"][rng.below(8)];
                        s.replace_range(start..start + j, bad);
                    }
                }
            }
            4 => {
                if let Some(i) = s[at..].find("<Type>") {
                    let start = at + i + 6;
                    if let Some(j) = s[start..].find('<') {
                        s.replace_range(start..start + j, ["99", "-5", "3", "12", "x"][rng.below(5)]);
                    }
                }
            }
            _ => {
                let bytes = unsafe_free_flip(&s, at);
                s = bytes;
            }
        }
    }
    s
}

fn unsafe_free_flip(s: &str, at: usize) -> String {
    let mut out: Vec<char> = s.chars().collect();
    if !out.is_empty() {
        let i = at % out.len();
        out[i] = ['x', '0', '-', ' ', '\n', '/'][i % 6];
    }
    out.into_iter().collect()
}

fn exercise_vsp3(src: &str) {
    if let Ok(v) = hangar_geometry::geom::vsp3::parse(src, "fuzz") {
        let b = build(&v.model, &Tess::density(0.2));
        let _ = b.mesh().check();
    }
}

fn exercise_yaml(src: &str) {
    if let Ok(m) = hangar_geometry::geom::yaml::parse(src, "fuzz.yaml") {
        let b = build(&m, &Tess::density(0.2));
        let _ = b.mesh().check();
    }
}

#[test]
fn mutated_aircraft_files_never_panic() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut sources: Vec<(String, String, bool)> = Vec::new();
    for name in ["fl52.vsp3", "A-10.vsp3"] {
        let p = root.join("../shared/data/autosurf-base").join(name);
        if let Ok(s) = std::fs::read_to_string(&p) {
            sources.push((name.into(), s, true));
        }
    }
    for name in ["airliner.yaml", "canard.yaml"] {
        let s = std::fs::read_to_string(root.join("examples/aircraft").join(name)).unwrap();
        sources.push((name.into(), s, false));
    }
    let mut rng = Rng(0x5EED_1234_ABCD_0001);
    let iterations = 120;
    for (name, src, is_vsp3) in &sources {
        for k in 0..iterations {
            let m = mutate(src, &mut rng);
            let r = catch_unwind(AssertUnwindSafe(|| if *is_vsp3 { exercise_vsp3(&m) } else { exercise_yaml(&m) }));
            if r.is_err() {
                let out = std::env::temp_dir().join(format!("hangar-fuzz-{name}-{k}"));
                let _ = std::fs::write(&out, &m);
                panic!("{name} mutation {k} panicked; input saved to {}", out.display());
            }
        }
    }
    // Plain garbage as well.
    for g in [
        "",
        "<",
        "<Vsp_Geometry>",
        "<Vsp_Geometry><Vehicle><Geom></Geom></Vehicle></Vsp_Geometry>",
        "geoms: 3",
        "geoms: [{}]",
    ] {
        exercise_vsp3(g);
        exercise_yaml(g);
    }
}
