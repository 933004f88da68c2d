//! The report's mesh settings: the `rules` stages' per-part settings as one table (a row
//! per distinct setting, with its rule set and how many variants share it), then each
//! job's files, folded.

use super::html::{self, esc};
use super::sections::{find, read_doc};
use super::{Ctx, JobFiles};

/// Mesh-settings jobs listed before "and N more".
const SETTINGS_JOBS: usize = 40;

/// One row of the mesh-settings table: a part's settings as `mesh_settings.json` gives
/// them (value and unit joined), in [`SETTINGS_COLUMNS`] order.
fn part_rows(doc: &serde_json::Value) -> Vec<(String, Vec<String>)> {
    let cell = |v: &serde_json::Value| match (v.get("value"), v.get("unit")) {
        (Some(x), Some(u)) if u != "1" => format!("{} {}", html::num(x), u.as_str().unwrap_or("")),
        (Some(x), _) => html::num(x),
        _ => v.as_str().map_or_else(|| v.to_string(), str::to_string),
    };
    let Some(parts) = doc.get("parts").and_then(|p| p.as_object()) else { return vec![] };
    parts
        .iter()
        .map(|(part, s)| {
            (part.clone(), SETTINGS_COLUMNS.iter().map(|(k, _)| s.get(*k).map_or_else(String::new, cell)).collect())
        })
        .collect()
}

/// The per-part settings of `mesh_settings.json` and their headings.
const SETTINGS_COLUMNS: [(&str, &str); 6] = [
    ("edge_length", "edge length"),
    ("surface_cells", "surface cells"),
    ("volume_cells", "volume cells"),
    ("initial_wall_spacing", "first cell"),
    ("growth_rate", "growth rate"),
    ("collision_buffer", "collision buffer"),
];

/// The rules stages' settings as a table per part (one row per distinct setting, with the
/// rule set and how many variants have it), then every job's files, folded.
pub fn mesh_settings(ctx: &mut Ctx, jobs: &[&JobFiles]) -> String {
    if jobs.is_empty() {
        return String::new();
    }
    let mut rows: std::collections::BTreeMap<(String, String, Vec<String>), usize> = Default::default();
    for job in jobs {
        let Some(rel) = find(job, "mesh_settings.json") else { continue };
        match read_doc::<serde_json::Value>(ctx, rel) {
            Ok(doc) => {
                let set = doc.pointer("/rule_set/name").and_then(|v| v.as_str()).unwrap_or("?").to_string();
                for (part, cells) in part_rows(&doc) {
                    *rows.entry((part, set.clone(), cells)).or_default() += 1;
                }
            }
            Err(e) => {
                let _ = ctx.note(format!("mesh settings of {}: {e}", job.job));
            }
        }
    }
    let mut s = String::from("<h2 id=\"mesh-settings\">Mesh settings</h2>");
    let mut head = vec!["part", "rule set"];
    head.extend(SETTINGS_COLUMNS.iter().map(|(_, h)| *h));
    head.push("variants");
    let table: Vec<Vec<String>> = rows
        .into_iter()
        .map(|((part, set, cells), n)| {
            let mut r = vec![esc(&part), esc(&set)];
            r.extend(cells.iter().map(|c| esc(c)));
            r.push(n.to_string());
            r
        })
        .collect();
    s += &html::table("mesh-settings", &head, &table);
    s += &format!(
        "<details><summary>the files of {} job(s)</summary><ul class=\"settings\">",
        jobs.len().min(SETTINGS_JOBS)
    );
    for job in jobs.iter().take(SETTINGS_JOBS) {
        let links: Vec<String> = job.outputs.iter().map(|o| ctx.link(o)).collect();
        s += &format!("<li><code>{}</code>: {}</li>", esc(&job.job), links.join(" · "));
    }
    s += "</ul></details>";
    if jobs.len() > SETTINGS_JOBS {
        s += &format!("<p class=\"meta\">and {} more jobs (see hangar.lock)</p>", jobs.len() - SETTINGS_JOBS);
    }
    s
}
