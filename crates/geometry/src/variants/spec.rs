//! Variant specs: the reference data's `Data_Breakdown.json` format (a list of models, each
//! with its part -> user-set mapping and the parameters to perturb), or the same content in
//! YAML. A spec file listing several models is matched by the aircraft's file name.

use indexmap::IndexMap;
use serde::{Deserialize, Serialize};
use std::path::Path;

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
pub fn read(path: &Path) -> Result<Vec<SpecEntry>, String> {
    let text = hangar_util::text::read_text(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let file = path.display().to_string();
    if path.extension().is_none_or(|e| e != "json") {
        // serde_json stops at 128 levels by itself; YAML needs the pre-scan.
        hangar_util::text::check_yaml(&text, hangar_util::text::MAX_YAML_DEPTH)
            .map_err(|d| format!("{file}:{}:{}: {d}", d.line, d.column))?;
    }
    let is_json = path.extension().is_some_and(|e| e == "json") || text.trim_start().starts_with(['[', '{']);
    // The top level is a list of models or one model; deserialise the text itself (not a
    // parsed value) so that errors keep their line and column.
    let is_list = if is_json {
        text.trim_start().starts_with('[')
    } else {
        matches!(serde_yaml::from_str::<serde_yaml::Value>(&text), Ok(serde_yaml::Value::Sequence(_)))
    };
    fn from_json<T: serde::de::DeserializeOwned>(text: &str, file: &str) -> Result<T, String> {
        let de = &mut serde_json::Deserializer::from_str(text);
        serde_path_to_error::deserialize(de).map_err(|e| {
            let p = e.path().to_string();
            let inner = e.into_inner();
            format!("{file}:{}:{}: `{p}`: {inner}", inner.line(), inner.column())
        })
    }
    fn from_yaml<T: serde::de::DeserializeOwned>(text: &str, file: &str) -> Result<T, String> {
        hangar_util::yaml::from_str(text)
            .map_err(|e| format!("{file}{}: `{}`: {}", e.position_suffix(), e.path, e.message))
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
                return Err(format!(
                    "{file}: model `{}`: `PhysicalLength: {l}` must be a positive, finite length in metres",
                    e.model
                ));
            }
        }
        for p in &e.params {
            if !(p.range[0].is_finite() && p.range[1].is_finite()) || p.range[0] > p.range[1] {
                return Err(format!(
                    "{file}: model `{}`: {} / {} / {}: range {:?} is not [lo, hi]",
                    e.model, p.geom, p.group, p.name, p.range
                ));
            }
        }
    }
    Ok(entries)
}

/// The entry for an aircraft file: by file name, then by stem.
pub fn for_aircraft<'a>(entries: &'a [SpecEntry], aircraft: &Path) -> Result<&'a SpecEntry, String> {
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
            let known: Vec<&str> = entries.iter().map(|e| e.model.as_str()).collect();
            let hint = hangar_util::suggest::did_you_mean(&name, known.iter().copied())
                .map(|s| format!(" (did you mean `{s}`?)"))
                .unwrap_or_default();
            format!("the variant spec has no entry for `{name}`{hint}; it lists: {}", known.join(", "))
        })
}
