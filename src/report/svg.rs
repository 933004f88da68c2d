//! Hand-written SVG for the report: line charts (training curves) and the stage graph.
//! Plain strings, no scripts or external fonts, so the page stays one offline file.

use super::html::esc;
use std::fmt::Write;

/// One line of a chart.
pub struct Series {
    pub name: String,
    pub colour: &'static str,
    pub points: Vec<(f64, f64)>,
}

const W: f64 = 520.0;
const H: f64 = 300.0;
const LEFT: f64 = 56.0;
const RIGHT: f64 = 16.0;
const TOP: f64 = 30.0;
const BOTTOM: f64 = 44.0;

/// A line chart with axes, ticks, a legend and an optional dashed vertical marker (the
/// best epoch). Non-finite points are skipped.
pub fn line_chart(title: &str, x_label: &str, series: &[Series], marker_x: Option<f64>) -> String {
    let frame = Frame::fit(series);
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" class="chart" width="{W}" height="{H}" viewBox="0 0 {W} {H}" role="img"><title>{}</title>"#,
        esc(title)
    );
    let _ = write!(s, r#"<text x="{LEFT}" y="18" class="ct">{}</text>"#, esc(title));
    axes(&mut s, &frame, x_label);
    if let Some(m) = marker_x.filter(|m| m.is_finite()) {
        let _ = write!(
            s,
            r#"<line x1="{px:.1}" x2="{px:.1}" y1="{TOP}" y2="{b}" class="marker"/>"#,
            px = frame.sx(m),
            b = H - BOTTOM
        );
    }
    for (i, ser) in series.iter().enumerate() {
        line(&mut s, &frame, ser, i);
    }
    s.push_str("</svg>");
    s
}

/// The data ranges a chart maps onto its plot area, and whether every x is a whole number.
struct Frame {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    integral_x: bool,
}

impl Frame {
    /// The ranges of the finite points of `series` (the unit square without any), a zero
    /// width widened to 1, the y axis from zero for all-positive values, 5 % headroom.
    fn fit(series: &[Series]) -> Frame {
        let pts = series.iter().flat_map(|s| s.points.iter()).filter(|(x, y)| x.is_finite() && y.is_finite());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for &(x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if x1 - x0 < 1e-12 {
            x1 = x0 + 1.0;
        }
        // Start the y axis at zero for values that are all positive (losses, accuracies).
        if y0 > 0.0 {
            y0 = 0.0;
        }
        if y1 - y0 < 1e-12 {
            y1 = y0 + 1.0;
        }
        y1 += (y1 - y0) * 0.05;
        let integral_x = series.iter().flat_map(|s| s.points.iter()).all(|(x, _)| !x.is_finite() || x.fract() == 0.0);
        Frame { x0, x1, y0, y1, integral_x }
    }

    /// Data x to SVG x.
    fn sx(&self, x: f64) -> f64 {
        LEFT + (x - self.x0) / (self.x1 - self.x0) * (W - LEFT - RIGHT)
    }

    /// Data y to SVG y (up is smaller).
    fn sy(&self, y: f64) -> f64 {
        H - BOTTOM - (y - self.y0) / (self.y1 - self.y0) * (H - TOP - BOTTOM)
    }
}

/// The axes, five grid lines with their y ticks, up to five x ticks, and the x label.
fn axes(s: &mut String, f: &Frame, x_label: &str) {
    let (x0, x1, y0, y1) = (f.x0, f.x1, f.y0, f.y1);
    let _ = write!(s, r#"<path d="M{LEFT} {TOP} V{b} H{r}" class="axis"/>"#, b = H - BOTTOM, r = W - RIGHT);
    for i in 0..=4 {
        let y = y0 + (y1 - y0) * i as f64 / 4.0;
        let _ = write!(
            s,
            r#"<line x1="{LEFT}" x2="{r}" y1="{py:.1}" y2="{py:.1}" class="grid"/><text x="{tx}" y="{ty:.1}" class="tick" text-anchor="end">{}</text>"#,
            tick(y),
            r = W - RIGHT,
            py = f.sy(y),
            tx = LEFT - 6.0,
            ty = f.sy(y) + 4.0
        );
        // Whole-number x values (epochs) get whole-number ticks.
        let x = if f.integral_x { x0 + ((x1 - x0) / 4.0).ceil() * i as f64 } else { x0 + (x1 - x0) * i as f64 / 4.0 };
        if x > x1 + 1e-9 {
            continue;
        }
        let _ = write!(
            s,
            r#"<text x="{px:.1}" y="{ty}" class="tick" text-anchor="middle">{}</text>"#,
            tick(x),
            px = f.sx(x),
            ty = H - BOTTOM + 16.0
        );
    }
    let _ = write!(
        s,
        r#"<text x="{cx}" y="{ty}" class="tick" text-anchor="middle">{}</text>"#,
        esc(x_label),
        cx = (LEFT + W - RIGHT) / 2.0,
        ty = H - 8.0
    );
}

/// Series `i` of a chart: its path over the finite points, a dot when there is only one,
/// and its legend entry (row `i`).
fn line(s: &mut String, f: &Frame, ser: &Series, i: usize) {
    let d: Vec<String> = ser
        .points
        .iter()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .enumerate()
        .map(|(k, &(x, y))| format!("{}{:.1} {:.1}", if k == 0 { 'M' } else { 'L' }, f.sx(x), f.sy(y)))
        .collect();
    let _ = write!(s, r#"<path d="{}" fill="none" stroke="{}" stroke-width="2"/>"#, d.join(" "), ser.colour);
    // A lone point (one epoch) is no line: a dot shows it.
    if let [(x, y)] = ser.points.iter().filter(|(x, y)| x.is_finite() && y.is_finite()).collect::<Vec<_>>()[..] {
        let _ = write!(s, r#"<circle cx="{:.1}" cy="{:.1}" r="3" fill="{}"/>"#, f.sx(*x), f.sy(*y), ser.colour);
    }
    let ly = TOP + 4.0 + 16.0 * i as f64;
    let lx = W - RIGHT - 150.0;
    let _ = write!(
        s,
        r#"<rect x="{lx}" y="{ry}" width="14" height="4" fill="{c}"/><text x="{tx}" y="{ty}" class="tick">{}</text>"#,
        esc(&ser.name),
        c = ser.colour,
        ry = ly,
        tx = lx + 20.0,
        ty = ly + 5.0
    );
}

fn tick(v: f64) -> String {
    if v.abs() >= 100.0 || (v.fract() == 0.0 && v.abs() < 1e6) {
        format!("{v:.0}")
    } else {
        format!("{v:.2}")
    }
}

/// A stage box of the graph drawing.
pub struct DagNode {
    pub name: String,
    /// Second line, e.g. "3 ran · 5 cached".
    pub detail: String,
    /// CSS class: `ran`, `cached`, `failed` or `idle`.
    pub class: &'static str,
    pub layer: usize,
}

/// Draws stages in columns by layer (longest path from a source), edges as curves.
pub fn dag(nodes: &[DagNode], edges: &[(usize, usize)]) -> String {
    const BW: f64 = 170.0;
    const BH: f64 = 44.0;
    const GX: f64 = 50.0;
    const GY: f64 = 16.0;
    let layers = nodes.iter().map(|n| n.layer).max().map_or(0, |m| m + 1);
    let mut row_of = vec![0usize; nodes.len()];
    let mut per_layer = vec![0usize; layers];
    for (i, n) in nodes.iter().enumerate() {
        row_of[i] = per_layer[n.layer];
        per_layer[n.layer] += 1;
    }
    let rows = per_layer.iter().copied().max().unwrap_or(1).max(1);
    let (w, h) = (layers as f64 * (BW + GX) - GX + 20.0, rows as f64 * (BH + GY) - GY + 20.0);
    let pos = |i: usize| {
        let n = &nodes[i];
        // Centre each column vertically.
        let offset = (rows - per_layer[n.layer]) as f64 * (BH + GY) / 2.0;
        (10.0 + n.layer as f64 * (BW + GX), 10.0 + offset + row_of[i] as f64 * (BH + GY))
    };
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" class="dag" width="{w}" height="{h}" viewBox="0 0 {w} {h}" role="img"><title>stage graph</title>"#
    );
    for &(a, b) in edges {
        let ((ax, ay), (bx, by)) = (pos(a), pos(b));
        let (x1, y1, x2, y2) = (ax + BW, ay + BH / 2.0, bx, by + BH / 2.0);
        let mx = (x1 + x2) / 2.0;
        let _ = write!(s, r#"<path d="M{x1} {y1} C{mx} {y1} {mx} {y2} {x2} {y2}" class="edge"/>"#);
    }
    for (i, n) in nodes.iter().enumerate() {
        let (x, y) = pos(i);
        let _ = write!(
            s,
            r#"<g class="node {}"><rect x="{x}" y="{y}" width="{BW}" height="{BH}" rx="6"/><text x="{tx}" y="{t1}" class="nn">{}</text><text x="{tx}" y="{t2}" class="nd">{}</text></g>"#,
            n.class,
            esc(&n.name),
            esc(&n.detail),
            tx = x + 8.0,
            t1 = y + 18.0,
            t2 = y + 35.0
        );
    }
    s.push_str("</svg>");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chart_has_one_path_per_series_and_escapes_names() {
        let s = line_chart(
            "loss <per epoch>",
            "epoch",
            &[
                Series { name: "train".into(), colour: "#1f77b4", points: vec![(0.0, 1.0), (1.0, 0.5)] },
                Series { name: "a&b".into(), colour: "#ff7f0e", points: vec![(0.0, f64::NAN), (1.0, 0.7)] },
            ],
            Some(1.0),
        );
        assert_eq!(s.matches("fill=\"none\"").count(), 2);
        assert!(s.contains("loss &lt;per epoch&gt;") && s.contains("a&amp;b"));
        assert!(s.contains("class=\"marker\""));
        assert!(!s.contains("NaN"), "non-finite points are skipped");
        assert_eq!(s.matches("<circle").count(), 1, "the series with one finite point gets a dot");
    }

    #[test]
    fn epochs_get_whole_number_ticks() {
        let pts: Vec<(f64, f64)> = (0..12).map(|e| (e as f64, 1.0 / (1.0 + e as f64))).collect();
        let s = line_chart("loss", "epoch", &[Series { name: "t".into(), colour: "#000", points: pts }], None);
        assert!(s.contains(">3</text>") && s.contains(">9</text>") && !s.contains(">2.75</text>"), "{s}");
    }

    #[test]
    fn dag_draws_every_node_and_edge() {
        let nodes: Vec<DagNode> = (0..3)
            .map(|i| DagNode { name: format!("s{i}"), detail: String::new(), class: "ran", layer: i.min(1) })
            .collect();
        let s = dag(&nodes, &[(0, 1), (0, 2)]);
        assert_eq!(s.matches("<rect").count(), 3);
        assert_eq!(s.matches("class=\"edge\"").count(), 2);
    }
}
