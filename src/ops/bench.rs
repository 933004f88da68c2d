//! The orchestrator's benchmarks as operations: a synthetic pipeline of N per-item shell
//! jobs and one aggregate (`benches/orchestrator.yaml`, which `benches/snakemake.sh` runs
//! too), run through the real CLI (the binary given, as a child process) in a temporary
//! workspace. [`orchestrator`]: cold, two no-ops, one item changed, two added, then, once
//! the disk has written back what those runs left (a `syncfs`, timed), a no-op, one more
//! changed and one more added; [`side_by_side`] runs it for two binaries in alternating order.
//! [`remote`]: the same pipeline pushed to a remote cache and pulled
//! into a fresh workspace, beside running it. Each run's job count is checked: a figure of
//! a run that did other work than it should is no figure.

use super::OpsError;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// The benchmark pipeline (one definition: `hangar bench` and `benches/snakemake.sh`).
pub const PIPELINE: &str = include_str!("../../benches/orchestrator.yaml");

fn bench_err(m: impl Into<String>) -> OpsError {
    OpsError::Bench(m.into())
}

/// One `hangar run` of a bench.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Phase {
    pub secs: f64,
    pub ran: u64,
    /// The seconds the jobs that ran took themselves (the run's `jobs.wall_s`): `secs`
    /// less this is what hangar spent around them.
    pub jobs_s: f64,
    /// This run's own peak RSS.
    pub rss_mb: f64,
}

fn hangar_run(exe: &Path, ws: &Path, jobs: Option<u32>) -> Result<Phase, OpsError> {
    let (secs, v, rss_mb) = hangar_run_measured(exe, ws, jobs, &[])?;
    let jobs_s = v["jobs"]["wall_s"].as_f64().unwrap_or(0.0);
    Ok(Phase { secs, ran: v["jobs"]["ran"].as_u64().unwrap_or(0), jobs_s, rss_mb })
}

/// The largest peak RSS of this process's waited-for children (MB).
fn peak_children_rss_mb() -> f64 {
    // SAFETY: getrusage fills the struct it is given.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut ru) };
    ru.ru_maxrss as f64 / 1024.0
}

/// `hangar bench orchestrator`'s figures.
#[derive(Debug, Serialize)]
pub struct OrchestratorFigures {
    pub items: usize,
    pub cold: Phase,
    pub noop: Phase,
    /// The second no-op (the first waits on what the cold run left).
    pub noop_again: Phase,
    pub changed_one: Phase,
    pub added_one: Phase,
    pub added_again: Phase,
    /// How long the `syncfs` before the settled runs took.
    pub settle_s: f64,
    /// A no-op on the settled disk: what re-running costs once the earlier runs' writeback
    /// is done (the first two follow a cold run's gigabyte of it by seconds).
    pub noop_settled: Phase,
    pub changed_settled: Phase,
    pub added_settled: Phase,
    pub peak_rss_mb: f64,
    /// The workspace, when asked to keep it.
    pub kept: Option<PathBuf>,
}

impl OrchestratorFigures {
    /// Every run with its name, in the order they ran.
    pub fn phases(&self) -> [(&'static str, &Phase); 9] {
        [
            ("cold", &self.cold),
            ("noop", &self.noop),
            ("noop_again", &self.noop_again),
            ("changed_one", &self.changed_one),
            ("added_one", &self.added_one),
            ("added_again", &self.added_again),
            ("noop_settled", &self.noop_settled),
            ("changed_settled", &self.changed_settled),
            ("added_settled", &self.added_settled),
        ]
    }
}

/// A bench workspace: the pipeline and `items` inputs of about `size` bytes each (one
/// line when `size` is 0).
fn bench_workspace(items: usize, size: usize) -> Result<tempfile::TempDir, OpsError> {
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

/// Writes `text` as the bench input `item-NNNNNN.txt` of the workspace `ws`.
fn write_item(ws: &Path, i: usize, text: &str) -> Result<(), OpsError> {
    std::fs::write(ws.join("data").join(format!("item-{i:06}.txt")), text).map_err(|e| bench_err(e.to_string()))
}

/// The orchestrator bench at `items` items, `hangar run --jobs jobs` each time, with the
/// binary `exe`; the workspace kept when `keep`.
pub fn orchestrator(exe: &Path, items: usize, jobs: Option<u32>, keep: bool) -> Result<OrchestratorFigures, OpsError> {
    let dir = bench_workspace(items, 0)?;
    let ws = dir.path();
    let cold = hangar_run(exe, ws, jobs)?;
    // The first no-op waits on what the cold run left (its writeback; the inputs it hashed
    // within the stat cache's racy second, hashed once more); the second is the steady one.
    let noop = hangar_run(exe, ws, jobs)?;
    let noop_again = hangar_run(exe, ws, jobs)?;
    write_item(ws, 0, "changed content\n")?;
    let changed_one = hangar_run(exe, ws, jobs)?;
    write_item(ws, items, "one more\n")?;
    let added_one = hangar_run(exe, ws, jobs)?;
    // The changes above follow the cold run by seconds, while its writeback (~1 GB at
    // 10^5 jobs) still holds the disk; the second addition is the steady one.
    write_item(ws, items + 1, "and one more\n")?;
    let added_again = hangar_run(exe, ws, jobs)?;
    // The same two changes on a settled disk: what a change costs hangar, without the
    // earlier runs' writeback in front of its syncs.
    let t = Instant::now();
    hangar_engine::cache::objects::sync_filesystem(ws).map_err(|e| bench_err(format!("cannot sync: {e}")))?;
    let settle_s = t.elapsed().as_secs_f64();
    let noop_settled = hangar_run(exe, ws, jobs)?;
    write_item(ws, 1, "changed on a settled disk\n")?;
    let changed_settled = hangar_run(exe, ws, jobs)?;
    write_item(ws, items + 2, "added on a settled disk\n")?;
    let added_settled = hangar_run(exe, ws, jobs)?;
    let f = OrchestratorFigures {
        items,
        cold,
        noop,
        noop_again,
        changed_one,
        added_one,
        added_again,
        settle_s,
        noop_settled,
        changed_settled,
        added_settled,
        peak_rss_mb: peak_children_rss_mb(),
        kept: None,
    };
    for (what, p) in f.phases() {
        let want = if what == "cold" {
            items as u64 + 1
        } else if what.starts_with("noop") {
            0
        } else {
            2
        };
        if p.ran != want {
            return Err(bench_err(format!(
                "the {what} run ran {} jobs, not {want}: the orchestrator is broken at {items} items",
                p.ran
            )));
        }
    }
    Ok(OrchestratorFigures { kept: keep.then(|| dir.keep()), ..f })
}

/// The orchestrator bench of two binaries on one machine: `rounds` rounds, each running
/// both benches one after the other, the first binary alternating (ABBA...), so that
/// neither always follows the other's writeback. Figures are per phase, in run order.
#[derive(Debug, Serialize)]
pub struct SideBySide {
    pub items: usize,
    pub baseline: PathBuf,
    /// Each round's figures of the baseline binary.
    pub before: Vec<OrchestratorFigures>,
    /// Each round's figures of this binary.
    pub after: Vec<OrchestratorFigures>,
}

impl SideBySide {
    /// Per phase: its name, the median seconds of the baseline and of this binary, and the
    /// median of this binary's seconds beyond the jobs' own (what hangar spent around them).
    pub fn medians(&self) -> Vec<(&'static str, f64, f64, f64)> {
        let median_of = |runs: &[OrchestratorFigures], i: usize, part: fn(&Phase) -> f64| {
            let mut v: Vec<f64> = runs.iter().map(|f| part(f.phases()[i].1)).collect();
            v.sort_by(f64::total_cmp);
            match v.len() {
                0 => f64::NAN,
                n if n % 2 == 1 => v[n / 2],
                n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
            }
        };
        let median = |runs: &[OrchestratorFigures], i: usize| median_of(runs, i, |p| p.secs);
        let names = self.after.first().or(self.before.first()).map(|f| f.phases().map(|(n, _)| n));
        names
            .into_iter()
            .flatten()
            .enumerate()
            .map(|(i, name)| {
                let hangar: fn(&Phase) -> f64 = |p| (p.secs - p.jobs_s).max(0.0);
                (name, median(&self.before, i), median(&self.after, i), median_of(&self.after, i, hangar))
            })
            .collect()
    }
}

/// [`orchestrator`] of `this` and of `baseline` side by side, `rounds` times (at least once).
pub fn side_by_side(
    this: &Path,
    baseline: &Path,
    items: usize,
    jobs: Option<u32>,
    rounds: usize,
) -> Result<SideBySide, OpsError> {
    if !baseline.is_file() {
        return Err(bench_err(format!("the baseline binary {} does not exist", baseline.display())));
    }
    let mut s = SideBySide { items, baseline: baseline.to_path_buf(), before: vec![], after: vec![] };
    for round in 0..rounds.max(1) {
        let baseline_first = round % 2 == 0;
        for first in [true, false] {
            if first == baseline_first {
                s.before.push(orchestrator(baseline, items, jobs, false)?);
            } else {
                s.after.push(orchestrator(this, items, jobs, false)?);
            }
        }
    }
    Ok(s)
}

/// `hangar bench remote`'s figures (seconds).
#[derive(Debug, Serialize)]
pub struct RemoteFigures {
    pub items: usize,
    pub item_bytes: usize,
    pub remote: String,
    pub local_cold_s: f64,
    pub write_cold_s: f64,
    pub pull_fresh_s: f64,
    pub pulled_jobs: u64,
    pub pulled_bytes: u64,
}

/// `hangar bench remote`: the orchestrator bench's pipeline run cold with a remote in
/// write mode (workspace A), then in a fresh workspace with an empty cache pulling all of
/// it (B), beside the same cold run without a remote (C): seconds, MB/s, and the ratio.
pub fn remote(
    exe: &Path,
    items: usize,
    size: usize,
    url: Option<String>,
    jobs: Option<u32>,
) -> Result<RemoteFigures, OpsError> {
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
    let local = hangar_run_json(exe, c.path(), jobs, &["--remote-mode", "off"])?;
    let write = hangar_run_json(exe, a.path(), jobs, &["--remote", &url, "--remote-mode", "write"])?;
    let pull = hangar_run_json(exe, b.path(), jobs, &["--remote", &url, "--remote-mode", "read"])?;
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
    Ok(RemoteFigures {
        items,
        item_bytes: size,
        remote: url,
        local_cold_s: local.0,
        write_cold_s: write.0,
        pull_fresh_s: pull.0,
        pulled_jobs: want,
        pulled_bytes: bytes,
    })
}

/// `hangar run bench.yaml --json EXTRA` in `ws`: seconds and the run record.
fn hangar_run_json(
    exe: &Path,
    ws: &Path,
    jobs: Option<u32>,
    extra: &[&str],
) -> Result<(f64, serde_json::Value), OpsError> {
    hangar_run_measured(exe, ws, jobs, extra).map(|(secs, v, _)| (secs, v))
}

/// [`hangar_run_json`] with the run's own peak RSS (MB), from `wait4` on it alone.
fn hangar_run_measured(
    exe: &Path,
    ws: &Path,
    jobs: Option<u32>,
    extra: &[&str],
) -> Result<(f64, serde_json::Value, f64), OpsError> {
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
