//! Reading a `predict` stage's output folder: per mesh `<stem>.probs.csv` (one row per
//! face, one probability per class), `<stem>.labels.csv` (true class per face, -1 when the
//! face's group is not a part), `<stem>.pred.obj` (the mesh, faces grouped by class) and
//! `summary.json` ([`PredictSummary`]).

use crate::artefacts::read_json;
use crate::predict::PredictSummary;
use crate::{err, StageError};
use std::path::Path;

pub struct MeshPrediction {
    pub stem: String,
    pub probs: Vec<Vec<f64>>,
    /// -1: not a part.
    pub labels: Vec<i64>,
}

/// Every mesh predicted in `dir`, by stem order.
pub fn read_dir(dir: &Path) -> Result<Vec<MeshPrediction>, StageError> {
    let mut stems: Vec<String> = std::fs::read_dir(dir)
        .map_err(StageError::file(dir))?
        .flatten()
        .filter_map(|e| e.file_name().to_string_lossy().strip_suffix(".probs.csv").map(str::to_string))
        .collect();
    stems.sort();
    if stems.is_empty() {
        return Err(err(format!("{}: no `<mesh>.probs.csv` files (is it a predict stage's output?)", dir.display())));
    }
    stems
        .into_iter()
        .map(|stem| {
            let probs = hangar_cad::conformal::read_probs_csv(&dir.join(format!("{stem}.probs.csv")))?;
            let lpath = dir.join(format!("{stem}.labels.csv"));
            let text = std::fs::read_to_string(&lpath).map_err(StageError::file(&lpath))?;
            let labels: Vec<i64> = text
                .lines()
                .filter(|l| !l.trim().is_empty())
                .enumerate()
                .map(|(i, l)| {
                    l.trim().parse().map_err(|source| StageError::ClassIndex {
                        path: lpath.clone(),
                        line: i + 1,
                        text: l.to_string(),
                        source,
                    })
                })
                .collect::<Result<_, _>>()?;
            if labels.len() != probs.len() {
                return Err(err(format!("{stem}: {} labels for {} probability rows", labels.len(), probs.len())));
            }
            Ok(MeshPrediction { stem, probs, labels })
        })
        .collect()
}

/// A predict folder's `summary.json`.
pub fn read_summary(dir: &Path) -> Result<PredictSummary, StageError> {
    read_json(&dir.join("summary.json"))
}

/// The rows whose true class is a part, with their labels.
pub fn labelled_rows(preds: &[MeshPrediction]) -> (Vec<Vec<f64>>, Vec<usize>) {
    let mut p = Vec::new();
    let mut l = Vec::new();
    for m in preds {
        for (row, &lab) in m.probs.iter().zip(&m.labels) {
            if lab >= 0 {
                p.push(row.clone());
                l.push(lab as usize);
            }
        }
    }
    (p, l)
}

/// One-hot top-1 sets (ties to the lower class).
pub fn top1_sets(probs: &[Vec<f64>]) -> Vec<Vec<bool>> {
    probs
        .iter()
        .map(|r| {
            let best = (0..r.len()).fold(0, |b, c| if r[c] > r[b] { c } else { b });
            (0..r.len()).map(|c| c == best).collect()
        })
        .collect()
}
