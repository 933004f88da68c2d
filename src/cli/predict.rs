//! `hangar predict`: labels one mesh with a trained segmenter's checkpoint, writing the
//! predicted OBJ and the per-face probability and label CSVs.

use super::error::CliError;
use std::path::Path;

pub fn predict(checkpoint: &Path, mesh: &Path, out: &Path, device: &str) -> Result<i32, CliError> {
    let e = |m: String| CliError::new("predict", m);
    let device = hangar_seg::device::by_name(device).map_err(|x| e(format!("--device: {x}")))?;
    let p = hangar_seg::predict::Predictor::load(checkpoint, &device).map_err(|x| e(x.to_string()))?;
    let g = hangar_seg::data::load_graph(mesh, None).map_err(|x| e(x.to_string()))?;
    let probs = p.probs(&g).map_err(|x| e(x.to_string()))?;
    let stem = mesh.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "mesh".into());
    super::output::write_into(out, &[checkpoint, mesh], || {
        hangar_seg::predict::write_prediction(&g, &probs, out, &stem).map_err(|x| e(x.to_string()))
    })?;
    outln!("{} -> {}", mesh.display(), out.join(format!("{stem}.pred.obj")).display());
    Ok(0)
}
