//! Variant specs: the reference data's `Data_Breakdown.json` format (a list of models, each
//! with its part -> user-set mapping and the parameters to perturb), or the same content in
//! YAML. A spec file listing several models is matched by the aircraft's file name.
//! Errors are [`SpecError`], each message starting with the file (or naming the aircraft).

use indexmap::IndexMap;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Why a spec file cannot be used, or has no entry for an aircraft. `file` is the path as
/// given; positions are 1-based.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    #[error("{file}: {source}")]
    Read { file: String, source: hangar_util::text::ReadError },
    /// The YAML pre-scan: nesting too deep, a repeated key.
    #[error("{file}:{}:{}: {problem}", problem.line, problem.column)]
    YamlShape { file: String, problem: hangar_util::text::YamlProblem },
    /// `path` is the field where deserialising stopped.
    #[error("{file}:{}:{}: `{path}`: {error}", error.line(), error.column())]
    Json { file: String, path: String, error: serde_json::Error },
    #[error("{file}{}: `{}`: {}", error.position_suffix(), error.path, error.message)]
    Yaml { file: String, error: hangar_util::yaml::YamlError },
    #[error("{file}: model `{model}`: `PhysicalLength: {length}` must be a positive, finite length in metres")]
    PhysicalLength { file: String, model: String, length: f64 },
    /// `param` is `geom / group / name`, as the spec names the parameter.
    #[error("{file}: model `{model}`: {param}: range {range:?} is not [lo, hi]")]
    Range { file: String, model: String, param: String, range: [f64; 2] },
    /// `known` are the models the spec lists; `suggestion` the closest to `name`.
    #[error(
        "the variant spec has no entry for `{name}`{}; it lists: {}",
        suggestion.as_ref().map(|s| format!(" (did you mean `{s}`?)")).unwrap_or_default(),
        known.join(", ")
    )]
    NoEntry { name: String, known: Vec<String>, suggestion: Option<String> },
}

/// What to write instead, where a name is close to one the spec or its format knows.
impl hangar_util::hint::Hint for SpecError {
    fn hint(&self) -> Option<String> {
        match self {
            SpecError::NoEntry { suggestion, .. } => suggestion.as_ref().map(|s| format!("did you mean `{s}`?")),
            SpecError::Yaml { error, .. } => error.suggestion().map(|s| format!("did you mean `{s}`?")),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SpecEntry {
    #[serde(rename = "Model")]
    pub model: String,
    /// The largest user-set index used (informational).
    #[serde(default)]
    pub sets: Option<usize>,
    /// Part name -> user-set indices.
    #[serde(rename = "Parts", default)]
    pub parts: IndexMap<String, Vec<usize>>,
    #[serde(rename = "Orientation", default)]
    pub orientation: Option<Vec<String>>,
    #[serde(rename = "Params", default)]
    pub params: Vec<SpecParam>,
    /// Sample ranges that `audit_range` finds suspicious as written (default: keep the base
    /// value and warn).
    #[serde(rename = "TrustRanges", default)]
    pub trust_ranges: bool,
    /// The physical length the normalised model stands for (rules use it), metres.
    #[serde(rename = "PhysicalLength", default)]
    pub physical_length_m: Option<f64>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SpecParam {
    #[serde(rename = "Geom")]
    pub geom: String,
    #[serde(rename = "GroupName")]
    pub group: String,
    #[serde(rename = "Name")]
    pub name: String,
    #[serde(rename = "Range")]
    pub range: [f64; 2],
    /// A parameter that may be absent from the model (skipped with a warning).
    #[serde(rename = "Optional", default)]
    pub optional: bool,
}

/// Reads a spec file (JSON or YAML by extension; content sniffed otherwise).
pub fn read(path: &Path) -> Result<Vec<SpecEntry>, SpecError> {
    let file = path.display().to_string();
    let text = hangar_util::text::read_text(path).map_err(|source| SpecError::Read { file: file.clone(), source })?;
    if path.extension().is_none_or(|e| e != "json") {
        // serde_json stops at 128 levels by itself; YAML needs the pre-scan.
        hangar_util::text::check_yaml(&text, hangar_util::text::MAX_YAML_DEPTH)
            .map_err(|problem| SpecError::YamlShape { file: file.clone(), problem })?;
    }
    let is_json = path.extension().is_some_and(|e| e == "json") || text.trim_start().starts_with(['[', '{']);
    // The top level is a list of models or one model; deserialise the text itself (not a
    // parsed value) so that errors keep their line and column.
    let is_list = if is_json {
        text.trim_start().starts_with('[')
    } else {
        matches!(serde_yaml::from_str::<serde_yaml::Value>(&text), Ok(serde_yaml::Value::Sequence(_)))
    };
    fn from_json<T: serde::de::DeserializeOwned>(text: &str, file: &str) -> Result<T, SpecError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            SpecError::Json { file: file.to_string(), path, error: e.into_inner() }
        })
    }
    fn from_yaml<T: serde::de::DeserializeOwned>(text: &str, file: &str) -> Result<T, SpecError> {
        hangar_util::yaml::from_str(text).map_err(|error| SpecError::Yaml { file: file.to_string(), error })
    }
    let entries: Vec<SpecEntry> = match (is_json, is_list) {
        (true, true) => from_json(&text, &file)?,
        (true, false) => vec![from_json(&text, &file)?],
        (false, true) => from_yaml(&text, &file)?,
        (false, false) => vec![from_yaml(&text, &file)?],
    };
    for e in &entries {
        if let Some(l) = e.physical_length_m {
            if !(l.is_finite() && l > 0.0) {
                return Err(SpecError::PhysicalLength { file, model: e.model.clone(), length: l });
            }
        }
        for p in &e.params {
            if !(p.range[0].is_finite() && p.range[1].is_finite()) || p.range[0] > p.range[1] {
                return Err(SpecError::Range {
                    file,
                    model: e.model.clone(),
                    param: format!("{} / {} / {}", p.geom, p.group, p.name),
                    range: p.range,
                });
            }
        }
    }
    Ok(entries)
}

/// The entry for an aircraft file: by file name, then by stem.
pub fn for_aircraft<'a>(entries: &'a [SpecEntry], aircraft: &Path) -> Result<&'a SpecEntry, SpecError> {
    if entries.len() == 1 && entries[0].model == "*" {
        return Ok(&entries[0]);
    }
    let name = aircraft.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let stem = aircraft.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    entries
        .iter()
        .find(|e| e.model == name)
        .or_else(|| {
            entries.iter().find(|e| Path::new(&e.model).file_stem().is_some_and(|s| s.to_string_lossy() == stem))
        })
        .ok_or_else(|| {
            let known: Vec<String> = entries.iter().map(|e| e.model.clone()).collect();
            let suggestion = hangar_util::suggest::did_you_mean(&name, known.iter().map(String::as_str));
            SpecError::NoEntry { name, known, suggestion }
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(model: &str) -> SpecEntry {
        SpecEntry {
            model: model.into(),
            sets: None,
            parts: IndexMap::new(),
            orientation: None,
            params: vec![],
            trust_ranges: false,
            physical_length_m: None,
        }
    }

    #[test]
    fn no_entry_names_the_models_with_the_closest_as_help() {
        let entries = [entry("airliner.vsp3"), entry("glider.vsp3")];
        let e = for_aircraft(&entries, Path::new("data/airlinr.vsp3")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "the variant spec has no entry for `airlinr.vsp3` (did you mean `airliner.vsp3`?); \
             it lists: airliner.vsp3, glider.vsp3"
        );
        assert_eq!(hangar_util::hint::Hint::hint(&e).as_deref(), Some("did you mean `airliner.vsp3`?"));
        let e = for_aircraft(&entries, Path::new("zzz.obj")).unwrap_err();
        assert_eq!(e.to_string(), "the variant spec has no entry for `zzz.obj`; it lists: airliner.vsp3, glider.vsp3");
        assert_eq!(hangar_util::hint::Hint::hint(&e), None);
        assert_eq!(for_aircraft(&entries, Path::new("x/glider.yaml")).unwrap().model, "glider.vsp3");
    }

    #[test]
    fn a_bad_range_names_the_file_model_and_parameter() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("s.yaml");
        std::fs::write(
            &f,
            "- Model: a.vsp3\n  Params:\n    - { Geom: wing, GroupName: XSec_1, Name: Span, Range: [2, 1] }\n",
        )
        .unwrap();
        let e = read(&f).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("{}: model `a.vsp3`: wing / XSec_1 / Span: range [2.0, 1.0] is not [lo, hi]", f.display())
        );
    }
}
