//! The aircraft geometry kernel: the parameter tree of a model, the `.vsp3` reader,
//! cross-section curves, placement, lofting and tessellation. Knows no pipeline.

pub mod build;
pub mod curves;
pub mod iges;
pub mod model;
mod shapes;
mod tip_cap;
pub mod vsp3;
pub mod xform;
pub mod xml;
pub mod yaml;

use std::path::Path;

/// Why an aircraft file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum GeomError {
    #[error(transparent)]
    Vsp3(#[from] vsp3::Vsp3Error),
    /// A YAML aircraft that does not parse or validate (the message starts with its place).
    #[error("{0}")]
    Yaml(String),
    #[error("{file}: {message}")]
    Read { file: String, message: String },
    #[error("{file}: not an aircraft file (expected .vsp3, .yaml or .yml)")]
    UnknownFormat { file: String },
}

impl hangar_util::hint::Hint for GeomError {
    fn hint(&self) -> Option<String> {
        match self {
            GeomError::UnknownFormat { .. } => Some("export the model from OpenVSP as .vsp3, or write it in Hangar's YAML format (examples/aircraft/ has four to copy)".into()),
            _ => None,
        }
    }
}

/// Reads an aircraft: `.vsp3` (OpenVSP) or `.yaml`/`.yml` (Hangar's format).
pub fn load(path: &Path) -> Result<model::Model, GeomError> {
    let file = || path.display().to_string();
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("vsp3") => Ok(vsp3::read(path)?.model),
        Some("yaml") | Some("yml") => {
            let src = hangar_util::text::read_text(path)
                .map_err(|e| GeomError::Read { file: file(), message: e.to_string() })?;
            yaml::parse(&src, &file()).map_err(GeomError::Yaml)
        }
        _ => Err(GeomError::UnknownFormat { file: file() }),
    }
}
