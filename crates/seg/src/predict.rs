//! Prediction from a checkpoint directory: per-face class probabilities, and the files the
//! calibration, test and CAD-mapping stages read (formats in the module doc of `seg`).

use super::data::Graph;
use super::layers::{node_features, FacesT, GraphT, Mode};
use super::model::Model;
use super::params::Params;
use super::train::Checkpoint;
use super::{Result, SegError};
use candle_core::{DType, Device};
use hangar_geometry::mesh::TriMesh;
use hangar_util::part::Part;
use std::fmt::Write as _;
use std::path::Path;

pub struct Predictor {
    pub checkpoint: Checkpoint,
    model: Model,
    _params: Params,
    device: Device,
}

impl Predictor {
    /// Loads `config.json` and `model.safetensors` from `dir`.
    pub fn load(dir: &Path, device: &Device) -> Result<Predictor> {
        let cfg = std::fs::read(dir.join("config.json"))
            .map_err(|e| SegError(format!("{}: cannot read config.json: {e}", dir.display())))?;
        let checkpoint: Checkpoint =
            serde_json::from_slice(&cfg).map_err(|e| SegError(format!("{}/config.json: {e}", dir.display())))?;
        let mut params = Params::new(0, DType::F32, device.clone());
        let model = Model::new(&mut params, &checkpoint.model)?;
        params.load(&dir.join("model.safetensors"))?;
        Ok(Predictor { checkpoint, model, _params: params, device: device.clone() })
    }

    /// Softmax probabilities per face, `[faces][classes]`.
    pub fn probs(&self, g: &Graph) -> Result<Vec<Vec<f32>>> {
        if g.faces.is_empty() {
            return Ok(vec![]);
        }
        let gt = GraphT::new(g, DType::F32, &self.device)?;
        let x = node_features(self.checkpoint.model.features, &g.pos, &g.faces, DType::F32, &self.device)?;
        let ft = FacesT::new(g, None, &self.device)?;
        let (logits, _) = self.model.forward(&x, &g.pos, &gt, &ft, &mut Mode::eval())?;
        let p = candle_nn::ops::softmax(&logits, 1)?;
        Ok(p.to_vec2::<f32>()?)
    }
}

/// The top class of each face.
pub fn argmax(probs: &[Vec<f32>]) -> Vec<usize> {
    probs
        .iter()
        .map(|r| r.iter().enumerate().fold((0, f32::NEG_INFINITY), |b, (i, &v)| if v > b.1 { (i, v) } else { b }).0)
        .collect()
}

/// Top-1 accuracy over the labelled faces.
pub fn accuracy(g: &Graph, probs: &[Vec<f32>]) -> f64 {
    let pred = argmax(probs);
    let (mut c, mut t) = (0usize, 0usize);
    for (l, p) in g.labels.iter().zip(pred) {
        if *l >= 0 {
            t += 1;
            c += (*l as usize == p) as usize;
        }
    }
    c as f64 / t.max(1) as f64
}

/// Writes `<stem>.probs.csv`, `<stem>.labels.csv` and `<stem>.pred.obj` into `dir`.
pub fn write_prediction(g: &Graph, probs: &[Vec<f32>], dir: &Path, stem: &str) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut csv = String::with_capacity(probs.len() * 40);
    for row in probs {
        let cells: Vec<String> = row.iter().map(|p| format!("{p:.6e}")).collect();
        let _ = writeln!(csv, "{}", cells.join(","));
    }
    std::fs::write(dir.join(format!("{stem}.probs.csv")), csv)?;
    let mut labels = String::with_capacity(g.labels.len() * 3);
    for l in &g.labels {
        let _ = writeln!(labels, "{l}");
    }
    std::fs::write(dir.join(format!("{stem}.labels.csv")), labels)?;
    let pred = argmax(probs);
    let mesh = TriMesh {
        positions: g.pos.iter().map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]).collect(),
        triangles: g.faces.clone(),
        face_group: pred.iter().map(|&c| c as u32).collect(),
        groups: Part::NAMES.iter().map(|s| s.to_string()).collect(),
    };
    let mut obj = Vec::new();
    mesh.write_obj(&mut obj)?;
    std::fs::write(dir.join(format!("{stem}.pred.obj")), obj)?;
    Ok(())
}
