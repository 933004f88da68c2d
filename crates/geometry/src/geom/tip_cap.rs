//! OpenVSP's ROUND and EDGE wing tip caps (`EndCap` group, `CapUMaxOption` 2 and 3): the
//! surface that closes a wing beyond its tip section instead of a flat plate.
//!
//! The tip section is read as pairs of points, the lower surface's point at t and the
//! upper's at 4 - t (trailing edge at t = 0, leading edge at t = 2). Each pair gets a cross
//! section from its upper point out to an apex and back to its lower point, reaching
//! beyond the tip along the span direction each surface has there (the tip point less the
//! one inboard of it: the wing is ruled between sections). With `c` the pair's distance,
//! `d` the unit vector from lower to upper and θ the angle the two span directions leave
//! between the surfaces (π when both are perpendicular to `d`):
//!
//! - ROUND: radius R = c / (2 sin(θ/2)), reach b = R tan(θ/4) (c/2 for θ = π) times the
//!   cap's `Length`; each half a cubic Bézier with an inner point R f Length along its
//!   span direction and one R f off the apex along ±d, f = 1.33244 tan(θ/8) (OpenVSP's
//!   value for 4/3 tan(α/4), the inner-point factor of an arc of α = θ/2): a half circle
//!   for Length 1 on a straight tip;
//! - EDGE: two straight faces to the apex at reach c/2 times `Length` (45° for Length 1).
//!
//! The apex is the midpoint of the two reached points moved `Offset` times their distance
//! along it (towards the upper surface); `SweepFlag` divides the reach by the sine of the
//! angle between the mean span direction and the chord (as if measured along the flow).
//! At the leading and trailing edges c is 0, so the cap closes onto the tip section there.
//! The Bézier control points off the surface belong to OpenVSP's stored box, which is
//! the box of the control net (`Cap::control`).

use super::model::Container;
use super::shapes::cubic3 as bezier;
use crate::mesh::{cross, dot, norm, sub, Vec3};

/// OpenVSP's factor for a circular arc's inner Bézier points (Code-Eli's cap creator):
/// times tan(θ/8) for each half of the cap, an arc of θ/2.
const ARC: f64 = 1.33244073741;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Round,
    Edge,
}

/// A ROUND or EDGE tip cap as its parameters give it.
#[derive(Debug, Clone, Copy)]
pub(super) struct TipCap {
    kind: Kind,
    length: f64,
    offset: f64,
    sweep: bool,
}

/// The cap's rings beyond the tip and the control points off its surface.
pub(super) struct Cap {
    /// `rings[k][j]`, k = 0 the first ring out from the tip, the last the apex (where
    /// column j and column n - j meet).
    pub(super) rings: Vec<Vec<Vec3>>,
    /// Bézier control points that are not on the surface (ROUND's inner points).
    pub(super) control: Vec<Vec3>,
}

impl TipCap {
    /// The tip cap the `EndCap` group asks for, when it is ROUND or EDGE.
    pub(super) fn of(params: &Container) -> Option<TipCap> {
        let kind = match params.or("EndCap", "CapUMaxOption", 1.0).round() as i32 {
            2 => Kind::Round,
            3 => Kind::Edge,
            _ => return None,
        };
        Some(TipCap {
            kind,
            length: params.or("EndCap", "CapUMaxLength", 1.0),
            offset: params.or("EndCap", "CapUMaxOffset", 0.0),
            sweep: params.or("EndCap", "CapUMaxSweepFlag", 0.0) > 0.5,
        })
    }

    /// The cap beyond `tip` (a section of `n` points, n even, t = 4 j / n), `inboard` being
    /// the section before it; ROUND rounds in `steps` rings, EDGE needs one.
    pub(super) fn build(&self, inboard: &[Vec3], tip: &[Vec3], steps: usize) -> Cap {
        let n = tip.len();
        let steps = if self.kind == Kind::Edge { 1 } else { steps.max(2) };
        let mut rings = vec![tip.to_vec(); steps];
        let mut control = Vec::new();
        let le = tip[n / 2];
        // The chord direction at the tip, trailing edge to leading edge (SweepFlag).
        let fwd = unit(sub(le, tip[0]));
        for j in 1..n / 2 {
            let (lo, up) = (j, n - j);
            let (pdn, pup) = (tip[lo], tip[up]);
            let c = norm(sub(pup, pdn));
            if c <= 1e-12 {
                continue;
            }
            let d = scale(sub(pup, pdn), 1.0 / c);
            let (t_dn, t_up) = (unit(sub(pdn, inboard[lo])), unit(sub(pup, inboard[up])));
            let theta =
                std::f64::consts::PI + dot(d, t_dn).clamp(-1.0, 1.0).acos() - dot(d, t_up).clamp(-1.0, 1.0).acos();
            let k = if self.sweep {
                let mean = unit(add(t_up, t_dn));
                let s = norm(cross(mean, fwd));
                if s > 1e-9 {
                    1.0 / s
                } else {
                    1.0
                }
            } else {
                1.0
            };
            // ROUND's radius (0 where the surfaces meet head on: a flat cap).
            let r = if theta > 1e-9 { c / (2.0 * (theta / 2.0).sin()) } else { 0.0 };
            let reach = match self.kind {
                Kind::Round => r * (theta / 4.0).tan(),
                Kind::Edge => c / 2.0,
            } * self.length
                * k;
            let (r_up, r_dn) = (add(pup, scale(t_up, reach)), add(pdn, scale(t_dn, reach)));
            let apex = add(scale(add(r_up, r_dn), 0.5), scale(sub(r_up, r_dn), self.offset));
            match self.kind {
                Kind::Edge => {
                    rings[0][up] = apex;
                    rings[0][lo] = apex;
                }
                Kind::Round => {
                    let f = ARC * (theta / 8.0).tan();
                    let arm = r * f * self.length * k;
                    let upper = [pup, add(pup, scale(t_up, arm)), add(apex, scale(d, r * f)), apex];
                    let lower = [pdn, add(pdn, scale(t_dn, arm)), add(apex, scale(d, -r * f)), apex];
                    control.extend([upper[1], upper[2], lower[1], lower[2]]);
                    for (s, ring) in rings.iter_mut().enumerate() {
                        let u = (s + 1) as f64 / steps as f64;
                        ring[up] = bezier(&upper, u);
                        ring[lo] = bezier(&lower, u);
                    }
                }
            }
        }
        Cap { rings, control }
    }
}

fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn scale(a: Vec3, f: f64) -> Vec3 {
    [a[0] * f, a[1] * f, a[2] * f]
}

fn unit(a: Vec3) -> Vec3 {
    let l = norm(a);
    if l > 0.0 {
        scale(a, 1.0 / l)
    } else {
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A straight, untwisted tip of a symmetric section: lower and upper pairs straight
    /// across the thickness, both span directions along +y.
    fn slab(n: usize, y: f64) -> Vec<Vec3> {
        (0..n)
            .map(|j| {
                let t = 4.0 * j as f64 / n as f64;
                // x from the trailing edge (1) to the leading edge (0) and back.
                let x = if t <= 2.0 { 1.0 - t / 2.0 } else { (t - 2.0) / 2.0 };
                let half = 0.1 * (std::f64::consts::PI * x).sin();
                let z = if t <= 2.0 { -half } else { half };
                [x, y, z]
            })
            .collect()
    }

    fn cap(kind: Kind, length: f64, offset: f64) -> Cap {
        TipCap { kind, length, offset, sweep: false }.build(&slab(16, 0.0), &slab(16, 1.0), 4)
    }

    #[test]
    fn a_round_cap_of_length_one_is_a_half_circle_over_each_pair() {
        let c = cap(Kind::Round, 1.0, 0.0);
        let tip = slab(16, 1.0);
        for j in 1..8 {
            let half = tip[16 - j][2];
            let apex = c.rings.last().unwrap()[j];
            // Reach c/2 = the half thickness, on the mid plane.
            assert!((apex[1] - 1.0 - half).abs() < 1e-12 && apex[2].abs() < 1e-12, "{j}: {apex:?}");
            assert_eq!(apex, c.rings.last().unwrap()[16 - j], "the halves meet at the apex");
            // Every ring point within 0.03 % of the radius of the circle (a cubic's error).
            for ring in &c.rings {
                let q = ring[16 - j];
                let r = ((q[1] - 1.0).powi(2) + q[2].powi(2)).sqrt();
                assert!((r - half).abs() <= 3e-4 * half, "{j}: {r} vs {half}");
            }
        }
        // Closed onto the tip at both edges.
        for ring in &c.rings {
            assert_eq!(ring[0], tip[0]);
            assert_eq!(ring[8], tip[8]);
        }
    }

    #[test]
    fn length_offset_and_kind_set_reach_and_apex() {
        let tip = slab(16, 1.0);
        let half = tip[12][2];
        let round = cap(Kind::Round, 15.0, 1.0);
        let apex = round.rings.last().unwrap()[4];
        assert!((apex[1] - 1.0 - 15.0 * half).abs() < 1e-12, "{apex:?}");
        // Offset 1: one pair distance (2 half) above the mid plane.
        assert!((apex[2] - 2.0 * half).abs() < 1e-12, "{apex:?}");
        // Control points reach out with the apex: the box OpenVSP stores holds them.
        let reach = round.control.iter().map(|p| p[1]).fold(f64::MIN, f64::max);
        assert!((reach - apex[1]).abs() < 1e-12);
        let edge = cap(Kind::Edge, 9.0, 0.0);
        assert_eq!(edge.rings.len(), 1);
        let apex = edge.rings[0][4];
        assert!((apex[1] - 1.0 - 9.0 * half).abs() < 1e-12 && apex[2].abs() < 1e-12, "{apex:?}");
        assert!(edge.control.is_empty());
    }
}
