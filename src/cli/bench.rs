//! `hangar bench orchestrator`: a synthetic pipeline of N per-item shell jobs and one
//! aggregate, run through the real CLI (this binary, as a child process) in a temporary
//! workspace: cold run, two no-op re-runs, one item changed, two items added, then, once the
//! disk has written back what those runs left (a `syncfs`, timed), one more changed and one
//! more added; `hangar bench remote`: the same pipeline pulled from a remote cache into a
//! fresh workspace.

use super::bench_domain;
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
pub(super) fn vsp3_files(dir: &Path) -> Result<Vec<std::path::PathBuf>, CliError> {
    let mut files: Vec<std::path::PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| bench_err(format!("cannot read {}: {e}", dir.display())))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "vsp3"))
        .collect();
    files.sort();
    Ok(files)
}

pub(super) fn bench_err(m: String) -> CliError {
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
        BenchCommand::Tessellate { dir, density, repeat } => {
            bench_domain::tessellate(&dir, density, repeat.max(1), json)
        }
        BenchCommand::Variants { dir, count, density } => bench_domain::variants(&dir, count, density, json),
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
        BenchCommand::Remesh { dir, limit } => bench_domain::remesh(&dir, limit, json),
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
