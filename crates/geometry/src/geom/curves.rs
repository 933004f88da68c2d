//! Cross-section curves: closed 2-D curves c(t), t in [0, 4], evaluated at any t.
//!
//! Body curves are centred and run right (+x, t=0) -> bottom (t=1) -> left (t=2) -> top
//! (t=3). Airfoils run trailing edge (t=0) -> lower surface -> leading edge (t=2) -> upper
//! surface, with x from the leading edge (0) to the chord. Formulas: vsp3-subset.md, §3.

use super::model::{curve_type as ct, Curve};
use std::f64::consts::PI;

pub type P2 = [f64; 2];

/// How a curve is used: as a body section, or as a wing airfoil of a given chord.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Role {
    Body,
    Airfoil { chord: f64 },
}

/// A curve ready to evaluate.
pub struct Evaluator<'a> {
    curve: &'a Curve,
    role: Role,
    /// Width and height of the shape (for Hermite scales and DeltaX/DeltaY).
    pub width: f64,
    pub height: f64,
    warnings: Vec<String>,
}

fn p(c: &Curve, name: &str, default: f64) -> f64 {
    c.params.or("XSecCurve", name, default)
}

impl<'a> Evaluator<'a> {
    pub fn new(curve: &'a Curve, role: Role) -> Evaluator<'a> {
        let mut warnings = vec![];
        let (width, height) = match (curve.curve_type, role) {
            (_, Role::Airfoil { chord }) => {
                let h = match curve.curve_type {
                    ct::ELLIPSE => p(curve, "Ellipse_Height", 0.0),
                    _ => chord * p(curve, "ThickChord", 0.1),
                };
                (chord, h)
            }
            (ct::POINT, _) => (0.0, 0.0),
            (ct::CIRCLE, _) => {
                let d = p(curve, "Circle_Diameter", 1.0);
                (d, d)
            }
            (ct::ELLIPSE, _) => (p(curve, "Ellipse_Width", 1.0), p(curve, "Ellipse_Height", 1.0)),
            (ct::SUPER_ELLIPSE, _) => (p(curve, "Super_Width", 1.0), p(curve, "Super_Height", 1.0)),
            (ct::ROUNDED_RECTANGLE, _) => (p(curve, "RoundedRect_Width", 1.0), p(curve, "RoundedRect_Height", 1.0)),
            (ct::GENERAL_FUSE, _) | (ct::EDIT_CURVE, _) => (p(curve, "Width", 1.0), p(curve, "Height", 1.0)),
            (other, _) => {
                let w =
                    ["Width", "Ellipse_Width", "Circle_Diameter"].iter().find_map(|n| curve.params.get("XSecCurve", n));
                let h = ["Height", "Ellipse_Height", "Circle_Diameter"]
                    .iter()
                    .find_map(|n| curve.params.get("XSecCurve", n));
                warnings.push(format!(
                    "curve type {} ({other}) is not supported; {}",
                    ct::name(other),
                    if w.is_some() { "drawn as an ellipse of its width and height" } else { "drawn as a point" }
                ));
                (w.unwrap_or(0.0), h.or(w).unwrap_or(0.0))
            }
        };
        if p(curve, "ShiftLE", 0.0).abs() > 1e-12 {
            warnings.push("ShiftLE is not supported and is ignored".into());
        }
        Evaluator { curve, role, width, height, warnings }
    }

    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// The curve at parameter `t` (wrapped into [0, 4)), with the generic modifiers
    /// (Theta, Scale, DeltaX, DeltaY) applied.
    pub fn at(&self, t: f64) -> P2 {
        let t = t.rem_euclid(4.0);
        let raw = self.shape(t);
        let theta = p(self.curve, "Theta", 0.0).to_radians();
        let scale = p(self.curve, "Scale", 1.0);
        let (s, c) = theta.sin_cos();
        let q = [scale * (c * raw[0] - s * raw[1]), scale * (s * raw[0] + c * raw[1])];
        let w = self.width;
        [q[0] + p(self.curve, "DeltaX", 0.0) * w, q[1] + p(self.curve, "DeltaY", 0.0) * w]
    }

    fn shape(&self, t: f64) -> P2 {
        let c = self.curve;
        if let Role::Airfoil { chord } = self.role {
            return match c.curve_type {
                ct::ELLIPSE => {
                    let phi = PI * t / 2.0;
                    [chord / 2.0 * (1.0 + phi.cos()), -self.height / 2.0 * phi.sin()]
                }
                ct::SIX_SERIES => scale2(airfoil_6(c, t), chord),
                ct::FILE_AIRFOIL if c.file_points.is_some() => scale2(file_airfoil(c, t), chord),
                _ => scale2(airfoil_4(c, t), chord),
            };
        }
        let (w, h) = (self.width, self.height);
        match c.curve_type {
            ct::POINT => [0.0, 0.0],
            ct::CIRCLE | ct::ELLIPSE => {
                let phi = PI * t / 2.0;
                [w / 2.0 * phi.cos(), -h / 2.0 * phi.sin()]
            }
            ct::SUPER_ELLIPSE => super_ellipse(c, t, w, h),
            ct::ROUNDED_RECTANGLE => rounded_rect(c, t, w, h),
            ct::GENERAL_FUSE => general_fuse(c, t, w, h),
            ct::EDIT_CURVE => edit_curve(c, t, w, h),
            _ if w > 0.0 || h > 0.0 => {
                let phi = PI * t / 2.0;
                [w / 2.0 * phi.cos(), -h / 2.0 * phi.sin()]
            }
            _ => [0.0, 0.0],
        }
    }
}

fn scale2(q: P2, s: f64) -> P2 {
    [q[0] * s, q[1] * s]
}

/// The 4-digit thickness polynomial coefficients: classic, or re-solved for a sharp
/// trailing edge keeping the TE slope, the values at x=0.1 and 0.3 and the slope at 0.3.
fn thickness_coefficients(sharp: bool) -> [f64; 5] {
    let a = [0.2969, -0.1260, -0.3516, 0.2843, -0.1015];
    if !sharp {
        return a;
    }
    let val = |x: f64| [x.sqrt(), x, x * x, x.powi(3), x.powi(4)];
    let der = |x: f64| [0.5 / x.sqrt(), 1.0, 2.0 * x, 3.0 * x * x, 4.0 * x.powi(3)];
    let dotp = |r: [f64; 5]| r.iter().zip(&a).map(|(p, q)| p * q).sum::<f64>();
    let rows = [val(1.0), der(1.0), val(0.1), val(0.3), der(0.3)];
    let rhs = [0.0, dotp(der(1.0)), dotp(val(0.1)), dotp(val(0.3)), dotp(der(0.3))];
    solve5(rows, rhs)
}

fn solve5(mut m: [[f64; 5]; 5], mut b: [f64; 5]) -> [f64; 5] {
    for col in 0..5 {
        let piv = (col..5).max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs())).unwrap_or(col);
        m.swap(col, piv);
        b.swap(col, piv);
        for r in 0..5 {
            if r != col && m[col][col] != 0.0 {
                let f = m[r][col] / m[col][col];
                for k in 0..5 {
                    m[r][k] -= f * m[col][k];
                }
                b[r] -= f * b[col];
            }
        }
    }
    let mut x = [0.0; 5];
    for i in 0..5 {
        x[i] = if m[i][i] != 0.0 { b[i] / m[i][i] } else { 0.0 };
    }
    x
}

/// Position along the chord for airfoil parameter t: cosine-clustered at LE and TE.
/// Returns (x, upper?).
fn chord_station(t: f64) -> (f64, bool) {
    if t <= 2.0 {
        let s = t / 2.0;
        ((1.0 + (PI * s).cos()) / 2.0, false)
    } else {
        let s = (t - 2.0) / 2.0;
        ((1.0 - (PI * s).cos()) / 2.0, true)
    }
}

fn thickness(x: f64, tc: f64, a: &[f64; 5]) -> f64 {
    let x = x.clamp(0.0, 1.0);
    tc / 0.2 * (a[0] * x.sqrt() + a[1] * x + a[2] * x * x + a[3] * x.powi(3) + a[4] * x.powi(4))
}

fn place_on_camber(x: f64, yt: f64, yc: f64, slope: f64, upper: bool, invert: bool) -> P2 {
    let th = slope.atan();
    let (s, c) = th.sin_cos();
    let q = if upper { [x - yt * s, yc + yt * c] } else { [x + yt * s, yc - yt * c] };
    if invert {
        [q[0], -q[1]]
    } else {
        q
    }
}

/// NACA 4-series, unit chord.
fn airfoil_4(c: &Curve, t: f64) -> P2 {
    let tc = p(c, "ThickChord", 0.12);
    let m = p(c, "Camber", 0.0);
    let pp = p(c, "CamberLoc", 0.4).clamp(0.05, 0.95);
    let a = thickness_coefficients(p(c, "SharpTEFlag", 1.0) > 0.5);
    let (x, upper) = chord_station(t);
    let (yc, dyc) = if m == 0.0 {
        (0.0, 0.0)
    } else if x <= pp {
        (m / (pp * pp) * (2.0 * pp * x - x * x), 2.0 * m / (pp * pp) * (pp - x))
    } else {
        let k = m / ((1.0 - pp) * (1.0 - pp));
        (k * ((1.0 - 2.0 * pp) + 2.0 * pp * x - x * x), 2.0 * k * (pp - x))
    };
    place_on_camber(x, thickness(x, tc, &a), yc, dyc, upper, p(c, "Invert", 0.0) > 0.5)
}

/// NACA 6-series approximation (vsp3-subset.md §3.9): 4-digit thickness at the same t/c
/// with the NACA a-series mean line for design lift `IdealCl` and loading `A`.
fn airfoil_6(c: &Curve, t: f64) -> P2 {
    let tc = p(c, "ThickChord", 0.1);
    let cli = p(c, "IdealCl", 0.0);
    let a = p(c, "A", 1.0).clamp(0.0, 1.0);
    let coef = thickness_coefficients(true);
    let (x, upper) = chord_station(t);
    let yc = |x: f64| mean_line_a(x.clamp(1e-9, 1.0 - 1e-9), a, cli);
    let h = 1e-5;
    let slope = if x > 2.0 * h && x < 1.0 - 2.0 * h { (yc(x + h) - yc(x - h)) / (2.0 * h) } else { 0.0 };
    let y0 = if (1e-9..=1.0 - 1e-9).contains(&x) { yc(x) } else { 0.0 };
    place_on_camber(x, thickness(x, tc, &coef), y0, slope, upper, false)
}

fn xlnx(x: f64) -> f64 {
    if x <= 0.0 {
        0.0
    } else {
        x * x.ln()
    }
}

/// The NACA a-series mean line y_c/c (Abbott & von Doenhoff).
fn mean_line_a(x: f64, a: f64, cli: f64) -> f64 {
    if cli == 0.0 {
        return 0.0;
    }
    if (1.0 - a).abs() < 1e-6 {
        return -cli / (4.0 * PI) * (xlnx(1.0 - x) + xlnx(x));
    }
    let sq_ln = |d: f64| if d.abs() < 1e-15 { 0.0 } else { 0.5 * d * d * d.abs().ln() };
    let g = -(1.0 / (1.0 - a)) * (a * a * (0.5 * a.max(1e-15).ln() - 0.25) + 0.25);
    let hh = (1.0 / (1.0 - a)) * (sq_ln(1.0 - a) - 0.25 * (1.0 - a).powi(2)) + g;
    let term = (1.0 / (1.0 - a)) * (sq_ln(a - x) - sq_ln(1.0 - x) + 0.25 * (1.0 - x).powi(2) - 0.25 * (a - x).powi(2));
    cli / (2.0 * PI * (a + 1.0)) * (term - xlnx(x) + g - hh * x)
}

/// An airfoil from stored points: upper and lower lists interpolated in x.
fn file_airfoil(c: &Curve, t: f64) -> P2 {
    let (up, lo) = c.file_points.as_ref().expect("checked by the caller");
    let (x, upper) = chord_station(t);
    let list = if upper { up } else { lo };
    let (x0, x1) = (
        list.iter().map(|q| q[0]).fold(f64::INFINITY, f64::min),
        list.iter().map(|q| q[0]).fold(f64::NEG_INFINITY, f64::max),
    );
    let span = (x1 - x0).max(1e-12);
    let xs = x0 + x * span;
    let mut pts: Vec<P2> = list.clone();
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]));
    let y = match pts.windows(2).find(|w| xs >= w[0][0] && xs <= w[1][0]) {
        Some(w) => {
            let f = if w[1][0] > w[0][0] { (xs - w[0][0]) / (w[1][0] - w[0][0]) } else { 0.0 };
            w[0][1] + f * (w[1][1] - w[0][1])
        }
        None => pts.last().map(|q| q[1]).unwrap_or(0.0),
    };
    [(xs - x0) / span, y / span]
}

fn super_ellipse(c: &Curve, t: f64, w: f64, h: f64) -> P2 {
    let m = p(c, "Super_M", 2.0).max(0.05);
    let n = p(c, "Super_N", 2.0).max(0.05);
    let phi = PI * t / 2.0;
    let (s, co) = phi.sin_cos();
    let f = |v: f64, e: f64| v.signum() * v.abs().powf(2.0 / e);
    [w / 2.0 * f(co, m), -h / 2.0 * f(s, n)]
}

/// The eight polyline points of a rounded rectangle at t = 0, 0.5, ..., 3.5.
fn rounded_rect_points(c: &Curve, w: f64, h: f64) -> [P2; 8] {
    let k = p(c, "RoundRect_Keystone", 0.5);
    let sk = p(c, "RoundRect_Skew", 0.0);
    let vsk = p(c, "RoundRect_VSkew", 0.0);
    let (w2, h2) = (w / 2.0, h / 2.0);
    let (wt2, wb2) = (k * w, (1.0 - k) * w);
    let (wo, ho) = (sk * w2, vsk * h2);
    [
        [w2, ho],
        [wb2 - wo, -h2 + ho],
        [-wo, -h2],
        [-wb2 - wo, -h2 - ho],
        [-w2, -ho],
        [-wt2 + wo, h2 - ho],
        [wo, h2],
        [wt2 + wo, h2 + ho],
    ]
}

fn corner_radii(c: &Curve) -> [f64; 4] {
    // Order: BR (t=0.5), BL (1.5), TL (2.5), TR (3.5).
    let tr = p(c, "RoundRectXSec_Radius", 0.0);
    let (br, bl, tl) =
        (p(c, "RoundRectXSec_RadiusBR", tr), p(c, "RoundRectXSec_RadiusBL", tr), p(c, "RoundRectXSec_RadiusTL", tr));
    match p(c, "RoundedRect_RadiusSymmetryType", 0.0).round() as i32 {
        3 => [tr; 4],
        2 => [tr, tl, tl, tr],
        1 => [br, br, tl, tl],
        _ => [br, bl, tl, tr],
    }
}

fn lerp(a: P2, b: P2, f: f64) -> P2 {
    [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f]
}

fn rounded_rect(c: &Curve, t: f64, w: f64, h: f64) -> P2 {
    if w <= 0.0 || h <= 0.0 {
        let d = [[w / 2.0, 0.0], [0.0, -h / 2.0], [-w / 2.0, 0.0], [0.0, h / 2.0]];
        let i = (t.floor() as usize) % 4;
        return lerp(d[i], d[(i + 1) % 4], t - t.floor());
    }
    let pts = rounded_rect_points(c, w, h);
    let radii = corner_radii(c);
    // Quarter [ci, ci + 1) runs from one mid point over corner ci to the next mid point.
    let (ci, f) = ((t.floor() as usize) % 4, t - t.floor());
    let prev = pts[(2 * ci) % 8];
    let cor = pts[(2 * ci + 1) % 8];
    let next = pts[(2 * ci + 2) % 8];
    let r = radii[ci];
    if r <= 1e-12 {
        return if f < 0.5 { lerp(prev, cor, f * 2.0) } else { lerp(cor, next, (f - 0.5) * 2.0) };
    }
    // A tangent circular fillet between the two edges meeting at the corner; the quarter
    // [prev, next] is parametrised by arc length.
    let e1 = [cor[0] - prev[0], cor[1] - prev[1]];
    let e2 = [next[0] - cor[0], next[1] - cor[1]];
    let (l1, l2) = ((e1[0] * e1[0] + e1[1] * e1[1]).sqrt(), (e2[0] * e2[0] + e2[1] * e2[1]).sqrt());
    if l1 < 1e-12 || l2 < 1e-12 {
        return lerp(prev, next, f);
    }
    let u1 = [e1[0] / l1, e1[1] / l1];
    let u2 = [e2[0] / l2, e2[1] / l2];
    let turn = (u1[0] * u2[1] - u1[1] * u2[0]).atan2(u1[0] * u2[0] + u1[1] * u2[1]);
    let d = (r * (turn.abs() / 2.0).tan()).min(l1.min(l2) * 0.999);
    let r = d / (turn.abs() / 2.0).tan().max(1e-12);
    let t1 = [cor[0] - u1[0] * d, cor[1] - u1[1] * d];
    let t2 = [cor[0] + u2[0] * d, cor[1] + u2[1] * d];
    let arc = r * turn.abs();
    // The corner (the middle of the fillet) stays at the quarter's middle parameter, as
    // OpenVSP's key corners do; each half is parametrised by arc length.
    let (first, second) = ((l1 - d) + arc / 2.0, arc / 2.0 + (l2 - d));
    let s = if f < 0.5 { f * 2.0 * first } else { first + (f - 0.5) * 2.0 * second };
    if s <= l1 - d {
        lerp(prev, t1, s / (l1 - d).max(1e-12))
    } else if s <= l1 - d + arc {
        // Centre on the inner side of the turn.
        let nrm = if turn > 0.0 { [-u1[1], u1[0]] } else { [u1[1], -u1[0]] };
        let centre = [t1[0] + nrm[0] * r, t1[1] + nrm[1] * r];
        let a0 = (t1[1] - centre[1]).atan2(t1[0] - centre[0]);
        let a = a0 + turn * (s - (l1 - d)) / arc.max(1e-12);
        [centre[0] + r * a.cos(), centre[1] + r * a.sin()]
    } else {
        lerp(t2, next, (s - l1 + d - arc) / (l2 - d).max(1e-12))
    }
}

fn bezier(p0: P2, p1: P2, p2: P2, p3: P2, u: f64) -> P2 {
    let v = 1.0 - u;
    let (a, b, c, d) = (v * v * v, 3.0 * v * v * u, 3.0 * v * u * u, u * u * u);
    [a * p0[0] + b * p1[0] + c * p2[0] + d * p3[0], a * p0[1] + b * p1[1] + c * p2[1] + d * p3[1]]
}

fn general_fuse(c: &Curve, t: f64, w: f64, h: f64) -> P2 {
    let m = p(c, "MaxWidthLoc", 0.0);
    let (at, ab) = (p(c, "TopTanAngle", 90.0).to_radians(), p(c, "BotTanAngle", 90.0).to_radians());
    let (ts, bs, us, ls) = (p(c, "TopStr", 0.83), p(c, "BotStr", 0.83), p(c, "UpStr", 0.83), p(c, "LowStr", 0.83));
    let top = [0.0, h / 2.0];
    let bot = [0.0, -h / 2.0];
    let q = [w / 2.0, m * h / 2.0];
    // Right half: Q -> bottom (t in [0,1]), top -> Q (t in [3,4]).
    let lower = |u: f64| {
        bezier(
            q,
            [q[0] - ls * h * ab.cos() / 3.0, q[1] - ls * h * ab.sin() / 3.0],
            [bot[0] + bs * w / 3.0, bot[1]],
            bot,
            u,
        )
    };
    let upper = |u: f64| {
        bezier(
            top,
            [top[0] + ts * w / 3.0, top[1]],
            [q[0] - us * h * at.cos() / 3.0, q[1] + us * h * at.sin() / 3.0],
            q,
            u,
        )
    };
    let mirror = |pt: P2| [-pt[0], pt[1]];
    match t {
        t if t < 1.0 => lower(t),
        t if t < 2.0 => mirror(lower(2.0 - t)),
        t if t < 3.0 => mirror(upper(t - 2.0)),
        t => upper(t - 3.0),
    }
}

fn edit_points(c: &Curve, w: f64, h: f64) -> Vec<(f64, P2)> {
    let n = c.edit_points.max((0..).take_while(|j| c.params.get("XSecCurve", &format!("X_{j}")).is_some()).count());
    (0..n)
        .filter_map(|j| {
            let u = c.params.get("XSecCurve", &format!("U_{j}"))?;
            let x = c.params.get("XSecCurve", &format!("X_{j}"))?;
            let y = c.params.get("XSecCurve", &format!("Y_{j}"))?;
            Some((4.0 * u, [x * w, y * h]))
        })
        .collect()
}

fn edit_curve(c: &Curve, t: f64, w: f64, h: f64) -> P2 {
    let pts = edit_points(c, w, h);
    if pts.is_empty() {
        return [0.0, 0.0];
    }
    if pts.len() == 1 {
        return pts[0].1;
    }
    match p(c, "CurveType", 0.0).round() as i32 {
        2 if pts.len() >= 4 && (pts.len() - 1).is_multiple_of(3) => {
            let segs = (pts.len() - 1) / 3;
            for k in 0..segs {
                let (t0, t1) = (pts[3 * k].0, pts[3 * k + 3].0);
                if t <= t1 || k == segs - 1 {
                    let u = if t1 > t0 { ((t - t0) / (t1 - t0)).clamp(0.0, 1.0) } else { 0.0 };
                    return bezier(pts[3 * k].1, pts[3 * k + 1].1, pts[3 * k + 2].1, pts[3 * k + 3].1, u);
                }
            }
            pts[0].1
        }
        1 if pts.len() > 3 => pchip(&pts, t),
        _ => linear(&pts, t),
    }
}

fn segment_of(pts: &[(f64, P2)], t: f64) -> usize {
    (0..pts.len() - 1).find(|&i| t <= pts[i + 1].0).unwrap_or(pts.len() - 2)
}

fn linear(pts: &[(f64, P2)], t: f64) -> P2 {
    let i = segment_of(pts, t);
    let (t0, t1) = (pts[i].0, pts[i + 1].0);
    let f = if t1 > t0 { ((t - t0) / (t1 - t0)).clamp(0.0, 1.0) } else { 0.0 };
    lerp(pts[i].1, pts[i + 1].1, f)
}

/// Monotone piecewise cubic Hermite (Fritsch-Carlson), periodic across the closing point.
fn pchip(pts: &[(f64, P2)], t: f64) -> P2 {
    let n = pts.len();
    let slope = |i: usize, k: usize| {
        let dt = pts[i + 1].0 - pts[i].0;
        if dt.abs() < 1e-12 {
            0.0
        } else {
            (pts[i + 1].1[k] - pts[i].1[k]) / dt
        }
    };
    let deriv = |i: usize, k: usize| -> f64 {
        // Neighbouring secants, wrapping around the closed curve at the ends.
        let (a, b) = if i == 0 || i == n - 1 { (slope(n - 2, k), slope(0, k)) } else { (slope(i - 1, k), slope(i, k)) };
        if a * b <= 0.0 {
            0.0
        } else {
            2.0 * a * b / (a + b)
        }
    };
    let i = segment_of(pts, t);
    let (t0, t1) = (pts[i].0, pts[i + 1].0);
    let dt = t1 - t0;
    if dt.abs() < 1e-12 {
        return pts[i].1;
    }
    let s = ((t - t0) / dt).clamp(0.0, 1.0);
    let (h00, h10, h01, h11) = (
        2.0 * s.powi(3) - 3.0 * s * s + 1.0,
        s.powi(3) - 2.0 * s * s + s,
        -2.0 * s.powi(3) + 3.0 * s * s,
        s.powi(3) - s * s,
    );
    let mut out = [0.0; 2];
    for k in 0..2 {
        out[k] = h00 * pts[i].1[k] + h10 * dt * deriv(i, k) + h01 * pts[i + 1].1[k] + h11 * dt * deriv(i + 1, k);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::model::Container;

    fn curve(t: i32, params: &[(&str, f64)]) -> Curve {
        let mut c = Container::default();
        for (k, v) in params {
            c.set("XSecCurve", k, *v);
        }
        Curve { curve_type: t, params: c, ..Default::default() }
    }

    #[test]
    fn sharp_te_naca_closes_and_keeps_thickness() {
        let c = curve(ct::FOUR_SERIES, &[("ThickChord", 0.12), ("SharpTEFlag", 1.0)]);
        let e = Evaluator::new(&c, Role::Airfoil { chord: 2.0 });
        let te_lo = e.at(0.0);
        let te_up = e.at(3.999999);
        assert!((te_lo[0] - 2.0).abs() < 1e-9 && te_lo[1].abs() < 1e-6 && te_up[1].abs() < 1e-5);
        assert!(e.at(2.0)[0].abs() < 1e-12);
        // Max thickness ~ 12 % of chord near x = 0.3.
        let ymax = (0..400).map(|i| e.at(2.0 + 2.0 * i as f64 / 400.0)[1]).fold(0.0, f64::max);
        assert!((ymax - 0.12).abs() < 0.01, "{ymax}");
    }

    #[test]
    fn body_curves_follow_the_parametrisation() {
        let c = curve(ct::ELLIPSE, &[("Ellipse_Width", 2.0), ("Ellipse_Height", 1.0)]);
        let e = Evaluator::new(&c, Role::Body);
        assert!((e.at(0.0)[0] - 1.0).abs() < 1e-12);
        assert!((e.at(1.0)[1] + 0.5).abs() < 1e-12);
        let r = curve(
            ct::ROUNDED_RECTANGLE,
            &[
                ("RoundedRect_Width", 2.0),
                ("RoundedRect_Height", 1.0),
                ("RoundRect_Keystone", 0.5),
                ("RoundRectXSec_Radius", 0.2),
                ("RoundedRect_RadiusSymmetryType", 3.0),
            ],
        );
        let e = Evaluator::new(&r, Role::Body);
        assert!((e.at(1.0)[1] + 0.5).abs() < 1e-9);
        let corner = e.at(0.5);
        assert!(corner[0] < 1.0 - 0.03 && corner[1] > -0.5 + 0.03, "a rounded corner: {corner:?}");
        let g = curve(ct::GENERAL_FUSE, &[("Width", 2.0), ("Height", 1.0)]);
        let e = Evaluator::new(&g, Role::Body);
        assert!((e.at(0.0)[0] - 1.0).abs() < 1e-12 && (e.at(3.0)[1] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_series_mean_line_peaks_near_design_lift() {
        let y = mean_line_a(0.5, 1.0, 0.3);
        assert!(y > 0.0 && y < 0.03, "{y}");
        let y = mean_line_a(0.4, 0.8, 0.3);
        assert!(y > 0.0 && y < 0.03, "{y}");
    }
}
