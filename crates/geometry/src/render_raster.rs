//! The rasteriser behind [`super::render_views`]: each panel's view projected, its faces
//! filled with a z-buffer and flat Lambert shading, the four panels on threads of their own.

use super::{scale3, Face, Layout, View, AMBIENT, BACKGROUND, EDGE_EPS_PX};
use crate::mesh::{dot, norm, TriMesh};

/// Maps view coordinates `(u, v)` to panel pixels: `x = cx + (u - uc) s`, `y = cy - (v - vc) s`.
#[derive(Debug, Clone, Copy)]
struct Frame {
    cx: f64,
    cy: f64,
    uc: f64,
    vc: f64,
    scale: f64,
}

/// The four panels' pixels, each view centred below its label and rasterised on a
/// thread of its own.
pub(super) fn rasterise_panels(
    mesh: &TriMesh,
    faces: &[Face],
    views: &[View; 4],
    lay: &Layout,
    ext: &[[f64; 4]; 4],
    scale: f64,
) -> Vec<Vec<u8>> {
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..4)
            .map(|k| {
                let (view, rect, e) = (&views[k], lay.panels[k], ext[k]);
                let top = lay.label_h.min(rect.h) as f64;
                let frame = Frame {
                    cx: rect.w as f64 / 2.0,
                    cy: top + (rect.h as f64 - top) / 2.0,
                    uc: (e[0] + e[1]) / 2.0,
                    vc: (e[2] + e[3]) / 2.0,
                    scale,
                };
                s.spawn(move || rasterise(mesh, faces, view, frame, rect.w, rect.h))
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("rasteriser thread panicked")).collect()
    })
}

/// Rasterises every face into a `w` x `h` RGB buffer with a z-buffer and flat Lambert shading.
fn rasterise(mesh: &TriMesh, faces: &[Face], view: &View, f: Frame, w: u32, h: u32) -> Vec<u8> {
    let (wu, hu) = (w as usize, h as usize);
    let mut rgb = Vec::with_capacity(wu * hu * 3);
    for _ in 0..wu * hu {
        rgb.extend_from_slice(&BACKGROUND);
    }
    if w == 0 || h == 0 {
        return rgb;
    }
    let mut canvas = Canvas { rgb, depth: vec![f32::INFINITY; wu * hu], w, h };
    let proj: Vec<[f32; 3]> = mesh
        .positions
        .iter()
        .map(|&p| {
            let x = f.cx + (dot(p, view.right) - f.uc) * f.scale;
            let y = f.cy - (dot(p, view.up) - f.vc) * f.scale;
            [x as f32, y as f32, dot(p, view.fwd) as f32]
        })
        .collect();
    let light = Light::of(view);
    for face in faces {
        let [a, b, c] = face.v.map(|i| proj[i as usize]);
        if !a.iter().chain(&b).chain(&c).all(|v| v.is_finite()) {
            continue;
        }
        canvas.fill(a, b, c, face, &light);
    }
    canvas.rgb
}

/// A view's fixed light and viewing direction, in f32 for the rasteriser.
struct Light {
    l: [f32; 3],
    fwd: [f32; 3],
}

impl Light {
    /// Light from over the viewer's upper-left shoulder, fixed relative to each view.
    fn of(view: &View) -> Light {
        let l = [-0.35, 0.5, -0.8]
            .iter()
            .zip([view.right, view.up, view.fwd])
            .fold([0.0; 3], |acc, (k, axis)| [acc[0] + k * axis[0], acc[1] + k * axis[1], acc[2] + k * axis[2]]);
        let l = scale3(l, 1.0 / norm(l)).map(|c| c as f32);
        Light { l, fwd: view.fwd.map(|c| c as f32) }
    }

    /// The face's colour, shaded: ambient plus Lambert.
    fn shade(&self, face: &Face) -> [u8; 3] {
        let (l, fwd) = (self.l, self.fwd);
        // Either winding is lit: the normal is first turned to face the viewer. (A plain
        // abs(n.l) would draw a dark crease across curved surfaces where n is normal to l.)
        let n = face.normal;
        let facing = if n[0] * fwd[0] + n[1] * fwd[1] + n[2] * fwd[2] > 0.0 { -1.0 } else { 1.0 };
        let lambert = (facing * (n[0] * l[0] + n[1] * l[1] + n[2] * l[2])).max(0.0);
        let shade = AMBIENT + (1.0 - AMBIENT) * lambert;
        face.colour.map(|v| (v as f32 * shade).round().clamp(0.0, 255.0) as u8)
    }
}

/// One panel's colour and depth buffers, `w` x `h`.
struct Canvas {
    rgb: Vec<u8>,
    depth: Vec<f32>,
    w: u32,
    h: u32,
}

impl Canvas {
    /// Draws the projected triangle `a, b, c` (pixel x, y and depth) where it is nearer
    /// than what is there; degenerate or off-canvas triangles draw nothing.
    fn fill(&mut self, a: [f32; 3], b: [f32; 3], c: [f32; 3], face: &Face, light: &Light) {
        let (wmax, hmax) = (self.w as i64 - 1, self.h as i64 - 1);
        let x0 = (a[0].min(b[0]).min(c[0]).floor() as i64).max(0);
        let x1 = (a[0].max(b[0]).max(c[0]).ceil() as i64).min(wmax);
        let y0 = (a[1].min(b[1]).min(c[1]).floor() as i64).max(0);
        let y1 = (a[1].max(b[1]).max(c[1]).ceil() as i64).min(hmax);
        if x0 > x1 || y0 > y1 {
            return;
        }
        // Work relative to the box corner so f32 keeps its precision far from the origin.
        let (ox, oy) = (x0 as f32, y0 as f32);
        let (ax, ay, bx, by, cx, cy) = (a[0] - ox, a[1] - oy, b[0] - ox, b[1] - oy, c[0] - ox, c[1] - oy);
        let area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax);
        if area.is_nan() || area.abs() <= 1e-9 {
            return;
        }
        let inv = 1.0 / area;
        // Barycentric weight i = (A_i x + B_i y + C_i) / area; the edge opposite vertex i.
        let e = [
            (by - cy, cx - bx, bx * cy - by * cx),
            (cy - ay, ax - cx, cx * ay - cy * ax),
            (ay - by, bx - ax, ax * by - ay * bx),
        ];
        let ea = e.map(|(p, q, r)| (p * inv, q * inv, r * inv));
        // Allow pixel centres a hair outside each edge: threshold = -eps * |edge| / |area|.
        let tol = e.map(|(p, q, _)| -EDGE_EPS_PX * (p * p + q * q).sqrt() * inv.abs());
        let col = light.shade(face);
        let (za, zb, zc) = (a[2], b[2], c[2]);
        let wu = self.w as usize;
        for y in y0..=y1 {
            let py = (y - y0) as f32 + 0.5;
            let r = ea.map(|(_, q, r)| q * py + r);
            let row = y as usize * wu;
            for x in x0..=x1 {
                let px = (x - x0) as f32 + 0.5;
                let l0 = ea[0].0 * px + r[0];
                let l1 = ea[1].0 * px + r[1];
                let l2 = ea[2].0 * px + r[2];
                if l0 < tol[0] || l1 < tol[1] || l2 < tol[2] {
                    continue;
                }
                let z = l0 * za + l1 * zb + l2 * zc;
                let i = row + x as usize;
                if z < self.depth[i] {
                    self.depth[i] = z;
                    self.rgb[i * 3..i * 3 + 3].copy_from_slice(&col);
                }
            }
        }
    }
}
