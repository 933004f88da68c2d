//! serde_yaml with the field and place of every error, for every reader of user YAML
//! (pipelines, aircraft, variant specs, rule sets).
//!
//! serde_yaml puts its own path in front of a message and " at line L column C" behind
//! it; readers show the field and the position themselves, so both are taken off here,
//! once.

use serde::de::DeserializeOwned;

/// A deserialisation error: the field path (`parts.wing.edge_length`; empty for the
/// document), its 1-based position when serde_yaml knows it, and the bare message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct YamlError {
    pub path: String,
    pub line: Option<usize>,
    pub column: Option<usize>,
    pub message: String,
}

impl YamlError {
    /// For "unknown field/variant `x`, expected one of `a`, `b`": the closest expected name.
    pub fn suggestion(&self) -> Option<String> {
        if !(self.message.starts_with("unknown field") || self.message.starts_with("unknown variant")) {
            return None;
        }
        let quoted: Vec<&str> = self.message.split('`').skip(1).step_by(2).collect();
        let (word, expected) = quoted.split_first()?;
        crate::suggest::did_you_mean(word, expected.iter().copied())
    }

    /// `:line:column` to append to a file name, or nothing.
    pub fn position_suffix(&self) -> String {
        match (self.line, self.column) {
            (Some(l), Some(c)) => format!(":{l}:{c}"),
            _ => String::new(),
        }
    }
}

/// Deserialises `src` as a `T`, tracking the field path of an error.
pub fn from_str<T: DeserializeOwned>(src: &str) -> Result<T, YamlError> {
    let de = serde_yaml::Deserializer::from_str(src);
    serde_path_to_error::deserialize(de).map_err(|e| from_path_error(e, |p| p.to_string()))
}

/// The error of a `serde_path_to_error` deserialisation, with the path written by `path`
/// (callers with their own path style pass it).
pub fn from_path_error(
    e: serde_path_to_error::Error<serde_yaml::Error>,
    path: impl FnOnce(&serde_path_to_error::Path) -> String,
) -> YamlError {
    let path = path(e.path());
    let inner = e.into_inner();
    YamlError {
        line: inner.location().map(|l| l.line()),
        column: inner.location().map(|l| l.column()),
        message: bare_message(&inner, &path),
        path,
    }
}

/// serde_yaml's message without its position suffix and without its own path in front
/// (when that path is a prefix of `path`, or has no spaces and `path` is empty).
pub fn bare_message(e: &serde_yaml::Error, path: &str) -> String {
    let mut msg = e.to_string();
    if let Some(i) = msg.find(" at line ") {
        msg.truncate(i);
    }
    if let Some((head, rest)) = msg.split_once(": ") {
        if !head.contains(' ') && (path.starts_with(head) || path.is_empty() || path == ".") {
            msg = rest.to_string();
        }
    }
    msg
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        edge_length: f64,
    }
    #[derive(Debug, serde::Deserialize)]
    #[allow(dead_code)]
    struct Outer {
        part: Inner,
    }

    #[test]
    fn errors_carry_path_position_and_a_bare_message() {
        let e = from_str::<Outer>("part:\n  edge_lenght: 1\n").unwrap_err();
        assert_eq!(e.path, "part.edge_lenght");
        assert_eq!((e.line, e.column), (Some(2), Some(3)));
        assert!(e.message.starts_with("unknown field `edge_lenght`"), "{}", e.message);
        assert!(!e.message.contains(" at line "), "{}", e.message);
        assert_eq!(e.suggestion().as_deref(), Some("edge_length"));
        assert_eq!(e.position_suffix(), ":2:3");

        let e = from_str::<Outer>("part:\n  edge_length: many\n").unwrap_err();
        assert_eq!(e.path, "part.edge_length");
        assert!(e.message.starts_with("invalid type"), "{}", e.message);
        assert_eq!(e.suggestion(), None);
    }
}
