//! The command line: parses arguments (clap), wires the built-in registry and the local
//! executor into the engine, and renders results for people or, with `--json`, as one
//! JSON object on stdout.
//!
//! Exit codes: 0 success, 1 a job failed (or `verify` found damage), 2 bad pipeline,
//! usage, or a cache that cannot be opened.

#[macro_use]
mod out;
mod aircraft;
mod bench;
mod conformal;
mod lockfile;
mod metrics;
mod rules;

use clap::{Parser, Subcommand};
use hangar_engine::cache::gc;
use hangar_engine::cache::Cache;
use hangar_engine::exec::local::LocalExecutor;
use hangar_engine::exec::progress::ProgressMode;
use hangar_engine::exec::scheduler::{JobReport, JobResult, Options, RunOutcome, Scheduler};
use hangar_engine::exec::slurm::{SlurmConfig, SlurmExecutor};
use hangar_engine::pipeline::dag::DagFormat;
use hangar_engine::pipeline::{self, Pipeline};
use indexmap::IndexMap;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;

const DEFAULT_PIPELINE: &str = "pipelines/default.yaml";

#[derive(Parser, Debug)]
#[command(
    name = "hangar",
    version,
    about = "A dataflow workflow orchestrator for expert-guided CFD meshing of aircraft"
)]
struct Cli {
    /// Workspace root: pipeline paths are relative to it [default: current directory].
    #[arg(short = 'C', long, global = true)]
    workspace: Option<PathBuf>,
    /// Cache directory [default: <workspace>/cache, or $HANGAR_CACHE].
    #[arg(long, global = true, env = "HANGAR_CACHE")]
    cache_dir: Option<PathBuf>,
    /// How cached outputs are put into the workspace: `copy` (a reflink where the file
    /// system has them, else a copy; editing the file never touches the cache) or
    /// `hardlink` (no extra space; the workspace file is the cache object).
    #[arg(long, global = true, env = "HANGAR_LINK", default_value = "copy")]
    link: hangar_engine::cache::objects::LinkMode,
    /// Print one JSON object on stdout instead of text.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run a pipeline: only the jobs whose inputs changed.
    Run {
        #[arg(default_value = DEFAULT_PIPELINE)]
        pipeline: PathBuf,
        /// Cpu slots for concurrent jobs [default: the number of cores].
        #[arg(short, long)]
        jobs: Option<u32>,
        /// GPUs jobs may claim with `resources.gpus`.
        #[arg(long, default_value_t = 0)]
        gpus: u32,
        /// After a failure, keep running everything not downstream of it.
        #[arg(short, long)]
        keep_going: bool,
        /// Run these stages' jobs even when cached.
        #[arg(long, num_args = 1..)]
        force: Vec<String>,
        /// Run only these stages and the stages they depend on (the rest is left as it is).
        #[arg(long, num_args = 1..)]
        only: Vec<String>,
        /// Show what would run, and why, without running or restoring anything.
        #[arg(short = 'n', long)]
        dry_run: bool,
        /// Where jobs run: `local` processes, or `slurm` (one `sbatch` per job; the cache
        /// must be on a file system the nodes share; --jobs, the cpus in flight, is then 512
        /// unless given).
        #[arg(long, value_enum, default_value_t = ExecutorKind::Local)]
        executor: ExecutorKind,
        /// Slurm partition (`sbatch --partition`).
        #[arg(long)]
        partition: Option<String>,
        /// Slurm account (`sbatch --account`).
        #[arg(long)]
        account: Option<String>,
        /// An extra `sbatch` flag, passed as given (repeatable): `--slurm-arg=--qos=high`.
        #[arg(long = "slurm-arg", allow_hyphen_values = true)]
        slurm_args: Vec<String>,
        /// Seconds between Slurm status polls (one `squeue` call for all jobs in flight).
        #[arg(long, default_value_t = 1.0)]
        slurm_poll: f64,
    },
    /// Runs one job spec on this host (the Slurm executor's batch scripts call it).
    #[command(hide = true)]
    ExecJob { spec: PathBuf },
    /// Per stage: jobs up to date, stale (and why), missing.
    Status {
        #[arg(default_value = DEFAULT_PIPELINE)]
        pipeline: PathBuf,
    },
    /// Print the stage graph.
    Dag {
        #[arg(default_value = DEFAULT_PIPELINE)]
        pipeline: PathBuf,
        #[arg(long, value_enum, default_value_t = DagFormat::Text)]
        format: DagFormat,
    },
    /// The runs recorded in the cache: when, what ran, what was cached, wall time.
    Log {
        /// Only the most recent N runs.
        #[arg(short = 'n', long, default_value_t = 20)]
        limit: usize,
    },
    /// Write a static HTML report of a run (graph, stage counts and times, training
    /// curves, evaluation tables, renders, mesh-settings links): open <out>/index.html.
    Report {
        #[arg(default_value = DEFAULT_PIPELINE)]
        pipeline: PathBuf,
        /// A run id from `hangar log` [default: the pipeline's latest run].
        #[arg(long)]
        run: Option<String>,
        /// Output folder (replaced as a whole).
        #[arg(short, long, default_value = "report")]
        out: PathBuf,
    },
    /// Drop cache entries and objects no pipeline's latest run refers to.
    Gc {
        #[arg(short = 'n', long)]
        dry_run: bool,
    },
    /// Re-hash the object store; report corrupt and missing objects.
    Verify {
        /// Delete corrupt objects (the jobs that made them will run again).
        #[arg(long)]
        repair: bool,
    },
    /// List an aircraft's geoms and parameters, addressed as (geom, group, name).
    Inspect {
        model: PathBuf,
        /// List every parameter.
        #[arg(long)]
        params: bool,
        /// Only this geom (name or id).
        #[arg(long)]
        geom: Option<String>,
    },
    /// Tessellate an aircraft into an OBJ (file coordinates, one group per geom).
    Mesh {
        model: PathBuf,
        #[arg(short, long)]
        out: PathBuf,
        /// Sampling density (1 = default; 2 doubles points in each direction).
        #[arg(long, default_value_t = 1.0)]
        density: f64,
    },
    /// Render orthographic views of an aircraft to a PNG.
    Render {
        model: PathBuf,
        #[arg(short, long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1.0)]
        density: f64,
        /// Colour by part label instead of by geom.
        #[arg(long)]
        by_part: bool,
        #[arg(long, default_value_t = 1600)]
        width: u32,
        #[arg(long, default_value_t = 1200)]
        height: u32,
    },
    /// Generate parametric variants of an aircraft: labelled meshes, CAD surfaces, IGES.
    Variants {
        aircraft: PathBuf,
        /// Variant spec (Data_Breakdown.json format, or the same content in YAML).
        #[arg(long)]
        spec: PathBuf,
        /// Perturbed variants to make (variant 0, the base model, is written too).
        #[arg(long, default_value_t = 20)]
        count: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 1.0)]
        density: f64,
        #[arg(short, long)]
        out: PathBuf,
    },
    /// Label a mesh with a trained segmenter: writes `<stem>.pred.obj` (faces grouped by
    /// predicted part), `<stem>.probs.csv` and `<stem>.labels.csv` into --out.
    Predict {
        /// A `train` stage's output folder.
        checkpoint: PathBuf,
        mesh: PathBuf,
        #[arg(short, long, default_value = ".")]
        out: PathBuf,
        /// `cpu`, or `cuda` in a build with the `cuda` feature.
        #[arg(long, default_value = "cpu")]
        device: String,
    },
    /// Conformal prediction (APS) for any classifier: calibrate, then prediction sets.
    Conformal {
        #[command(subcommand)]
        cmd: conformal::ConformalCommand,
    },
    /// The expert meshing-rules database: show, check, and emit mesh settings.
    Rules {
        #[command(subcommand)]
        cmd: rules::RulesCommand,
    },
    /// Benchmarks printed as figures.
    Bench {
        #[command(subcommand)]
        which: bench::BenchCommand,
    },
}

/// An error rendered for the user, with its exit code.
#[derive(Debug)]
pub struct CliError {
    pub code: i32,
    pub kind: &'static str,
    pub message: String,
    pub detail: Option<serde_json::Value>,
}

impl From<pipeline::error::PipelineError> for CliError {
    fn from(e: pipeline::error::PipelineError) -> Self {
        CliError { code: 2, kind: "pipeline", message: e.to_string(), detail: serde_json::to_value(&e).ok() }
    }
}

impl From<hangar_engine::cache::CacheError> for CliError {
    fn from(e: hangar_engine::cache::CacheError) -> Self {
        let kind = if matches!(e, hangar_engine::cache::CacheError::Locked { .. }) { "cache_locked" } else { "cache" };
        CliError { code: 2, kind, message: e.to_string(), detail: None }
    }
}

fn io_err(context: &str) -> impl Fn(std::io::Error) -> CliError + '_ {
    move |e| CliError { code: 2, kind: "io", message: format!("{context}: {e}"), detail: None }
}

/// Runs the CLI; returns the process exit code.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return code;
        }
    };
    let json = cli.json;
    let code = match dispatch(cli) {
        Ok(code) => code,
        Err(e) => {
            if json {
                let mut obj = serde_json::json!({ "error": { "kind": e.kind, "message": e.message } });
                if let Some(d) = e.detail {
                    obj["error"]["detail"] = d;
                }
                outln!("{obj}");
            } else {
                eprintln!("error: {}", e.message);
            }
            e.code
        }
    };
    match out::finish() {
        None => code,
        // The reader closed the pipe (`| head -1`): it had what it wanted; quiet, and the
        // command's own exit code stands.
        Some(e) if e.kind() == std::io::ErrorKind::BrokenPipe => code,
        Some(e) => {
            eprintln!("error: cannot write to standard output: {e}");
            2
        }
    }
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum ExecutorKind {
    Local,
    Slurm,
}

struct Env {
    workspace: PathBuf,
    cache_dir: PathBuf,
    json: bool,
    /// `run --executor slurm`.
    slurm: Option<SlurmConfig>,
    link: hangar_engine::cache::objects::LinkMode,
}

/// Opens the cache with this invocation's link mode, saying what it recovered from a killed
/// run (stderr: stdout may be JSON).
fn open_cache(env: &Env) -> Result<Cache, CliError> {
    let mut cache = Cache::open(&env.cache_dir)?;
    cache.objects.mode = env.link;
    if let Some(line) = cache.recovery.describe() {
        eprintln!("{line}");
    }
    Ok(cache)
}

fn dispatch(cli: Cli) -> Result<i32, CliError> {
    let cwd = std::env::current_dir().map_err(io_err("cannot read the current directory"))?;
    // Absolute from here on: jobs run with the workspace as their current directory, so a
    // relative path would point somewhere else inside them.
    let workspace = match &cli.workspace {
        Some(w) => std::fs::canonicalize(cwd.join(w)).map_err(|e| CliError {
            code: 2,
            kind: "io",
            message: format!("cannot use workspace `{}`: {e}\n  help: -C names an existing folder", w.display()),
            detail: None,
        })?,
        None => std::fs::canonicalize(&cwd).unwrap_or(cwd.clone()),
    };
    let cache_dir = cli.cache_dir.as_ref().map(|c| cwd.join(c)).unwrap_or_else(|| workspace.join("cache"));
    let env = Env { workspace, cache_dir, json: cli.json, slurm: None, link: cli.link };
    match cli.command {
        Command::Run {
            pipeline,
            jobs,
            gpus,
            keep_going,
            force,
            only,
            dry_run,
            executor,
            partition,
            account,
            slurm_args,
            slurm_poll,
        } => {
            let slurm = executor == ExecutorKind::Slurm;
            // Duration::from_secs_f64 panics past its range: a day is plenty.
            if slurm && !(slurm_poll.is_finite() && slurm_poll > 0.0 && slurm_poll <= 86400.0) {
                let message = "--slurm-poll must be a positive number of seconds, at most 86400 (a day)".into();
                return Err(CliError { code: 2, kind: "usage", message, detail: None });
            }
            let env = Env {
                slurm: slurm.then(|| {
                    let hangar = std::env::current_exe().unwrap_or_else(|_| PathBuf::from("hangar"));
                    SlurmConfig {
                        partition,
                        account,
                        extra: slurm_args,
                        poll: std::time::Duration::from_secs_f64(slurm_poll).max(hangar_engine::exec::slurm::MIN_POLL),
                        hangar,
                    }
                }),
                ..env
            };
            let jobs = jobs.unwrap_or_else(|| {
                if slurm {
                    512
                } else {
                    std::thread::available_parallelism().map(|n| n.get() as u32).unwrap_or(1)
                }
            });
            if jobs == 0 {
                return Err(CliError {
                    code: 2,
                    kind: "usage",
                    message: "--jobs must be at least 1".into(),
                    detail: None,
                });
            }
            let opts = Options {
                jobs,
                gpus,
                keep_going,
                force,
                dry_run,
                progress: if env.json { ProgressMode::Quiet } else { ProgressMode::Auto },
                partial: !only.is_empty(),
            };
            cmd_run(&env, &pipeline, &only, opts)
        }
        Command::ExecJob { spec } => {
            Ok(hangar_engine::exec::slurm::exec_job(&spec, Arc::new(hangar_stages::registry())))
        }
        Command::Status { pipeline } => cmd_status(&env, &pipeline),
        Command::Dag { pipeline, format } => {
            let p = load(&env, &pipeline)?;
            let cache = open_cache(&env)?;
            let text = planned_graph(&env, &p, &cache)?.render(&p, format);
            if env.json {
                outln!("{}", serde_json::json!({ "format": format!("{format:?}").to_lowercase(), "graph": text }));
            } else {
                out!("{text}");
            }
            Ok(0)
        }
        Command::Log { limit } => cmd_log(&env, limit),
        Command::Report { pipeline, run, out } => cmd_report(&env, &pipeline, run.as_deref(), &out),
        Command::Gc { dry_run } => {
            let cache = open_cache(&env)?;
            let r = gc::gc(&cache, dry_run).map_err(io_err("gc failed"))?;
            if env.json {
                outln!("{}", serde_json::to_string(&r).unwrap_or_default());
            } else {
                let verb = if dry_run { "would free" } else { "freed" };
                outln!(
                    "{verb} {} in {} object(s); {} job entr(ies), {} log dir(s); kept {} job(s), {} object(s)",
                    human_bytes(r.bytes_freed),
                    r.objects_removed,
                    r.jobs_removed,
                    r.log_dirs_removed,
                    r.jobs_kept,
                    r.objects_kept
                );
                for p in &r.pipelines_forgotten {
                    outln!("forgot pipeline `{p}` (its file is gone)");
                }
                for w in &r.workspaces_unseen {
                    outln!("kept the entries of workspace `{w}` (it is not visible from here)");
                }
            }
            Ok(0)
        }
        Command::Verify { repair } => {
            let cache = open_cache(&env)?;
            let r = gc::verify(&cache).map_err(io_err("verify failed"))?;
            if repair {
                for name in &r.corrupt {
                    let h = hangar_engine::fingerprint::Hash::from_hex(name).ok();
                    if let Some(h) = h {
                        let _ = std::fs::remove_file(cache.objects.path_of(&h));
                    }
                }
            }
            if env.json {
                outln!(
                    "{}",
                    serde_json::json!({ "ok": r.ok(), "objects_checked": r.objects_checked, "corrupt": r.corrupt, "missing": r.missing, "repaired": repair })
                );
            } else {
                outln!(
                    "checked {} object(s): {} corrupt, {} missing",
                    r.objects_checked,
                    r.corrupt.len(),
                    r.missing.len()
                );
                for c in &r.corrupt {
                    outln!("corrupt: objects/{}/{}", &c[..2], &c[2..]);
                }
                for m in &r.missing {
                    outln!("missing: {} of {} ({})", m.path, m.job, m.hash);
                }
                if !r.ok() && !repair {
                    outln!("help: `hangar verify --repair` deletes corrupt objects; jobs that need a lost object run again");
                }
            }
            Ok(if r.ok() { 0 } else { 1 })
        }
        Command::Bench { which } => bench::run(which, env.json),
        Command::Conformal { cmd } => conformal::run(cmd, env.json),
        Command::Predict { checkpoint, mesh, out, device } => {
            let e = |m: String| CliError { code: 2, kind: "predict", message: m, detail: None };
            let device = hangar_seg::device::by_name(&device).map_err(|x| e(format!("--device: {x}")))?;
            let p = hangar_seg::predict::Predictor::load(&checkpoint, &device).map_err(|x| e(x.to_string()))?;
            let g = hangar_seg::data::load_graph(&mesh, None).map_err(|x| e(x.to_string()))?;
            let probs = p.probs(&g).map_err(|x| e(x.to_string()))?;
            let stem = mesh.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "mesh".into());
            hangar_seg::predict::write_prediction(&g, &probs, &out, &stem).map_err(|x| e(x.to_string()))?;
            outln!("{} -> {}", mesh.display(), out.join(format!("{stem}.pred.obj")).display());
            Ok(0)
        }
        Command::Rules { cmd } => rules::run(cmd, env.json),
        Command::Variants { aircraft, spec, count, seed, density, out } => {
            aircraft::variants(&aircraft, &spec, count, seed, density, &out, env.json)
        }
        Command::Inspect { model, params, geom } => aircraft::inspect(&model, params, geom.as_deref(), env.json),
        Command::Mesh { model, out, density } => aircraft::mesh(&model, &out, density, env.json),
        Command::Render { model, out, density, by_part, width, height } => {
            aircraft::render(&model, &out, density, by_part, width, height)
        }
    }
}

fn load(env: &Env, path: &Path) -> Result<Pipeline, CliError> {
    let registry = hangar_stages::registry();
    // Relative to the current directory when that is the workspace (shorter messages).
    let in_cwd = path.is_absolute() || std::env::current_dir().is_ok_and(|d| d == env.workspace);
    let file = if in_cwd { path.to_path_buf() } else { env.workspace.join(path) };
    Ok(pipeline::load(&file, &env.workspace, &registry)?)
}

/// Domain checks of a loaded pipeline before anything runs (`stages::variants::preflight`:
/// aircraft files and spec entries that do not match): warnings on stderr, errors exit 2.
fn preflight(env: &Env, p: &Pipeline) -> Result<(), CliError> {
    let found = hangar_stages::variants::preflight(p, &env.workspace);
    for w in &found.warnings {
        eprintln!("warning: {w}");
    }
    if found.errors.is_empty() {
        return Ok(());
    }
    let detail = serde_json::json!({ "errors": found.errors, "warnings": found.warnings });
    Err(CliError { code: 2, kind: "pipeline", message: found.errors.join("\n"), detail: Some(detail) })
}

fn runtime() -> Result<tokio::runtime::Runtime, CliError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(io_err("cannot start the async runtime"))
}

fn schedule(env: &Env, p: &Pipeline, cache: &Cache, opts: Options) -> Result<RunOutcome, CliError> {
    let registry = Arc::new(hangar_stages::registry());
    let executor: Arc<dyn hangar_engine::exec::Executor> = match &env.slurm {
        Some(cfg) if !opts.dry_run => {
            hangar_engine::exec::slurm::preflight(cfg).map_err(|message| CliError {
                code: 2,
                kind: "slurm",
                message,
                detail: None,
            })?;
            Arc::new(SlurmExecutor::new(cfg.clone()))
        }
        _ => Arc::new(LocalExecutor::new(registry.clone()).with_processes(cache.processes.clone())),
    };
    let rt = runtime()?;
    let sched = Scheduler::new(p, cache, &env.workspace, opts, registry, executor)?;
    let out = rt.block_on(sched.run())?;
    if let Some(message) = out.index_error {
        let help = if message.contains("No space left") {
            format!(
                "free space on the disk holding {}, then run again: the jobs that finished are kept in its journal",
                env.cache_dir.display()
            )
        } else {
            format!(
                "run `hangar verify` to check the object store; if the index stays unusable, delete {} (every job is then looked up afresh and runs again)",
                env.cache_dir.join("index").display()
            )
        };
        return Err(CliError {
            code: 2,
            kind: "cache_index",
            message: format!("{message}\n  help: {help}"),
            detail: None,
        });
    }
    Ok(out)
}

/// The stage graph with the edges that path deps on produced files add (planned dry:
/// nothing runs or is restored), as `hangar dag` prints it.
fn planned_graph(env: &Env, p: &Pipeline, cache: &Cache) -> Result<hangar_engine::pipeline::dag::StageGraph, CliError> {
    let registry = Arc::new(hangar_stages::registry());
    let executor = Arc::new(LocalExecutor::new(registry.clone()));
    let opts = Options {
        jobs: 1,
        gpus: 0,
        keep_going: true,
        force: vec![],
        dry_run: true,
        progress: ProgressMode::Quiet,
        partial: false,
    };
    Ok(Scheduler::new(p, cache, &env.workspace, opts, registry, executor)?.planned_graph()?)
}

/// The part of `p` that `--only STAGE...` runs: those stages and all they depend on,
/// including dependencies through files another stage produces (as `hangar dag` sees them).
fn upstream_of(env: &Env, p: &Pipeline, cache: &Cache, only: &[String]) -> Result<Pipeline, CliError> {
    for name in only {
        if p.stage(name).is_none() {
            let help = pipeline::error::did_you_mean(name, p.stages.iter().map(|s| s.name.as_str()));
            return Err(CliError {
                code: 2,
                kind: "usage",
                message: format!(
                    "--only names no stage `{name}`{}",
                    help.map(|h| format!(" (did you mean `{h}`?)")).unwrap_or_default()
                ),
                detail: None,
            });
        }
    }
    let g = planned_graph(env, p, cache)?;
    let mut keep = vec![false; p.stages.len()];
    let mut todo: Vec<usize> = only.iter().filter_map(|n| p.stage(n)).map(|s| s.index).collect();
    while let Some(i) = todo.pop() {
        if !std::mem::replace(&mut keep[i], true) {
            todo.extend(g.upstream(i));
        }
    }
    Ok(p.subset(&keep))
}

/// Job counts, as in the `--json` summary.
#[derive(Debug, Default, Clone, Serialize)]
pub struct Counts {
    pub total: usize,
    pub ran: usize,
    pub cached: usize,
    pub restored: usize,
    pub failed: usize,
    pub skipped: usize,
    /// Dry run only: jobs that would run.
    pub would_run: usize,
    /// Seconds spent in the jobs that ran (summed over jobs, so it can exceed the run's wall
    /// time when jobs ran side by side).
    #[serde(serialize_with = "millis")]
    pub wall_s: f64,
}

fn millis<S: serde::Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_f64((v * 1000.0).round() / 1000.0)
}

impl Counts {
    fn add(&mut self, j: &JobReport) {
        self.total += 1;
        if j.result == JobResult::Ran {
            self.wall_s += j.wall_s;
        }
        match j.result {
            JobResult::Ran => self.ran += 1,
            JobResult::Cached | JobResult::Restorable => self.cached += 1,
            JobResult::Restored => self.restored += 1,
            JobResult::Failed => self.failed += 1,
            JobResult::Skipped => self.skipped += 1,
            JobResult::WouldRun | JobResult::Blocked => self.would_run += 1,
        }
    }
}

#[derive(Serialize)]
struct Failure<'a> {
    job: &'a str,
    stage: &'a str,
    message: &'a str,
    log: Option<&'a str>,
}

fn cmd_run(env: &Env, path: &Path, only: &[String], opts: Options) -> Result<i32, CliError> {
    let p = load(env, path)?;
    preflight(env, &p)?;
    let cache = open_cache(env)?;
    let p = if only.is_empty() { p } else { upstream_of(env, &p, &cache, only)? };
    let dry = opts.dry_run;
    let out = schedule(env, &p, &cache, opts)?;
    let mut total = Counts::default();
    let mut stages: IndexMap<String, Counts> = p.stages.iter().map(|s| (s.name.clone(), Counts::default())).collect();
    for j in &out.jobs {
        total.add(j);
        stages.get_mut(&j.stage).expect("known stage").add(j);
    }
    let failures: Vec<Failure> = out
        .jobs
        .iter()
        .filter(|j| j.result == JobResult::Failed)
        .map(|j| Failure {
            job: &j.job,
            stage: &j.stage,
            message: j.reasons.first().map(String::as_str).unwrap_or(""),
            log: j.log_err.as_deref(),
        })
        .collect();
    let summary = serde_json::json!({
        "run_id": out.run_id,
        "pipeline": out.pipeline,
        "dry_run": dry,
        "cancelled": out.cancelled,
        "jobs": total,
        "stages": stages,
        "wall_s": (out.wall_s * 1000.0).round() / 1000.0,
        "failures": failures,
        "metrics": if dry { serde_json::Value::Null } else { metrics::collect(&env.workspace, &p.metrics) },
        "would_run": if dry { serde_json::to_value(out.jobs.iter().filter(|j| matches!(j.result, JobResult::WouldRun | JobResult::Blocked)).map(|j| serde_json::json!({"job": j.job, "reasons": j.reasons})).collect::<Vec<_>>()).unwrap_or_default() } else { serde_json::Value::Null },
    });
    if !dry {
        let _ = cache.runs.insert(out.run_id.as_bytes(), serde_json::to_vec(&summary).unwrap_or_default());
        let _ = cache.flush();
        if let Err(e) = lockfile::update(&env.workspace, &out) {
            eprintln!("warning: cannot write {}: {e}", lockfile::FILE);
        }
    }
    if env.json {
        outln!("{summary}");
    } else {
        for (name, c) in &stages {
            let mut parts = vec![];
            for (n, w) in [
                (c.ran, "ran"),
                (c.cached, "cached"),
                (c.restored, "restored"),
                (c.failed, "failed"),
                (c.skipped, "skipped"),
                (c.would_run, "would run"),
            ] {
                if n > 0 {
                    parts.push(format!("{n} {w}"));
                }
            }
            outln!("{name}: {} job(s){}{}", c.total, if parts.is_empty() { "" } else { ": " }, parts.join(", "));
        }
        if dry {
            for j in out.jobs.iter().filter(|j| matches!(j.result, JobResult::WouldRun | JobResult::Blocked)) {
                outln!("  would run {}: {}", j.job, j.reasons.join("; "));
            }
        }
        for s in &out.unknown_stages {
            outln!("{s}: jobs known once its upstream has run");
        }
        for f in &failures {
            eprintln!("error: job {} failed: {}", f.job, f.message);
            if let Some(l) = f.log {
                eprintln!("  log: {l}");
            }
        }
        outln!(
            "{} job(s) in {:.2}s: {} ran, {} cached, {} restored, {} failed, {} skipped",
            total.total,
            out.wall_s,
            total.ran,
            total.cached,
            total.restored,
            total.failed,
            total.skipped
        );
    }
    Ok(if out.cancelled {
        130
    } else if total.failed > 0 {
        1
    } else {
        0
    })
}

#[derive(Serialize, Default)]
struct StageStatus {
    total: usize,
    up_to_date: usize,
    stale: usize,
    missing: usize,
    /// Jobs not known until upstream jobs run (`foreach: <stage>`).
    pending_expansion: bool,
    jobs: Vec<JobStatus>,
}

#[derive(Serialize)]
struct JobStatus {
    job: String,
    state: &'static str,
    reasons: Vec<String>,
}

fn cmd_status(env: &Env, path: &Path) -> Result<i32, CliError> {
    let p = load(env, path)?;
    preflight(env, &p)?;
    let cache = open_cache(env)?;
    let opts = Options {
        jobs: 1,
        gpus: u32::MAX,
        keep_going: true,
        force: vec![],
        dry_run: true,
        progress: ProgressMode::Quiet,
        partial: false,
    };
    let out = schedule(env, &p, &cache, opts)?;
    let mut stages: IndexMap<String, StageStatus> =
        p.stages.iter().map(|s| (s.name.clone(), StageStatus::default())).collect();
    for s in &out.unknown_stages {
        stages[s].pending_expansion = true;
    }
    for j in &out.jobs {
        let st = stages.get_mut(&j.stage).expect("known stage");
        st.total += 1;
        let state = match j.result {
            JobResult::Cached | JobResult::Restorable => "up_to_date",
            JobResult::WouldRun | JobResult::Blocked if j.seen_before => "stale",
            JobResult::WouldRun | JobResult::Blocked => "missing",
            _ => "error",
        };
        match state {
            "up_to_date" => st.up_to_date += 1,
            "stale" => st.stale += 1,
            "missing" => st.missing += 1,
            _ => {}
        }
        if state != "up_to_date" || j.result == JobResult::Restorable {
            st.jobs.push(JobStatus { job: j.job.clone(), state, reasons: j.reasons.clone() });
        }
    }
    let all_fresh = stages.values().all(|s| s.stale == 0 && s.missing == 0 && !s.pending_expansion);
    if env.json {
        outln!("{}", serde_json::json!({ "pipeline": p.id, "up_to_date": all_fresh, "stages": stages }));
    } else {
        for (name, s) in &stages {
            outln!(
                "{name}: {} job(s): {} up to date, {} stale, {} missing{}",
                s.total,
                s.up_to_date,
                s.stale,
                s.missing,
                if s.pending_expansion { " (more jobs once upstream runs)" } else { "" }
            );
            for j in &s.jobs {
                outln!("  {} {}: {}", j.state.replace('_', " "), j.job, j.reasons.join("; "));
            }
        }
    }
    Ok(0)
}

fn cmd_log(env: &Env, limit: usize) -> Result<i32, CliError> {
    let cache = open_cache(env)?;
    let mut runs: Vec<serde_json::Value> =
        cache.runs.iter().flatten().filter_map(|(_, v)| serde_json::from_slice(&v).ok()).collect();
    // Run ids start with a UTC timestamp: sorting them sorts by time.
    runs.sort_by(|a, b| b["run_id"].as_str().cmp(&a["run_id"].as_str()));
    runs.truncate(limit);
    if env.json {
        outln!("{}", serde_json::json!({ "runs": runs }));
        return Ok(0);
    }
    if runs.is_empty() {
        outln!("no runs recorded in {}", env.cache_dir.display());
    }
    for r in &runs {
        let j = &r["jobs"];
        outln!(
            "{}  {:<28} {:>5} jobs: {:>4} ran, {:>4} cached, {:>3} restored, {:>3} failed  {:>8.2}s",
            r["run_id"].as_str().unwrap_or("?"),
            r["pipeline"].as_str().unwrap_or("?"),
            j["total"],
            j["ran"],
            j["cached"],
            j["restored"],
            j["failed"],
            r["wall_s"].as_f64().unwrap_or(0.0)
        );
        for (file, m) in r["metrics"].as_object().into_iter().flatten() {
            let Some(m) = m.as_object() else { continue };
            let shown: Vec<String> = m
                .iter()
                .take(6)
                .map(|(k, v)| match v.as_f64() {
                    Some(x) if x.fract() != 0.0 => format!("{k}={x:.4}"),
                    _ => format!("{k}={v}"),
                })
                .collect();
            let more = if m.len() > 6 { format!(" (+{} more; --json has all)", m.len() - 6) } else { String::new() };
            outln!("    {file}: {}{more}", shown.join(", "));
        }
    }
    Ok(0)
}

fn cmd_report(env: &Env, path: &Path, run: Option<&str>, out: &Path) -> Result<i32, CliError> {
    use crate::report::{self, ReportError};
    let p = load(env, path)?;
    let cache = open_cache(env)?;
    let runs = cache.runs.iter().flatten().filter_map(|(_, v)| serde_json::from_slice(&v).ok());
    let fail = |e: ReportError| {
        let kind = match e {
            ReportError::NoRun { .. } | ReportError::UnknownRun { .. } => "no_run",
            _ => "report",
        };
        CliError { code: 2, kind, message: e.to_string(), detail: None }
    };
    let record = report::pick_run(runs, &p.id, run).map_err(fail)?;
    let (lock_run, jobs) = report::read_lock(&env.workspace, &p.id);
    let out = if out.is_absolute() { out.to_path_buf() } else { env.workspace.join(out) };
    let graph = planned_graph(env, &p, &cache)?;
    let input =
        report::ReportInput { pipeline: &p, graph: &graph, workspace: &env.workspace, run: record, lock_run, jobs };
    let w = report::write(&input, &out).map_err(fail)?;
    if env.json {
        outln!(
            "{}",
            serde_json::json!({ "index": w.index, "images": w.images, "run_id": input.run["run_id"], "notes": w.notes })
        );
    } else {
        for n in &w.notes {
            eprintln!("note: {n}");
        }
        outln!("wrote {} ({} images): open it in a browser", w.index.display(), w.images);
    }
    Ok(0)
}

fn human_bytes(b: u64) -> String {
    match b {
        b if b >= 1 << 30 => format!("{:.1} GiB", b as f64 / (1u64 << 30) as f64),
        b if b >= 1 << 20 => format!("{:.1} MiB", b as f64 / (1u64 << 20) as f64),
        b if b >= 1 << 10 => format!("{:.1} KiB", b as f64 / 1024.0),
        b => format!("{b} B"),
    }
}
