//! Hangar's compact YAML aircraft format. It maps onto the same parameter tree as `.vsp3`
//! (same geom types, group names and parameter names), so a variant spec addresses both
//! the same way; it only adds shorthands for what OpenVSP spreads over many parameters.
//!
//! ```yaml
//! name: demo-jet
//! geoms:
//!   - name: fuselage
//!     type: Fuselage
//!     part: fuselage                 # the part label (fuselage | wing | stabilizer | engine)
//!     params: { Design: { Length: 30 } }
//!     xsecs:
//!       - { curve: point, XSec: { XLocPercent: 0 }, tangent: { angle: 80, strength: 0.8 } }
//!       - { curve: ellipse, XSec: { XLocPercent: 0.2 }, XSecCurve: { Ellipse_Width: 3, Ellipse_Height: 3.4 } }
//!       - { curve: point, XSec: { XLocPercent: 1 }, tangent: { angle: -20 } }
//!   - name: wing
//!     type: Wing
//!     sym: xz                        # Sym/Sym_Planar_Flag: none | xy | xz | yz (combinable: "xz+xy")
//!     params: { XForm: { X_Rel_Location: 11, Z_Rel_Location: -1 } }
//!     xsecs:
//!       - { curve: naca4, XSec: { Tip_Chord: 6 }, XSecCurve: { ThickChord: 0.14 } }
//!       - { curve: naca4, XSec: { Span: 14, Root_Chord: 6, Tip_Chord: 2, Sweep: 28, Dihedral: 5 } }
//! ```

use super::model::{curve_type, xsec_type, Container, Curve, Geom, Model, XSec};
use indexmap::IndexMap;
use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAircraft {
    name: Option<String>,
    #[serde(default)]
    description: Option<String>,
    geoms: Vec<RawGeom>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGeom {
    name: String,
    #[serde(rename = "type")]
    type_name: String,
    #[serde(default)]
    parent: Option<String>,
    #[serde(default)]
    part: Option<String>,
    #[serde(default)]
    sym: Option<String>,
    /// User sets (as in `.vsp3` `Set_List`), for variant specs that map parts by set.
    #[serde(default)]
    sets: Vec<usize>,
    /// Custom geom script module: Duct, Disk, Cone.
    #[serde(default)]
    script: Option<String>,
    #[serde(default)]
    params: Params,
    #[serde(default)]
    xsecs: Vec<RawXSec>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawXSec {
    curve: String,
    #[serde(default, rename = "XSec", deserialize_with = "xsec_values")]
    xsec: IndexMap<String, f64>,
    #[serde(default, rename = "XSecCurve", deserialize_with = "xsec_curve_values")]
    xsec_curve: IndexMap<String, f64>,
    /// Body sections: the same tangent angle (degrees) and strength on all four sides.
    #[serde(default)]
    tangent: Option<RawTangent>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTangent {
    angle: Num,
    #[serde(default = "one")]
    strength: Num,
}

fn one() -> Num {
    Num(1.0)
}

/// `params:` groups of values; each value is checked against OpenVSP's limits for its
/// group and name while serde_yaml still knows where it is.
#[derive(Debug, Default)]
struct Params(IndexMap<String, IndexMap<String, f64>>);

impl<'de> Deserialize<'de> for Params {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Params;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a map of parameter groups")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Params, A::Error> {
                let mut out = IndexMap::new();
                while let Some(group) = map.next_key::<String>()? {
                    let values = map.next_value_seed(Group(&group))?;
                    out.insert(group, values);
                }
                Ok(Params(out))
            }
        }
        d.deserialize_map(V)
    }
}

/// The values of one group, named for the limit check.
struct Group<'a>(&'a str);

impl<'de> serde::de::DeserializeSeed<'de> for Group<'_> {
    type Value = IndexMap<String, f64>;
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        struct V<'a>(&'a str);
        impl<'de> serde::de::Visitor<'de> for V<'_> {
            type Value = IndexMap<String, f64>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "a map of `{}` parameter values", self.0)
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
                let mut out = IndexMap::new();
                while let Some(name) = map.next_key::<String>()? {
                    let v = map.next_value::<Num>()?.0;
                    if let Some((lo, hi)) = super::model::limits(self.0, &name) {
                        if !(lo..=hi).contains(&v) {
                            return Err(serde::de::Error::custom(format!(
                                "`{}.{name}: {v}` is outside OpenVSP's limits {}",
                                self.0,
                                super::model::show_limits(lo, hi)
                            )));
                        }
                    }
                    out.insert(name, v);
                }
                Ok(out)
            }
        }
        d.deserialize_map(V(self.0))
    }
}

fn xsec_values<'de, D: serde::Deserializer<'de>>(d: D) -> Result<IndexMap<String, f64>, D::Error> {
    serde::de::DeserializeSeed::deserialize(Group("XSec"), d)
}

fn xsec_curve_values<'de, D: serde::Deserializer<'de>>(d: D) -> Result<IndexMap<String, f64>, D::Error> {
    serde::de::DeserializeSeed::deserialize(Group("XSecCurve"), d)
}

/// A parameter value: finite (`.nan`, `.inf` and `1e999` are refused, located by
/// serde_yaml) and within the `.vsp3` reader's magnitude bound.
#[derive(Debug, Clone, Copy)]
struct Num(f64);

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = f64;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a number")
            }
            fn visit_f64<E>(self, v: f64) -> Result<f64, E> {
                Ok(v)
            }
            fn visit_i64<E>(self, v: i64) -> Result<f64, E> {
                Ok(v as f64)
            }
            fn visit_u64<E>(self, v: u64) -> Result<f64, E> {
                Ok(v as f64)
            }
            // YAML leaves `1e999` a string (no float holds it): say what it is.
            fn visit_str<E: serde::de::Error>(self, s: &str) -> Result<f64, E> {
                match s.trim().parse::<f64>() {
                    Ok(v) if !v.is_finite() => Ok(v),
                    _ => Err(E::invalid_type(serde::de::Unexpected::Str(s), &self)),
                }
            }
        }
        let v = d.deserialize_any(V)?;
        if !v.is_finite() {
            return Err(serde::de::Error::custom(format!("{v} is not a finite number; give a finite value")));
        }
        if v.abs() > super::vsp3::MAX_MAGNITUDE {
            return Err(serde::de::Error::custom(format!(
                "{v:e} is out of range (|value| > {:e}); no aircraft needs it",
                super::vsp3::MAX_MAGNITUDE
            )));
        }
        Ok(Num(v))
    }
}

/// Parses the YAML text of an aircraft; errors name the line, column and field.
pub fn parse(src: &str, file: &str) -> Result<Model, String> {
    hangar_util::text::check_yaml(src, hangar_util::text::MAX_YAML_DEPTH)
        .map_err(|d| format!("{file}:{}:{}: {d}", d.line, d.column))?;
    let raw: RawAircraft = hangar_util::yaml::from_str(src)
        .map_err(|e| format!("{file}{}: `{}`: {}", e.position_suffix(), e.path, e.message))?;

    let _ = raw.description;
    let mut model = Model { name: raw.name.unwrap_or_else(|| file.to_string()), geoms: vec![], set_names: vec![] };
    let ids: Vec<String> = (0..raw.geoms.len()).map(|i| format!("G{i:03}")).collect();
    for (gi, g) in raw.geoms.iter().enumerate() {
        let at = |what: &str| format!("{file}: geoms[{gi}] (`{}`): {what}", g.name);
        model.geoms.push(geom(&raw.geoms, &ids, gi, &at)?);
    }
    Ok(model)
}

/// Geom `gi` of `geoms` (ids given by `ids`, errors placed by `at`): its type checked, its
/// `sym` and `parent` shorthands resolved, its xsecs converted.
fn geom(geoms: &[RawGeom], ids: &[String], gi: usize, at: &dyn Fn(&str) -> String) -> Result<Geom, String> {
    let g = &geoms[gi];
    let known = ["Fuselage", "Stack", "Wing", "Pod", "Blank", "Custom"];
    if !known.contains(&g.type_name.as_str()) {
        let hint = hangar_util::suggest::did_you_mean(&g.type_name, known)
            .map(|s| format!(" (did you mean `{s}`?)"))
            .unwrap_or_default();
        return Err(at(&format!("unknown type `{}`{hint}; known: {}", g.type_name, known.join(", "))));
    }
    let mut params = Container::default();
    for (group, values) in &g.params.0 {
        for (k, v) in values {
            params.set(group, k, *v);
        }
    }
    if let Some(sym) = &g.sym {
        params.set("Sym", "Sym_Planar_Flag", sym_flag(sym, at)?);
    }
    let parent = match &g.parent {
        None => None,
        Some(p) => {
            let pi = geoms
                .iter()
                .position(|o| &o.name == p)
                .ok_or_else(|| at(&format!("parent `{p}` is not a geom of this aircraft")))?;
            Some(ids[pi].clone())
        }
    };
    let xtype = match g.type_name.as_str() {
        "Wing" => xsec_type::WING,
        "Stack" => xsec_type::STACK,
        _ => xsec_type::FUSE,
    };
    let mut xsecs = Vec::new();
    for (xi, x) in g.xsecs.iter().enumerate() {
        xsecs.push(xsec(x, xi, xtype, at)?);
    }
    if matches!(g.type_name.as_str(), "Fuselage" | "Stack" | "Wing") && xsecs.len() < 2 {
        return Err(at("needs at least two xsecs"));
    }
    if g.type_name == "Custom" && g.script.is_none() {
        return Err(at("a Custom geom needs `script: Duct | Disk | Cone`"));
    }
    Ok(Geom {
        id: ids[gi].clone(),
        name: g.name.clone(),
        type_name: g.type_name.clone(),
        parent,
        user_sets: g.sets.clone(),
        part: g.part.clone(),
        params,
        xsecs,
        custom_module: g.script.clone(),
    })
}

/// `sym: xz+xy` as `Sym_Planar_Flag`: the sum of each named plane's bit.
fn sym_flag(sym: &str, at: &dyn Fn(&str) -> String) -> Result<f64, String> {
    let mut flag = 0.0;
    for s in sym.split('+').map(str::trim) {
        flag += match s {
            "none" | "" => 0.0,
            "xy" => 1.0,
            "xz" => 2.0,
            "yz" => 4.0,
            other => return Err(at(&format!("`sym: {other}`: use none, xy, xz, yz (or a combination like xz+xy)"))),
        };
    }
    Ok(flag)
}

/// Xsec `xi` of a geom: its curve named, the `tangent` shorthand spread over all four
/// sides (incoming and outgoing), the edit curve's points counted.
fn xsec(x: &RawXSec, xi: usize, xtype: i32, at: &dyn Fn(&str) -> String) -> Result<XSec, String> {
    let ct = curve_type::from_name(&x.curve).ok_or_else(|| {
        at(&format!("xsecs[{xi}]: unknown curve `{}` (point, circle, ellipse, super_ellipse, rounded_rectangle, general_fuse, naca4, naca6, edit_curve)", x.curve))
    })?;
    let mut xp = Container::default();
    for (k, v) in &x.xsec {
        xp.set("XSec", k, *v);
    }
    if let Some(t) = &x.tangent {
        for side in ["Top", "Right", "Bottom", "Left"] {
            for lr in ["L", "R"] {
                xp.set("XSec", &format!("{side}{lr}Angle"), t.angle.0);
                xp.set("XSec", &format!("{side}{lr}Strength"), t.strength.0);
                xp.set("XSec", &format!("{side}{lr}AngleSet"), 1.0);
            }
        }
    }
    let mut cp = Container::default();
    for (k, v) in &x.xsec_curve {
        cp.set("XSecCurve", k, *v);
    }
    let edit_points = (0..).take_while(|j| cp.get("XSecCurve", &format!("X_{j}")).is_some()).count();
    Ok(XSec {
        xsec_type: xtype,
        params: xp,
        curve: Curve { curve_type: ct, params: cp, edit_points, file_points: None },
    })
}
