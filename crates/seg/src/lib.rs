//! Face segmentation of labelled aircraft meshes: the data set, the networks (the paper's
//! ResP/T-Net/GAT hybrid and the naive GCN baseline), the scheduled augmentation layer,
//! training and prediction, all in candle.
//!
//! Classes, in the reference data's order: 0 fuselage, 1 stabilizer, 2 engine, 3 wing
//! ([`hangar_util::part::Part`]). A face whose OBJ group is none of these has label -1 and is ignored by the
//! loss and the accuracy.
//!
//! # Files
//!
//! A checkpoint directory (written by [`train::train`], read by [`predict::Predictor`]):
//! - `model.safetensors`: the weights of the best validation epoch, one tensor per
//!   trainable variable, names like `gat0.w`, `post1.fc1.w` (see the model files).
//! - `config.json`: [`train::Checkpoint`]: `{"model": ModelConfig, "train": TrainConfig,
//!   "classes": [...], "best_epoch": n, "best_val_acc": x}`; enough to rebuild the network.
//! - `metrics.json`: [`train::Metrics`]: `{"epochs": [{"epoch", "lr", "train_loss",
//!   "train_acc", "val_loss", "val_acc"}...], "best_epoch", "best_val_acc",
//!   "majority_val_acc"}`; accuracies are top-1 face accuracy in [0, 1].
//! - `split.json`: [`data::Split`]: `{"train": [paths], "val": [paths], "test": [paths],
//!   "holdout": [bases]}`; `val` is the calibration set (validation during training,
//!   calibration for the conformal stage), `test` the rest of the held-out meshes.
//!
//! Per predicted mesh `<stem>` (written by [`predict::write_prediction`]):
//! - `<stem>.probs.csv`: one row per face (OBJ face order), 4 comma-separated softmax
//!   probabilities in class order, summing to 1, no header.
//! - `<stem>.labels.csv`: one integer per row and face: the true class index from the OBJ
//!   group, or -1 when the group is not a part.
//! - `<stem>.pred.obj`: the mesh with faces grouped (`g <part>`) by their predicted class.

// Mesh code indexes coordinates by axis (`p[k]` for k in 0..3): clearer than iterators.
#![allow(clippy::needless_range_loop)]

pub mod augment;
pub mod bench;
pub mod data;
pub mod device;
pub mod features;
pub mod fused;
pub mod fused_norm;
pub mod fused_pool;
pub mod gat;
pub mod gcn;
pub mod layers;
pub mod model;
pub mod params;
pub mod point_blocks;
pub mod point_ops;
pub mod pointmlp;
pub mod pointnet2;
pub mod predict;
pub mod rng;
pub mod train;

#[cfg(test)]
#[path = "point_grads_tests.rs"]
mod point_grads_tests;

/// Errors of this module: plain messages (candle's, I/O's, the data's).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct SegError(pub String);

impl From<candle_core::Error> for SegError {
    fn from(e: candle_core::Error) -> Self {
        SegError(e.to_string())
    }
}

impl From<hangar_geometry::mesh::ObjError> for SegError {
    fn from(e: hangar_geometry::mesh::ObjError) -> Self {
        SegError(e.to_string())
    }
}

impl From<std::io::Error> for SegError {
    fn from(e: std::io::Error) -> Self {
        SegError(e.to_string())
    }
}

impl From<serde_json::Error> for SegError {
    fn from(e: serde_json::Error) -> Self {
        SegError(e.to_string())
    }
}

pub type Result<T> = std::result::Result<T, SegError>;

/// The class index of an OBJ group name (`fuselage`, `stabilizer`, `engine`, `wing`; the
/// spellings `Part::from_alias` accepts too), or -1.
pub fn class_of_group(name: &str) -> i64 {
    hangar_util::part::Part::from_alias(name).map_or(-1, |p| p.index() as i64)
}
