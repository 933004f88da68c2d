//! `hangar inspect`, `hangar mesh`, `hangar render`: the geometry kernel from the command
//! line, on `.vsp3` or Hangar-YAML aircraft.

use super::CliError;
use hangar_geometry::geom::build::{build, Tess};
use hangar_geometry::geom::model::{curve_type, Model};
use hangar_geometry::render::{render_views, write_png, Colouring, RenderOptions};
use std::path::Path;

fn geom_err(message: String) -> CliError {
    CliError::new("aircraft", message)
}

fn load(path: &Path) -> Result<Model, CliError> {
    hangar_geometry::geom::load(path).map_err(|e| CliError::from_hinted("aircraft", &e))
}

pub fn inspect(path: &Path, params: bool, geom_filter: Option<&str>, json: bool) -> Result<i32, CliError> {
    let model = load(path)?;
    let name_of =
        |id: &str| model.geoms.iter().find(|g| g.id == id).map(|g| g.name.clone()).unwrap_or_else(|| id.to_string());
    let mut geoms = Vec::new();
    for (i, g) in model.geoms.iter().enumerate() {
        if geom_filter.is_some_and(|f| g.name != f && g.name.trim() != f.trim() && g.id != f) {
            continue;
        }
        let curves: Vec<&str> = g.xsecs.iter().map(|x| curve_type::name(x.curve.curve_type)).collect();
        let plist = model.params_of(i);
        geoms.push((i, g, curves, plist));
    }
    if json {
        let arr: Vec<serde_json::Value> = geoms
            .iter()
            .map(|(_, g, curves, plist)| {
                let mut v = serde_json::json!({
                    "id": g.id, "name": g.name, "type": g.type_name,
                    "parent": g.parent.as_deref().map(name_of), "user_sets": g.user_sets, "part": g.part,
                    "custom_script": g.custom_module, "xsecs": g.xsecs.len(), "curves": curves, "param_count": plist.len(),
                });
                if params {
                    v["params"] = plist.iter().map(|(gr, n, val)| serde_json::json!({"group": gr, "name": n, "value": val})).collect();
                }
                v
            })
            .collect();
        outln!("{}", serde_json::json!({ "model": model.name, "geoms": arr }));
        return Ok(0);
    }
    outln!("{}: {} geom(s)", model.name, model.geoms.len());
    for (i, g, curves, plist) in &geoms {
        let parent = g.parent.as_deref().map(name_of).map(|p| format!(" parent {p:?}")).unwrap_or_default();
        let script = g.custom_module.as_deref().map(|s| format!("/{s}")).unwrap_or_default();
        let sets = if g.user_sets.is_empty() {
            "-".to_string()
        } else {
            g.user_sets.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(",")
        };
        outln!(
            "#{i} {:?} {}{script} id {}{parent} sets {sets}{} xsecs {}{}; {} params",
            g.name,
            g.type_name,
            g.id,
            g.part.as_deref().map(|p| format!(" part {p}")).unwrap_or_default(),
            g.xsecs.len(),
            if curves.is_empty() { String::new() } else { format!(" [{}]", curves.join(", ")) },
            plist.len()
        );
        if params {
            for (gr, n, v) in plist {
                outln!("    ({:?}, {gr}, {n}) = {v}", g.name);
            }
        }
    }
    if !params {
        outln!("(--params lists every parameter as (geom, group, name) = value)");
    }
    Ok(0)
}

pub fn mesh(path: &Path, out: &Path, density: f64, json: bool) -> Result<i32, CliError> {
    let model = load(path)?;
    let built = build(&model, &Tess::density(density));
    let m = built.mesh();
    let write = || -> std::io::Result<()> {
        // Written beside the target and renamed: a killed run leaves no half OBJ.
        hangar_util::atomic::replace_with(out, "obj", |tmp| {
            let mut f = std::fs::File::create(tmp)?;
            m.write_obj(&mut f)?;
            f.sync_all()
        })
    };
    write().map_err(|e| geom_err(format!("cannot write {}: {e}", out.display())))?;
    if json {
        outln!(
            "{}",
            serde_json::json!({ "model": model.name, "out": out, "faces": m.triangles.len(), "vertices": m.positions.len(), "groups": m.groups, "warnings": built.warnings })
        );
    } else {
        for w in &built.warnings {
            hangar_util::errln!("warning: {w}");
        }
        outln!(
            "{}: {} faces, {} vertices, {} group(s) -> {}",
            model.name,
            m.triangles.len(),
            m.positions.len(),
            m.groups.len(),
            out.display()
        );
    }
    Ok(0)
}

pub fn render(path: &Path, out: &Path, density: f64, by_part: bool, width: u32, height: u32) -> Result<i32, CliError> {
    let model = load(path)?;
    let built = build(&model, &Tess::density(density));
    let m = built.mesh();
    let colours = if by_part {
        // Part of each group's geom: `part:` (YAML) or unlabelled.
        let labels_of: Vec<String> = built
            .geoms
            .iter()
            .map(|g| model.geoms[g.geom].part.clone().unwrap_or_else(|| "unlabelled".into()))
            .collect();
        let mut labels: Vec<String> = Vec::new();
        let group_colour: Vec<u32> = m
            .groups
            .iter()
            .map(|gname| {
                let l = built
                    .geoms
                    .iter()
                    .position(|g| &g.group == gname)
                    .map(|i| labels_of[i].clone())
                    .unwrap_or_default();
                match labels.iter().position(|x| *x == l) {
                    Some(i) => i as u32,
                    None => {
                        labels.push(l);
                        (labels.len() - 1) as u32
                    }
                }
            })
            .collect();
        Colouring { face_colour: m.face_group.iter().map(|&g| group_colour[g as usize]).collect(), labels }
    } else {
        Colouring::by_group(&m)
    };
    let img = render_views(&m, &colours, &RenderOptions { width, height, title: Some(model.name.clone()) });
    hangar_util::atomic::replace_with(out, "png", |tmp| write_png(&img, tmp))
        .map_err(|e| geom_err(format!("cannot write {}: {e}", out.display())))?;
    outln!("{} -> {}", model.name, out.display());
    Ok(0)
}

pub fn variants(
    aircraft: &Path,
    spec_path: &Path,
    count: usize,
    seed: u64,
    density: f64,
    out: &Path,
    json: bool,
) -> Result<i32, CliError> {
    use hangar_geometry::variants::{self, spec};
    let entries = spec::read(spec_path).map_err(|e| geom_err(e.to_string()))?;
    let entry = spec::for_aircraft(&entries, aircraft).map_err(|e| geom_err(e.to_string()))?;
    let t = std::time::Instant::now();
    let written = super::output::write_into(out, &[aircraft, spec_path], || {
        variants::run(aircraft, entry, count, seed, &Tess::density(density), out).map_err(|e| geom_err(e.to_string()))
    })?;
    if json {
        outln!(
            "{}",
            serde_json::json!({ "aircraft": aircraft, "out": out, "variants": written, "wall_s": t.elapsed().as_secs_f64() })
        );
    } else {
        for w in &written {
            let parts: Vec<String> = w.faces_per_part.iter().map(|(p, n)| format!("{p} {n}")).collect();
            outln!(
                "{}: {} faces ({}); {} CAD surfaces",
                w.mesh,
                w.faces_per_part.iter().map(|x| x.1).sum::<usize>(),
                parts.join(", "),
                w.surfaces
            );
        }
        outln!("{} variant(s) in {:.2}s -> {}", written.len(), t.elapsed().as_secs_f64(), out.display());
    }
    Ok(0)
}
