//! The report's account of where its numbers come from: the run (start, end, host,
//! hangar's version, the pipeline file's hash, every param with the overrides marked),
//! the runs that made the outputs shown (a no-op made none: its outputs are older runs'),
//! and a timeline of the jobs of each of those runs, from their records in the cache.

use super::html::{self, esc};
use super::JobFiles;
use hangar_engine::cache::runs::RunRecord;
use hangar_engine::cache::RunInfo;
use hangar_engine::pipeline::Pipeline;
use serde_json::Value;
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// Timelines drawn, newest making run first.
const TIMELINES: usize = 3;

/// `2026-12-23 23:41:15 UTC` for milliseconds since the epoch.
pub fn utc(ms: u64) -> String {
    chrono::DateTime::from_timestamp_millis(ms as i64)
        .map_or_else(|| format!("{ms} ms"), |t| t.format("%Y-%m-%d %H:%M:%S UTC").to_string())
}

/// The start of run `id` (`20261223T234115Z-…`), in milliseconds since the epoch.
pub fn started_ms(id: &str) -> Option<u64> {
    let stamp = id.split('-').next()?;
    let t = chrono::NaiveDateTime::parse_from_str(stamp, "%Y%m%dT%H%M%SZ").ok()?;
    u64::try_from(t.and_utc().timestamp_millis()).ok()
}

/// `params` flattened to dotted keys, sorted.
fn flat_params(v: &Value, prefix: &str, out: &mut Vec<(String, Value)>) {
    match v {
        Value::Object(m) => {
            for (k, child) in m {
                let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                flat_params(child, &key, out);
            }
        }
        v if !prefix.is_empty() => out.push((prefix.to_string(), v.clone())),
        _ => {}
    }
}

/// The provenance section: the run, its params, and the runs that made its outputs.
pub fn section(p: &Pipeline, run: &RunRecord, jobs: &[JobFiles]) -> String {
    let mut rows: Vec<Vec<String>> = Vec::new();
    let mut row = |k: &str, v: String| rows.push(vec![esc(k), v]);
    row(
        "run",
        format!(
            "<code>{}</code>{}",
            esc(&run.run_id),
            run.name.as_deref().map(|n| format!(" (<b>{}</b>)", esc(n))).unwrap_or_default()
        ),
    );
    row("kind", esc(run.kind()));
    if let Some(start) = started_ms(&run.run_id) {
        row("started", esc(&utc(start)));
        row("ended", esc(&utc(start + (run.wall_s * 1000.0) as u64)));
    }
    row("wall time", format!("{:.2} s", run.wall_s));
    match &run.provenance {
        Some(pv) => {
            row("host", esc(&pv.host));
            row("hangar", esc(&pv.hangar));
            row("pipeline", format!("<code>{}</code> · blake3 <code>{}</code>", esc(&p.id), esc(&pv.pipeline_hash)));
        }
        None => row("pipeline", format!("<code>{}</code> (an older record: no host, version or hash)", esc(&p.id))),
    }
    let mut s = String::from("<h2 id=\"provenance\">Provenance</h2>");
    s += &html::table("provenance", &["", ""], &rows);

    s += &params_table(p, run);
    s += &made_by(p, run, jobs);
    s
}

/// Every param of the pipeline file with its value in this run, `--set` ones marked.
fn params_table(p: &Pipeline, run: &RunRecord) -> String {
    let mut params = Vec::new();
    flat_params(&serde_json::to_value(&p.params).unwrap_or_default(), "", &mut params);
    if !params.is_empty() || !run.overrides.is_empty() {
        let mut prows: Vec<Vec<String>> = params
            .iter()
            .map(|(k, v)| match run.overrides.get(k) {
                Some(o) => vec![
                    format!("<code>{}</code>", esc(k)),
                    esc(&o.to_string()),
                    format!("--set (file: {})", esc(&v.to_string())),
                ],
                None => vec![format!("<code>{}</code>", esc(k)), esc(&v.to_string()), "file".into()],
            })
            .collect();
        for (k, o) in &run.overrides {
            if !params.iter().any(|(pk, _)| pk == k) {
                prows.push(vec![format!("<code>{}</code>", esc(k)), esc(&o.to_string()), "--set".into()]);
            }
        }
        return html::table("params", &["param", "value", "from"], &prows);
    }
    String::new()
}

/// The runs that made the outputs shown (a no-op made none), a row each, and a timeline of
/// each of the latest.
fn made_by(p: &Pipeline, run: &RunRecord, jobs: &[JobFiles]) -> String {
    // The runs that made the outputs shown, newest first.
    let mut makers: BTreeMap<&str, Vec<(&JobFiles, &RunInfo)>> = BTreeMap::new();
    for j in jobs {
        if let Some(m) = &j.made {
            makers.entry(m.run_id.as_str()).or_default().push((j, m));
        }
    }
    if makers.is_empty() {
        return String::new();
    }
    let mrows: Vec<Vec<String>> = makers
        .iter()
        .rev()
        .map(|(id, js)| {
            let start = js.iter().map(|(_, m)| m.started_ms).min().unwrap_or(0);
            let end = js.iter().map(|(_, m)| m.ended_ms).max().unwrap_or(0);
            let mut hosts: Vec<&str> = js.iter().map(|(_, m)| m.host.as_str()).collect();
            hosts.sort_unstable();
            hosts.dedup();
            let this = if *id == run.run_id { " (this run)" } else { "" };
            vec![
                format!("<code>{}</code>{this}", esc(id)),
                js.len().to_string(),
                esc(&utc(start)),
                esc(&utc(end)),
                format!(
                    "{:.2}",
                    js.iter().map(|(_, m)| m.ended_ms.saturating_sub(m.started_ms)).sum::<u64>() as f64 / 1000.0
                ),
                esc(&hosts.join(", ")),
            ]
        })
        .collect();
    let mut s = String::from("<h3>The runs that made these outputs</h3>");
    s += &html::table(
        "made-by",
        &["run", "jobs", "first job started", "last job ended", "job seconds", "hosts"],
        &mrows,
    );
    s += "<p class=\"meta\">Per job, the wall time between its start and end as its record holds them; CPU time is not recorded per job.</p>";
    s += "<h3 id=\"timeline\">Timeline</h3>";
    for (id, js) in makers.iter().rev().take(TIMELINES) {
        s += &timeline(p, id, js);
    }
    s
}

/// One making run's jobs as bars on a time axis, a lane per stage.
fn timeline(p: &Pipeline, run_id: &str, jobs: &[(&JobFiles, &RunInfo)]) -> String {
    const W: f64 = 1000.0;
    const LANE: f64 = 18.0;
    const LEFT: f64 = 150.0;
    let lanes: Vec<&str> =
        p.stages.iter().map(|s| s.name.as_str()).filter(|n| jobs.iter().any(|(j, _)| j.stage == *n)).collect();
    let t0 = jobs.iter().map(|(_, m)| m.started_ms).min().unwrap_or(0);
    let t1 = jobs.iter().map(|(_, m)| m.ended_ms).max().unwrap_or(t0).max(t0 + 1);
    let span = (t1 - t0) as f64;
    let x = |t: u64| LEFT + (t.saturating_sub(t0)) as f64 / span * (W - LEFT - 10.0);
    let h = lanes.len() as f64 * LANE + 34.0;
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<figure class="timeline"><svg xmlns="http://www.w3.org/2000/svg" class="chart" width="{W}" height="{h}" viewBox="0 0 {W} {h}" style="max-width:100%;height:auto" role="img"><title>timeline of run {}</title>"#,
        esc(run_id)
    );
    for (i, lane) in lanes.iter().enumerate() {
        let y = 6.0 + i as f64 * LANE;
        let _ = write!(s, r#"<text x="4" y="{}">{}</text>"#, y + 12.0, esc(lane));
        for (j, m) in jobs.iter().filter(|(j, _)| j.stage == *lane) {
            let (a, b) = (x(m.started_ms), x(m.ended_ms));
            let _ = write!(
                s,
                r##"<rect x="{a:.1}" y="{y}" width="{:.1}" height="{}" fill="#6a9fd8"><title>{} · {:.2} s</title></rect>"##,
                (b - a).max(1.0),
                LANE - 4.0,
                esc(&j.job),
                m.ended_ms.saturating_sub(m.started_ms) as f64 / 1000.0
            );
        }
    }
    let axis_y = 10.0 + lanes.len() as f64 * LANE;
    let _ = write!(s, r#"<line x1="{LEFT}" y1="{axis_y}" x2="{}" y2="{axis_y}" class="axis"/>"#, W - 10.0);
    for k in 0..=4 {
        let t = t0 + (span * k as f64 / 4.0) as u64;
        let _ =
            write!(s, r#"<text x="{:.1}" y="{}">{:.1} s</text>"#, x(t) - 10.0, axis_y + 14.0, (t - t0) as f64 / 1000.0);
    }
    let _ = write!(s, "</svg><figcaption>jobs of run {} from {}</figcaption></figure>", esc(run_id), esc(&utc(t0)));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_and_milliseconds_read_as_utc_times() {
        let ms = started_ms("20261223T234115Z-12ab").unwrap();
        assert_eq!(utc(ms), "2026-12-23 23:41:15 UTC");
        assert_eq!(utc(ms + 61_500), "2026-12-23 23:42:16 UTC");
        assert!(started_ms("garbage").is_none());
    }

    #[test]
    fn params_flatten_to_dotted_keys() {
        let mut out = Vec::new();
        flat_params(&serde_json::json!({"alpha": 0.05, "train": {"epochs": 40, "preset": "cpu"}}), "", &mut out);
        let keys: Vec<&str> = out.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(keys, ["alpha", "train.epochs", "train.preset"]);
    }
}
