//! Run-time overrides of a pipeline's `params:` (`hangar run --set KEY=VALUE`,
//! `--params-file FILE`): each names a param the file defines, by its dotted path, and
//! keeps its kind (a number stays a number, a list a list), so a typo or a wrong type is an
//! error before anything runs. Jobs whose params did not change keep their keys.

use serde_yaml::Value;
use std::path::Path;

/// One override: the dotted key and the value it sets.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub key: String,
    pub value: Value,
    /// Where it came from, for errors: `--set` or the params file.
    pub from: String,
}

/// Why an override is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OverrideError {
    #[error("{from}: `{arg}` is not KEY=VALUE")]
    NotKeyValue { from: String, arg: String },
    #[error("{from}: `params` has no `{key}`")]
    Unknown { from: String, key: String, suggestion: Option<String> },
    #[error("{from}: `params.{key}` is a map; set one of its keys ({keys})")]
    IsMap { from: String, key: String, keys: String },
    #[error("{from}: `params.{key}` is {expected} in the file; `{given}` is not")]
    WrongType { from: String, key: String, expected: &'static str, given: String },
    #[error("{file}: {message}")]
    File { file: String, message: String },
}

impl hangar_util::hint::Hint for OverrideError {
    fn hint(&self) -> Option<String> {
        match self {
            OverrideError::Unknown { suggestion: Some(s), .. } => Some(format!("did you mean `{s}`?")),
            OverrideError::Unknown { .. } => Some("`hangar run --set` sets params the pipeline file defines".into()),
            OverrideError::NotKeyValue { .. } => Some("write `--set train.epochs=40` (a param's dotted key)".into()),
            _ => None,
        }
    }
}

/// `KEY=VALUE` of `--set`: the value is read as YAML (`40`, `0.1`, `true`, `[1, 2]`), so it
/// has a kind to check against the file's.
pub fn parse_set(arg: &str) -> Result<Override, OverrideError> {
    let from = "--set".to_string();
    let Some((key, text)) = arg.split_once('=') else {
        return Err(OverrideError::NotKeyValue { from, arg: arg.into() });
    };
    let key = key.trim();
    if key.is_empty() {
        return Err(OverrideError::NotKeyValue { from, arg: arg.into() });
    }
    let value = serde_yaml::from_str::<Value>(text).unwrap_or_else(|_| Value::String(text.to_string()));
    Ok(Override { key: key.to_string(), value, from })
}

/// The leaves of a YAML map file as overrides (`train: { epochs: 40 }` sets `train.epochs`).
pub fn read_params_file(path: &Path) -> Result<Vec<Override>, OverrideError> {
    let file = path.display().to_string();
    let text = hangar_util::text::read_text(path)
        .map_err(|e| OverrideError::File { file: file.clone(), message: e.to_string() })?;
    let doc: Value = hangar_util::yaml::from_str(&text)
        .map_err(|e| OverrideError::File { file: format!("{file}{}", e.position_suffix()), message: e.message })?;
    let Value::Mapping(_) = doc else {
        return Err(OverrideError::File { file, message: "a params file is a map of params to set".into() });
    };
    let mut out = vec![];
    leaves(&doc, String::new(), &mut |key, value| out.push(Override { key, value: value.clone(), from: file.clone() }));
    Ok(out)
}

/// Calls `f` with the dotted key and value of every leaf of `v` (a value that is not a
/// non-empty map).
fn leaves(v: &Value, prefix: String, f: &mut impl FnMut(String, &Value)) {
    match v {
        Value::Mapping(m) if !m.is_empty() => {
            for (k, x) in m {
                let k = super::template::scalar_text(k).unwrap_or_default();
                leaves(x, if prefix.is_empty() { k } else { format!("{prefix}.{k}") }, f);
            }
        }
        _ => f(prefix, v),
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Sequence(_) => "a list",
        Value::Mapping(_) => "a map",
        Value::Tagged(_) => "a tagged value",
    }
}

/// Applies `o` to `params`, keeping each value's kind (text is accepted for a string param
/// whatever it reads as: `--set name=42` sets the string "42").
pub(crate) fn apply(params: &mut Value, o: &Override) -> Result<(), OverrideError> {
    let mut known = vec![];
    leaves(params, String::new(), &mut |key, _| known.push(key));
    let unknown = || OverrideError::Unknown {
        from: o.from.clone(),
        key: o.key.clone(),
        suggestion: hangar_util::suggest::did_you_mean(&o.key, known.iter().map(String::as_str)),
    };
    let mut slot = &mut *params;
    for seg in o.key.split('.') {
        let Value::Mapping(m) = slot else { return Err(unknown()) };
        slot = m.get_mut(Value::String(seg.to_string())).ok_or_else(unknown)?;
    }
    let given = || match &o.value {
        Value::String(s) => s.clone(),
        v => serde_yaml::to_string(v).unwrap_or_default().trim().to_string(),
    };
    let value = match (&*slot, &o.value) {
        (Value::Mapping(m), _) => {
            let keys: Vec<String> = m.keys().filter_map(|k| super::template::scalar_text(k).ok()).collect();
            return Err(OverrideError::IsMap { from: o.from.clone(), key: o.key.clone(), keys: keys.join(", ") });
        }
        (Value::String(_), Value::String(_)) => o.value.clone(),
        (Value::String(_), Value::Number(_) | Value::Bool(_)) => Value::String(given()),
        (Value::Number(_), Value::Number(_))
        | (Value::Bool(_), Value::Bool(_))
        | (Value::Sequence(_), Value::Sequence(_))
        | (Value::Null, _) => o.value.clone(),
        (old, _) => {
            return Err(OverrideError::WrongType {
                from: o.from.clone(),
                key: o.key.clone(),
                expected: kind(old),
                given: given(),
            })
        }
    };
    *slot = value;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> Value {
        serde_yaml::from_str("alpha: 0.05\ntrain: { epochs: 12, preset: small, augment: true }\ntargets: [0.6, 1.0]\n")
            .unwrap()
    }

    #[test]
    fn overrides_keep_the_kind_of_the_file_value() {
        let mut p = params();
        for arg in ["alpha=0.1", "train.epochs=40", "train.preset=cpu", "train.augment=false", "targets=[1.0]"] {
            apply(&mut p, &parse_set(arg).unwrap()).unwrap();
        }
        let want: Value =
            serde_yaml::from_str("alpha: 0.1\ntrain: { epochs: 40, preset: cpu, augment: false }\ntargets: [1.0]\n")
                .unwrap();
        assert_eq!(p, want);
        // A string param takes any text.
        apply(&mut p, &parse_set("train.preset=42").unwrap()).unwrap();
        assert_eq!(p["train"]["preset"], Value::String("42".into()));
    }

    #[test]
    fn unknown_keys_wrong_kinds_and_maps_are_errors() {
        let mut p = params();
        let e = apply(&mut p, &parse_set("train.epoch=40").unwrap()).unwrap_err();
        assert_eq!(e.to_string(), "--set: `params` has no `train.epoch`");
        assert_eq!(hangar_util::hint::Hint::hint(&e).as_deref(), Some("did you mean `train.epochs`?"));
        let e = apply(&mut p, &parse_set("train.epochs=many").unwrap()).unwrap_err();
        assert_eq!(e.to_string(), "--set: `params.train.epochs` is a number in the file; `many` is not");
        let e = apply(&mut p, &parse_set("train=1").unwrap()).unwrap_err();
        assert!(e.to_string().contains("is a map; set one of its keys (epochs, preset, augment)"), "{e}");
        assert!(matches!(parse_set("alpha").unwrap_err(), OverrideError::NotKeyValue { .. }));
        assert_eq!(p, params(), "nothing applied");
    }
}
