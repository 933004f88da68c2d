//! The naive GCN baseline (Kipf & Welling): six graph convolutions
//! `H' = ReLU(D^-1/2 (A + I) D^-1/2 H W + b)` on the node features, then the same face
//! pooling (min | mean | max) and MLP as the main network. No T-Nets, no attention.

use super::layers::{face_pool, FacesT, GraphT, Linear, Mlp, Mode};
use super::model::ModelConfig;
use super::params::Params;
use super::Result;
use candle_core::Tensor;

pub struct GcnNet {
    convs: Vec<Linear>,
    head: Mlp,
}

impl GcnNet {
    pub fn new(p: &mut Params, c: &ModelConfig) -> Result<GcnNet> {
        let mut d = c.features.dim();
        let mut convs = Vec::new();
        for (i, &w) in c.gcn_dims.iter().enumerate() {
            convs.push(Linear::new(p, &format!("gcn{i}"), d, w)?);
            d = w;
        }
        let head = Mlp::new(p, "head", 3 * d, &c.head, c.classes)?;
        Ok(GcnNet { convs, head })
    }

    pub fn forward(&self, x: &Tensor, g: &GraphT, faces: &FacesT, _mode: &mut Mode) -> Result<(Tensor, Vec<Tensor>)> {
        let mut h = x.clone();
        for conv in &self.convs {
            let hw = conv.forward(&h)?;
            let msg = hw.index_select(&g.src, 0)?.broadcast_mul(&g.gcn_w)?;
            let d = hw.dim(1)?;
            h = Tensor::zeros((g.n, d), msg.dtype(), msg.device())?.index_add(&g.dst, &msg, 0)?.relu()?;
        }
        Ok((self.head.forward(&face_pool(&h, faces)?)?, vec![]))
    }
}
