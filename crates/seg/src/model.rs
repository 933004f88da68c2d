//! Model configuration (saved as part of a checkpoint's `config.json`), the presets, and the
//! network behind one type.

use super::features::Features;
use super::gat::GatNet;
use super::gcn::GcnNet;
use super::layers::{FacesT, GraphT, Mode};
use super::params::Params;
use super::point_blocks::faces_from_vertices;
use super::pointmlp::{PointMlp, PointMlpConfig};
use super::pointnet2::{PointNet2, PointNet2Config};
use super::{Result, SegError};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// The paper's ResP / T-Net / GAT network ([`GatNet`]).
    Gat,
    /// The naive 6-layer GCN baseline ([`GcnNet`]).
    Gcn,
    /// PointNet++ on the vertices ([`PointNet2`]).
    #[serde(rename = "pointnet2")]
    PointNet2,
    /// PointMLP on the vertices ([`PointMlp`]).
    #[serde(rename = "pointmlp")]
    PointMlp,
}

impl ModelKind {
    pub const ALL: [ModelKind; 4] = [ModelKind::Gat, ModelKind::Gcn, ModelKind::PointNet2, ModelKind::PointMlp];

    /// The name a pipeline, a table and `config.json` use.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Gat => "gat",
            ModelKind::Gcn => "gcn",
            ModelKind::PointNet2 => "pointnet2",
            ModelKind::PointMlp => "pointmlp",
        }
    }

    pub fn parse(s: &str) -> Option<ModelKind> {
        Self::ALL.into_iter().find(|k| k.name() == s)
    }
}

/// How the GCN baseline turns its node features into face scores ([`GcnNet`]).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum GcnReadout {
    /// Kipf & Welling's node classifier, a face the sum of its vertices' scores: the
    /// presets' readout.
    VertexSum,
    /// The main network's face pooling and face MLP after the convolutions.
    FacePool,
}

/// The readout of checkpoints written before [`ModelConfig::gcn_readout`] existed.
fn readout_before_the_field() -> GcnReadout {
    GcnReadout::FacePool
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ModelConfig {
    pub kind: ModelKind,
    /// The preset it came from (`paper` or `small`).
    pub preset: String,
    /// Priming width (ResP blocks, the second T-Net).
    pub embed: usize,
    /// GAT heads (concatenated).
    pub heads: usize,
    /// Features per head of each GAT layer.
    pub gat_dims: Vec<usize>,
    /// Post-processing width.
    pub post: usize,
    /// T-Net hidden width `w` (point-wise `k -> w -> 2w`, dense `2w -> w -> k*k`).
    pub tnet: usize,
    /// Hidden widths of the face MLP.
    pub head: Vec<usize>,
    /// Dropout on the GAT attention coefficients, training only.
    pub dropout: f64,
    /// Widths of the GCN baseline's layers (with the `vertex_sum` readout the last layer
    /// maps to the classes instead).
    pub gcn_dims: Vec<usize>,
    /// The GCN baseline's readout (checkpoints without the field: `face_pool`).
    #[serde(default = "readout_before_the_field")]
    pub gcn_readout: GcnReadout,
    pub classes: usize,
    /// What each node feeds the network (checkpoints without the field: xyz).
    #[serde(default)]
    pub features: Features,
    /// The PointNet++ layers (kind `pointnet2` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pointnet2: Option<PointNet2Config>,
    /// The PointMLP layers (kind `pointmlp` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pointmlp: Option<PointMlpConfig>,
}

impl ModelConfig {
    /// `paper`: the reference widths (GAT 8 heads x 64, 64, 128, 128 as in the public
    /// notebook; dense embedding 128; post 128; face MLP 512/1024/1024/4; GCN 6 x 128).
    /// `cpu`: between the two, sized for a CPU run of the ten AutoSurf bases: 4 heads x
    /// 16, 16, 32, 32, embedding 32, post 64, face MLP 128.
    /// `small`: 2 heads x 16, widths 16-32, for CPU tests.
    pub fn preset(name: &str, kind: ModelKind) -> Result<ModelConfig> {
        let c = match name {
            "paper" => ModelConfig {
                kind,
                preset: name.into(),
                embed: 128,
                heads: 8,
                gat_dims: vec![64, 64, 128, 128],
                post: 128,
                tnet: 64,
                head: vec![512, 1024, 1024],
                dropout: 0.1,
                gcn_dims: vec![128; 6],
                gcn_readout: GcnReadout::VertexSum,
                classes: 4,
                features: Features::Xyz,
                pointnet2: None,
                pointmlp: None,
            },
            "cpu" => ModelConfig {
                kind,
                preset: name.into(),
                embed: 32,
                heads: 4,
                gat_dims: vec![16, 16, 32, 32],
                post: 64,
                tnet: 16,
                head: vec![128],
                dropout: 0.1,
                gcn_dims: vec![64; 6],
                gcn_readout: GcnReadout::VertexSum,
                classes: 4,
                features: Features::Xyz,
                pointnet2: None,
                pointmlp: None,
            },
            "small" => ModelConfig {
                kind,
                preset: name.into(),
                embed: 16,
                heads: 2,
                gat_dims: vec![16; 4],
                post: 32,
                tnet: 8,
                head: vec![32],
                dropout: 0.1,
                gcn_dims: vec![16; 6],
                gcn_readout: GcnReadout::VertexSum,
                classes: 4,
                features: Features::Xyz,
                pointnet2: None,
                pointmlp: None,
            },
            _ => return Err(SegError(format!("unknown preset `{name}` (presets: paper, cpu, small)"))),
        };
        Ok(ModelConfig {
            pointnet2: (kind == ModelKind::PointNet2).then(|| PointNet2Config::preset(name)).flatten(),
            pointmlp: (kind == ModelKind::PointMlp).then(|| PointMlpConfig::preset(name)).flatten(),
            ..c
        })
    }
}

pub enum Model {
    Gat(Box<GatNet>),
    Gcn(GcnNet),
    PointNet2(PointNet2),
    PointMlp(PointMlp),
}

impl Model {
    pub fn new(p: &mut Params, c: &ModelConfig) -> Result<Model> {
        Ok(match c.kind {
            ModelKind::Gat => Model::Gat(Box::new(GatNet::new(p, c)?)),
            ModelKind::Gcn => Model::Gcn(GcnNet::new(p, c)?),
            ModelKind::PointNet2 => {
                let cfg = c.pointnet2.as_ref().ok_or_else(|| missing("pointnet2"))?;
                Model::PointNet2(PointNet2::new(p, cfg, c.features.dim(), c.classes)?)
            }
            ModelKind::PointMlp => {
                let cfg = c.pointmlp.as_ref().ok_or_else(|| missing("pointmlp"))?;
                Model::PointMlp(PointMlp::new(p, cfg, c.features.dim(), c.classes)?)
            }
        })
    }

    /// Face scores `[F, classes]` (logits) and the T-Net matrices to regularise, from the
    /// node features `x` of the mesh `g` at positions `pos` (the step's, augmented: the
    /// point networks sample and group by them).
    pub fn forward(
        &self,
        x: &Tensor,
        pos: &[[f32; 3]],
        g: &GraphT,
        faces: &FacesT,
        mode: &mut Mode,
    ) -> Result<(Tensor, Vec<Tensor>)> {
        match self {
            Model::Gat(m) => m.forward(x, g, faces, mode),
            Model::Gcn(m) => m.forward(x, g, faces, mode),
            Model::PointNet2(_) | Model::PointMlp(_) => {
                let vertices = self.vertex_scores(x, pos, mode).expect("a point model")?;
                Ok((faces_from_vertices(&vertices, faces)?, vec![]))
            }
        }
    }

    /// The point models' per-vertex scores `[N, classes]` (a face's is the sum of its
    /// vertices'); `None` for the graph networks, whose forward needs the graph.
    pub fn vertex_scores(&self, x: &Tensor, pos: &[[f32; 3]], mode: &mut Mode) -> Option<Result<Tensor>> {
        match self {
            Model::PointNet2(m) => Some(m.vertex_scores(x, pos, mode)),
            Model::PointMlp(m) => Some(m.vertex_scores(x, pos, mode)),
            Model::Gat(_) | Model::Gcn(_) => None,
        }
    }
}

fn missing(kind: &str) -> SegError {
    SegError(format!("config.json: model kind `{kind}` without its `{kind}` layers"))
}
