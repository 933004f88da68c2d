//! A run's final metrics: the numbers in the JSON files a pipeline lists under `metrics:`,
//! flattened to dotted keys (`faces.conformal.coverage`), stored in the run record so that
//! `hangar log` and `hangar report` can show what a run achieved without its outputs.

use hangar_engine::cache::runs::Metrics;
use serde_json::{Map, Value};
use std::path::Path;

/// Object nesting followed below a file's top level; arrays (per-epoch curves, confusion
/// matrices) are skipped: a run record holds summary numbers, not data sets.
const MAX_DEPTH: usize = 3;

/// `{file: {dotted key: number}}` for every listed file; a missing or unreadable file maps
/// to `{"error": why}` so a run record says why a metric is absent.
pub fn collect(workspace: &Path, files: &[String]) -> Metrics {
    let error = |why: String| Map::from_iter([("error".to_string(), Value::String(why))]);
    let mut all = Metrics::new();
    for f in files {
        let entry = match std::fs::read(workspace.join(f)) {
            Err(e) => error(e.to_string()),
            Ok(bytes) => match serde_json::from_slice::<Value>(&bytes) {
                Err(e) => error(format!("not JSON: {e}")),
                Ok(v) => {
                    let mut out = Map::new();
                    flatten(&v, "", 0, &mut out);
                    out
                }
            },
        };
        all.insert(f.clone(), entry);
    }
    all
}

fn flatten(v: &Value, prefix: &str, depth: usize, out: &mut Map<String, Value>) {
    match v {
        Value::Number(_) if !prefix.is_empty() => {
            out.insert(prefix.to_string(), v.clone());
        }
        Value::Object(m) if depth <= MAX_DEPTH => {
            for (k, child) in m {
                let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                flatten(child, &key, depth + 1, out);
            }
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_flattened_and_arrays_and_strings_skipped() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("m.json"),
            r#"{"acc": 0.5, "model": "gat", "epochs": [1, 2], "faces": {"n": 3, "conformal": {"coverage": 0.9}}}"#,
        )
        .unwrap();
        let v = collect(dir.path(), &["m.json".into(), "missing.json".into()]);
        assert_eq!(
            Value::Object(v["m.json"].clone()),
            serde_json::json!({"acc": 0.5, "faces.n": 3, "faces.conformal.coverage": 0.9})
        );
        assert!(v["missing.json"]["error"].as_str().unwrap().contains("No such file"));
    }
}
