//! `hangar bench orchestrator`: a synthetic pipeline of N per-item shell jobs and one
//! aggregate, run through the real CLI (this binary, as a child process) in a temporary
//! workspace: cold run, two no-op re-runs, one item changed, two items added, then, once the
//! disk has written back what those runs left (a `syncfs`, timed), one more changed and one
//! more added; `hangar bench remote`: the same pipeline pulled from a remote cache into a
//! fresh workspace.

use super::CliError;
use clap::Subcommand;
use hangar_seg::train::TrainEvent;
use std::io::IsTerminal;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Planning and caching overhead of the orchestrator itself.
    Orchestrator {
        #[arg(long, default_value_t = 1000)]
        items: usize,
        /// Cpu slots for the runs [default: the number of cores].
        #[arg(long)]
        jobs: Option<u32>,
        /// Keep the temporary workspace and print its path.
        #[arg(long)]
        keep: bool,
    },
    /// The remote cache: the orchestrator bench's pipeline pulled from a remote into a fresh
    /// workspace, beside running it (seconds, MB/s, ratio).
    Remote {
        #[arg(long, default_value_t = 1000)]
        items: usize,
        /// Bytes per item (each job's output is as large).
        #[arg(long, default_value_t = 16384)]
        item_bytes: usize,
        /// The remote to measure (a fresh prefix under it) [default: a temporary file:// folder].
        #[arg(long, value_name = "URL")]
        remote: Option<String>,
        /// Cpu slots for the runs [default: the number of cores].
        #[arg(long)]
        jobs: Option<u32>,
    },
    /// The variants stage on every `.vsp3` of a folder: meshes, CAD JSON and IGES written
    /// (target: the ten models x 21 in < 60 s on 2 cores).
    Variants {
        #[arg(long, default_value = "../shared/data/autosurf-base")]
        dir: std::path::PathBuf,
        #[arg(long, default_value_t = 20)]
        count: usize,
        #[arg(long, default_value_t = 1.0)]
        density: f64,
    },
    /// Nearest-CAD-surface assignment: kd-tree vs the brute-force formula (target: 100k
    /// faces against 1M surface points in < 1 s on 2 cores).
    Cadmap {
        #[arg(long, default_value_t = 100_000)]
        faces: usize,
        #[arg(long, default_value_t = 1_000_000)]
        points: usize,
        #[arg(long, default_value_t = 7)]
        seed: u64,
    },
    /// Remesh throughput: the base models (variant 0) of a folder at all four targets, with
    /// 1 and then 2 jobs; run from the repository root (it uses stages/remesh.py).
    Remesh {
        #[arg(long, default_value = "../shared/data/autosurf-base")]
        dir: std::path::PathBuf,
        /// Only the first N models (all by default).
        #[arg(long)]
        limit: Option<usize>,
    },
    /// Training speed and memory of the segmenter on synthetic meshes (seconds per epoch,
    /// peak RSS); `benches/run.sh` runs it beside the PyTorch Geometric twin.
    Train {
        #[arg(long, default_value = "small")]
        preset: String,
        #[arg(long, default_value = "gat")]
        model: String,
        #[arg(long, default_value_t = 16)]
        meshes: usize,
        #[arg(long, default_value_t = 20_000)]
        vertices: usize,
        #[arg(long, default_value_t = 2)]
        epochs: usize,
        #[arg(long, default_value_t = 20_000)]
        face_budget: usize,
        /// `cpu`, or `cuda` in a build with the `cuda` feature.
        #[arg(long, default_value = "cpu")]
        device: String,
    },
    /// Submitting N jobs to the Slurm cluster on PATH: job arrays, then one `sbatch` per
    /// job (held, then cancelled: submission alone is measured).
    Slurm {
        #[arg(long, default_value_t = 10_000)]
        jobs: usize,
    },
    /// Reading and tessellating every `.vsp3` in a folder (target: the ten models in < 2 s).
    Tessellate {
        #[arg(long, default_value = "../shared/data/autosurf-base")]
        dir: std::path::PathBuf,
        #[arg(long, default_value_t = 1.0)]
        density: f64,
        /// Repetitions (the best is reported).
        #[arg(long, default_value_t = 3)]
        repeat: usize,
    },
}

const PIPELINE: &str = include_str!("../../benches/orchestrator.yaml");

/// The `.vsp3` files of `dir`, sorted.
fn vsp3_files(dir: &Path) -> Result<Vec<std::path::PathBuf>, CliError> {
    let mut files: Vec<std::path::PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| bench_err(format!("cannot read {}: {e}", dir.display())))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "vsp3"))
        .collect();
    files.sort();
    Ok(files)
}

fn bench_err(m: String) -> CliError {
    CliError { code: 1, kind: "bench", message: m, hint: None, detail: None }
}

struct Phase {
    secs: f64,
    ran: u64,
    /// This run's own peak RSS.
    rss_mb: f64,
}

fn hangar_run(exe: &Path, ws: &Path, jobs: Option<u32>) -> Result<Phase, CliError> {
    let (secs, v, rss_mb) = hangar_run_measured(exe, ws, jobs, &[])?;
    Ok(Phase { secs, ran: v["jobs"]["ran"].as_u64().unwrap_or(0), rss_mb })
}

fn peak_children_rss_mb() -> f64 {
    // SAFETY: getrusage fills the struct it is given.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut ru) };
    ru.ru_maxrss as f64 / 1024.0
}

pub fn run(which: BenchCommand, json: bool) -> Result<i32, CliError> {
    match which {
        BenchCommand::Orchestrator { items, jobs, keep } => orchestrator(items, jobs, keep, json),
        BenchCommand::Remote { items, item_bytes, remote: url, jobs } => remote(items, item_bytes, url, jobs, json),
        BenchCommand::Tessellate { dir, density, repeat } => tessellate(&dir, density, repeat.max(1), json),
        BenchCommand::Variants { dir, count, density } => variants(&dir, count, density, json),
        BenchCommand::Cadmap { faces, points, seed } => {
            let r = hangar_cad::cad::bench_assign(faces, points, seed).map_err(|e| bench_err(e.to_string()))?;
            if json {
                outln!(
                    "{}",
                    serde_json::json!({ "faces": r.faces, "points": r.points, "kd_s": r.kd_s, "build_s": r.build_s, "query_s": r.query_s, "brute_s_estimated": r.brute_s_estimated, "speedup": r.speedup, "target_s": 1.0 })
                );
            } else {
                outln!(
                    "cadmap bench: {} faces -> nearest of {} surface points ({} surfaces)",
                    r.faces,
                    r.points,
                    r.surfaces
                );
                outln!(
                    "  kd-tree   {:.3} s (build {:.3} s, queries {:.3} s); target < 1 s",
                    r.kd_s,
                    r.build_s,
                    r.query_s
                );
                outln!("  brute     {:.1} s (estimated from {} faces)", r.brute_s_estimated, r.brute_faces);
                outln!("  speed-up  {:.0}x", r.speedup);
            }
            Ok(0)
        }
        BenchCommand::Remesh { dir, limit } => remesh(&dir, limit, json),
        BenchCommand::Slurm { jobs } => super::bench_slurm::run(jobs.max(1), json),
        BenchCommand::Train { preset, model, meshes, vertices, epochs, face_budget, device } => {
            let kind = match model.as_str() {
                "gat" => hangar_seg::model::ModelKind::Gat,
                "gcn" => hangar_seg::model::ModelKind::Gcn,
                other => return Err(bench_err(format!("--model is gat or gcn, not `{other}`"))),
            };
            let dev = hangar_seg::device::by_name(&device).map_err(|e| bench_err(format!("--device: {e}")))?;
            let mut log: Box<dyn std::io::Write> =
                if json { Box::new(std::io::sink()) } else { Box::new(std::io::stderr()) };
            // A bar per epoch on a terminal (the epoch lines are written after each clears).
            let draw = !json && std::io::stderr().is_terminal();
            let mut bar: Option<indicatif::ProgressBar> = None;
            let mut on = |e: TrainEvent| match e {
                TrainEvent::Step { epoch, epochs, step, steps, loss, acc } if draw => {
                    let b = bar.get_or_insert_with(|| epoch_bar(epoch, epochs, steps));
                    b.set_position(step as u64);
                    b.set_message(format!("loss {loss:.4}  acc {acc:.4}"));
                }
                TrainEvent::Epoch(_) => {
                    if let Some(b) = bar.take() {
                        b.finish_and_clear();
                    }
                }
                _ => {}
            };
            let r = hangar_seg::bench::bench_train(
                &preset,
                kind,
                meshes,
                vertices,
                epochs,
                face_budget,
                &dev,
                &mut log,
                &mut on,
            )
            .map_err(|e| bench_err(e.to_string()))?;
            if json {
                outln!("{}", serde_json::to_string(&r).unwrap_or_default());
            } else {
                outln!(
                    "train bench: {preset} {model} on {device}, {} parameters, {meshes} meshes x {vertices} vertices ({} faces), face budget {face_budget}",
                    r.parameters, r.faces_per_mesh
                );
                outln!(
                    "  {:.2} s per epoch (median of {}), peak RSS {:.0} MiB",
                    r.median_seconds_per_epoch,
                    r.epochs,
                    r.peak_rss_mib
                );
            }
            Ok(0)
        }
    }
}

/// The progress bar of one training epoch: meshes done, running loss and accuracy.
fn epoch_bar(epoch: usize, epochs: usize, steps: usize) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new(steps as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "epoch {prefix} [{bar:30.cyan/blue}] {pos}/{len} meshes  {msg} (eta {eta})",
    ) {
        b.set_style(style.progress_chars("=> "));
    }
    b.set_prefix(format!("{}/{epochs}", epoch + 1));
    b
}

fn variants(dir: &Path, count: usize, density: f64, json: bool) -> Result<i32, CliError> {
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

fn remesh(dir: &Path, limit: Option<usize>, json: bool) -> Result<i32, CliError> {
    use hangar_geometry::variants::{self, spec};
    let repo = std::env::current_dir().map_err(|e| bench_err(e.to_string()))?;
    if !repo.join("stages/remesh.py").is_file() {
        return Err(bench_err("run `hangar bench remesh` from the repository root (it needs stages/remesh.py)".into()));
    }
    let entries = spec::read(&dir.join("Data_Breakdown.json")).map_err(|e| bench_err(e.to_string()))?;
    let mut files = vsp3_files(dir)?;
    files.truncate(limit.unwrap_or(usize::MAX));
    let ws = tempfile::Builder::new().prefix("hangar-bench-remesh-").tempdir().map_err(|e| bench_err(e.to_string()))?;
    let ws = ws.path();
    std::fs::create_dir_all(ws.join("stages")).map_err(|e| bench_err(e.to_string()))?;
    for f in ["remesh.py", "requirements-remesh.txt"] {
        std::fs::copy(repo.join("stages").join(f), ws.join("stages").join(f)).map_err(|e| bench_err(e.to_string()))?;
    }
    for f in &files {
        let e = spec::for_aircraft(&entries, f).map_err(|e| bench_err(e.to_string()))?;
        variants::run(f, e, 0, 7, &hangar_geometry::geom::build::Tess::default(), &ws.join("in"))
            .map_err(|e| bench_err(e.to_string()))?;
    }
    let exe = std::env::current_exe().map_err(|e| bench_err(e.to_string()))?;
    let envs =
        std::env::var_os("HANGAR_ENV_DIR").map(std::path::PathBuf::from).unwrap_or_else(|| repo.join("cache/envs"));
    // Before: the stage until issue 21 (10 iterations, every one with MeshLab's surface
    // test, from the dense input); after: its defaults. Same inputs and machine, one run.
    let configs = [("before (10 checked iterations)", ", iterations: 10, prepass: 0"), ("after (defaults)", "")];
    let mut rows = Vec::new();
    let mut part_areas: Option<PartAreas> = None;
    for (name, extra) in configs {
        std::fs::write(
            ws.join("bench.yaml"),
            format!("inputs:\n  meshes: {{ glob: \"in/*.obj\" }}\nstages:\n  remesh:\n    foreach: meshes\n    uses: remesh\n    env: {{ python: stages/requirements-remesh.txt }}\n    with: {{ mesh: \"${{item}}\", script: stages/remesh.py, targets: [0.4, 0.6, 0.8, 1.0]{extra} }}\n    outs: [\"out/${{item.stem}}/\"]\n"),
        )
        .map_err(|e| bench_err(e.to_string()))?;
        let _ = std::fs::remove_dir_all(ws.join("cache"));
        let _ = std::fs::remove_dir_all(ws.join("out"));
        // The environment is made (once) before timing starts.
        let mut warm = Command::new(&exe);
        warm.current_dir(ws).env("HANGAR_ENV_DIR", &envs).args(["run", "bench.yaml", "--dry-run", "--json"]);
        let _ = warm.output();
        let t = Instant::now();
        let out = Command::new(&exe)
            .current_dir(ws)
            .env("HANGAR_ENV_DIR", &envs)
            .args(["run", "bench.yaml", "--json", "--jobs", "2"])
            .output()
            .map_err(|e| bench_err(e.to_string()))?;
        let secs = t.elapsed().as_secs_f64();
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
        if !out.status.success() {
            return Err(bench_err(format!("hangar run failed: {v} {}", String::from_utf8_lossy(&out.stderr))));
        }
        let (phases, meshes) = remesh_phases(&ws.join("cache/logs"));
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
    outln!("remesh bench: {} base models x 4 targets, 2 jobs (environment ready beforehand)", files.len());
    for r in &rows {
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
    Ok(0)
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

fn tessellate(dir: &Path, density: f64, repeat: usize, json: bool) -> Result<i32, CliError> {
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

fn orchestrator(items: usize, jobs: Option<u32>, keep: bool, json: bool) -> Result<i32, CliError> {
    let exe = std::env::current_exe().map_err(|e| bench_err(format!("cannot find the hangar binary: {e}")))?;
    let dir = tempfile::Builder::new().prefix("hangar-bench-").tempdir().map_err(|e| bench_err(e.to_string()))?;
    let ws = dir.path();
    let data = ws.join("data");
    std::fs::create_dir_all(&data).map_err(|e| bench_err(e.to_string()))?;
    std::fs::write(ws.join("bench.yaml"), PIPELINE).map_err(|e| bench_err(e.to_string()))?;
    for i in 0..items {
        std::fs::write(data.join(format!("item-{i:06}.txt")), format!("item number {i}\n"))
            .map_err(|e| bench_err(e.to_string()))?;
    }
    let cold = hangar_run(&exe, ws, jobs)?;
    // The first no-op waits on what the cold run left (its writeback; the inputs it hashed
    // within the stat cache's racy second, hashed once more); the second is the steady one.
    let noop = hangar_run(&exe, ws, jobs)?;
    let noop2 = hangar_run(&exe, ws, jobs)?;
    std::fs::write(data.join("item-000000.txt"), "changed content\n").map_err(|e| bench_err(e.to_string()))?;
    let changed = hangar_run(&exe, ws, jobs)?;
    std::fs::write(data.join(format!("item-{items:06}.txt")), "one more\n").map_err(|e| bench_err(e.to_string()))?;
    let added = hangar_run(&exe, ws, jobs)?;
    // The changes above follow the cold run by seconds, while its writeback (~1 GB at
    // 10^5 jobs) still holds the disk; the second addition is the steady one.
    std::fs::write(data.join(format!("item-{:06}.txt", items + 1)), "and one more\n")
        .map_err(|e| bench_err(e.to_string()))?;
    let added2 = hangar_run(&exe, ws, jobs)?;
    // The same two changes on a settled disk: what a change costs hangar, without the
    // earlier runs' writeback in front of its syncs.
    let t = Instant::now();
    hangar_engine::cache::objects::sync_filesystem(ws).map_err(|e| bench_err(format!("cannot sync: {e}")))?;
    let settle_s = t.elapsed().as_secs_f64();
    std::fs::write(
        data.join("item-000001.txt"),
        "changed on a settled disk
",
    )
    .map_err(|e| bench_err(e.to_string()))?;
    let changed_settled = hangar_run(&exe, ws, jobs)?;
    std::fs::write(
        data.join(format!("item-{:06}.txt", items + 2)),
        "added on a settled disk
",
    )
    .map_err(|e| bench_err(e.to_string()))?;
    let added_settled = hangar_run(&exe, ws, jobs)?;
    let rss = peak_children_rss_mb();
    let rss1 = |x: f64| (x * 10.0).round() / 10.0;
    // The incremental guarantees at this size: a figure of a run that did other work than
    // it should is no figure.
    let expected = [
        (cold.ran, items as u64 + 1, "cold"),
        (noop.ran, 0, "no-op"),
        (noop2.ran, 0, "second no-op"),
        (changed.ran, 2, "one changed"),
        (added.ran, 2, "one added"),
        (added2.ran, 2, "second added"),
        (changed_settled.ran, 2, "settled changed"),
        (added_settled.ran, 2, "settled added"),
    ];
    for (ran, want, what) in expected {
        if ran != want {
            return Err(bench_err(format!(
                "the {what} run ran {ran} jobs, not {want}: the orchestrator is broken at {items} items"
            )));
        }
    }
    let r3 = |x: f64| (x * 1000.0).round() / 1000.0;
    if json {
        outln!(
            "{}",
            serde_json::json!({
                "items": items,
                "cold_s": r3(cold.secs), "noop_s": r3(noop.secs), "noop_again_s": r3(noop2.secs), "changed_one_s": r3(changed.secs), "added_one_s": r3(added.secs), "added_again_s": r3(added2.secs),
                "settle_s": r3(settle_s), "changed_settled_s": r3(changed_settled.secs), "added_settled_s": r3(added_settled.secs),
                "jobs_run": { "cold": cold.ran, "noop": noop.ran, "noop_again": noop2.ran, "changed_one": changed.ran, "added_one": added.ran, "added_again": added2.ran, "changed_settled": changed_settled.ran, "added_settled": added_settled.ran },
                "peak_rss_mb": rss1(rss),
                "rss_mb": { "cold": rss1(cold.rss_mb), "noop": rss1(noop.rss_mb), "noop_again": rss1(noop2.rss_mb), "changed_one": rss1(changed.rss_mb), "added_one": rss1(added.rss_mb), "added_again": rss1(added2.rss_mb), "changed_settled": rss1(changed_settled.rss_mb), "added_settled": rss1(added_settled.rss_mb) },
            })
        );
    } else {
        outln!("orchestrator bench, {items} items (+1 aggregate)");
        outln!(
            "  cold run      {:>8.3} s  {:>6} jobs ran  ({:.2} ms/job)",
            cold.secs,
            cold.ran,
            cold.secs * 1000.0 / cold.ran.max(1) as f64
        );
        for (what, p) in [
            ("no-op re-run", &noop),
            ("no-op again", &noop2),
            ("one changed", &changed),
            ("one added", &added),
            ("added again", &added2),
        ] {
            outln!("  {what:<13} {:>8.3} s  {:>6} jobs ran  (peak RSS {:.1} MB)", p.secs, p.ran, p.rss_mb);
        }
        outln!("  (disk settled: syncfs took {settle_s:.3} s)");
        for (what, p) in [("changed", &changed_settled), ("added", &added_settled)] {
            outln!("  {what:<13} {:>8.3} s  {:>6} jobs ran  (peak RSS {:.1} MB)", p.secs, p.ran, p.rss_mb);
        }
        outln!("  peak RSS      {:>8.1} MB (cold {:.1} MB)", rss, cold.rss_mb);
        outln!("  no-op / cold ratio {:.4}", noop.secs / cold.secs.max(1e-9));
    }
    if keep {
        let kept = dir.keep();
        hangar_util::errln!("workspace kept at {}", kept.display());
    }
    Ok(0)
}

/// `hangar run bench.yaml --json EXTRA` in `ws`: seconds and the run record.
fn hangar_run_json(
    exe: &Path,
    ws: &Path,
    jobs: Option<u32>,
    extra: &[&str],
) -> Result<(f64, serde_json::Value), CliError> {
    hangar_run_measured(exe, ws, jobs, extra).map(|(secs, v, _)| (secs, v))
}

/// [`hangar_run_json`] with the run's own peak RSS (MB), from `wait4` on it alone.
fn hangar_run_measured(
    exe: &Path,
    ws: &Path,
    jobs: Option<u32>,
    extra: &[&str],
) -> Result<(f64, serde_json::Value, f64), CliError> {
    use std::io::Read;
    let mut cmd = Command::new(exe);
    cmd.current_dir(ws).args(["run", "bench.yaml", "--json"]).args(extra).env_remove("HANGAR_CACHE");
    if let Some(j) = jobs {
        cmd.args(["--jobs", &j.to_string()]);
    }
    cmd.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
    let t = Instant::now();
    let mut child = cmd.spawn().map_err(|e| bench_err(format!("cannot run {}: {e}", exe.display())))?;
    let mut stdout = Vec::new();
    let mut stderr = Vec::new();
    let mut err_pipe = child.stderr.take();
    let err_thread = std::thread::spawn(move || {
        if let Some(p) = err_pipe.as_mut() {
            let _ = p.read_to_end(&mut stderr);
        }
        stderr
    });
    if let Some(mut p) = child.stdout.take() {
        let _ = p.read_to_end(&mut stdout);
    }
    // SAFETY: wait4 fills the status and rusage it is given, for the child spawned above
    // (std's Child is never waited on after this).
    let (rc, status, ru) = unsafe {
        let mut status = 0;
        let mut ru: libc::rusage = std::mem::zeroed();
        let rc = libc::wait4(child.id() as libc::pid_t, &mut status, 0, &mut ru);
        (rc, status, ru)
    };
    let secs = t.elapsed().as_secs_f64();
    let stderr = err_thread.join().unwrap_or_default();
    if rc < 0 {
        return Err(bench_err(format!("cannot wait for hangar run: {}", std::io::Error::last_os_error())));
    }
    let v: serde_json::Value = serde_json::from_slice(&stdout)
        .map_err(|e| bench_err(format!("bad JSON from hangar run ({e}): {}", String::from_utf8_lossy(&stderr))))?;
    if !(libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0) {
        return Err(bench_err(format!("hangar run failed: {v}")));
    }
    // ru_maxrss is in KiB on Linux.
    Ok((secs, v, ru.ru_maxrss as f64 / 1024.0))
}

/// A bench workspace: the pipeline and `items` inputs of about `size` bytes each.
fn bench_workspace(items: usize, size: usize) -> Result<tempfile::TempDir, CliError> {
    let dir = tempfile::Builder::new().prefix("hangar-bench-").tempdir().map_err(|e| bench_err(e.to_string()))?;
    let data = dir.path().join("data");
    std::fs::create_dir_all(&data).map_err(|e| bench_err(e.to_string()))?;
    std::fs::write(dir.path().join("bench.yaml"), PIPELINE).map_err(|e| bench_err(e.to_string()))?;
    for i in 0..items {
        let line = format!("item number {i}\n");
        let text = line.repeat((size / line.len()).max(1));
        std::fs::write(data.join(format!("item-{i:06}.txt")), text).map_err(|e| bench_err(e.to_string()))?;
    }
    Ok(dir)
}

/// `hangar bench remote`: the orchestrator bench's pipeline run cold with a remote in
/// write mode (workspace A), then in a fresh workspace with an empty cache pulling all of
/// it (B), beside the same cold run without a remote (C): seconds, MB/s, and the ratio.
fn remote(items: usize, size: usize, url: Option<String>, jobs: Option<u32>, json: bool) -> Result<i32, CliError> {
    let exe = std::env::current_exe().map_err(|e| bench_err(format!("cannot find the hangar binary: {e}")))?;
    let folder =
        tempfile::Builder::new().prefix("hangar-bench-remote-").tempdir().map_err(|e| bench_err(e.to_string()))?;
    let url = match url {
        // A fresh prefix each time: the bench measures a cold remote.
        Some(u) => format!(
            "{}/bench-{}-{}",
            u.trim_end_matches('/'),
            std::process::id(),
            hangar_engine::exec::scheduler::now_ms()
        ),
        None => format!("file://{}", folder.path().display()),
    };
    let (a, b, c) = (bench_workspace(items, size)?, bench_workspace(items, size)?, bench_workspace(items, size)?);
    let local = hangar_run_json(&exe, c.path(), jobs, &["--remote-mode", "off"])?;
    let write = hangar_run_json(&exe, a.path(), jobs, &["--remote", &url, "--remote-mode", "write"])?;
    let pull = hangar_run_json(&exe, b.path(), jobs, &["--remote", &url, "--remote-mode", "read"])?;
    let want = items as u64 + 1;
    let n = |v: &serde_json::Value, p: &str| v.pointer(p).and_then(|x| x.as_u64()).unwrap_or(0);
    if n(&write.1, "/remote/pushed_jobs") != want || n(&pull.1, "/jobs/pulled") != want || n(&pull.1, "/jobs/ran") != 0
    {
        return Err(bench_err(format!(
            "the remote did not carry the {want} jobs: pushed {}, then pulled {} and ran {} (remote: {})",
            n(&write.1, "/remote/pushed_jobs"),
            n(&pull.1, "/jobs/pulled"),
            n(&pull.1, "/jobs/ran"),
            pull.1["remote"]
        )));
    }
    let bytes = n(&pull.1, "/remote/pulled_bytes");
    let mb = bytes as f64 / 1e6;
    let r3 = |x: f64| (x * 1000.0).round() / 1000.0;
    if json {
        outln!(
            "{}",
            serde_json::json!({
                "items": items, "item_bytes": size, "remote": url,
                "local_cold_s": r3(local.0), "write_cold_s": r3(write.0), "pull_fresh_s": r3(pull.0),
                "pulled_jobs": want, "pulled_mb": r3(mb), "pull_mb_per_s": r3(mb / pull.0.max(1e-9)),
                "pull_vs_run": r3(pull.0 / local.0.max(1e-9)),
            })
        );
    } else {
        outln!("remote bench, {items} items of ~{size} B (+1 aggregate), remote {url}");
        outln!("  cold run, no remote        {:>8.3} s", local.0);
        outln!("  cold run, writing remote   {:>8.3} s  ({} jobs pushed)", write.0, want);
        outln!(
            "  fresh workspace, pulling   {:>8.3} s  ({want} jobs, {mb:.1} MB, {:.1} MB/s)",
            pull.0,
            mb / pull.0.max(1e-9)
        );
        outln!("  pulling / running          {:>8.3}", pull.0 / local.0.max(1e-9));
    }
    Ok(0)
}
