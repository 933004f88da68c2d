//! The paper's segmentation network: priming (ResP blocks with a T-Net), mesh analysis
//! (GAT layers), post-processing (ResP blocks with a T-Net), face pooling and an MLP.
//!
//! ```text
//! features [N,k] -> T-Net(k) -> Dense(k -> embed) -> ResP x2 -> T-Net(embed)
//!   -> GAT(heads x gat_dims[0]) -> ... -> GAT(heads x gat_dims[3])      (ELU, dropout)
//!   -> Dense(heads*gat_dims[-1] -> post) -> ResP x2 -> T-Net(post)
//!   -> per face [min | mean | max] of its 3 vertices [F, 3 post] -> MLP(head) -> 4 scores
//! ```
//!
//! Where the paper leaves freedom: its figure puts a T-Net residual at each layer; here one
//! T-Net closes each module (input, priming, post-processing), since a k x k T-Net on the
//! 512- or 1024-wide GAT output would need a dense layer of 10^8 weights. Normalisation is
//! a per-node layer norm (PointMLP uses batch norm; one mesh is one batch here).

use super::layers::{face_pool, Dense, FacesT, Gat, GraphT, Mlp, Mode, ResP, TNet};
use super::model::ModelConfig;
use super::params::Params;
use super::Result;
use candle_core::Tensor;

pub struct GatNet {
    tnet_in: TNet,
    embed: Dense,
    prime: Vec<ResP>,
    tnet_prime: TNet,
    gats: Vec<Gat>,
    proj: Dense,
    post: Vec<ResP>,
    tnet_post: TNet,
    head: Mlp,
}

impl GatNet {
    pub fn new(p: &mut Params, c: &ModelConfig) -> Result<GatNet> {
        let k = c.features.dim();
        let tnet_in = TNet::new(p, "tnet_in", k, c.tnet)?;
        let embed = Dense::new(p, "embed", k, c.embed)?;
        let prime = (0..2).map(|i| ResP::new(p, &format!("prime{i}"), c.embed)).collect::<Result<_>>()?;
        let tnet_prime = TNet::new(p, "tnet_prime", c.embed, c.tnet)?;
        let mut gats = Vec::new();
        let mut d = c.embed;
        for (i, &f) in c.gat_dims.iter().enumerate() {
            let g = Gat::new(p, &format!("gat{i}"), d, c.heads, f, c.dropout)?;
            d = g.out_dim();
            gats.push(g);
        }
        let proj = Dense::new(p, "proj", d, c.post)?;
        let post = (0..2).map(|i| ResP::new(p, &format!("post{i}"), c.post)).collect::<Result<_>>()?;
        let tnet_post = TNet::new(p, "tnet_post", c.post, c.tnet)?;
        let head = Mlp::new(p, "head", 3 * c.post, &c.head, c.classes)?;
        Ok(GatNet { tnet_in, embed, prime, tnet_prime, gats, proj, post, tnet_post, head })
    }

    /// Face scores `[F, classes]` and the T-Net matrices.
    pub fn forward(&self, x: &Tensor, g: &GraphT, faces: &FacesT, mode: &mut Mode) -> Result<(Tensor, Vec<Tensor>)> {
        let (h, a0) = self.tnet_in.forward(x)?;
        let mut h = self.embed.forward(&h)?;
        for b in &self.prime {
            h = b.forward(&h)?;
        }
        let (mut h, a1) = self.tnet_prime.forward(&h)?;
        for l in &self.gats {
            h = l.forward(&h, g, mode)?;
        }
        let mut h = self.proj.forward(&h)?;
        for b in &self.post {
            h = b.forward(&h)?;
        }
        let (h, a2) = self.tnet_post.forward(&h)?;
        let scores = self.head.forward(&face_pool(&h, faces)?)?;
        Ok((scores, vec![a0, a1, a2]))
    }
}
