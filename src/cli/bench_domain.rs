//! The domain stages' speed benches: `hangar bench variants` (meshes, CAD JSON and IGES
//! of every `.vsp3` of a folder), `bench remesh` (meshes per minute, edge length against
//! the target, label agreement across targets, the phases the remesher logged) and
//! `bench tessellate`.

use super::bench::{bench_err, vsp3_files};
use super::CliError;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

pub fn variants(dir: &Path, count: usize, density: f64, json: bool) -> Result<i32, CliError> {
    use hangar_geometry::variants::{self, spec};
    let spec_path = dir.join("Data_Breakdown.json");
    let entries = spec::read(&spec_path).map_err(|e| bench_err(e.to_string()))?;
    let files = vsp3_files(dir)?;
    let out =
        tempfile::Builder::new().prefix("hangar-bench-variants-").tempdir().map_err(|e| bench_err(e.to_string()))?;
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let tess = hangar_geometry::geom::build::Tess::density(density);
    let t = Instant::now();
    let next = std::sync::atomic::AtomicUsize::new(0);
    type Row = Result<(String, usize, u64), String>;
    let results: std::sync::Mutex<Vec<Row>> = Default::default();
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(f) = files.get(i) else { break };
                let r = spec::for_aircraft(&entries, f).map_err(|e| e.to_string()).and_then(|e| {
                    let d = out.path().join(f.file_stem().unwrap_or_default());
                    let w = variants::run(f, e, count, 7, &tess, &d).map_err(|e| e.to_string())?;
                    let bytes: u64 = std::fs::read_dir(&d)
                        .map(|r| r.flatten().filter_map(|e| e.metadata().ok()).map(|m| m.len()).sum())
                        .unwrap_or(0);
                    Ok((f.file_name().unwrap_or_default().to_string_lossy().into_owned(), w.len(), bytes))
                });
                results.lock().unwrap().push(r);
            });
        }
    });
    let secs = t.elapsed().as_secs_f64();
    let mut rows = results.into_inner().unwrap().into_iter().collect::<Result<Vec<_>, _>>().map_err(bench_err)?;
    rows.sort();
    let total: usize = rows.iter().map(|r| r.1).sum();
    let bytes: u64 = rows.iter().map(|r| r.2).sum();
    if json {
        outln!(
            "{}",
            serde_json::json!({ "models": rows.len(), "variants": total, "wall_s": secs, "threads": threads, "bytes": bytes, "target_s": 60.0 })
        );
    } else {
        outln!(
            "variants bench: {} models x {} = {total} variants (meshes, CAD JSON, IGES) on {threads} thread(s)",
            rows.len(),
            count + 1
        );
        outln!(
            "  wall {secs:.2} s ({:.1} ms per variant), {:.0} MB written; target < 60 s: {:.0} % of it",
            secs * 1000.0 / total.max(1) as f64,
            bytes as f64 / 1e6,
            secs / 60.0 * 100.0
        );
    }
    Ok(0)
}

pub fn remesh(dir: &Path, limit: Option<usize>, json: bool) -> Result<i32, CliError> {
    let repo = std::env::current_dir().map_err(|e| bench_err(e.to_string()))?;
    if !repo.join("stages/remesh.py").is_file() {
        return Err(bench_err("run `hangar bench remesh` from the repository root (it needs stages/remesh.py)".into()));
    }
    let entries = hangar_geometry::variants::spec::read(&dir.join("Data_Breakdown.json"))
        .map_err(|e| bench_err(e.to_string()))?;
    let mut files = vsp3_files(dir)?;
    files.truncate(limit.unwrap_or(usize::MAX));
    let ws = tempfile::Builder::new().prefix("hangar-bench-remesh-").tempdir().map_err(|e| bench_err(e.to_string()))?;
    let ws = ws.path();
    remesh_workspace(&repo, &entries, &files, ws)?;
    let envs =
        std::env::var_os("HANGAR_ENV_DIR").map(std::path::PathBuf::from).unwrap_or_else(|| repo.join("cache/envs"));
    // Before: the stage until issue 21 (10 iterations, every one with MeshLab's surface
    // test, from the dense input); after: its defaults. Same inputs and machine, one run.
    let configs = [("before (10 checked iterations)", ", iterations: 10, prepass: 0"), ("after (defaults)", "")];
    let mut rows = Vec::new();
    let mut part_areas: Option<PartAreas> = None;
    for (name, extra) in configs {
        let (secs, phases, meshes) = remesh_timed(ws, &envs, extra)?;
        let (lo, hi, areas) = remesh_quality(ws, &files)?;
        let base = part_areas.get_or_insert_with(|| areas.clone());
        rows.push(serde_json::json!({
            "config": name, "seconds": secs, "meshes": meshes, "meshes_per_min": meshes as f64 / secs * 60.0,
            "phases_s": phases, "edge_mean_rel_min": lo, "edge_mean_rel_max": hi,
            "part_area_agreement_min": label_agreement(base, &areas).0,
            "part_area_agreement_worst": label_agreement(base, &areas).1,
        }));
    }
    let per_min = |r: &serde_json::Value| r["meshes_per_min"].as_f64().unwrap_or(0.0);
    let speedup = per_min(&rows[1]) / per_min(&rows[0]).max(1e-9);
    if json {
        outln!(
            "{}",
            serde_json::json!({ "models": files.len(), "targets": 4, "jobs": 2, "configs": rows, "speedup": speedup })
        );
        return Ok(0);
    }
    print_remesh(files.len(), &rows, speedup);
    Ok(0)
}

/// The remesh bench's workspace `ws`: the stage's script and requirements from `repo`,
/// and variant 0 of every model in `files` (their spec `entries`) under `in/`.
fn remesh_workspace(
    repo: &Path,
    entries: &[hangar_geometry::variants::spec::SpecEntry],
    files: &[std::path::PathBuf],
    ws: &Path,
) -> Result<(), CliError> {
    use hangar_geometry::variants::{self, spec};
    std::fs::create_dir_all(ws.join("stages")).map_err(|e| bench_err(e.to_string()))?;
    for f in ["remesh.py", "requirements-remesh.txt"] {
        std::fs::copy(repo.join("stages").join(f), ws.join("stages").join(f)).map_err(|e| bench_err(e.to_string()))?;
    }
    for f in files {
        let e = spec::for_aircraft(entries, f).map_err(|e| bench_err(e.to_string()))?;
        variants::run(f, e, 0, 7, &hangar_geometry::geom::build::Tess::default(), &ws.join("in"))
            .map_err(|e| bench_err(e.to_string()))?;
    }
    Ok(())
}

/// One timed cold run of the remesh stage in `ws` with `extra` arguments (its cache and
/// outputs removed first, its environment made before the clock starts): seconds, the
/// jobs' summed phases, meshes made.
fn remesh_timed(
    ws: &Path,
    envs: &Path,
    extra: &str,
) -> Result<(f64, serde_json::Map<String, serde_json::Value>, u64), CliError> {
    let exe = std::env::current_exe().map_err(|e| bench_err(e.to_string()))?;
    std::fs::write(
        ws.join("bench.yaml"),
        format!("inputs:\n  meshes: {{ glob: \"in/*.obj\" }}\nstages:\n  remesh:\n    foreach: meshes\n    uses: remesh\n    env: {{ python: stages/requirements-remesh.txt }}\n    with: {{ mesh: \"${{item}}\", script: stages/remesh.py, targets: [0.4, 0.6, 0.8, 1.0]{extra} }}\n    outs: [\"out/${{item.stem}}/\"]\n"),
    )
    .map_err(|e| bench_err(e.to_string()))?;
    let _ = std::fs::remove_dir_all(ws.join("cache"));
    let _ = std::fs::remove_dir_all(ws.join("out"));
    // The environment is made (once) before timing starts.
    let mut warm = Command::new(&exe);
    warm.current_dir(ws).env("HANGAR_ENV_DIR", envs).args(["run", "bench.yaml", "--dry-run", "--json"]);
    let _ = warm.output();
    let t = Instant::now();
    let out = Command::new(&exe)
        .current_dir(ws)
        .env("HANGAR_ENV_DIR", envs)
        .args(["run", "bench.yaml", "--json", "--jobs", "2"])
        .output()
        .map_err(|e| bench_err(e.to_string()))?;
    let secs = t.elapsed().as_secs_f64();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
    if !out.status.success() {
        return Err(bench_err(format!("hangar run failed: {v} {}", String::from_utf8_lossy(&out.stderr))));
    }
    let (phases, meshes) = remesh_phases(&ws.join("cache/logs"));
    Ok((secs, phases, meshes))
}

fn print_remesh(models: usize, rows: &[serde_json::Value], speedup: f64) {
    let per_min = |r: &serde_json::Value| r["meshes_per_min"].as_f64().unwrap_or(0.0);
    outln!("remesh bench: {models} base models x 4 targets, 2 jobs (environment ready beforehand)");
    for r in rows {
        outln!(
            "  {:<32} {:>7.1} s  {:>6.1} meshes/min  edge/target {:.2}-{:.2}  part areas as before >= {:.2} %",
            r["config"].as_str().unwrap_or_default(),
            r["seconds"].as_f64().unwrap_or(0.0),
            per_min(r),
            r["edge_mean_rel_min"].as_f64().unwrap_or(0.0),
            r["edge_mean_rel_max"].as_f64().unwrap_or(0.0),
            r["part_area_agreement_min"].as_f64().unwrap_or(0.0) * 100.0
        );
        let phases = r["phases_s"].as_object().cloned().unwrap_or_default();
        let line: Vec<String> = phases
            .iter()
            .map(|(k, v)| format!("{} {:.1}", k.trim_end_matches("_s"), v.as_f64().unwrap_or(0.0)))
            .collect();
        outln!("    job seconds by phase: {}", line.join(", "));
    }
    outln!("  speedup {speedup:.2}x in meshes per minute");
}

/// The summed phase timings the remesh jobs logged (`hangar_stages::remesh::PHASES`) under
/// `logs`, and the number of meshes they made. `script` is the whole Python process; the
/// rest of it (start-up, writing the job) is `script - import - read - union - remesh - write`.
fn remesh_phases(logs: &Path) -> (serde_json::Map<String, serde_json::Value>, u64) {
    let mut sums: std::collections::BTreeMap<String, f64> = Default::default();
    let mut meshes = 0;
    let mut stack = vec![logs.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let text = std::fs::read_to_string(&p).unwrap_or_default();
            for line in text.lines().filter_map(|l| l.strip_prefix(hangar_stages::remesh::PHASES)) {
                let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else { continue };
                meshes += v["meshes"].as_u64().unwrap_or(0);
                for (k, x) in v.as_object().into_iter().flatten().filter(|(k, _)| k.ends_with("_s")) {
                    *sums.entry(k.clone()).or_default() += x.as_f64().unwrap_or(0.0);
                }
            }
        }
    }
    (sums.into_iter().map(|(k, v)| (k, serde_json::json!((v * 100.0).round() / 100.0))).collect(), meshes)
}

/// Per remeshed output (file name) and part: its area.
type PartAreas = std::collections::BTreeMap<String, std::collections::BTreeMap<String, f64>>;

/// Over every remeshed output: the least and largest mean edge / target, and each part's
/// area (so a configuration's labels can be compared with another's).
fn remesh_quality(ws: &Path, files: &[std::path::PathBuf]) -> Result<(f64, f64, PartAreas), CliError> {
    let io = |e: std::io::Error| bench_err(e.to_string());
    let (mut lo, mut hi, mut areas) = (f64::INFINITY, 0.0f64, PartAreas::new());
    for f in files {
        let stem = format!("{}-v000", f.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default());
        for e in std::fs::read_dir(ws.join("out").join(&stem)).map_err(io)?.flatten() {
            let p = e.path();
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            if name.ends_with(".quality.json") {
                let q: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).map_err(io)?).unwrap_or_default();
                let r = q["quality"]["edge_mean_rel"].as_f64().unwrap_or(0.0);
                (lo, hi) = (lo.min(r), hi.max(r));
            } else if name.ends_with(".obj") {
                let m = hangar_geometry::mesh::read_obj(&p).map_err(|e| bench_err(e.to_string()))?;
                let by = areas.entry(name).or_default();
                for (t, &g) in m.triangles.iter().zip(&m.face_group) {
                    let [a, b, c] = t.map(|v| m.positions[v as usize]);
                    let (u, w) = ([b[0] - a[0], b[1] - a[1], b[2] - a[2]], [c[0] - a[0], c[1] - a[1], c[2] - a[2]]);
                    let x = [u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]];
                    *by.entry(m.groups[g as usize].clone()).or_default() +=
                        0.5 * (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
                }
            }
        }
    }
    Ok((lo, hi, areas))
}

/// The least, over outputs, share of `base`'s labelled area that `other` labels the same
/// way (per part min(area, base area), summed, over the base's total).
fn label_agreement(base: &PartAreas, other: &PartAreas) -> (f64, String) {
    let mut least = (1.0f64, String::new());
    for (name, b) in base {
        let Some(o) = other.get(name) else { return (0.0, name.clone()) };
        let total: f64 = b.values().sum();
        let same: f64 = b.iter().map(|(k, a)| a.min(o.get(k).copied().unwrap_or(0.0))).sum();
        if same / total.max(1e-300) < least.0 {
            least = (same / total.max(1e-300), format!("{name}: {b:.4?} before, {o:.4?} now"));
        }
    }
    least
}

pub fn tessellate(dir: &Path, density: f64, repeat: usize, json: bool) -> Result<i32, CliError> {
    use hangar_geometry::geom::build::{build, Tess};
    let files = vsp3_files(dir)?;
    if files.is_empty() {
        return Err(bench_err(format!("no .vsp3 files in {}", dir.display())));
    }
    let tess = Tess::density(density);
    let mut rows = Vec::new();
    let mut total_best = 0.0;
    for f in &files {
        let mut best = (f64::INFINITY, 0.0, 0.0, 0usize);
        for _ in 0..repeat {
            let t0 = Instant::now();
            let v = hangar_geometry::geom::vsp3::read(f).map_err(|e| bench_err(e.to_string()))?;
            let t1 = Instant::now();
            let m = build(&v.model, &tess).mesh();
            let t2 = Instant::now();
            let total = (t2 - t0).as_secs_f64();
            if total < best.0 {
                best = (total, (t1 - t0).as_secs_f64(), (t2 - t1).as_secs_f64(), m.triangles.len());
            }
        }
        total_best += best.0;
        rows.push((f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(), best));
    }
    if json {
        let models: Vec<serde_json::Value> = rows
            .iter()
            .map(|(n, b)| serde_json::json!({"model": n, "total_s": b.0, "parse_s": b.1, "build_s": b.2, "faces": b.3}))
            .collect();
        outln!(
            "{}",
            serde_json::json!({ "density": density, "models": models, "total_s": total_best, "target_s": 2.0 })
        );
    } else {
        outln!("tessellate bench, density {density}, best of {repeat}");
        for (n, b) in &rows {
            outln!("  {n:<12} parse {:>7.1} ms  build {:>7.1} ms  {:>8} faces", b.1 * 1000.0, b.2 * 1000.0, b.3);
        }
        outln!(
            "  total {:.3} s for {} models (target < 2 s: {:.0} % of it)",
            total_best,
            rows.len(),
            total_best / 2.0 * 100.0
        );
    }
    Ok(0)
}
