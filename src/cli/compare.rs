//! `hangar compare [RUN...]`: renders [`crate::ops::compare`]. For a person: a column per
//! run, a row per param that differs between them (their `--set`/`--params-file`
//! overrides; `-` is the file's value) and per metric of the pipeline's `metrics:` files
//! that differs, grouped by file, rounded, each with its change against the first run;
//! `--all` keeps the unchanged rows. `--json` and `--csv` (a row per run) give every value
//! at full precision for scripts; `--stages` compares two runs' job keys instead.

use super::context::Env;
use super::error::CliError;
use crate::ops::compare::{self, Comparison};
use crate::ops::recorded;
use serde_json::{json, Value};
use std::collections::BTreeSet;

pub fn compare(env: &Env, wanted: &[String], csv: bool, stages: bool, all: bool) -> Result<i32, CliError> {
    let cache = env.open_cache_to_read()?;
    let runs = recorded::runs(&cache);
    let chosen = compare::choose(&cache, &runs, wanted)?;
    if stages {
        return super::compare_stages::print(env, &cache, &chosen);
    }
    let table = Table(Comparison::new(&chosen));
    if env.json {
        outln!("{}", table.to_json());
    } else if csv {
        out!("{}", table.to_csv());
    } else {
        out!("{}", table.to_text(all));
    }
    Ok(0)
}

/// A [`Comparison`] as JSON, CSV or a table for a person.
struct Table<'a>(Comparison<'a>);

impl<'a> std::ops::Deref for Table<'a> {
    type Target = Comparison<'a>;

    fn deref(&self) -> &Comparison<'a> {
        &self.0
    }
}

impl Table<'_> {
    fn to_json(&self) -> Value {
        let rows: Vec<Value> = self
            .runs
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let params: serde_json::Map<String, Value> = self
                    .params
                    .iter()
                    .map(|k| (k.clone(), r.overrides.get(k).cloned().unwrap_or(Value::Null)))
                    .collect();
                let metrics: serde_json::Map<String, Value> = self
                    .metrics
                    .iter()
                    .map(|m| {
                        let v = Comparison::value(r, m).cloned().unwrap_or(Value::Null);
                        (format!("{}:{}", m.0, m.1), json!({ "value": v, "delta": self.delta(i, m) }))
                    })
                    .collect();
                json!({ "run_id": r.run_id, "name": r.name, "params": params, "metrics": metrics })
            })
            .collect();
        json!({ "params": self.params, "runs": rows })
    }

    /// Header and rows as cells: run, params (`-`: the file's value), then each metric and
    /// its change against the first run.
    fn cells(&self) -> (Vec<String>, Vec<Vec<String>>) {
        let mut head = vec!["run".to_string()];
        head.extend(self.params.iter().cloned());
        for m in &self.metrics {
            head.push(format!("{}:{}", m.0, m.1));
            head.push("Δ".into());
        }
        let rows = self
            .runs
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let mut row = vec![r.label()];
                row.extend(self.params.iter().map(|k| r.overrides.get(k).map_or("-".into(), show)));
                for m in &self.metrics {
                    row.push(Comparison::value(r, m).map_or(String::new(), show));
                    row.push(self.delta(i, m).map_or(String::new(), |d| format!("{d:+.4}")));
                }
                row
            })
            .collect();
        (head, rows)
    }

    /// The table for a person: a column per run (and its change against the first), a
    /// row per param and metric; unchanged metrics left out unless `all`.
    fn to_text(&self, all: bool) -> String {
        let mut head = vec![String::new()];
        for (i, r) in self.runs.iter().enumerate() {
            head.push(r.label());
            if i > 0 {
                head.push("Δ".into());
            }
        }
        let mut rows: Vec<Vec<String>> = Vec::new();
        let params: Vec<&String> = if all {
            self.runs.iter().flat_map(|r| r.overrides.keys()).collect::<BTreeSet<_>>().into_iter().collect()
        } else {
            self.params.iter().collect()
        };
        if !params.is_empty() {
            rows.push(vec!["params".into()]);
        }
        for k in params {
            let mut row = vec![format!("  {k}")];
            for (i, r) in self.runs.iter().enumerate() {
                row.push(r.overrides.get(k).map_or("-".into(), show));
                if i > 0 {
                    row.push(String::new());
                }
            }
            rows.push(row);
        }
        let mut hidden = 0;
        let mut file = None;
        for m in &self.metrics {
            if !all && self.unchanged(m) {
                hidden += 1;
                continue;
            }
            if file != Some(&m.0) {
                rows.push(vec![m.0.clone()]);
                file = Some(&m.0);
            }
            let mut row = vec![format!("  {}", m.1)];
            for (i, r) in self.runs.iter().enumerate() {
                row.push(Comparison::value(r, m).map_or(String::new(), rounded));
                if i > 0 {
                    row.push(self.delta(i, m).filter(|d| *d != 0.0).map_or(String::new(), signed));
                }
            }
            rows.push(row);
        }
        let mut s = aligned(&head, &rows);
        if hidden > 0 {
            s += &format!("({hidden} unchanged metric(s) not shown; --all shows them)\n");
        }
        if rows.is_empty() && hidden == 0 {
            s += "(no params differ and no run has metrics)\n";
        }
        s
    }

    fn to_csv(&self) -> String {
        let (head, rows) = self.cells();
        let field = |c: &String| {
            if c.contains([',', '"', '\n']) {
                format!("\"{}\"", c.replace('"', "\"\""))
            } else {
                c.clone()
            }
        };
        let mut s = String::new();
        for r in std::iter::once(&head).chain(&rows) {
            s += &r.iter().map(field).collect::<Vec<_>>().join(",");
            s.push('\n');
        }
        s
    }
}

/// Rows under `head`, each column as wide as its widest cell; a row of one cell (a group's
/// title) spans the line.
fn aligned(head: &[String], rows: &[Vec<String>]) -> String {
    let width = |c: usize| {
        rows.iter()
            .filter(|r| r.len() > 1)
            .chain([&head.to_vec()])
            .map(|r| r.get(c).map_or(0, |x| x.chars().count()))
            .max()
            .unwrap_or(0)
    };
    let widths: Vec<usize> = (0..head.len()).map(width).collect();
    let line = |cells: &[String]| -> String {
        if cells.len() == 1 {
            return format!("{}\n", cells[0]);
        }
        let padded: Vec<String> = cells
            .iter()
            .zip(&widths)
            .enumerate()
            .map(|(i, (c, w))| if i == 0 { format!("{c:<w$}") } else { format!("{c:>w$}") })
            .collect();
        format!("{}\n", padded.join("  ").trim_end())
    };
    std::iter::once(head).chain(rows.iter().map(Vec::as_slice)).map(line).collect()
}

/// A number rounded for reading: integers as they are, others to four decimals (one
/// from 1000 up); anything else as [`show`] writes it.
fn rounded(v: &Value) -> String {
    match v.as_f64() {
        Some(x) if v.is_f64() => round(x),
        _ => show(v),
    }
}

fn round(x: f64) -> String {
    if x.abs() >= 1000.0 {
        format!("{x:.1}")
    } else {
        format!("{x:.4}")
    }
}

/// A change, signed and rounded as [`rounded`] rounds.
fn signed(d: f64) -> String {
    let s = if d.fract() == 0.0 && d.abs() < 1e15 { format!("{d}") } else { round(d) };
    if d >= 0.0 {
        format!("+{s}")
    } else {
        s
    }
}

/// A JSON value as a cell: strings bare, numbers as JSON writes them.
fn show(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        v => v.to_string(),
    }
}
