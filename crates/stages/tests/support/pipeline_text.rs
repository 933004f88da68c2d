//! Reading and editing pipeline text in the `with:` argument tests: shared by
//! crates/stages/tests/stage_args.rs and the root's tests/stage_args.rs (each includes it
//! by `#[path]`).

use hangar_engine::pipeline::{self, error::PipelineError};
use std::path::{Path, PathBuf};

/// The repository's root: the nearest folder up from the including crate that holds
/// `pipelines/default.yaml`.
pub fn repo() -> PathBuf {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    let root = here.ancestors().find(|d| d.join("pipelines/default.yaml").is_file()).expect("the repository's root");
    root.canonicalize().unwrap()
}

pub fn default_yaml() -> String {
    std::fs::read_to_string(repo().join("pipelines/default.yaml")).unwrap()
}

/// Replaces the one occurrence of `from` in `text`.
pub fn edit(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "`{from}` must occur once");
    text.replacen(from, to, 1)
}

pub fn parse(source: &str) -> Result<pipeline::Pipeline, PipelineError> {
    pipeline::parse(source, Path::new("p.yaml"), "p.yaml".into(), &hangar_stages::registry())
}

/// 1-based line and column of the first `needle` in `text`.
pub fn position(text: &str, needle: &str) -> (usize, usize) {
    let at = text.find(needle).unwrap_or_else(|| panic!("no `{needle}`"));
    let line = text[..at].matches('\n').count() + 1;
    let column = at - text[..at].rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, column)
}
