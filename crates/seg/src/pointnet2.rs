//! PointNet++ part segmentation (Qi et al. 2017, single-scale grouping) on a mesh's
//! vertices: set abstraction levels, a group-all level, feature propagation back to every
//! vertex, a per-vertex head; a face scores the sum of its vertices' scores.
//!
//! ```text
//! level 0: the vertices, features x [N,k]
//! SA l:   m_l centres by FPS of level l-1; per centre the first K_l points within r_l;
//!         per member [p_j - c, f_j] -> SharedMlp -> max over the K_l members   [m_l, C_l]
//! global: [p, f_L] over every point of the last level -> SharedMlp -> max      [1, C_g]
//! FP:     global -> level L: ContextDense(f_L; global) -> SharedMlp, then level l -> l-1
//!         by 3-NN inverse-squared-distance interpolation; [f_{l-1}, interpolated]
//!         -> SharedMlp (level 0's skip is x)
//! head:   Dense(head), dropout, Linear -> classes per vertex; a face = sum of its 3
//! ```
//!
//! The authors' configuration is the `paper` preset with the radii halved (their clouds fill
//! the unit sphere, these meshes the unit box); normalisation is the mesh-batch norm of
//! [`super::layers::Norm`] (their batch norm, one mesh a batch), so the global feature
//! enters after the first norm of its stage ([`ContextDense`]) instead of beside every
//! point's features, where the norm would remove it. `benches/point_twins.py` is
//! the same network in PyTorch, held to this one's outputs by `tests/point_twins.rs`.

use super::layers::{dropout_mask, Dense, Linear, Mode, SharedMlp};
use super::params::Params;
use super::point_blocks::{gather, group_max, interpolate, position_tensor, relative, ContextDense};
use super::point_ops::{ball_query, farthest_points, pick, three_nn};
use super::{Result, SegError};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

/// One set abstraction level.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SetAbstraction {
    /// Centres sampled (at most the level below's points).
    pub centres: usize,
    pub radius: f64,
    /// Members per centre (the ball query's `k`).
    pub neighbours: usize,
    pub widths: Vec<usize>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PointNet2Config {
    /// Fine to coarse.
    pub levels: Vec<SetAbstraction>,
    /// Widths of the group-all level.
    pub global: Vec<usize>,
    /// Feature propagation widths, coarse to fine: global -> last level first, one more
    /// than `levels`.
    pub propagate: Vec<Vec<usize>>,
    pub head: usize,
    pub dropout: f64,
}

impl PointNet2Config {
    pub fn preset(name: &str) -> Option<PointNet2Config> {
        let sa = |centres, radius, neighbours, widths: &[usize]| SetAbstraction {
            centres,
            radius,
            neighbours,
            widths: widths.to_vec(),
        };
        let c = |levels, global: &[usize], propagate: &[&[usize]], head| PointNet2Config {
            levels,
            global: global.to_vec(),
            propagate: propagate.iter().map(|w| w.to_vec()).collect(),
            head,
            dropout: 0.5,
        };
        Some(match name {
            "paper" => c(
                vec![sa(512, 0.1, 32, &[64, 64, 128]), sa(128, 0.2, 64, &[128, 128, 256])],
                &[256, 512, 1024],
                &[&[256, 256], &[256, 128], &[128, 128, 128]],
                128,
            ),
            "cpu" => c(
                vec![sa(512, 0.1, 32, &[32, 32, 64]), sa(128, 0.2, 32, &[64, 64, 128])],
                &[128, 256],
                &[&[128, 128], &[128, 64], &[64, 64]],
                64,
            ),
            "small" => c(vec![sa(64, 0.2, 8, &[8, 16]), sa(16, 0.4, 8, &[16, 32])], &[32], &[&[32], &[32], &[16]], 16),
            _ => return None,
        })
    }
}

pub struct PointNet2 {
    cfg: PointNet2Config,
    sa: Vec<SharedMlp>,
    global: SharedMlp,
    /// The first layer of the stage from the global level to the last (the global feature
    /// its context); `fp[0]` holds that stage's other layers, `fp[i]` the i-th stage's.
    global_in: ContextDense,
    fp: Vec<SharedMlp>,
    head: Dense,
    out: Linear,
}

impl PointNet2 {
    pub fn new(p: &mut Params, cfg: &PointNet2Config, features: usize, classes: usize) -> Result<PointNet2> {
        if cfg.propagate.len() != cfg.levels.len() + 1 || cfg.propagate.iter().any(|w| w.is_empty()) {
            return Err(SegError(format!(
                "pointnet2: {} propagation stages for {} levels (one more than the levels, none empty, is needed)",
                cfg.propagate.len(),
                cfg.levels.len()
            )));
        }
        let mut dims = vec![features];
        let mut sa = Vec::new();
        for (i, l) in cfg.levels.iter().enumerate() {
            sa.push(SharedMlp::new(p, &format!("sa{i}"), 3 + dims[i], &l.widths)?);
            dims.push(*l.widths.last().unwrap_or(&dims[i]));
        }
        let last = *dims.last().unwrap_or(&features);
        let global = SharedMlp::new(p, "global", 3 + last, &cfg.global)?;
        let g = *cfg.global.last().unwrap_or(&last);
        let global_in = ContextDense::new(p, "fp0.in", last, g, cfg.propagate[0][0])?;
        let mut fp = vec![SharedMlp::new(p, "fp0", cfg.propagate[0][0], &cfg.propagate[0][1..])?];
        let mut coarse = cfg.propagate[0][cfg.propagate[0].len() - 1];
        for (i, widths) in cfg.propagate.iter().enumerate().skip(1) {
            let skip = dims[dims.len() - 1 - i];
            fp.push(SharedMlp::new(p, &format!("fp{i}"), skip + coarse, widths)?);
            coarse = widths[widths.len() - 1];
        }
        let head = Dense::new(p, "head", coarse, cfg.head)?;
        let out = Linear::new(p, "out", cfg.head, classes)?;
        Ok(PointNet2 { cfg: cfg.clone(), sa, global, global_in, fp, head, out })
    }

    /// Per-vertex scores `[N, classes]`.
    pub fn vertex_scores(&self, x: &Tensor, pos: &[[f32; 3]], mode: &mut Mode) -> Result<Tensor> {
        let (dtype, device) = (x.dtype(), x.device());
        // Each level's positions (level 0: the vertices) and features.
        let mut levels = vec![pos.to_vec()];
        let mut feats = vec![x.clone()];
        for (l, mlp) in self.cfg.levels.iter().zip(&self.sa) {
            let below = &levels[levels.len() - 1];
            let centres = pick(below, &farthest_points(below, l.centres));
            let members = ball_query(below, &centres, l.radius, l.neighbours);
            let rel = relative(below, &centres, &members, l.neighbours, dtype, device)?;
            let h = Tensor::cat(&[rel, gather(&feats[feats.len() - 1], &members)?], 1)?;
            feats.push(group_max(&mlp.forward(&h)?, l.neighbours)?);
            levels.push(centres);
        }
        let top = &levels[levels.len() - 1];
        let f_top = &feats[feats.len() - 1];
        let h = Tensor::cat(&[position_tensor(top, dtype, device)?, f_top.clone()], 1)?;
        let g = self.global.forward(&h)?.max_keepdim(0)?;
        let mut h = self.fp[0].forward(&self.global_in.forward(f_top, &g)?)?;
        for (i, mlp) in self.fp.iter().enumerate().skip(1) {
            let (fine, coarse) = (&levels[levels.len() - 1 - i], &levels[levels.len() - i]);
            let (idx, w) = three_nn(coarse, fine);
            let up = interpolate(&h, &idx, &w)?;
            h = mlp.forward(&Tensor::cat(&[feats[levels.len() - 1 - i].clone(), up], 1)?)?;
        }
        let mut h = self.head.forward(&h)?;
        if mode.train && self.cfg.dropout > 0.0 {
            h = (&h * dropout_mask(&mut mode.rng, h.dims2()?, self.cfg.dropout, dtype, device)?)?;
        }
        self.out.forward(&h)
    }
}
