//! IGES 5.3 export of surface patches as rational B-spline surfaces (entity 128, degree 1
//! in both directions: exactly the sampled grid, which CAD and meshing tools read as a
//! surface). Byte-deterministic: the file's date field is fixed, not the clock's.

use crate::mesh::Vec3;
use std::fmt::Write as _;

/// One surface to export: a grid of points (rows x columns, at least 2 x 2) and a label.
pub struct IgesSurface<'a> {
    pub label: &'a str,
    pub grid: &'a [Vec<Vec3>],
}

fn hollerith(s: &str) -> String {
    let clean: String = s.chars().filter(|c| c.is_ascii() && !c.is_ascii_control() && *c != ',' && *c != ';').collect();
    format!("{}H{}", clean.len(), clean)
}

fn real(x: f64) -> String {
    let x = if x.is_finite() { x } else { 0.0 };
    let s = format!("{x:.8}");
    if s == "-0.00000000" {
        "0.00000000".into()
    } else {
        s
    }
}

/// Splits `params` (already joined by `,`, ended by `;`) into lines of at most `width`
/// characters, breaking after delimiters.
fn pack(items: &[String], width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut cur = String::new();
    for (i, it) in items.iter().enumerate() {
        let delim = if i + 1 == items.len() { ';' } else { ',' };
        let piece = format!("{it}{delim}");
        if !cur.is_empty() && cur.len() + piece.len() > width {
            lines.push(std::mem::take(&mut cur));
        }
        cur.push_str(&piece);
    }
    if !cur.is_empty() {
        lines.push(cur);
    }
    lines
}

fn record(data: &str, section: char, seq: usize) -> String {
    format!("{data:<72}{section}{seq:>7}\n")
}

/// Writes an IGES file holding `surfaces`. Grids smaller than 2 x 2 are skipped.
pub fn write(surfaces: &[IgesSurface], source: &str) -> String {
    let mut out = String::new();
    let start =
        [format!("Hangar CAD surfaces of {source}"), "Degree-1 B-spline surfaces through sampled grids".to_string()];
    for (i, s) in start.iter().enumerate() {
        out.push_str(&record(&s.chars().take(72).collect::<String>(), 'S', i + 1));
    }
    let g_lines = pack(&global_params(source), 72);
    for (i, l) in g_lines.iter().enumerate() {
        out.push_str(&record(l, 'G', i + 1));
    }
    let mut entities = Entities { d_section: String::new(), p_section: String::new(), p_seq: 1, d_seq: 1 };
    for s in surfaces {
        let rows = s.grid.len();
        let cols = s.grid.first().map(|r| r.len()).unwrap_or(0);
        if rows < 2 || cols < 2 || s.grid.iter().any(|r| r.len() != cols) {
            continue;
        }
        entities.push_surface(s, rows, cols);
    }
    out.push_str(&entities.d_section);
    out.push_str(&entities.p_section);
    let t = format!("S{:>7}G{:>7}D{:>7}P{:>7}", start.len(), g_lines.len(), entities.d_seq - 1, entities.p_seq - 1);
    out.push_str(&record(&t, 'T', 1));
    out
}

/// The global section's parameters: delimiters, names, the hangar version, units
/// (metres), and the fixed date that keeps the file byte-deterministic.
fn global_params(source: &str) -> Vec<String> {
    vec![
        "1H,".to_string(),
        "1H;".to_string(),
        hollerith("hangar"),
        hollerith(&format!("{source}.igs")),
        hollerith("hangar"),
        hollerith(env!("CARGO_PKG_VERSION")),
        "32".into(),
        "38".into(),
        "6".into(),
        "308".into(),
        "15".into(),
        hollerith("hangar"),
        "1.0".into(),
        "6".into(),
        hollerith("M"),
        "1".into(),
        "1.0".into(),
        hollerith("20000101.000000"),
        "1.0E-9".into(),
        "1000.0".into(),
        hollerith("hangar"),
        hollerith("hangar"),
        "11".into(),
        "0".into(),
    ]
}

/// The directory-entry and parameter-data sections as they grow, with the next sequence
/// number of each.
struct Entities {
    d_section: String,
    p_section: String,
    p_seq: usize,
    d_seq: usize,
}

impl Entities {
    /// Appends one surface (a `rows` x `cols` grid, both at least 2) as entity 128: its
    /// parameter lines, then its two directory-entry lines.
    fn push_surface(&mut self, s: &IgesSurface, rows: usize, cols: usize) {
        let lines = pack(&bspline_params(s.grid, rows, cols), 64);
        let first_p = self.p_seq;
        for l in &lines {
            let _ = write!(self.p_section, "{}", record(&format!("{l:<64}{:>8}", self.d_seq), 'P', self.p_seq));
            self.p_seq += 1;
        }
        let label: String = s.label.chars().filter(|c| c.is_ascii_alphanumeric()).take(8).collect();
        let d1 = format!("{:>8}{:>8}{:>8}{:>8}{:>8}{:>8}{:>8}{:>8}{:>8}", 128, first_p, 0, 0, 0, 0, 0, 0, "00000000");
        let d2 = format!("{:>8}{:>8}{:>8}{:>8}{:>8}{:>8}{:>8}{:>8}{:>8}", 128, 0, 0, lines.len(), 0, "", "", label, 0);
        self.d_section.push_str(&record(&d1, 'D', self.d_seq));
        self.d_section.push_str(&record(&d2, 'D', self.d_seq + 1));
        self.d_seq += 2;
    }
}

/// Entity 128's parameters for a degree 1 x 1 surface whose control points are the grid:
/// clamped uniform knots, unit weights, the points row by row, the parameter ranges.
fn bspline_params(grid: &[Vec<Vec3>], rows: usize, cols: usize) -> Vec<String> {
    let (k1, k2) = (cols - 1, rows - 1);
    let mut items: Vec<String> = vec!["128".into(), k1.to_string(), k2.to_string(), "1".into(), "1".into()];
    items.extend(["0", "0", "1", "0", "0"].map(String::from));
    let knots = |k: usize| -> Vec<String> {
        let mut v = vec!["0.0".to_string()];
        v.extend((0..=k).map(|i| format!("{i}.0")));
        v.push(format!("{k}.0"));
        v
    };
    items.extend(knots(k1));
    items.extend(knots(k2));
    items.extend(std::iter::repeat_n("1.0".to_string(), cols * rows));
    for r in grid {
        for p in r {
            items.extend([real(p[0]), real(p[1]), real(p[2])]);
        }
    }
    items.extend(["0.0".to_string(), format!("{k1}.0"), "0.0".to_string(), format!("{k2}.0")]);
    items
}

/// Counts the entities of each type in IGES text (a structural read-back for tests and
/// for checking exports): (entity type, count), sorted.
pub fn count_entities(text: &str) -> Result<Vec<(u32, usize)>, String> {
    let mut counts = std::collections::BTreeMap::new();
    let d: Vec<&str> = text.lines().filter(|l| l.len() >= 80 && l.as_bytes()[72] == b'D').collect();
    if !d.len().is_multiple_of(2) {
        return Err("odd number of directory-entry lines".into());
    }
    for pair in d.chunks(2) {
        let ty: u32 = pair[0][..8].trim().parse().map_err(|_| format!("bad entity type in `{}`", &pair[0][..8]))?;
        *counts.entry(ty).or_insert(0) += 1;
    }
    Ok(counts.into_iter().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_width_records_and_entity_count() {
        let g1 = vec![
            vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
            vec![[0.0, 1.0, 0.0], [1.0, 1.0, 0.5], [2.0, 1.0, 0.0]],
        ];
        let text = write(&[IgesSurface { label: "S0", grid: &g1 }, IgesSurface { label: "S1", grid: &g1 }], "test");
        assert!(text.lines().all(|l| l.len() == 80), "every record is 80 columns");
        assert_eq!(count_entities(&text).unwrap(), vec![(128, 2)]);
        let t = text.lines().last().unwrap();
        assert!(t.starts_with("S      2G") && t.contains("D      4P") && t.ends_with("T      1"), "{t}");
        assert_eq!(
            text,
            write(&[IgesSurface { label: "S0", grid: &g1 }, IgesSurface { label: "S1", grid: &g1 }], "test")
        );
    }
}
