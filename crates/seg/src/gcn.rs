//! The naive GCN baseline (Kipf & Welling): graph convolutions
//! `H' = ReLU(D^-1/2 (A + I) D^-1/2 H W + b)` on the node features, no T-Nets, no attention,
//! no norms. Its readout ([`GcnReadout`]):
//!
//! ```text
//! vertex_sum: conv widths gcn_dims[..5], then a sixth conv -> classes (no ReLU): a node
//!             classifier; a face = the sum of its 3 vertices' scores, as the paper scores
//!             faces with its other vertex baselines (PointNet++, PointMLP)
//! face_pool:  six convs of widths gcn_dims, then the main network's face pooling
//!             (min | mean | max) and face MLP (checkpoints written before the readout had
//!             a name)
//! ```

use super::layers::{face_pool, FacesT, GraphT, Linear, Mlp, Mode};
use super::model::{GcnReadout, ModelConfig};
use super::params::Params;
use super::point_blocks::faces_from_vertices;
use super::{Result, SegError};
use candle_core::Tensor;

pub struct GcnNet {
    convs: Vec<Linear>,
    /// The face MLP of the `face_pool` readout; none for `vertex_sum`.
    head: Option<Mlp>,
}

impl GcnNet {
    pub fn new(p: &mut Params, c: &ModelConfig) -> Result<GcnNet> {
        let Some((_, hidden)) = c.gcn_dims.split_last() else {
            return Err(SegError("config.json: the GCN needs at least one layer width (`gcn_dims`)".into()));
        };
        let widths: Vec<usize> = match c.gcn_readout {
            GcnReadout::VertexSum => hidden.iter().copied().chain([c.classes]).collect(),
            GcnReadout::FacePool => c.gcn_dims.clone(),
        };
        let mut d = c.features.dim();
        let mut convs = Vec::new();
        for (i, &w) in widths.iter().enumerate() {
            convs.push(Linear::new(p, &format!("gcn{i}"), d, w)?);
            d = w;
        }
        let head = match c.gcn_readout {
            GcnReadout::VertexSum => None,
            GcnReadout::FacePool => Some(Mlp::new(p, "head", 3 * d, &c.head, c.classes)?),
        };
        Ok(GcnNet { convs, head })
    }

    pub fn forward(&self, x: &Tensor, g: &GraphT, faces: &FacesT, _mode: &mut Mode) -> Result<(Tensor, Vec<Tensor>)> {
        let mut h = x.clone();
        for (i, conv) in self.convs.iter().enumerate() {
            let hw = conv.forward(&h)?;
            let msg = hw.index_select(&g.src, 0)?.broadcast_mul(&g.gcn_w)?;
            let d = hw.dim(1)?;
            h = Tensor::zeros((g.n, d), msg.dtype(), msg.device())?.index_add(&g.dst, &msg, 0)?;
            // A node classifier's last layer gives the scores themselves.
            if self.head.is_some() || i + 1 < self.convs.len() {
                h = super::layers::relu(&h)?;
            }
        }
        let scores = match &self.head {
            None => faces_from_vertices(&h, faces)?,
            Some(head) => head.forward(&face_pool(&h, faces)?)?,
        };
        Ok((scores, vec![]))
    }
}

#[cfg(test)]
mod tests {
    use super::super::model::{GcnReadout, ModelConfig, ModelKind};
    use super::super::params::Params;
    use super::GcnNet;
    use candle_core::{DType, Device};

    fn shapes(c: &ModelConfig) -> Vec<(String, Vec<usize>)> {
        let mut p = Params::new(1, DType::F32, Device::Cpu);
        GcnNet::new(&mut p, c).unwrap();
        p.vars.iter().map(|(n, v)| (n.clone(), v.as_tensor().dims().to_vec())).collect()
    }

    #[test]
    fn the_presets_gcn_is_six_convolutions_ending_in_the_classes() {
        let c = ModelConfig::preset("cpu", ModelKind::Gcn).unwrap();
        assert_eq!(c.gcn_readout, GcnReadout::VertexSum);
        let s = shapes(&c);
        let weights: Vec<&Vec<usize>> = s.iter().filter(|(n, _)| n.ends_with(".w")).map(|(_, d)| d).collect();
        assert_eq!(weights.len(), 6, "{s:?}");
        assert!(s.iter().all(|(n, _)| n.starts_with("gcn")), "no face MLP: {s:?}");
        let dims: Vec<(usize, usize)> = weights.iter().map(|d| (d[0], d[1])).collect();
        let din = c.features.dim();
        assert_eq!(dims, [(din, 64), (64, 64), (64, 64), (64, 64), (64, 64), (64, 4)]);
    }

    #[test]
    fn a_checkpoint_without_the_readout_keeps_its_face_mlp() {
        let mut json = serde_json::to_value(ModelConfig::preset("small", ModelKind::Gcn).unwrap()).unwrap();
        json.as_object_mut().unwrap().remove("gcn_readout");
        let c: ModelConfig = serde_json::from_value(json).unwrap();
        assert_eq!(c.gcn_readout, GcnReadout::FacePool);
        let s = shapes(&c);
        assert!(s.iter().any(|(n, _)| n.starts_with("head.")), "{s:?}");
        assert_eq!(s.iter().filter(|(n, _)| n.starts_with("gcn") && n.ends_with(".w")).count(), 6);
    }
}
