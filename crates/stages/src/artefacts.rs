//! The files one stage writes and another reads, as the writer's serde types, in one place
//! for their readers (the kinds here, `hangar report`). Every reader refuses a file whose
//! fields are missing, renamed or unknown, naming the file: a renamed field is an error,
//! never a silent zero.
//!
//! | file | written by | read by |
//! |---|---|---|
//! | `<stem>.surfaces.json` ([`SurfacesFile`]) | `cadmap` | `evaluate` |
//! | `evaluation.json` ([`Evaluation`]) | `evaluate` | `tables` |
//! | a predict folder ([`MeshPrediction`], `summary.json`: [`PredictSummary`]) | `predict` | `calibrate`, `cadmap`, `evaluate` |
//! | `metrics.json`, `config.json` ([`Metrics`], [`Checkpoint`]) | `train` (`hangar_seg::train`) | `tables` |
//!
//! Writers write through [`write_json`], whose bytes are those `serde_json::json!` gave
//! before these types existed (keys sorted, numbers as serde_json formats them).

use crate::StageError;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize};
use std::path::Path;

pub use crate::cadmap::{SurfaceRow, SurfacesFile, Vote, VoteDecision};
pub use crate::evaluate::{
    ConformalResults, Counts, Evaluation, FaceResults, MeshAccuracy, MeshCoverage, SurfaceResults,
};
pub use crate::predict::{MeshSummary, PredictSummary};
pub use crate::predictions::{read_dir as read_predictions, read_summary, MeshPrediction};
pub use hangar_seg::train::{Checkpoint, EpochMetrics, Metrics};

/// Writes `doc` as pretty JSON with its keys sorted: through a `serde_json::Value`, as the
/// `json!` documents these types replace were, so the bytes stay the same.
pub fn write_json<T: Serialize>(path: &Path, doc: &T) -> Result<(), StageError> {
    let v = serde_json::to_value(doc).map_err(StageError::json(path))?;
    let bytes = serde_json::to_vec_pretty(&v).map_err(StageError::json(path))?;
    std::fs::write(path, bytes).map_err(StageError::file(path))
}

/// Reads the JSON file at `path` as a `T`; errors name the file.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, StageError> {
    let bytes = std::fs::read(path).map_err(StageError::file(path))?;
    serde_json::from_slice(&bytes).map_err(StageError::json(path))
}

/// For an `Option` field that must be present, as `null` or a value (serde otherwise reads
/// a missing `Option` field as `None`): `#[serde(deserialize_with = "nullable")]`.
pub fn nullable<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<Option<T>, D::Error> {
    Option::<T>::deserialize(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Serialize, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Doc {
        zeta: u32,
        alpha: f64,
        #[serde(deserialize_with = "nullable")]
        maybe: Option<u32>,
    }

    #[test]
    fn written_as_json_did_and_read_strictly() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.json");
        write_json(&p, &Doc { zeta: 1, alpha: 1.0, maybe: None }).unwrap();
        let expect = serde_json::to_vec_pretty(&serde_json::json!({"zeta": 1, "alpha": 1.0, "maybe": null})).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), expect);
        assert_eq!(read_json::<Doc>(&p).unwrap(), Doc { zeta: 1, alpha: 1.0, maybe: None });
        for bad in [r#"{"zeta": 1, "alpha": 1.0}"#, r#"{"zeta": 1, "alfa": 1.0, "maybe": 2}"#] {
            std::fs::write(&p, bad).unwrap();
            let e = read_json::<Doc>(&p).unwrap_err().to_string();
            assert!(e.starts_with(&p.display().to_string()), "{e}");
        }
    }
}
