//! Lenient serde helpers for built-in kinds' `with:` arguments, written once for all kinds.
//!
//! A rendered template is text (`count: ${params.count}` arrives as `"4"`, see
//! `jobs::Vars::render_with`), so a number or a boolean argument is accepted as itself or as
//! its text. Use them on argument fields:
//!
//! ```ignore
//! #[serde(default, deserialize_with = "args::opt")]
//! epochs: Option<usize>,
//! #[serde(deserialize_with = "args::list")]
//! holdout: Vec<String>,
//! ```
//!
//! Every helper deserializes a `serde_json::Value` first: arguments always come as JSON.

use serde::de::{Deserialize, DeserializeOwned, Deserializer, Error as _};
use serde_json::Value;

/// A scalar argument type and its lenient reading.
pub trait Scalar: Sized {
    /// `Err(what was expected)` when `v` is neither the value nor its text.
    fn from_json(v: &Value) -> Result<Self, &'static str>;
}

const NUMBER: &str = "a number";
const WHOLE: &str = "a whole number >= 0";

impl Scalar for f64 {
    fn from_json(v: &Value) -> Result<f64, &'static str> {
        match v {
            Value::Number(n) => n.as_f64().ok_or(NUMBER),
            Value::String(s) => s.trim().parse().map_err(|_| NUMBER),
            _ => Err(NUMBER),
        }
    }
}

/// A whole number >= 0: an integer, a float without a fraction (`20.0`), or their text.
fn whole(v: &Value) -> Result<u64, &'static str> {
    let from_f64 = |x: f64| (x >= 0.0 && x.fract() == 0.0 && x < u64::MAX as f64).then_some(x as u64).ok_or(WHOLE);
    match v {
        Value::Number(n) => n.as_u64().map(Ok).unwrap_or_else(|| n.as_f64().map_or(Err(WHOLE), from_f64)),
        Value::String(s) => {
            let s = s.trim();
            s.parse::<u64>().or_else(|_| s.parse::<f64>().map_err(|_| WHOLE).and_then(from_f64))
        }
        _ => Err(WHOLE),
    }
}

impl Scalar for u64 {
    fn from_json(v: &Value) -> Result<u64, &'static str> {
        whole(v)
    }
}

impl Scalar for usize {
    fn from_json(v: &Value) -> Result<usize, &'static str> {
        whole(v).and_then(|n| usize::try_from(n).map_err(|_| WHOLE))
    }
}

impl Scalar for bool {
    fn from_json(v: &Value) -> Result<bool, &'static str> {
        const BOOL: &str = "true or false";
        match v {
            Value::Bool(b) => Ok(*b),
            Value::String(s) => match s.trim() {
                "true" => Ok(true),
                "false" => Ok(false),
                _ => Err(BOOL),
            },
            _ => Err(BOOL),
        }
    }
}

/// Text only: a number where a name or a path is expected is a mistake worth naming.
impl Scalar for String {
    fn from_json(v: &Value) -> Result<String, &'static str> {
        v.as_str().map(str::to_string).ok_or("text")
    }
}

/// `v` as JSON text for a message, short.
fn shown(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 60 {
        format!("{}...", s.chars().take(57).collect::<String>())
    } else {
        s
    }
}

fn one<T: Scalar, E: serde::de::Error>(v: &Value) -> Result<T, E> {
    T::from_json(v).map_err(|what| E::custom(format!("must be {what}, not {}", shown(v))))
}

/// A scalar argument, as itself or its text.
pub fn scalar<'de, D: Deserializer<'de>, T: Scalar>(d: D) -> Result<T, D::Error> {
    one(&Value::deserialize(d)?)
}

/// An optional scalar argument (with `#[serde(default)]`): `null` is absent.
pub fn opt<'de, D: Deserializer<'de>, T: Scalar>(d: D) -> Result<Option<T>, D::Error> {
    match Value::deserialize(d)? {
        Value::Null => Ok(None),
        v => one(&v).map(Some),
    }
}

/// A list argument: a list of scalars, or one scalar (a one-element list), each lenient.
/// A list param rendered (`${params.holdout}`) arrives as a list of texts.
pub fn list<'de, D: Deserializer<'de>, T: Scalar>(d: D) -> Result<Vec<T>, D::Error> {
    match Value::deserialize(d)? {
        Value::Array(items) => items
            .iter()
            .enumerate()
            .map(|(i, x)| {
                T::from_json(x).map_err(|what| D::Error::custom(format!("[{i}] must be {what}, not {}", shown(x))))
            })
            .collect(),
        v => one(&v).map(|x| vec![x]),
    }
}

/// An optional list argument (with `#[serde(default)]`): `null` is absent.
pub fn opt_list<'de, D: Deserializer<'de>, T: Scalar>(d: D) -> Result<Option<Vec<T>>, D::Error> {
    match Value::deserialize(d)? {
        Value::Null => Ok(None),
        v => list(v).map(Some).map_err(D::Error::custom),
    }
}

/// The field names of the struct `T` deserializes as (its argument names), in declaration
/// order; empty when `T` is not a struct. Asks `T`'s `Deserialize` with a deserializer that
/// records what `deserialize_struct` is given and stops.
pub(crate) fn field_names<T: DeserializeOwned>() -> &'static [&'static str] {
    let mut names: &'static [&'static str] = &[];
    let _ = T::deserialize(Introspect(&mut names));
    names
}

struct Introspect<'a>(&'a mut &'static [&'static str]);

impl<'de> Deserializer<'de> for Introspect<'_> {
    type Error = serde::de::value::Error;

    fn deserialize_any<V: serde::de::Visitor<'de>>(self, _: V) -> Result<V::Value, Self::Error> {
        Err(Self::Error::custom("not a struct"))
    }

    fn deserialize_struct<V: serde::de::Visitor<'de>>(
        self,
        _name: &'static str,
        fields: &'static [&'static str],
        _: V,
    ) -> Result<V::Value, Self::Error> {
        *self.0 = fields;
        Err(Self::Error::custom("introspected"))
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf option
        unit unit_struct newtype_struct seq tuple tuple_struct map enum identifier ignored_any
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[derive(Debug, serde::Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct A {
        #[serde(deserialize_with = "scalar")]
        n: f64,
        #[serde(default, deserialize_with = "opt")]
        w: Option<usize>,
        #[serde(default, deserialize_with = "opt")]
        b: Option<bool>,
        #[serde(default, deserialize_with = "list")]
        l: Vec<String>,
        #[serde(default, deserialize_with = "opt_list")]
        xs: Option<Vec<f64>>,
    }

    fn a(v: Value) -> Result<A, String> {
        serde_json::from_value(v).map_err(|e| e.to_string())
    }

    #[test]
    fn numbers_as_themselves_or_their_text() {
        assert_eq!(a(json!({"n": 1.5})).unwrap().n, 1.5);
        assert_eq!(a(json!({"n": " 2e-3 "})).unwrap().n, 0.002);
        assert_eq!(a(json!({"n": 3})).unwrap().n, 3.0);
        let e = a(json!({"n": "many"})).unwrap_err();
        assert!(e.contains("must be a number, not \"many\""), "{e}");
        assert!(a(json!({"n": true})).is_err());
    }

    #[test]
    fn whole_numbers_refuse_fractions_and_negatives() {
        assert_eq!(a(json!({"n": 0, "w": 20})).unwrap().w, Some(20));
        assert_eq!(a(json!({"n": 0, "w": "12"})).unwrap().w, Some(12));
        assert_eq!(a(json!({"n": 0, "w": 20.0})).unwrap().w, Some(20));
        assert_eq!(a(json!({"n": 0, "w": "4.0"})).unwrap().w, Some(4));
        assert_eq!(a(json!({"n": 0, "w": null})).unwrap().w, None);
        for bad in [json!(-1), json!(1.5), json!("one"), json!([1]), json!("-2")] {
            let e = a(json!({"n": 0, "w": bad})).unwrap_err();
            assert!(e.contains("must be a whole number >= 0"), "{e}");
        }
    }

    #[test]
    fn booleans_as_themselves_or_their_text() {
        assert_eq!(a(json!({"n": 0, "b": true})).unwrap().b, Some(true));
        assert_eq!(a(json!({"n": 0, "b": "false"})).unwrap().b, Some(false));
        assert_eq!(a(json!({"n": 0, "b": " true "})).unwrap().b, Some(true));
        for bad in [json!("yes"), json!(1), json!("True")] {
            let e = a(json!({"n": 0, "b": bad})).unwrap_err();
            assert!(e.contains("must be true or false"), "{e}");
        }
    }

    #[test]
    fn lists_take_one_value_or_many() {
        assert_eq!(a(json!({"n": 0, "l": "x"})).unwrap().l, ["x"]);
        assert_eq!(a(json!({"n": 0, "l": ["x", "y"]})).unwrap().l, ["x", "y"]);
        let e = a(json!({"n": 0, "l": ["x", 3]})).unwrap_err();
        assert!(e.contains("[1] must be text, not 3"), "{e}");
        assert_eq!(a(json!({"n": 0, "xs": ["0.6", 1]})).unwrap().xs, Some(vec![0.6, 1.0]));
        assert_eq!(a(json!({"n": 0, "xs": "0.4"})).unwrap().xs, Some(vec![0.4]));
        assert_eq!(a(json!({"n": 0})).unwrap().xs, None);
    }

    #[test]
    fn field_names_are_the_structs() {
        assert_eq!(field_names::<A>(), ["n", "w", "b", "l", "xs"]);
        assert!(field_names::<u32>().is_empty());
    }
}
