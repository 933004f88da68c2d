//! A small software rasteriser that draws a [`TriMesh`] as four orthographic views (top,
//! side, front, 3/4) coloured by group, with a legend, into a PNG, so a person can see at a
//! glance that a generated model looks like the aircraft it is meant to be.

use crate::mesh::{cross, dot, norm, sub, TriMesh, Vec3};
use raster::rasterise_panels;
use std::io;
use std::path::Path;

#[path = "render_raster.rs"]
mod raster;

/// Size of the whole image (all four panels, title and legend) and an optional title.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOptions {
    pub width: u32,
    pub height: u32,
    pub title: Option<String>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions { width: 1600, height: 1200, title: None }
    }
}

/// Colour per face: index into a palette, e.g. the face's group. `labels[i]` is the legend text of colour i.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Colouring {
    pub face_colour: Vec<u32>,
    pub labels: Vec<String>,
}

impl Colouring {
    /// One colour per group, labelled with the group names.
    pub fn by_group(mesh: &TriMesh) -> Colouring {
        let mut face_colour = mesh.face_group.clone();
        face_colour.resize(mesh.triangles.len(), 0);
        Colouring { face_colour, labels: mesh.groups.clone() }
    }
}

/// An RGB8 image, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

impl Image {
    fn new(width: u32, height: u32, fill: [u8; 3]) -> Image {
        let n = width as usize * height as usize;
        let mut rgb = Vec::with_capacity(n * 3);
        for _ in 0..n {
            rgb.extend_from_slice(&fill);
        }
        Image { width, height, rgb }
    }

    /// The colour at `(x, y)`; panics when out of range.
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Fills the rectangle `[x0, x1) x [y0, y1)`, clipped to the image.
    fn fill_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
        let (x0, x1) = (x0.max(0), x1.min(self.width as i64));
        let (y0, y1) = (y0.max(0), y1.min(self.height as i64));
        for y in y0..y1 {
            let row = y as usize * self.width as usize;
            for x in x0..x1 {
                let i = (row + x as usize) * 3;
                self.rgb[i..i + 3].copy_from_slice(&c);
            }
        }
    }
}

const BACKGROUND: [u8; 3] = [232, 232, 232];
const TEXT: [u8; 3] = [30, 30, 30];
const DIVIDER: [u8; 3] = [160, 160, 160];
const LEGEND_BG: [u8; 3] = [250, 250, 250];
const AMBIENT: f32 = 0.3;
/// How far (in pixels) a pixel centre may lie outside a triangle and still be covered, so
/// that rounding never opens cracks along shared edges.
const EDGE_EPS_PX: f32 = 1e-3;

/// Distinct, readable colours (Tableau 10 without its grey, then darker/brighter extras).
const PALETTE: [[u8; 3]; 14] = [
    [31, 119, 180],  // blue
    [255, 127, 14],  // orange
    [44, 160, 44],   // green
    [214, 39, 40],   // red
    [148, 103, 189], // purple
    [140, 86, 75],   // brown
    [227, 119, 194], // pink
    [188, 189, 34],  // olive
    [23, 190, 207],  // cyan
    [72, 61, 139],   // slate blue
    [255, 215, 0],   // gold
    [0, 128, 128],   // teal
    [128, 0, 0],     // maroon
    [0, 90, 50],     // dark green
];

fn palette(i: u32) -> [u8; 3] {
    PALETTE[i as usize % PALETTE.len()]
}

/// An orthographic camera: image right, image up, and the viewing direction (away from the viewer).
struct View {
    name: &'static str,
    right: Vec3,
    up: Vec3,
    fwd: Vec3,
}

fn views() -> [View; 4] {
    // 3/4 view: the eye sits above, in front of (small x) and left of (-y) the model.
    let (el, az) = (30f64.to_radians(), 45f64.to_radians());
    let fwd = [el.cos() * az.cos(), el.cos() * az.sin(), -el.sin()];
    let r = cross(fwd, [0.0, 0.0, 1.0]);
    let right = scale3(r, 1.0 / norm(r));
    let up = cross(right, fwd);
    [
        View { name: "TOP (NOSE UP)", right: [0.0, 1.0, 0.0], up: [-1.0, 0.0, 0.0], fwd: [0.0, 0.0, -1.0] },
        View { name: "SIDE (FROM LEFT)", right: [1.0, 0.0, 0.0], up: [0.0, 0.0, 1.0], fwd: [0.0, 1.0, 0.0] },
        View { name: "FRONT (FROM NOSE)", right: [0.0, -1.0, 0.0], up: [0.0, 0.0, 1.0], fwd: [1.0, 0.0, 0.0] },
        View { name: "3/4 (ABOVE FRONT LEFT)", right, up, fwd },
    ]
}

fn scale3(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// A rectangle of the image, in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Rect {
    x: u32,
    y: u32,
    w: u32,
    h: u32,
}

/// Where everything goes, from the image size alone.
struct Layout {
    /// Font scale (a glyph is 5x7 cells of `font` pixels).
    font: u32,
    title_h: u32,
    /// Top, side, front, 3/4: in reading order of the 2x2 grid.
    panels: [Rect; 4],
    /// Height of the label strip at the top of each panel.
    label_h: u32,
    margin: u32,
}

fn layout(width: u32, height: u32, has_title: bool) -> Layout {
    let font = ((width.min(height) as f64 / 600.0).round() as u32).max(1);
    let title_h = if has_title { (7 * (font + 1) + 6 * font).min(height) } else { 0 };
    let grid_h = height - title_h;
    let xs = [0, width / 2, width];
    let ys = [title_h, title_h + grid_h / 2, height];
    let rect = |c: usize, r: usize| Rect { x: xs[c], y: ys[r], w: xs[c + 1] - xs[c], h: ys[r + 1] - ys[r] };
    let panels = [rect(0, 0), rect(1, 0), rect(0, 1), rect(1, 1)];
    let min_side = (width / 2).min(grid_h / 2);
    Layout {
        font,
        title_h,
        panels,
        label_h: 7 * font + 6 * font,
        margin: ((min_side as f64 * 0.04) as u32).max(2 * font),
    }
}

/// A triangle that survived validation, with its unit normal and base colour.
struct Face {
    v: [u32; 3],
    normal: [f32; 3],
    colour: [u8; 3],
}

fn valid_faces(mesh: &TriMesh, colours: &Colouring) -> Vec<Face> {
    let n = mesh.positions.len();
    let finite = |p: &Vec3| p.iter().all(|c| c.is_finite());
    let mut faces = Vec::with_capacity(mesh.triangles.len());
    for (i, t) in mesh.triangles.iter().enumerate() {
        if t.iter().any(|&v| v as usize >= n) {
            continue;
        }
        let [a, b, c] = t.map(|v| mesh.positions[v as usize]);
        if !(finite(&a) && finite(&b) && finite(&c)) {
            continue;
        }
        let nrm = cross(sub(b, a), sub(c, a));
        let len = norm(nrm);
        if !(len > 0.0 && len.is_finite()) {
            continue;
        }
        let colour = palette(colours.face_colour.get(i).copied().unwrap_or(0));
        let normal = [(nrm[0] / len) as f32, (nrm[1] / len) as f32, (nrm[2] / len) as f32];
        faces.push(Face { v: *t, normal, colour });
    }
    faces
}

/// The largest image side, in pixels: 8192 x 8192 is 200 MB of RGBA and z-buffer. The CLI
/// refuses more (`--width`/`--height`); a library caller asking for more gets this.
pub const MAX_SIDE: u32 = 8192;

/// Draws four views of `mesh` in a 2x2 grid at one common scale, with labels and a legend.
pub fn render_views(mesh: &TriMesh, colours: &Colouring, opts: &RenderOptions) -> Image {
    let (width, height) = (opts.width.clamp(1, MAX_SIDE), opts.height.clamp(1, MAX_SIDE));
    let title = opts.title.as_deref().filter(|t| !t.trim().is_empty());
    let lay = layout(width, height, title.is_some());
    let views = views();
    let faces = valid_faces(mesh, colours);
    let ext = view_extents(mesh, &faces, &views);
    let scale = common_scale(&lay, &ext);

    let mut img = Image::new(width, height, BACKGROUND);
    if !faces.is_empty() {
        let buffers = rasterise_panels(mesh, &faces, &views, &lay, &ext, scale);
        for (rect, buf) in lay.panels.iter().zip(&buffers) {
            blit(&mut img, *rect, buf);
        }
    }
    draw_decorations(&mut img, &lay, &views, title);
    draw_legend(&mut img, &colours.labels, lay.title_h, lay.font);
    img
}

/// Each view's extent `[u min, u max, v min, v max]` over the vertices of valid faces.
fn view_extents(mesh: &TriMesh, faces: &[Face], views: &[View; 4]) -> [[f64; 4]; 4] {
    let mut used = vec![false; mesh.positions.len()];
    for f in faces {
        for &v in &f.v {
            used[v as usize] = true;
        }
    }
    let mut ext = [[f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY]; 4];
    for (p, _) in mesh.positions.iter().zip(&used).filter(|(_, &u)| u) {
        for (e, view) in ext.iter_mut().zip(views) {
            let (u, v) = (dot(*p, view.right), dot(*p, view.up));
            *e = [e[0].min(u), e[1].max(u), e[2].min(v), e[3].max(v)];
        }
    }
    ext
}

/// The one scale (pixels per model unit) at which every view fits the smallest panel
/// inside its margins and below its label; 1 when nothing has an extent.
fn common_scale(lay: &Layout, ext: &[[f64; 4]; 4]) -> f64 {
    let min_w = lay.panels.iter().map(|r| r.w).min().unwrap_or(0) as f64;
    let min_h = lay.panels.iter().map(|r| r.h).min().unwrap_or(0) as f64;
    let avail_w = (min_w - 2.0 * lay.margin as f64).max(1.0);
    let avail_h = (min_h - lay.label_h as f64 - 2.0 * lay.margin as f64).max(1.0);
    let mut scale = f64::INFINITY;
    for e in ext {
        let (du, dv) = (e[1] - e[0], e[3] - e[2]);
        if du > 0.0 {
            scale = scale.min(avail_w / du);
        }
        if dv > 0.0 {
            scale = scale.min(avail_h / dv);
        }
    }
    if !scale.is_finite() {
        scale = 1.0;
    }
    scale
}

/// Dividers between panels, then each panel's label and the title.
fn draw_decorations(img: &mut Image, lay: &Layout, views: &[View; 4], title: Option<&str>) {
    let (width, height) = (img.width, img.height);
    let [_, side, front, _] = lay.panels;
    img.fill_rect(side.x as i64, lay.title_h as i64, side.x as i64 + 1, height as i64, DIVIDER);
    img.fill_rect(0, front.y as i64, width as i64, front.y as i64 + 1, DIVIDER);
    if lay.title_h > 0 {
        img.fill_rect(0, lay.title_h as i64 - 1, width as i64, lay.title_h as i64, DIVIDER);
    }
    let pad = 3 * lay.font;
    for (view, rect) in views.iter().zip(&lay.panels) {
        draw_text(img, (rect.x + pad) as i64, (rect.y + pad) as i64, view.name, lay.font, TEXT);
    }
    if let Some(t) = title {
        let fs = lay.font + 1;
        let max_chars = (width.saturating_sub(2 * pad) / (6 * fs)) as usize;
        let t = truncate(t.trim(), max_chars);
        let x = (width as i64 - text_width(&t, fs) as i64) / 2;
        draw_text(img, x.max(0), (3 * lay.font) as i64, &t, fs, TEXT);
    }
}

fn blit(img: &mut Image, r: Rect, buf: &[u8]) {
    let (iw, rw) = (img.width as usize, r.w as usize);
    for row in 0..r.h as usize {
        let dst = ((r.y as usize + row) * iw + r.x as usize) * 3;
        img.rgb[dst..dst + rw * 3].copy_from_slice(&buf[row * rw * 3..(row + 1) * rw * 3]);
    }
}

/// A legend box in the top-right corner: a swatch and a (truncated) label per colour.
fn draw_legend(img: &mut Image, labels: &[String], top: u32, fs: u32) {
    if labels.is_empty() {
        return;
    }
    let (pad, swatch, line_h, adv) = (3 * fs, 7 * fs, 10 * fs, 6 * fs);
    let max_w = (img.width / 3).max(img.width.min(40 * adv));
    let Some(max_chars) = max_w.checked_sub(2 * pad + swatch + 2 * fs).map(|w| (w / adv) as usize) else {
        return;
    };
    let avail_h = img.height.saturating_sub(top + 4 * pad);
    let max_lines = (avail_h / line_h) as usize;
    if max_chars < 1 || max_lines < 1 {
        return;
    }
    let mut lines: Vec<(Option<u32>, String)> = Vec::new();
    let shown = if labels.len() > max_lines { max_lines - 1 } else { labels.len() };
    for (i, l) in labels.iter().take(shown).enumerate() {
        lines.push((Some(i as u32), truncate(l, max_chars)));
    }
    if shown < labels.len() {
        lines.push((None, truncate(&format!("+{} MORE", labels.len() - shown), max_chars + 2)));
    }
    let text_w = lines.iter().map(|(_, t)| text_width(t, fs)).max().unwrap_or(0);
    let box_w = (2 * pad + swatch + 2 * fs + text_w) as i64;
    let box_h = (2 * pad + lines.len() as u32 * line_h - 3 * fs) as i64;
    let x0 = img.width as i64 - box_w - pad as i64;
    let y0 = (top + pad) as i64;
    img.fill_rect(x0 - 1, y0 - 1, x0 + box_w + 1, y0 + box_h + 1, DIVIDER);
    img.fill_rect(x0, y0, x0 + box_w, y0 + box_h, LEGEND_BG);
    for (k, (colour, text)) in lines.iter().enumerate() {
        let y = y0 + (pad + k as u32 * line_h) as i64;
        let x = x0 + pad as i64;
        if let Some(c) = colour {
            img.fill_rect(x, y, x + swatch as i64, y + swatch as i64, palette(*c));
        }
        draw_text(img, x + (swatch + 2 * fs) as i64, y, text, fs, TEXT);
    }
}

/// `s` cut to `max` characters, ending in `..` when cut.
fn truncate(s: &str, max: usize) -> String {
    if s.chars().count() <= max {
        return s.to_string();
    }
    if max <= 2 {
        return s.chars().take(max).collect();
    }
    let mut t: String = s.chars().take(max - 2).collect();
    t.push_str("..");
    t
}

fn text_width(s: &str, fs: u32) -> u32 {
    (s.chars().count() as u32 * 6 * fs).saturating_sub(fs)
}

/// Draws `s` with its top-left corner at `(x, y)`, each font cell `fs` pixels square.
fn draw_text(img: &mut Image, x: i64, y: i64, s: &str, fs: u32, colour: [u8; 3]) {
    let fs64 = fs as i64;
    for (k, ch) in s.chars().enumerate() {
        let gx = x + k as i64 * 6 * fs64;
        if gx >= img.width as i64 {
            break;
        }
        for (r, bits) in glyph(ch).iter().enumerate() {
            for c in 0..5 {
                if bits & (0x10 >> c) != 0 {
                    let px = gx + c * fs64;
                    let py = y + r as i64 * fs64;
                    img.fill_rect(px, py, px + fs64, py + fs64, colour);
                }
            }
        }
    }
}

/// A 5x7 glyph, one byte per row (top first), bit 4 the leftmost column. Lower case is drawn
/// as upper case; unknown characters as `?`.
fn glyph(ch: char) -> [u8; 7] {
    match ch.to_ascii_uppercase() {
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        ' ' => [0; 7],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '_' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        '=' => [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '/' => [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00],
        '#' => [0x0A, 0x0A, 0x1F, 0x0A, 0x1F, 0x0A, 0x0A],
        _ => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x00, 0x04], // '?'
    }
}

/// Writes `img` as an 8-bit RGB PNG.
pub fn write_png(img: &Image, path: &Path) -> io::Result<()> {
    let file = std::fs::File::create(path)?;
    let mut enc = png::Encoder::new(io::BufWriter::new(file), img.width, img.height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Fast);
    let mut writer = enc.write_header().map_err(png_error)?;
    writer.write_image_data(&img.rgb).map_err(png_error)?;
    writer.finish().map_err(png_error)
}

fn png_error(e: png::EncodingError) -> io::Error {
    match e {
        png::EncodingError::IoError(e) => e,
        other => io::Error::new(io::ErrorKind::InvalidData, other.to_string()),
    }
}

#[cfg(test)]
#[path = "render_tests.rs"]
mod tests;
