//! The part vocabulary: the four classes every layer names (variants write them as OBJ
//! groups, the segmenter predicts them, the rules give each its mesh settings).

use serde::{Deserialize, Serialize};
use std::fmt;

/// A part class of the aircraft, in the reference data's label order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Part {
    Fuselage,
    Stabilizer,
    Engine,
    Wing,
}

/// A name that is not a part.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown part `{name}`{}; parts: {}", .hint.as_ref().map(|h| format!(" (did you mean `{h}`?)")).unwrap_or_default(), Part::NAMES.join(", "))]
pub struct UnknownPart {
    pub name: String,
    pub hint: Option<String>,
}

impl Part {
    /// All parts, in label order (0 fuselage, 1 stabilizer, 2 engine, 3 wing).
    pub const ALL: [Part; 4] = [Part::Fuselage, Part::Stabilizer, Part::Engine, Part::Wing];
    /// Their names, in the same order (the OBJ group names and class labels).
    pub const NAMES: [&'static str; 4] = ["fuselage", "stabilizer", "engine", "wing"];

    pub fn name(self) -> &'static str {
        Part::NAMES[self.index()]
    }

    /// The class index (label order).
    pub fn index(self) -> usize {
        self as usize
    }

    pub fn from_index(i: usize) -> Option<Part> {
        Part::ALL.get(i).copied()
    }

    /// The part of exactly this name.
    pub fn from_name(s: &str) -> Option<Part> {
        Part::ALL.into_iter().find(|p| p.name() == s)
    }

    /// `from_name` with an error that lists the parts and suggests the closest.
    pub fn parse(s: &str) -> Result<Part, UnknownPart> {
        Part::from_name(s)
            .ok_or_else(|| UnknownPart { name: s.to_string(), hint: crate::suggest::did_you_mean(s, Part::NAMES) })
    }

    /// The part a data set's spelling names, case and surrounding space ignored: the
    /// AutoSurf specs write `Fuselages`, `Stabalizers` [sic], `Engines`, `Wings`.
    pub fn from_alias(name: &str) -> Option<Part> {
        match name.trim().to_ascii_lowercase().as_str() {
            "fuselage" | "fuselages" | "body" => Some(Part::Fuselage),
            "stabalizers" | "stabilizers" | "stabilizer" | "stabalizer" | "tail" | "empennage" => {
                Some(Part::Stabilizer)
            }
            "engine" | "engines" | "nacelle" | "nacelles" => Some(Part::Engine),
            "wing" | "wings" => Some(Part::Wing),
            _ => None,
        }
    }
}

/// The canonical label of a spec's part name: the part's name for a known spelling,
/// otherwise the name trimmed and lowercased (a part the vocabulary does not know keeps
/// its own label).
pub fn canonical_name(name: &str) -> String {
    Part::from_alias(name).map(|p| p.name().to_string()).unwrap_or_else(|| name.trim().to_ascii_lowercase())
}

impl fmt::Display for Part {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_indices_and_aliases_agree() {
        for (i, p) in Part::ALL.into_iter().enumerate() {
            assert_eq!(p.index(), i);
            assert_eq!(Part::from_index(i), Some(p));
            assert_eq!(Part::from_name(p.name()), Some(p));
            assert_eq!(Part::from_alias(&format!(" {}S ", p.name().to_uppercase())), Some(p));
        }
        assert_eq!(Part::from_alias("Stabalizers"), Some(Part::Stabilizer));
        assert_eq!(canonical_name(" Canard "), "canard");
        assert_eq!(Part::from_index(4), None);
    }

    #[test]
    fn unknown_parts_get_a_suggestion() {
        let e = Part::parse("wnig").unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown part `wnig` (did you mean `wing`?); parts: fuselage, stabilizer, engine, wing"
        );
        assert!(Part::parse("zzzzzz").unwrap_err().hint.is_none());
    }
}
