//! Reading OpenVSP `.vsp3` files into the parameter tree (the subset described in
//! shared/docs/vsp3-subset.md). Unknown elements are ignored; a missing required element is
//! an error naming its path.

use super::model::{Container, Curve, Geom, Model, XSec};
use super::xml::{self, Element};
use crate::mesh::Bounds;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum Vsp3Error {
    #[error("{file}: {message}")]
    Malformed { file: String, message: String },
    #[error("{file}: cannot read: {source}")]
    Io { file: String, source: std::io::Error },
}

/// A model with what OpenVSP stored next to it: per-geom bounding boxes (world frame,
/// symmetric copies included), for validation.
#[derive(Debug, Clone)]
pub struct Vsp3 {
    pub model: Model,
    pub stored_bounds: Vec<Option<Bounds>>,
}

pub fn read(path: &Path) -> Result<Vsp3, Vsp3Error> {
    let file = path.display().to_string();
    let src = hangar_util::text::read_text(path).map_err(|e| match e {
        hangar_util::text::ReadError::Io(source) => Vsp3Error::Io { file: file.clone(), source },
        hangar_util::text::ReadError::NotUtf8(b) => Vsp3Error::Malformed { file: file.clone(), message: b.to_string() },
    })?;
    let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    parse(&src, &name).map_err(|message| Vsp3Error::Malformed { file, message })
}

fn need<'a>(e: &'a Element, name: &str, path: &str) -> Result<&'a Element, String> {
    e.child(name).ok_or_else(|| format!("missing element {path}/{name}"))
}

/// Parses `.vsp3` text; `name` becomes the model name.
pub fn parse(src: &str, name: &str) -> Result<Vsp3, String> {
    // The reader's messages stand as they are inside `Vsp3Error::Malformed`.
    let root = xml::parse(src).map_err(|e| e.to_string())?;
    if root.name != "Vsp_Geometry" {
        return Err(format!("not an OpenVSP file: the root element is <{}>, not <Vsp_Geometry>", root.name));
    }
    let vehicle = need(&root, "Vehicle", "Vsp_Geometry")?;
    let set_names = root
        .child("SetNames")
        .map(|s| s.children_named("Set").map(|e| e.text.trim().to_string()).collect())
        .unwrap_or_default();
    let mut model = Model { name: name.to_string(), geoms: vec![], set_names };
    let mut stored = Vec::new();
    for (gi, g) in vehicle.children_named("Geom").enumerate() {
        let path = format!("Vsp_Geometry/Vehicle/Geom[{gi}]");
        let (geom, bbox) = geom(g, &path)?;
        check_required(&geom, &path)?;
        model.geoms.push(geom);
        stored.push(bbox);
    }
    Ok(Vsp3 { model, stored_bounds: stored })
}

/// The parameters geometry cannot do without, by geom type and curve type: a file that
/// lacks one is refused with the element path (defaults would silently change the shape).
fn check_required(g: &Geom, path: &str) -> Result<(), String> {
    use super::model::curve_type as ct;
    let need = |c: &Container, group: &str, names: &[&str], at: &str| -> Result<(), String> {
        for n in names {
            if c.get(group, n).is_none() {
                return Err(format!("{at}/{group}: missing parameter `{n}` (geom `{}`)", g.name));
            }
        }
        Ok(())
    };
    let pc = format!("{path}/ParmContainer");
    let surf = if g.type_name == "Wing" { "WingGeom" } else { "FuselageGeom" };
    match g.type_name.as_str() {
        "Fuselage" | "Stack" | "Wing" | "Pod" | "Custom" => {
            need(&g.params, "XForm", &["X_Rel_Location", "Y_Rel_Location", "Z_Rel_Location"], &pc)?;
        }
        _ => return Ok(()),
    }
    match g.type_name.as_str() {
        "Fuselage" => need(&g.params, "Design", &["Length"], &pc)?,
        "Pod" => need(&g.params, "Design", &["Length", "FineRatio"], &pc)?,
        "Custom" => match g.custom_module.as_deref() {
            Some("Disk") => need(&g.params, "Design", &["Diameter"], &pc)?,
            Some("Cone") => need(&g.params, "Design", &["Diameter", "Height"], &pc)?,
            Some("Duct") => need(&g.params, "Design", &["Width", "Height", "Chord", "ThickChord"], &pc)?,
            _ => {}
        },
        _ => {}
    }
    for (i, x) in g.xsecs.iter().enumerate() {
        let at = format!("{path}/{surf}/XSecSurf/XSec[{i}]/ParmContainer");
        match g.type_name.as_str() {
            "Fuselage" => need(&x.params, "XSec", &["XLocPercent"], &at)?,
            "Stack" => need(&x.params, "XSec", &["XDelta", "YDelta", "ZDelta"], &at)?,
            "Wing" => need(&x.params, "XSec", &["Span", "Root_Chord", "Tip_Chord", "Sweep", "Dihedral"], &at)?,
            _ => {}
        }
        let cat = format!("{path}/{surf}/XSecSurf/XSec[{i}]/XSec/XSecCurve/ParmContainer");
        let c = &x.curve.params;
        match x.curve.curve_type {
            ct::CIRCLE => need(c, "XSecCurve", &["Circle_Diameter"], &cat)?,
            ct::ELLIPSE if g.type_name != "Wing" => need(c, "XSecCurve", &["Ellipse_Width", "Ellipse_Height"], &cat)?,
            ct::ROUNDED_RECTANGLE => need(c, "XSecCurve", &["RoundedRect_Width", "RoundedRect_Height"], &cat)?,
            ct::GENERAL_FUSE => need(c, "XSecCurve", &["Width", "Height"], &cat)?,
            ct::FOUR_SERIES | ct::SIX_SERIES => need(c, "XSecCurve", &["ThickChord"], &cat)?,
            ct::EDIT_CURVE => {
                need(c, "XSecCurve", &["Width", "Height"], &cat)?;
                for j in 0..x.curve.edit_points {
                    need(c, "XSecCurve", &[&format!("U_{j}"), &format!("X_{j}"), &format!("Y_{j}")], &cat)?;
                }
            }
            _ => {}
        }
    }
    Ok(())
}

/// The largest magnitude a stored value may have. Real files stay below 1e8 (Reynolds
/// numbers); a placement of 1e308 is finite but its geometry overflows to infinity.
pub const MAX_MAGNITUDE: f64 = 1e12;

/// A stored number: finite (`NaN`, `inf` and `1e999` are refused) and within
/// [`MAX_MAGNITUDE`]; `at` names the element for the message.
pub fn number(text: &str, at: &str) -> Result<f64, String> {
    let t = text.trim();
    let x: f64 = t.parse().map_err(|_| format!("{at}: `{t}` is not a number"))?;
    if !x.is_finite() {
        return Err(format!("{at}: `{t}` is not a finite number; give a finite value"));
    }
    if x.abs() > MAX_MAGNITUDE {
        return Err(format!("{at}: `{t}` is out of range (|value| > {MAX_MAGNITUDE:e}); no aircraft needs it"));
    }
    Ok(x)
}

/// Reads a `ParmContainer`: every child with `Value=` children is a group.
pub fn container(pc: &Element, path: &str) -> Result<Container, String> {
    let mut c = Container::default();
    for group in &pc.children {
        if group.name == "ID" || group.name == "Name" {
            continue;
        }
        for p in &group.children {
            if let Some(v) = p.attr("Value") {
                let at = format!("{path}/{}/{}", group.name, p.name);
                let x = number(v, &at)?;
                if let Some((lo, hi)) = super::model::limits(&group.name, &p.name) {
                    if !(lo..=hi).contains(&x) {
                        return Err(format!(
                            "{at}: `{}` is outside OpenVSP's limits {}",
                            v.trim(),
                            super::model::show_limits(lo, hi)
                        ));
                    }
                }
                c.set(&group.name, &p.name, x);
            }
        }
    }
    Ok(c)
}

fn int_text(e: &Element, name: &str, path: &str) -> Result<i32, String> {
    let t = &need(e, name, path)?.text;
    let v = number(t, &format!("{path}/{name}"))?;
    if v.abs() > i32::MAX as f64 {
        return Err(format!("{path}/{name}: `{}` is out of range for a type code", t.trim()));
    }
    Ok(v.round() as i32)
}

fn geom(g: &Element, path: &str) -> Result<(Geom, Option<Bounds>), String> {
    let pc = need(g, "ParmContainer", path)?;
    let pc_path = format!("{path}/ParmContainer");
    let id = need(pc, "ID", &pc_path)?.text.trim().to_string();
    // Names keep interior and trailing spaces (see the spec, 1.8); only newlines around
    // the element text are layout.
    let name = need(pc, "Name", &pc_path)?.text.trim_matches(['\n', '\r']).to_string();
    let params = container(pc, &pc_path)?;
    let base = need(g, "GeomBase", path)?;
    let type_name = need(base, "TypeName", &format!("{path}/GeomBase"))?.text.trim().to_string();
    let parent =
        base.child_text("ParentID").map(str::trim).filter(|p| !p.is_empty() && *p != "NONE").map(str::to_string);
    let user_sets = g
        .child("Geom")
        .and_then(|inner| inner.child("Set_List"))
        .map(|sl| {
            sl.text
                .split(',')
                .map(str::trim)
                .filter(|s| !s.is_empty())
                .enumerate()
                .filter(|(i, s)| *i >= 3 && *s == "1")
                .map(|(i, _)| i - 3)
                .collect()
        })
        .unwrap_or_default();
    let mut xsecs = Vec::new();
    let surf_parent = g.child("FuselageGeom").or_else(|| g.child("WingGeom"));
    if let Some(sp) = surf_parent {
        let sp_path = format!("{path}/{}", sp.name);
        let surf = need(sp, "XSecSurf", &sp_path)?;
        for (i, xs) in surf.children_named("XSec").enumerate() {
            xsecs.push(xsec(xs, &format!("{sp_path}/XSecSurf/XSec[{i}]"))?);
        }
    }
    let custom_module =
        g.child("CustomGeom").and_then(|c| c.child_text("ScriptFileModule")).map(|s| s.trim().to_string());
    let bbox = params.groups.get("BBox").and_then(|b| {
        let v = |k: &str| b.get(k).copied();
        let min = [v("X_Min")?, v("Y_Min")?, v("Z_Min")?];
        let len = [v("X_Len")?, v("Y_Len")?, v("Z_Len")?];
        Some(Bounds { min, max: [min[0] + len[0], min[1] + len[1], min[2] + len[2]] })
    });
    Ok((Geom { id, name, type_name, parent, user_sets, part: None, params, xsecs, custom_module }, bbox))
}

fn xsec(xs: &Element, path: &str) -> Result<XSec, String> {
    let pc = need(xs, "ParmContainer", path)?;
    let params = container(pc, &format!("{path}/ParmContainer"))?;
    let meta_path = format!("{path}/XSec");
    let meta = need(xs, "XSec", path)?;
    let xsec_type = int_text(meta, "Type", &meta_path)?;
    let curve_el = need(meta, "XSecCurve", &meta_path)?;
    let curve_path = format!("{meta_path}/XSecCurve");
    let cpc = need(curve_el, "ParmContainer", &curve_path)?;
    let cparams = container(cpc, &format!("{curve_path}/ParmContainer"))?;
    let inner = need(curve_el, "XSecCurve", &curve_path)?;
    let curve_type = int_text(inner, "Type", &format!("{curve_path}/XSecCurve"))?;
    // A count that does not parse was read as 0 points before: say so instead.
    let edit_points = match curve_el.child("EditCurveXSec").and_then(|e| e.child_text("NumPts")) {
        None => 0,
        Some(t) => t
            .trim()
            .parse::<usize>()
            .map_err(|_| format!("{curve_path}/EditCurveXSec/NumPts: `{}` is not a count of points", t.trim()))?,
    };
    let file_points = match find_deep(curve_el, "FileAirfoil") {
        Some(fa) => file_airfoil_points(fa, &format!("{curve_path}/.../FileAirfoil"))?,
        None => None,
    };
    Ok(XSec { xsec_type, params, curve: Curve { curve_type, params: cparams, edit_points, file_points } })
}

fn find_deep<'a>(e: &'a Element, name: &str) -> Option<&'a Element> {
    e.children.iter().find_map(|c| if c.name == name { Some(c) } else { find_deep(c, name) })
}

/// Upper and lower point lists of a file airfoil (`<UpperPnts>`/`<LowerPnts>`: "x, y, z,"
/// triples), when present; a token that is not a finite number is an error.
fn file_airfoil_points(fa: &Element, path: &str) -> Result<Option<super::model::AirfoilPoints>, String> {
    let read = |name: &str| -> Result<Option<Vec<[f64; 2]>>, String> {
        let Some(el) = fa.child(name) else { return Ok(None) };
        let at = format!("{path}/{name}");
        let nums = el
            .text
            .split([',', ' ', '\n', '\t', '\r'])
            .filter(|s| !s.trim().is_empty())
            .map(|s| number(s, &at))
            .collect::<Result<Vec<f64>, String>>()?;
        let pts: Vec<[f64; 2]> = nums.chunks_exact(3).map(|c| [c[0], c[1]]).collect();
        Ok((pts.len() >= 2).then_some(pts))
    };
    Ok(match (read("UpperPnts")?, read("LowerPnts")?) {
        (Some(u), Some(l)) => Some((u, l)),
        _ => None,
    })
}

#[cfg(test)]
mod tests {
    /// One fuselage of three sections; `curve` is the middle section's XSecCurve content.
    fn model(curve: &str) -> String {
        let xsec = |loc: f64, inner: &str| {
            format!(
                "<XSec><ParmContainer><XSec><XLocPercent Value=\"{loc}\"/></XSec></ParmContainer><XSec><Type>0</Type>\
                 <XSecCurve><ParmContainer><XSecCurve><Circle_Diameter Value=\"2\"/></XSecCurve></ParmContainer>{inner}\
                 </XSecCurve></XSec></XSec>"
            )
        };
        let point = "<XSecCurve><Type>0</Type></XSecCurve>";
        format!(
            "<Vsp_Geometry><Vehicle><Geom><ParmContainer><ID>G</ID><Name>b</Name><XForm><X_Rel_Location Value=\"0\"/>\
             <Y_Rel_Location Value=\"0\"/><Z_Rel_Location Value=\"0\"/></XForm><Design><Length Value=\"10\"/></Design>\
             </ParmContainer><GeomBase><TypeName>Fuselage</TypeName></GeomBase><FuselageGeom><XSecSurf>{}{}{}\
             </XSecSurf></FuselageGeom></Geom></Vehicle></Vsp_Geometry>",
            xsec(0.0, point),
            xsec(0.5, curve),
            xsec(1.0, point)
        )
    }

    #[test]
    fn counts_and_numbers_that_do_not_parse_are_errors_not_zeros() {
        assert!(super::parse(&model("<XSecCurve><Type>1</Type></XSecCurve>"), "m").is_ok());
        let bad = "<XSecCurve><Type>1</Type></XSecCurve><EditCurveXSec><NumPts>-3</NumPts></EditCurveXSec>";
        let e = super::parse(&model(bad), "m").unwrap_err();
        assert!(e.contains("XSec[1]/XSec/XSecCurve/EditCurveXSec/NumPts: `-3` is not a count"), "{e}");
        let e = super::parse(&model("<XSecCurve><Type>NaN</Type></XSecCurve>"), "m").unwrap_err();
        assert!(e.contains("XSecCurve/XSecCurve/Type: `NaN` is not a finite number"), "{e}");
    }
}
