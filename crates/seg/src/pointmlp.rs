//! PointMLP segmentation (Ma et al. 2022) on a mesh's vertices: an embedding, stages of
//! k-NN grouping with the geometric affine module and residual point blocks, a decoder of
//! 3-NN interpolation back to every vertex, a global context, a per-vertex head; a face
//! scores the sum of its vertices' scores.
//!
//! ```text
//! embed:   Dense(k -> embed)                                                    [N, E]
//! stage s: m_s anchors by FPS of the level below; each anchor's K nearest (xyz);
//!          d = f_j - f_anchor; d' = alpha * d / (std(d) + 1e-5) + beta   (std over all of d)
//!          [d', f_anchor] -> Dense(-> C_s) -> pre ResP blocks -> max over K
//!          -> pos ResP blocks                                                    [m_s, C_s]
//! decoder: from the last stage down, 3-NN interpolation onto the level below,
//!          [f_below, interpolated] -> Dense(-> D_i) -> ResP blocks (level 0: the embedding)
//! global:  per stage Dense(C_s -> G) then max over its points; concatenated, Linear, ReLU
//! head:    ContextDense(decoded; global) -> head, dropout, Linear -> classes per vertex
//! ```
//!
//! The `paper` preset is the authors' elite configuration (embedding 32, widths x2 x2 x2 x1,
//! pre/pos blocks 1 1 2 1, 24 neighbours, residual expansion 0.25, anchors halved each
//! stage from 1024) with a decoder like their part-segmentation model's; `cpu` halves the
//! encoder's widths and keeps the full-resolution path (the embedding and the decoder's
//! last two levels) at theirs: at half width there PointMLP fit its training meshes worst
//! of the five models (docs/autosurf-cpu.md). Not as the authors, since one mesh is one
//! batch of the norms: the global context's last map has no norm (a norm over one row is
//! zero), and the context enters the head after its norm ([`ContextDense`]) rather than
//! beside every vertex's features, where the norm would remove it. The PyTorch twin is
//! `benches/point_twins.py`.

use super::layers::{dropout_mask, Dense, Linear, Mode, ResP};
use super::params::Params;
use super::point_blocks::{gather, group_max, interpolate, ContextDense};
use super::point_ops::{farthest_points, knn, pick, three_nn};
use super::{Result, SegError};
use candle_core::{DType, Tensor};
use serde::{Deserialize, Serialize};

/// One encoder stage.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PointMlpStage {
    /// Anchors sampled (at most the level below's points).
    pub centres: usize,
    pub neighbours: usize,
    pub width: usize,
    /// Residual blocks on each grouped point (before the max) and on each anchor (after).
    pub pre_blocks: usize,
    pub pos_blocks: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PointMlpConfig {
    pub embed: usize,
    pub stages: Vec<PointMlpStage>,
    /// A residual block's hidden width is its width times this.
    pub res_expansion: f64,
    /// Decoder widths, coarse to fine (one per stage).
    pub decoder: Vec<usize>,
    pub decoder_blocks: usize,
    /// Width of the global context.
    pub global: usize,
    pub head: usize,
    pub dropout: f64,
}

impl PointMlpConfig {
    pub fn preset(name: &str) -> Option<PointMlpConfig> {
        let st = |centres, neighbours, width, pre_blocks, pos_blocks| PointMlpStage {
            centres,
            neighbours,
            width,
            pre_blocks,
            pos_blocks,
        };
        let elite = |e: usize, k| {
            vec![st(512, k, 2 * e, 1, 1), st(256, k, 4 * e, 1, 1), st(128, k, 8 * e, 2, 2), st(64, k, 8 * e, 1, 1)]
        };
        let c = |embed, stages, res_expansion, decoder: &[usize], global, head| PointMlpConfig {
            embed,
            stages,
            res_expansion,
            decoder: decoder.to_vec(),
            decoder_blocks: 1,
            global,
            head,
            dropout: 0.5,
        };
        Some(match name {
            "paper" => c(32, elite(32, 24), 0.25, &[256, 128, 64, 64], 64, 128),
            "cpu" => c(32, elite(16, 24), 0.25, &[128, 64, 64, 64], 32, 64),
            "small" => c(8, vec![st(64, 8, 16, 1, 1), st(16, 8, 32, 1, 1)], 0.5, &[16, 16], 8, 16),
            _ => return None,
        })
    }
}

/// One encoder stage's layers.
struct Stage {
    alpha: Tensor,
    beta: Tensor,
    transfer: Dense,
    pre: Vec<ResP>,
    pos: Vec<ResP>,
    global: Dense,
}

/// One decoder step's layers.
struct Up {
    fuse: Dense,
    blocks: Vec<ResP>,
}

pub struct PointMlp {
    cfg: PointMlpConfig,
    embed: Dense,
    stages: Vec<Stage>,
    ups: Vec<Up>,
    global: Linear,
    head: ContextDense,
    out: Linear,
}

fn blocks(p: &mut Params, name: &str, n: usize, dim: usize, expansion: f64) -> Result<Vec<ResP>> {
    let hidden = ((dim as f64 * expansion).round() as usize).max(1);
    (0..n).map(|i| ResP::with_hidden(p, &format!("{name}{i}"), dim, hidden)).collect()
}

impl PointMlp {
    pub fn new(p: &mut Params, cfg: &PointMlpConfig, features: usize, classes: usize) -> Result<PointMlp> {
        if cfg.decoder.len() != cfg.stages.len() {
            return Err(SegError(format!(
                "pointmlp: {} decoder widths for {} stages (one each is needed)",
                cfg.decoder.len(),
                cfg.stages.len()
            )));
        }
        let embed = Dense::new(p, "embed", features, cfg.embed)?;
        let mut dims = vec![cfg.embed];
        let mut stages = Vec::new();
        for (i, s) in cfg.stages.iter().enumerate() {
            let d = dims[i];
            stages.push(p.scoped(&format!("stage{i}"), |p| {
                Ok(Stage {
                    alpha: p.constant("alpha", &[d], 1.0)?,
                    beta: p.constant("beta", &[d], 0.0)?,
                    transfer: Dense::new(p, "transfer", 2 * d, s.width)?,
                    pre: blocks(p, "pre", s.pre_blocks, s.width, cfg.res_expansion)?,
                    pos: blocks(p, "pos", s.pos_blocks, s.width, cfg.res_expansion)?,
                    global: Dense::new(p, "global", s.width, cfg.global)?,
                })
            })?);
            dims.push(s.width);
        }
        let mut coarse = dims[dims.len() - 1];
        let mut ups = Vec::new();
        for (i, &w) in cfg.decoder.iter().enumerate() {
            let skip = dims[dims.len() - 2 - i];
            ups.push(p.scoped(&format!("up{i}"), |p| {
                Ok(Up {
                    fuse: Dense::new(p, "fuse", skip + coarse, w)?,
                    blocks: blocks(p, "block", cfg.decoder_blocks, w, cfg.res_expansion)?,
                })
            })?);
            coarse = w;
        }
        let global = Linear::new(p, "global", cfg.global * cfg.stages.len(), cfg.global)?;
        let head = ContextDense::new(p, "head", coarse, cfg.global, cfg.head)?;
        let out = Linear::new(p, "out", cfg.head, classes)?;
        Ok(PointMlp { cfg: cfg.clone(), embed, stages, ups, global, head, out })
    }

    /// The geometric affine module and the stage's blocks on the level below's features.
    fn stage(&self, s: &Stage, k: usize, f: &Tensor, anchors: &[u32], members: &[u32]) -> Result<Tensor> {
        let centre: Vec<u32> = anchors.iter().flat_map(|&a| std::iter::repeat_n(a, k)).collect();
        let anchor = gather(f, &centre)?;
        let d = (gather(f, members)? - &anchor)?;
        // The spread of d over all its entries (unbiased), summed in f64: an f32 sum over
        // 10^5 entries is off by 1e-4, which moves the scores by 1e-3.
        let n = d.elem_count();
        let wide = d.to_dtype(DType::F64)?;
        let dev = wide.broadcast_sub(&wide.mean_all()?.reshape((1, 1))?)?;
        let std = (dev.sqr()?.sum_all()? / (n.max(2) - 1) as f64)?.sqrt()?.to_dtype(d.dtype())?;
        let d = d.broadcast_div(&(std + 1e-5)?.reshape((1, 1))?)?;
        let d = d.broadcast_mul(&s.alpha)?.broadcast_add(&s.beta)?;
        let mut h = s.transfer.forward(&Tensor::cat(&[d, anchor], 1)?)?;
        for b in &s.pre {
            h = b.forward(&h)?;
        }
        let mut h = group_max(&h, k)?;
        for b in &s.pos {
            h = b.forward(&h)?;
        }
        Ok(h)
    }

    /// Per-vertex scores `[N, classes]`.
    pub fn vertex_scores(&self, x: &Tensor, pos: &[[f32; 3]], mode: &mut Mode) -> Result<Tensor> {
        let mut levels = vec![pos.to_vec()];
        let mut feats = vec![self.embed.forward(x)?];
        for (s, layers) in self.cfg.stages.iter().zip(&self.stages) {
            let below = &levels[levels.len() - 1];
            let anchors = farthest_points(below, s.centres);
            let centres = pick(below, &anchors);
            let k = s.neighbours.min(below.len());
            let members = knn(below, &centres, k);
            feats.push(self.stage(layers, k, &feats[feats.len() - 1], &anchors, &members)?);
            levels.push(centres);
        }
        let pooled: Vec<Tensor> = self
            .stages
            .iter()
            .zip(&feats[1..])
            .map(|(s, f)| Ok(s.global.forward(f)?.max_keepdim(0)?))
            .collect::<Result<_>>()?;
        let g = crate::layers::relu(&self.global.forward(&Tensor::cat(&pooled, 1)?)?)?;
        let mut h = feats[feats.len() - 1].clone();
        for (i, up) in self.ups.iter().enumerate() {
            let (fine, coarse) = (levels.len() - 2 - i, levels.len() - 1 - i);
            let (idx, w) = three_nn(&levels[coarse], &levels[fine]);
            let lifted = interpolate(&h, &idx, &w)?;
            h = up.fuse.forward(&Tensor::cat(&[feats[fine].clone(), lifted], 1)?)?;
            for b in &up.blocks {
                h = b.forward(&h)?;
            }
        }
        let mut h = self.head.forward(&h, &g)?;
        if mode.train && self.cfg.dropout > 0.0 {
            h = (&h * dropout_mask(&mut mode.rng, h.dims2()?, self.cfg.dropout, x.dtype(), x.device())?)?;
        }
        self.out.forward(&h)
    }
}
