//! The small labelled data set the segmenter's tests train on, made from the bundled
//! aircraft: shared by crates/seg/tests/training.rs and crates/stages/tests/seg_kinds.rs
//! (each includes it by `#[path]`).

use hangar_geometry::geom::build::Tess;
use hangar_geometry::variants::{self, spec};
use std::path::Path;
use std::sync::OnceLock;

const AIRCRAFT: [&str; 4] = ["airliner", "fighter", "turboprop", "canard"];

/// `count + 1` low-density variants of every bundled aircraft, written once per test run
/// into a temporary workspace: `build/variants/<a>/<a>-vNNN.obj`.
pub fn workspace() -> &'static (tempfile::TempDir, Vec<String>) {
    static WS: OnceLock<(tempfile::TempDir, Vec<String>)> = OnceLock::new();
    WS.get_or_init(|| {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let ws = tempfile::tempdir().unwrap();
        let entries = spec::read(&root.join("examples/specs/aircraft.yaml")).unwrap();
        let mut rel = Vec::new();
        for a in AIRCRAFT {
            let path = root.join(format!("examples/aircraft/{a}.yaml"));
            let entry = spec::for_aircraft(&entries, &path).unwrap();
            let dir = ws.path().join(format!("build/variants/{a}"));
            let written = variants::run(&path, entry, 2, 3, &Tess::density(0.25), &dir).unwrap();
            rel.extend(written.iter().map(|w| format!("build/variants/{a}/{}", w.mesh)));
        }
        (ws, rel)
    })
}
