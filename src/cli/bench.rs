//! `hangar bench`: the subcommands, and the orchestrator's benches ([`crate::ops::bench`],
//! run with this binary) rendered; the domain benches call their crates (`bench_domain`,
//! `bench_slurm`; train and cadmap here).

use super::bench_domain;
use super::CliError;
use crate::ops::bench;
use clap::Subcommand;
use hangar_seg::train::TrainEvent;
use std::io::IsTerminal;
use std::path::Path;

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
        /// Another hangar binary to run the same bench beside this one (e.g. a build of an
        /// earlier commit): each phase's median seconds of both, and their ratio.
        #[arg(long, value_name = "BIN", conflicts_with = "keep")]
        baseline: Option<std::path::PathBuf>,
        /// With --baseline: rounds of both benches, the first binary alternating each round.
        #[arg(long, default_value_t = 1, requires = "baseline")]
        rounds: usize,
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
    /// Training speed and memory of a segmenter on synthetic meshes (seconds per epoch,
    /// peak RSS); `benches/run.sh` runs it beside its PyTorch twin.
    Train {
        #[arg(long, default_value = "small")]
        preset: String,
        /// gat, gcn, pointnet2 or pointmlp.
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

pub fn run(which: BenchCommand, json: bool) -> Result<i32, CliError> {
    match which {
        BenchCommand::Orchestrator { items, jobs, baseline: Some(b), rounds, .. } => {
            side_by_side(&b, items, jobs, rounds, json)
        }
        BenchCommand::Orchestrator { items, jobs, keep, baseline: None, .. } => orchestrator(items, jobs, keep, json),
        BenchCommand::Remote { items, item_bytes, remote: url, jobs } => remote(items, item_bytes, url, jobs, json),
        BenchCommand::Tessellate { dir, density, repeat } => {
            bench_domain::tessellate(&dir, density, repeat.max(1), json)
        }
        BenchCommand::Variants { dir, count, density } => bench_domain::variants(&dir, count, density, json),
        BenchCommand::Cadmap { faces, points, seed } => cadmap(faces, points, seed, json),
        BenchCommand::Remesh { dir, limit } => bench_domain::remesh(&dir, limit, json),
        BenchCommand::Slurm { jobs } => super::bench_slurm::run(jobs.max(1), json),
        BenchCommand::Train { preset, model, meshes, vertices, epochs, face_budget, device } => {
            train(&TrainBench { preset, model, meshes, vertices, epochs, face_budget, device }, json)
        }
    }
}

/// `hangar bench cadmap`: the kd-tree assignment beside the brute-force estimate.
fn cadmap(faces: usize, points: usize, seed: u64, json: bool) -> Result<i32, CliError> {
    let r = hangar_cad::cad::bench_assign(faces, points, seed).map_err(|e| bench_err(e.to_string()))?;
    if json {
        outln!(
            "{}",
            serde_json::json!({ "faces": r.faces, "points": r.points, "kd_s": r.kd_s, "build_s": r.build_s, "query_s": r.query_s, "brute_s_estimated": r.brute_s_estimated, "speedup": r.speedup, "target_s": 1.0 })
        );
    } else {
        outln!("cadmap bench: {} faces -> nearest of {} surface points ({} surfaces)", r.faces, r.points, r.surfaces);
        outln!("  kd-tree   {:.3} s (build {:.3} s, queries {:.3} s); target < 1 s", r.kd_s, r.build_s, r.query_s);
        outln!("  brute     {:.1} s (estimated from {} faces)", r.brute_s_estimated, r.brute_faces);
        outln!("  speed-up  {:.0}x", r.speedup);
    }
    Ok(0)
}

/// `hangar bench train`'s arguments.
struct TrainBench {
    preset: String,
    model: String,
    meshes: usize,
    vertices: usize,
    epochs: usize,
    face_budget: usize,
    device: String,
}

/// `hangar bench train`: seconds per epoch and peak RSS on synthetic meshes.
fn train(t: &TrainBench, json: bool) -> Result<i32, CliError> {
    let TrainBench { preset, model, meshes, vertices, epochs, face_budget, device } = t;
    let (meshes, vertices, epochs, face_budget) = (*meshes, *vertices, *epochs, *face_budget);
    let Some(kind) = hangar_seg::model::ModelKind::parse(model) else {
        return Err(bench_err(format!("--model is gat, gcn, pointnet2 or pointmlp, not `{model}`")));
    };
    let dev = hangar_seg::device::by_name(device).map_err(|e| bench_err(format!("--device: {e}")))?;
    let mut log: Box<dyn std::io::Write + Send> =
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
    let r =
        hangar_seg::bench::bench_train(preset, kind, meshes, vertices, epochs, face_budget, &dev, &mut log, &mut on)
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
    let f = bench::orchestrator(&this_binary()?, items, jobs, keep)?;
    let r1 = |x: f64| (x * 10.0).round() / 10.0;
    let r3 = |x: f64| (x * 1000.0).round() / 1000.0;
    if json {
        let mut v = serde_json::json!({ "items": items, "settle_s": r3(f.settle_s), "peak_rss_mb": r1(f.peak_rss_mb) });
        for (name, p) in f.phases() {
            v[format!("{name}_s")] = r3(p.secs).into();
            v["jobs_run"][name] = p.ran.into();
            v["jobs_s"][name] = r3(p.jobs_s).into();
            v["rss_mb"][name] = r1(p.rss_mb).into();
        }
        outln!("{v}");
    } else {
        print_orchestrator(&f);
    }
    if let Some(kept) = &f.kept {
        hangar_util::errln!("workspace kept at {}", kept.display());
    }
    Ok(0)
}

fn print_orchestrator(f: &bench::OrchestratorFigures) {
    let cold = &f.cold;
    outln!("orchestrator bench, {} items (+1 aggregate)", f.items);
    outln!(
        "  cold run      {:>8.3} s  {:>6} jobs ran  ({:.2} ms/job)",
        cold.secs,
        cold.ran,
        cold.secs * 1000.0 / cold.ran.max(1) as f64
    );
    for (what, p) in [
        ("no-op re-run", &f.noop),
        ("no-op again", &f.noop_again),
        ("one changed", &f.changed_one),
        ("one added", &f.added_one),
        ("added again", &f.added_again),
    ] {
        phase_line(what, p);
    }
    outln!("  (disk settled: syncfs took {:.3} s)", f.settle_s);
    for (what, p) in [("no-op", &f.noop_settled), ("changed", &f.changed_settled), ("added", &f.added_settled)] {
        phase_line(what, p);
    }
    outln!("  peak RSS      {:>8.1} MB (cold {:.1} MB)", f.peak_rss_mb, cold.rss_mb);
    outln!("  no-op / cold ratio {:.4}", f.noop.secs / cold.secs.max(1e-9));
}

/// A re-run's seconds, split into its jobs' own and hangar's around them.
fn phase_line(what: &str, p: &bench::Phase) {
    outln!(
        "  {what:<13} {:>8.3} s  {:>6} jobs ran  (jobs {:.3} s, hangar {:.3} s; peak RSS {:.1} MB)",
        p.secs,
        p.ran,
        p.jobs_s,
        (p.secs - p.jobs_s).max(0.0),
        p.rss_mb
    );
}

fn side_by_side(baseline: &Path, items: usize, jobs: Option<u32>, rounds: usize, json: bool) -> Result<i32, CliError> {
    let s = bench::side_by_side(&this_binary()?, baseline, items, jobs, rounds)?;
    let r3 = |x: f64| (x * 1000.0).round() / 1000.0;
    let medians = s.medians();
    if json {
        let mut v = serde_json::json!({ "items": items, "rounds": s.after.len(), "baseline": s.baseline });
        for (name, before, after, hangar) in &medians {
            v["phases"][*name] = serde_json::json!({
                "baseline_s": r3(*before),
                "this_s": r3(*after),
                "this_hangar_s": r3(*hangar),
                "ratio": r3(after / before),
            });
        }
        outln!("{v}");
        return Ok(0);
    }
    outln!(
        "orchestrator bench, {items} items (+1 aggregate): this binary beside {} ({} round{}, medians)",
        s.baseline.display(),
        s.after.len(),
        if s.after.len() == 1 { "" } else { "s" }
    );
    outln!("  {:<16} {:>10} {:>10} {:>8} {:>18}", "phase", "baseline s", "this s", "ratio", "this, beyond jobs");
    for (name, before, after, hangar) in medians {
        outln!("  {name:<16} {before:>10.3} {after:>10.3} {:>8.3} {hangar:>18.3}", after / before);
    }
    Ok(0)
}

fn this_binary() -> Result<std::path::PathBuf, CliError> {
    std::env::current_exe().map_err(|e| bench_err(format!("cannot find the hangar binary: {e}")))
}

/// `hangar bench remote`: the orchestrator bench's pipeline run cold with a remote in
/// write mode, then in a fresh workspace pulling all of it, beside the same cold run
/// without a remote: seconds, MB/s, and the ratio.
fn remote(items: usize, size: usize, url: Option<String>, jobs: Option<u32>, json: bool) -> Result<i32, CliError> {
    let f = bench::remote(&this_binary()?, items, size, url, jobs)?;
    let mb = f.pulled_bytes as f64 / 1e6;
    let r3 = |x: f64| (x * 1000.0).round() / 1000.0;
    if json {
        outln!(
            "{}",
            serde_json::json!({
                "items": items, "item_bytes": size, "remote": f.remote,
                "local_cold_s": r3(f.local_cold_s), "write_cold_s": r3(f.write_cold_s), "pull_fresh_s": r3(f.pull_fresh_s),
                "pulled_jobs": f.pulled_jobs, "pulled_mb": r3(mb), "pull_mb_per_s": r3(mb / f.pull_fresh_s.max(1e-9)),
                "pull_vs_run": r3(f.pull_fresh_s / f.local_cold_s.max(1e-9)),
            })
        );
    } else {
        outln!("remote bench, {items} items of ~{size} B (+1 aggregate), remote {}", f.remote);
        outln!("  cold run, no remote        {:>8.3} s", f.local_cold_s);
        outln!("  cold run, writing remote   {:>8.3} s  ({} jobs pushed)", f.write_cold_s, f.pulled_jobs);
        outln!(
            "  fresh workspace, pulling   {:>8.3} s  ({} jobs, {mb:.1} MB, {:.1} MB/s)",
            f.pull_fresh_s,
            f.pulled_jobs,
            mb / f.pull_fresh_s.max(1e-9)
        );
        outln!("  pulling / running          {:>8.3}", f.pull_fresh_s / f.local_cold_s.max(1e-9));
    }
    Ok(0)
}
