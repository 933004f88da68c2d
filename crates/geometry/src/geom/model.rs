//! The aircraft model as a parameter tree: geoms with parameter containers and cross
//! sections, addressed as (geom, group, name) exactly as OpenVSP and variant specs do.
//! Both the `.vsp3` reader and Hangar's YAML aircraft format produce this tree.

use std::collections::BTreeMap;

/// One parameter group: name -> value.
pub type Group = BTreeMap<String, f64>;

/// A parameter container: groups of named values.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Container {
    pub groups: BTreeMap<String, Group>,
}

impl Container {
    pub fn get(&self, group: &str, name: &str) -> Option<f64> {
        self.groups.get(group)?.get(name).copied()
    }
    /// A value with a default for parameters the file may omit.
    pub fn or(&self, group: &str, name: &str, default: f64) -> f64 {
        self.get(group, name).unwrap_or(default)
    }
    pub fn set(&mut self, group: &str, name: &str, v: f64) {
        self.groups.entry(group.to_string()).or_default().insert(name.to_string(), v);
    }
}

/// XSec types (stored as element text in `.vsp3`).
pub mod xsec_type {
    pub const FUSE: i32 = 0;
    pub const STACK: i32 = 1;
    pub const WING: i32 = 2;
}

/// XSecCurve type ids (OpenVSP 3.32).
pub mod curve_type {
    pub const POINT: i32 = 0;
    pub const CIRCLE: i32 = 1;
    pub const ELLIPSE: i32 = 2;
    pub const SUPER_ELLIPSE: i32 = 3;
    pub const ROUNDED_RECTANGLE: i32 = 4;
    pub const GENERAL_FUSE: i32 = 5;
    pub const FOUR_SERIES: i32 = 7;
    pub const SIX_SERIES: i32 = 8;
    pub const EDIT_CURVE: i32 = 11;
    pub const FILE_AIRFOIL: i32 = 12;

    pub fn name(t: i32) -> &'static str {
        match t {
            POINT => "point",
            CIRCLE => "circle",
            ELLIPSE => "ellipse",
            SUPER_ELLIPSE => "super_ellipse",
            ROUNDED_RECTANGLE => "rounded_rectangle",
            GENERAL_FUSE => "general_fuse",
            6 => "file_fuse",
            FOUR_SERIES => "naca4",
            SIX_SERIES => "naca6",
            9 => "biconvex",
            10 => "wedge",
            EDIT_CURVE => "edit_curve",
            FILE_AIRFOIL => "file_airfoil",
            13 => "cst_airfoil",
            14 => "vkt_airfoil",
            15 => "four_digit_mod",
            16 => "five_digit",
            17 => "five_digit_mod",
            18 => "one_six_series",
            _ => "unknown",
        }
    }

    pub fn from_name(s: &str) -> Option<i32> {
        (-1..20).find(|&t| name(t) == s && t != -1)
    }
}

/// Upper and lower surface points of a file airfoil, each leading edge -> trailing edge.
pub type AirfoilPoints = (Vec<[f64; 2]>, Vec<[f64; 2]>);

/// A 2-D cross-section curve.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Curve {
    pub curve_type: i32,
    /// Groups `XSecCurve` (shape), `Cap`, `Close`, `Trim`, ...
    pub params: Container,
    /// Points of an edit curve (`NumPts`).
    pub edit_points: usize,
    /// Points of a file airfoil (upper and lower, each LE -> TE, unit chord), if any.
    pub file_points: Option<AirfoilPoints>,
}

/// One cross section: its placement parameters (group `XSec`) and its curve.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct XSec {
    pub xsec_type: i32,
    pub params: Container,
    pub curve: Curve,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Geom {
    pub id: String,
    /// Exactly as stored (may hold interior or trailing spaces).
    pub name: String,
    /// `Fuselage`, `Stack`, `Wing`, `Pod`, `Blank`, `Custom`, ...
    pub type_name: String,
    pub parent: Option<String>,
    /// User-set membership: indices i of `Set_i`.
    pub user_sets: Vec<usize>,
    /// Part label given directly (Hangar YAML `part:`), if any.
    pub part: Option<String>,
    pub params: Container,
    pub xsecs: Vec<XSec>,
    /// Script module of a custom geom (`Duct`, `Disk`, `Cone`).
    pub custom_module: Option<String>,
}

/// An aircraft: its geoms in file order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Model {
    pub name: String,
    pub geoms: Vec<Geom>,
    pub set_names: Vec<String>,
}

/// Why a (geom, group, name) address does not resolve.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("no geom named `{0}`")]
    NoGeom(String),
    #[error("geom name `{0}` is ambiguous: {1} geoms have it (ids {2})")]
    Ambiguous(String, usize, String),
    #[error("geom `{geom}` has no group `{group}`")]
    NoGroup { geom: String, group: String },
    #[error("geom `{geom}` has no parameter `{name}` in group `{group}`{hint}")]
    NoParam { geom: String, group: String, name: String, hint: String },
}

impl Model {
    /// The geom named `name`: exact match first, then a whitespace-trimmed match; more
    /// than one match is an error naming the ids.
    pub fn find_geom(&self, name: &str) -> Result<usize, ParamError> {
        let exact: Vec<usize> = (0..self.geoms.len()).filter(|&i| self.geoms[i].name == name).collect();
        let hits = if exact.is_empty() {
            (0..self.geoms.len()).filter(|&i| self.geoms[i].name.trim() == name.trim()).collect()
        } else {
            exact
        };
        match hits.len() {
            0 => Err(ParamError::NoGeom(name.to_string())),
            1 => Ok(hits[0]),
            n => Err(ParamError::Ambiguous(
                name.to_string(),
                n,
                hits.iter().map(|&i| self.geoms[i].id.as_str()).collect::<Vec<_>>().join(", "),
            )),
        }
    }

    fn slot(&self, g: usize, group: &str) -> Option<(&Container, String)> {
        let geom = &self.geoms[g];
        if let Some((base, idx)) = group.rsplit_once('_') {
            if let Ok(i) = idx.parse::<usize>() {
                let xs = geom.xsecs.get(i)?;
                return match base {
                    "XSec" => Some((&xs.params, "XSec".into())),
                    "XSecCurve" => Some((&xs.curve.params, "XSecCurve".into())),
                    _ => None,
                };
            }
        }
        Some((&geom.params, group.to_string()))
    }

    /// The value at (geom, group, name).
    pub fn param(&self, geom: &str, group: &str, name: &str) -> Result<f64, ParamError> {
        let g = self.find_geom(geom)?;
        self.param_of(g, group, name)
    }

    pub fn param_of(&self, g: usize, group: &str, name: &str) -> Result<f64, ParamError> {
        let geom_name = self.geoms[g].name.clone();
        let no_group = || ParamError::NoGroup { geom: geom_name.clone(), group: group.to_string() };
        let (c, gname) = self.slot(g, group).ok_or_else(no_group)?;
        let grp = c.groups.get(&gname).ok_or_else(no_group)?;
        grp.get(name).copied().ok_or_else(|| {
            let near = hangar_util::suggest::did_you_mean(name, grp.keys().map(String::as_str));
            ParamError::NoParam {
                geom: geom_name,
                group: group.to_string(),
                name: name.to_string(),
                hint: near.map(|n| format!(" (did you mean `{n}`?)")).unwrap_or_default(),
            }
        })
    }

    /// Sets an existing parameter.
    pub fn set_param_of(&mut self, g: usize, group: &str, name: &str, v: f64) -> Result<(), ParamError> {
        self.param_of(g, group, name)?;
        let geom = &mut self.geoms[g];
        if let Some((base, idx)) = group.rsplit_once('_') {
            if let Ok(i) = idx.parse::<usize>() {
                let xs = &mut geom.xsecs[i];
                let c = if base == "XSec" { &mut xs.params } else { &mut xs.curve.params };
                c.set(base, name, v);
                return Ok(());
            }
        }
        geom.params.set(group, name, v);
        Ok(())
    }

    /// Every parameter as ((group, name), value) of geom `g`, XSec groups as `XSec_i`.
    pub fn params_of(&self, g: usize) -> Vec<(String, String, f64)> {
        let geom = &self.geoms[g];
        let mut out = Vec::new();
        for (gn, grp) in &geom.params.groups {
            for (n, v) in grp {
                out.push((gn.clone(), n.clone(), *v));
            }
        }
        for (i, xs) in geom.xsecs.iter().enumerate() {
            for (n, v) in xs.params.groups.get("XSec").into_iter().flatten() {
                out.push((format!("XSec_{i}"), n.clone(), *v));
            }
            for (n, v) in xs.curve.params.groups.get("XSecCurve").into_iter().flatten() {
                out.push((format!("XSecCurve_{i}"), n.clone(), *v));
            }
        }
        out
    }
}

/// A resolved (geom, group, name) address.
#[derive(Debug, Clone, PartialEq)]
pub struct Address {
    pub geom: usize,
    pub group: String,
    pub name: String,
    /// Set when the address was resolved through a documented alias.
    pub note: Option<String>,
}

/// How a variant range relates to the base value.
#[derive(Debug, Clone, PartialEq)]
pub enum RangeCheck {
    Inside,
    /// Outside, but within a factor of two: rounding, or a deliberate shift.
    Outside {
        by: f64,
    },
    /// Far outside: the whole range is a factor `factor` away from the base value, which
    /// looks like a typo (FL_13 `WingGeom/XSec_2/Tip_Chord`).
    Suspicious {
        factor: f64,
    },
}

/// `[lo, hi]` of [`limits`] for messages: `[1e-8, 1e12]`, `[-89, 89]`.
pub fn show_limits(lo: f64, hi: f64) -> String {
    let f = |x: f64| if x != 0.0 && !(1e-3..1e6).contains(&x.abs()) { format!("{x:e}") } else { format!("{x}") };
    format!("[{}, {}]", f(lo), f(hi))
}

/// OpenVSP's limits for the parameters that matter (vsp3-subset.md, Appendix A).
pub fn limits(group: &str, name: &str) -> Option<(f64, f64)> {
    let g = group.split('_').next().unwrap_or(group);
    Some(match (g, name) {
        ("XForm", n) if n.ends_with("_Rel_Rotation") => (-180.0, 180.0),
        ("XForm", "Origin") => (0.0, 1.0),
        ("Design", "Length") => (1e-8, 1e12),
        ("Design", "FineRatio") => (1.0, 1000.0),
        ("XSec", "XLocPercent") => (0.0, 1.0),
        ("XSec", "YLocPercent" | "ZLocPercent") => (-1.0, 1.0),
        ("XSec", "XRotate" | "YRotate" | "ZRotate" | "Twist") => (-180.0, 180.0),
        ("XSec", "Span") => (1e-6, 1e6),
        ("XSec", "Root_Chord" | "Tip_Chord") => (0.0, 1e6),
        ("XSec", "Sweep" | "Sec_Sweep") => (-89.0, 89.0),
        ("XSec", "Sweep_Location" | "Twist_Location") => (0.0, 1.0),
        ("XSec", "Dihedral") => (-360.0, 360.0),
        ("XSecCurve", "Width" | "Height") => (1e-12, 1e12),
        ("XSecCurve", n) if n.starts_with("Circle_") || n.starts_with("Ellipse_") || n.starts_with("RoundedRect_") => {
            (0.0, 1e12)
        }
        ("XSecCurve", "RoundRect_Keystone") => (0.0, 1.0),
        ("XSecCurve", "ThickChord") => (0.0, 1.0),
        ("XSecCurve", "Camber") => (0.0, 0.09),
        ("XSecCurve", "CamberLoc") => (0.1, 0.9),
        ("XSecCurve", "TopStr" | "BotStr" | "UpStr" | "LowStr") => (0.0, 5.0),
        _ => return None,
    })
}

/// Classifies range [lo, hi] against the base value.
pub fn audit_range(base: f64, lo: f64, hi: f64) -> RangeCheck {
    if base >= lo && base <= hi {
        return RangeCheck::Inside;
    }
    let near = if base < lo { lo } else { hi };
    let factor = if base.abs() > 1e-12 && near.abs() > 1e-12 && base.signum() == near.signum() {
        (near / base).abs().max((base / near).abs())
    } else {
        1.0
    };
    if factor >= 2.0 {
        RangeCheck::Suspicious { factor }
    } else {
        RangeCheck::Outside { by: (base - near).abs() }
    }
}

impl Model {
    /// Resolves an address as variant specs write it. One documented alias: an edit-curve
    /// section addressed as `Ellipse_Width`/`Ellipse_Height` (A-10 `MainBody`
    /// `XSecCurve_1`, whose curve is an edit curve) means its `Width`/`Height`.
    pub fn resolve(&self, geom: &str, group: &str, name: &str) -> Result<Address, ParamError> {
        let g = self.find_geom(geom)?;
        match self.param_of(g, group, name) {
            Ok(_) => Ok(Address { geom: g, group: group.to_string(), name: name.to_string(), note: None }),
            Err(e @ ParamError::NoParam { .. }) => {
                let alias = match name {
                    "Ellipse_Width" => "Width",
                    "Ellipse_Height" => "Height",
                    _ => return Err(e),
                };
                let idx = group.strip_prefix("XSecCurve_").and_then(|i| i.parse::<usize>().ok());
                let is_edit = idx
                    .and_then(|i| self.geoms[g].xsecs.get(i))
                    .is_some_and(|x| x.curve.curve_type == curve_type::EDIT_CURVE);
                if is_edit && self.param_of(g, group, alias).is_ok() {
                    Ok(Address {
                        geom: g,
                        group: group.to_string(),
                        name: alias.to_string(),
                        note: Some(format!("`{geom}` {group} is an edit curve: `{name}` is read as its `{alias}`")),
                    })
                } else {
                    Err(e)
                }
            }
            Err(e) => Err(e),
        }
    }

    pub fn get(&self, a: &Address) -> f64 {
        self.param_of(a.geom, &a.group, &a.name).unwrap_or(f64::NAN)
    }

    /// Sets a parameter the way OpenVSP's update does for wing chords: a section's
    /// `Root_Chord` is also the previous section's `Tip_Chord`, and a `Tip_Chord` the next
    /// section's `Root_Chord` (vsp3-subset.md §4.3.2); setting in spec order makes the
    /// later write win.
    pub fn set(&mut self, a: &Address, v: f64) -> Result<(), ParamError> {
        self.set_param_of(a.geom, &a.group, &a.name, v)?;
        if self.geoms[a.geom].type_name != "Wing" {
            return Ok(());
        }
        let Some(i) = a.group.strip_prefix("XSec_").and_then(|i| i.parse::<usize>().ok()) else { return Ok(()) };
        let n = self.geoms[a.geom].xsecs.len();
        match a.name.as_str() {
            "Root_Chord" if i >= 1 => self.geoms[a.geom].xsecs[i - 1].params.set("XSec", "Tip_Chord", v),
            "Tip_Chord" if i + 1 < n => self.geoms[a.geom].xsecs[i + 1].params.set("XSec", "Root_Chord", v),
            _ => {}
        }
        Ok(())
    }
}
