//! Plain-text tables for conformal prediction: probability rows, labels, prediction sets.
//!
//! Fields are comma-separated; a line without a comma is split on whitespace instead (what
//! `numpy.savetxt` writes by default). Blank lines are skipped. The first line is a header
//! (skipped) only when none of its cells is a number and none is empty (`p0,p1`, `label`);
//! a first line with some numbers is data, so a bad cell there is an error with its row
//! and column, never a silently dropped row. Row numbers in errors count data rows
//! only (1-based), and the file line is given too. Writes are atomic: a sibling temporary
//! file renamed over the target, so a reader never sees half a file.

use super::ConformalError;
use std::path::Path;

fn read_text(path: &Path) -> Result<String, ConformalError> {
    hangar_util::text::read_text(path).map_err(|e| ConformalError::Io { path: path.to_path_buf(), source: e.into() })
}

fn fields(line: &str) -> Vec<&str> {
    if line.contains(',') {
        line.split(',').map(str::trim).collect()
    } else {
        line.split_whitespace().collect()
    }
}

/// A header line: every cell is non-empty and not a number.
fn is_header(f: &[&str]) -> bool {
    f.iter().all(|x| !x.is_empty() && x.parse::<f64>().is_err())
}

/// Data lines as (1-based file line, fields), the header (if any) dropped.
fn data_lines(text: &str) -> Vec<(usize, Vec<&str>)> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text); // a BOM is not part of the header
    let mut out = Vec::new();
    let mut first = true;
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let f = fields(line);
        if std::mem::take(&mut first) && is_header(&f) {
            continue; // header
        }
        out.push((i + 1, f));
    }
    out
}

fn csv_err(path: &Path, line: usize, row: usize, message: String) -> ConformalError {
    ConformalError::Csv { path: path.to_path_buf(), line, row, message }
}

/// Parses probability rows from text (`path` names the source in errors). Values are not
/// checked here beyond being numbers; [`super::calibrate`] and [`super::prediction_sets`]
/// validate them.
pub fn parse_probs(text: &str, path: &Path) -> Result<Vec<Vec<f64>>, ConformalError> {
    let lines = data_lines(text);
    let mut rows = Vec::with_capacity(lines.len());
    for (r, (line, f)) in lines.into_iter().enumerate() {
        let mut row = Vec::with_capacity(f.len());
        for (c, x) in f.iter().enumerate() {
            match x.parse::<f64>() {
                Ok(v) => row.push(v),
                Err(_) if x.is_empty() => return Err(csv_err(path, line, r + 1, format!("column {} is empty", c + 1))),
                Err(_) => return Err(csv_err(path, line, r + 1, format!("column {}: {x:?} is not a number", c + 1))),
            }
        }
        rows.push(row);
    }
    Ok(rows)
}

/// Reads a CSV of class probabilities: one row per sample, one column per class.
pub fn read_probs_csv(path: &Path) -> Result<Vec<Vec<f64>>, ConformalError> {
    parse_probs(&read_text(path)?, path)
}

/// A label field: a non-negative integer; `2.0` or `2.000e+00` (numpy's default) also pass.
fn parse_label(x: &str) -> Result<usize, String> {
    if let Ok(v) = x.parse::<usize>() {
        return Ok(v);
    }
    match x.parse::<f64>() {
        Ok(v) if v < 0.0 => Err(format!("label {x} is negative")),
        Ok(v) if v.fract() == 0.0 && v < 9.0e15 => Ok(v as usize),
        Ok(_) => Err(format!("label {x} is not an integer class index")),
        Err(_) if x.is_empty() => Err("the label is empty".into()),
        Err(_) => Err(format!("label {x:?} is not a number")),
    }
}

/// Parses labels from text, one class index per row.
pub fn parse_labels(text: &str, path: &Path) -> Result<Vec<usize>, ConformalError> {
    let lines = data_lines(text);
    let mut labels = Vec::with_capacity(lines.len());
    for (r, (line, f)) in lines.into_iter().enumerate() {
        if f.len() != 1 {
            return Err(csv_err(path, line, r + 1, format!("expected one label, found {} columns", f.len())));
        }
        labels.push(parse_label(f[0]).map_err(|m| csv_err(path, line, r + 1, m))?);
    }
    Ok(labels)
}

/// Reads a CSV of true labels: one 0-based class index per row.
pub fn read_labels_csv(path: &Path) -> Result<Vec<usize>, ConformalError> {
    parse_labels(&read_text(path)?, path)
}

/// Prediction sets as CSV: one row per sample, one 0/1 column per class, no header.
pub fn sets_to_csv(sets: &[Vec<bool>]) -> String {
    let mut s = String::with_capacity(sets.iter().map(|r| 2 * r.len()).sum());
    for row in sets {
        for (c, &b) in row.iter().enumerate() {
            if c > 0 {
                s.push(',');
            }
            s.push(if b { '1' } else { '0' });
        }
        s.push('\n');
    }
    s
}

/// Writes prediction sets as CSV ([`sets_to_csv`]), atomically.
pub fn write_sets_csv(path: &Path, sets: &[Vec<bool>]) -> Result<(), ConformalError> {
    write_atomic(path, sets_to_csv(sets).as_bytes())
}

/// Writes `bytes` to `path` whole (`hangar_util::atomic::write`).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ConformalError> {
    hangar_util::atomic::write(path, bytes).map_err(|source| ConformalError::Io { path: path.to_path_buf(), source })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("t.csv")
    }

    #[test]
    fn header_blank_lines_and_whitespace() {
        let rows = parse_probs("\u{feff}p0,p1\n0.25, 0.75\n\n1,0\n", p()).unwrap();
        assert_eq!(rows, vec![vec![0.25, 0.75], vec![1.0, 0.0]]);
        let rows = parse_probs("2.5e-01 7.5e-01\n", p()).unwrap();
        assert_eq!(rows, vec![vec![0.25, 0.75]]);
        let rows = parse_probs("\n0.5,0.5\r\n0.5,0.5\r\n", p()).unwrap();
        assert_eq!(rows.len(), 2);
    }

    #[test]
    fn bad_fields_name_line_and_row() {
        let e = parse_probs("a,b\n0.5,0.5\n0.5,x\n", p()).unwrap_err();
        let m = e.to_string();
        assert!(m.contains("line 3") && m.contains("data row 2") && m.contains("column 2"), "{m}");
        assert_eq!(e.row(), Some(2));
        let m = parse_probs("0.5,0.5\n0.5,,\n", p()).unwrap_err().to_string();
        assert!(m.contains("data row 2") && m.contains("empty"), "{m}");
    }

    #[test]
    fn a_first_row_with_numbers_is_data_not_a_header() {
        // One bad cell in the first data row: an error at row 1, column 2, not a lost row.
        let e = parse_probs("0.5,x\n0.5,0.5\n", p()).unwrap_err();
        let m = e.to_string();
        assert!(m.contains("line 1") && m.contains("data row 1") && m.contains("column 2"), "{m}");
        let e = parse_probs("0.5,\n0.5,0.5\n", p()).unwrap_err().to_string();
        assert!(e.contains("data row 1") && e.contains("empty"), "{e}");
        // A header with an empty cell is not a header either.
        assert!(parse_probs("p0,\n0.5,0.5\n", p()).is_err());
        assert_eq!(parse_labels("y\n1\n", p()).unwrap(), vec![1]);
        let m = parse_labels("1 2\n1\n", p()).unwrap_err().to_string();
        assert!(m.contains("data row 1"), "{m}");
    }

    #[test]
    fn labels() {
        assert_eq!(parse_labels("label\n0\n3\n2.000000000000000000e+00\n", p()).unwrap(), vec![0, 3, 2]);
        let m = parse_labels("0\n-1\n", p()).unwrap_err().to_string();
        assert!(m.contains("data row 2") && m.contains("negative"), "{m}");
        let m = parse_labels("0\n1.5\n", p()).unwrap_err().to_string();
        assert!(m.contains("data row 2") && m.contains("not an integer"), "{m}");
        let m = parse_labels("0\n1,2\n", p()).unwrap_err().to_string();
        assert!(m.contains("data row 2") && m.contains("one label"), "{m}");
        let m = parse_labels("0\nabc\n", p()).unwrap_err().to_string();
        assert!(m.contains("line 2") && m.contains("not a number"), "{m}");
    }

    #[test]
    fn sets_round_trip_atomically() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("s.csv");
        let sets = vec![vec![true, false, true], vec![false, false, false]];
        write_sets_csv(&f, &sets).unwrap();
        assert_eq!(std::fs::read_to_string(&f).unwrap(), "1,0,1\n0,0,0\n");
        write_sets_csv(&f, &sets[..1]).unwrap();
        assert_eq!(std::fs::read_to_string(&f).unwrap(), "1,0,1\n");
        let leftovers = std::fs::read_dir(dir.path()).unwrap().count();
        assert_eq!(leftovers, 1, "no temporary files left behind");
        let e = write_sets_csv(&dir.path().join("missing/s.csv"), &sets).unwrap_err();
        assert!(matches!(e, ConformalError::Io { .. }));
    }
}
