//! `uses: remesh`: one labelled mesh remeshed at every target by `stages/remesh.py`
//! (pymeshlab, in the job's managed Python environment), labels carried back by nearest
//! input face, and a `quality.json` per output.
//!
//! ```yaml
//! remesh:
//!   foreach: { stage: variants, glob: "*.obj" }
//!   uses: remesh
//!   env: { python: stages/requirements-remesh.txt }
//!   with: { mesh: "${in}", script: stages/remesh.py, targets: "${params.remesh_targets_pct}" }
//!   outs: ["build/remesh/${item.stem}/"]
//!   timeout: 30m
//! ```
//!
//! Protocol with the script: `python remesh.py JOB.json RESULT.json` (both described in
//! the script's docstring); a non-zero exit or `"ok": false` fails the job with its message.

use crate::{err, StageError};
use hangar_engine::exec::builtin::{args, BuiltinCtx, BuiltinError, Cancel, TypedBuiltin};
use hangar_geometry::remesh::{quality, transfer_labels};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

pub struct Remesh;

/// The job log's line of phase timings (JSON after it), which `hangar bench remesh` reads.
pub const PHASES: &str = "remesh phases: ";

const DEFAULT_TARGETS: [f64; 4] = [0.4, 0.6, 0.8, 1.0];

/// `with:` of `remesh`.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemeshArgs {
    /// The labelled input mesh (`.obj`, workspace-relative), usually `${in}`.
    pub mesh: String,
    /// The remesh script (`stages/remesh.py`).
    pub script: String,
    /// Target edge lengths, percent of the bounding-box diagonal, each in (0, 100); one
    /// number or a list; default 0.4, 0.6, 0.8, 1.0.
    #[serde(default, deserialize_with = "args::opt_list")]
    pub targets: Option<Vec<f64>>,
    /// MeshLab's maximal surface distance, percent of the diagonal; default 0.5.
    #[serde(default, deserialize_with = "args::opt")]
    pub maxsurfdist: Option<f64>,
    /// Merge the parts' intersecting shells first; default true.
    #[serde(default, deserialize_with = "args::opt")]
    pub union: Option<bool>,
    /// MeshLab's remeshing iterations of the final pass; default 3 (10 kept less of the
    /// input's area than 3 and took longer: `hangar bench remesh`).
    #[serde(default, deserialize_with = "args::opt")]
    pub iterations: Option<f64>,
    /// MeshLab's `checksurfdist`: every edge operation of the final pass is tested against
    /// the surface (within `maxsurfdist`); default true.
    #[serde(default, deserialize_with = "args::opt")]
    pub check_surface_distance: Option<bool>,
    /// A first pass to `prepass` x the target, 3 iterations without the surface test, that
    /// the final pass starts from (the test on the dense input was most of the time);
    /// in [0, 1), 0 for none; default 0.8.
    #[serde(default, deserialize_with = "args::opt")]
    pub prepass: Option<f64>,
}

/// `0.4` -> `0.4`, `1` -> `1.0`: stable, readable file-name parts.
fn pct_label(p: f64) -> String {
    let s = format!("{p}");
    if s.contains('.') {
        s
    } else {
        format!("{s}.0")
    }
}

/// Runs `cmd` to completion, killing it (and its process group) past `timeout` or once
/// the run is stopping (`cancel`).
fn run_with_timeout(
    mut cmd: std::process::Command,
    timeout: Option<Duration>,
    cancel: &Cancel,
) -> Result<std::process::Output, StageError> {
    use std::os::unix::process::CommandExt;
    cmd.process_group(0).stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
    // The script dies with hangar (it is spawned and waited for on this one thread).
    // SAFETY: prctl is async-signal-safe.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
    let mut child = cmd.spawn().map_err(StageError::Spawn)?;
    let started = Instant::now();
    let pid = child.id() as i32;
    // Drain the pipes on threads so a chatty script cannot block on a full pipe.
    let mut out = child.stdout.take().expect("piped");
    let mut errp = child.stderr.take().expect("piped");
    let t_out = std::thread::spawn(move || {
        let mut b = Vec::new();
        let _ = std::io::Read::read_to_end(&mut out, &mut b);
        b
    });
    let t_err = std::thread::spawn(move || {
        let mut b = Vec::new();
        let _ = std::io::Read::read_to_end(&mut errp, &mut b);
        b
    });
    loop {
        if let Some(status) = child.try_wait()? {
            return Ok(std::process::Output {
                status,
                stdout: t_out.join().unwrap_or_default(),
                stderr: t_err.join().unwrap_or_default(),
            });
        }
        if cancel.is_cancelled() {
            // SAFETY: signalling the process group we created.
            unsafe { libc::kill(-pid, libc::SIGKILL) };
            let _ = child.wait();
            return Err(BuiltinError::Cancelled.into());
        }
        if timeout.is_some_and(|t| started.elapsed() > t) {
            // SAFETY: signalling the process group we created.
            unsafe { libc::kill(-pid, libc::SIGKILL) };
            let _ = child.wait();
            return Err(err(format!(
                "the remesh script ran past the job's timeout ({:?}) and was killed",
                timeout.unwrap_or_default()
            )));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

impl TypedBuiltin for Remesh {
    type Args = RemeshArgs;
    type Error = StageError;

    fn name(&self) -> &'static str {
        "remesh"
    }

    fn version(&self) -> &'static str {
        // 2: quality.json sums edges in a fixed order (byte-reproducible).
        // 3: MeshLab on one OpenMP thread (the same remesh every run).
        // 4: a prepass without the surface test, then 3 iterations with it (`prepass`).
        // 5: vertices and faces in an order from the geometry alone (`canonical_order`).
        // 6: the remesher's input in such an order too, the union on one libigl thread.
        "6"
    }

    fn run(&self, args: RemeshArgs, ctx: &mut BuiltinCtx) -> Result<(), StageError> {
        let input = ctx.workspace.join(&args.mesh);
        let script = ctx.workspace.join(&args.script);
        let settings = Settings::from_args(args)?;
        let targets = &settings.targets;
        let [(_, dir)] = ctx.outs.as_slice() else {
            return Err(err("`remesh` writes one directory out, e.g. outs: [\"build/remesh/${item.stem}/\"]"));
        };
        let labelled = hangar_geometry::mesh::read_obj(&input)?;
        if labelled.triangles.is_empty() {
            return Err(err(format!("{}: the input mesh has no faces", input.display())));
        }
        let stem = input.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "mesh".into());
        let work = dir.join(".work");
        std::fs::create_dir_all(&work)?;
        let raw: Vec<PathBuf> = targets.iter().map(|t| work.join(format!("raw-{}.obj", pct_label(*t)))).collect();
        let job = settings.script_job(&input, &raw);
        let job_path = work.join("job.json");
        let result_path = work.join("result.json");
        std::fs::write(&job_path, serde_json::to_vec_pretty(&job).unwrap_or_default())?;
        let cmd = script_command(ctx, &script, &job_path, &result_path);
        let t0 = Instant::now();
        let output = run_with_timeout(cmd, ctx.timeout, &ctx.cancel)?;
        let script_s = t0.elapsed().as_secs_f64();
        let result = script_result(&output, &result_path, &input)?;
        writeln!(
            ctx.log,
            "{}: pymeshlab took {:.1}s; union: {}",
            ctx.job,
            t0.elapsed().as_secs_f64(),
            result["union"]
        )?;
        let diag = {
            let s = labelled.bounds().size();
            (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt()
        };
        let outputs = Outputs {
            labelled: &labelled,
            dir,
            stem: &stem,
            diag,
            maxsurfdist: settings.maxsurfdist,
            union: &result["union"],
        };
        let mut summary = Vec::new();
        let (mut transfer_s, mut quality_s) = (0.0, 0.0);
        for (t, p) in targets.iter().zip(&raw) {
            let (line, t_transfer, t_quality) = outputs.write(*t, p)?;
            transfer_s += t_transfer;
            quality_s += t_quality;
            summary.push(line);
        }
        std::fs::remove_dir_all(&work)?;
        writeln!(ctx.log, "{}", summary.join("\n"))?;
        // Where the job's time went, for `hangar bench remesh` (the log, never an output).
        let phases = phases(&result, script_s, transfer_s, quality_s, targets.len());
        writeln!(ctx.log, "{PHASES}{phases}")?;
        Ok(())
    }
}

/// The job's phase timings (the log's [`PHASES`] line): the script's, from its result, and
/// this side's label transfer and quality.
fn phases(
    result: &serde_json::Value,
    script_s: f64,
    transfer_s: f64,
    quality_s: f64,
    meshes: usize,
) -> serde_json::Value {
    let outputs = result["outputs"].as_array().map(Vec::as_slice).unwrap_or_default();
    let sum = |k: &str| outputs.iter().filter_map(|o| o[k].as_f64()).sum::<f64>();
    serde_json::json!({
        "script_s": script_s, "import_s": result["seconds"]["import"], "read_s": result["seconds"]["read"],
        "union_s": result["seconds"]["union"], "remesh_s": sum("seconds"), "write_s": sum("write_seconds"),
        "transfer_s": transfer_s, "quality_s": quality_s, "meshes": meshes,
    })
}

/// The script's settings: `with:` with its defaults filled in and its ranges checked.
struct Settings {
    targets: Vec<f64>,
    maxsurfdist: f64,
    union: bool,
    iterations: f64,
    check_surface_distance: bool,
    prepass: f64,
}

impl Settings {
    fn from_args(args: RemeshArgs) -> Result<Settings, StageError> {
        let targets = args.targets.unwrap_or_else(|| DEFAULT_TARGETS.to_vec());
        if targets.is_empty() || targets.iter().any(|t| !(*t > 0.0 && *t < 100.0)) {
            return Err(err(format!("`with.targets` must be percentages in (0, 100), got {targets:?}")));
        }
        let maxsurfdist = args.maxsurfdist.unwrap_or(0.5);
        let union = args.union.unwrap_or(true);
        let iterations = args.iterations.unwrap_or(3.0);
        let check_surface_distance = args.check_surface_distance.unwrap_or(true);
        let prepass = args.prepass.unwrap_or(0.8);
        if !(0.0..1.0).contains(&prepass) {
            return Err(err(format!("`with.prepass` must be in [0, 1) (0: none), got {prepass}")));
        }
        Ok(Settings { targets, maxsurfdist, union, iterations, check_surface_distance, prepass })
    }

    /// The script's `JOB.json`: remesh `input` at each target into the `raw` path beside it.
    fn script_job(&self, input: &Path, raw: &[PathBuf]) -> serde_json::Value {
        let Settings { targets, maxsurfdist, union, iterations, check_surface_distance, prepass } = self;
        serde_json::json!({
            "input": input, "union": union, "maxsurfdist_pct": maxsurfdist, "iterations": iterations,
            "check_surface_distance": check_surface_distance, "prepass": prepass,
            "outputs": targets.iter().zip(raw).map(|(t, p)| serde_json::json!({"target_pct": t, "path": p})).collect::<Vec<_>>(),
        })
    }
}

/// `python SCRIPT JOB.json RESULT.json` in the job's Python environment (`VIRTUAL_ENV`,
/// else `python3`), from the workspace, with the job's environment.
fn script_command(ctx: &BuiltinCtx, script: &Path, job_path: &Path, result_path: &Path) -> std::process::Command {
    let python = ctx
        .env
        .iter()
        .find(|(k, _)| k == "VIRTUAL_ENV")
        .map(|(_, v)| Path::new(v).join("bin/python"))
        .unwrap_or_else(|| "python3".into());
    let mut cmd = std::process::Command::new(&python);
    cmd.arg(script)
        .arg(job_path)
        .arg(result_path)
        .current_dir(ctx.workspace)
        .envs(ctx.env.iter().map(|(k, v)| (k, v)))
        // MeshLab's filters run on OpenMP threads, and with more than one the remesh of
        // the same input differs run to run (A-10-v001 at 1 %: same face count, half the
        // coordinates moved); one thread gives the same bytes every time. Jobs run side
        // by side for the cores. The boolean union's libigl loops take their threads from
        // IGL_NUM_THREADS: with several, its output order changed run to run (A-10-v002:
        // three unions, three orders, one geometry), and one order in three gave another
        // remesh; remesh.py also puts the union in a geometric order before remeshing.
        .env("OMP_NUM_THREADS", "1")
        .env("IGL_NUM_THREADS", "1");
    cmd
}

/// The script's `RESULT.json` (null when missing or unreadable), or the job's failure:
/// the script's own error, else its last 8 lines of stderr.
fn script_result(
    output: &std::process::Output,
    result_path: &Path,
    input: &Path,
) -> Result<serde_json::Value, StageError> {
    let stderr = String::from_utf8_lossy(&output.stderr);
    let result: serde_json::Value = std::fs::read(result_path)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or(serde_json::Value::Null);
    if !output.status.success() || result["ok"] != true {
        let msg = result["error"].as_str().map(str::to_string).unwrap_or_else(|| {
            let lines: Vec<&str> = stderr.lines().collect();
            lines[lines.len().saturating_sub(8)..].join("\n")
        });
        return Err(err(format!("remeshing {} failed: {msg}", input.display())));
    }
    Ok(result)
}

/// What every remeshed target's outputs share: the labelled input, the out folder and
/// the names and figures that go into each `quality.json`.
struct Outputs<'a> {
    labelled: &'a hangar_geometry::mesh::TriMesh,
    dir: &'a Path,
    stem: &'a str,
    /// The input's bounding-box diagonal (targets are percentages of it).
    diag: f64,
    maxsurfdist: f64,
    union: &'a serde_json::Value,
}

impl Outputs<'_> {
    /// Target `t`'s raw remesh at `raw`, labelled by transfer, written with its quality;
    /// returns its summary line and the seconds of transfer and of quality.
    fn write(&self, t: f64, raw: &Path) -> Result<(String, f64, f64), StageError> {
        let mut m = hangar_geometry::mesh::read_obj(raw)?;
        if m.triangles.is_empty() {
            return Err(err(format!("target {t}% produced an empty mesh")));
        }
        let t1 = Instant::now();
        transfer_labels(self.labelled, &mut m);
        let t2 = Instant::now();
        // MeshLab (on one thread) still rotates a few faces' vertex lists differently from
        // run to run: one order from the geometry (and the groups by name, not in the
        // input file's order), so the same input gives the same bytes.
        m.canonical_order();
        let name = format!("{}-r{}", self.stem, pct_label(t));
        let q = quality(&m, t / 100.0 * self.diag);
        let transfer_s = (t2 - t1).as_secs_f64();
        let quality_s = t2.elapsed().as_secs_f64();
        let mut obj = Vec::new();
        m.write_obj(&mut obj)?;
        std::fs::write(self.dir.join(format!("{name}.obj")), obj)?;
        let qv = serde_json::json!({ "target_pct": t, "maxsurfdist_pct": self.maxsurfdist, "quality": q, "union": self.union });
        std::fs::write(
            self.dir.join(format!("{name}.quality.json")),
            serde_json::to_vec_pretty(&qv).unwrap_or_default(),
        )?;
        Ok((format!("{name}: {} faces, edge {:.2}x target", q.faces, q.edge_mean_rel), transfer_s, quality_s))
    }
}
