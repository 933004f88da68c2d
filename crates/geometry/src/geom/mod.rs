//! The aircraft geometry kernel: the parameter tree of a model, the `.vsp3` reader,
//! cross-section curves, placement, lofting and tessellation. Knows no pipeline.

pub mod build;
pub mod curves;
pub mod iges;
pub mod model;
pub mod vsp3;
pub mod xform;
pub mod xml;
pub mod yaml;

use std::path::Path;

/// Reads an aircraft: `.vsp3` (OpenVSP) or `.yaml`/`.yml` (Hangar's format).
pub fn load(path: &Path) -> Result<model::Model, String> {
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("vsp3") => vsp3::read(path).map(|v| v.model).map_err(|e| e.to_string()),
        Some("yaml") | Some("yml") => {
            let src = hangar_util::text::read_text(path).map_err(|e| format!("{}: {e}", path.display()))?;
            yaml::parse(&src, &path.display().to_string())
        }
        _ => Err(format!("{}: not an aircraft file (expected .vsp3, .yaml or .yml)", path.display())),
    }
}
