//! The command line as clap parses it, and its validation into the option structs the
//! commands take (`run`'s flags checked and turned into scheduler options and a Slurm
//! configuration). Every flag, default and help line of `hangar --help` is here.

use super::error::CliError;
use super::{bench, conformal, rules};
use hangar_engine::cache::objects::LinkMode;
use hangar_engine::exec::progress::ProgressMode;
use hangar_engine::exec::scheduler::Options;
use hangar_engine::exec::slurm::SlurmConfig;
use hangar_engine::pipeline::dag::DagFormat;
use hangar_engine::pipeline::overrides::Override;
use hangar_engine::remote::RemoteMode;
use hangar_geometry::render::MAX_SIDE;
use std::path::PathBuf;

/// `--density`: finite, 0.1 to 20 (`Tess::density`'s range; points grow with its square)
/// mesh, already millions of faces).
fn parse_density(s: &str) -> Result<f64, String> {
    let d: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if d.is_finite() && (0.1..=20.0).contains(&d) {
        Ok(d)
    } else {
        Err(format!("{s} is outside 0.1-20"))
    }
}

pub const DEFAULT_PIPELINE: &str = "pipelines/default.yaml";

#[derive(clap::Parser, Debug)]
#[command(
    name = "hangar",
    version,
    about = "A dataflow workflow orchestrator for expert-guided CFD meshing of aircraft"
)]
pub struct Cli {
    /// Run as if started in DIR (as git's and cargo's -C); the workspace is the nearest
    /// folder from there up holding .hangar.yaml, hangar.lock or cache/lock.
    #[arg(short = 'C', long, global = true)]
    pub workspace: Option<PathBuf>,
    /// Cache directory [default: <workspace>/cache, or $HANGAR_CACHE].
    #[arg(long, global = true, env = "HANGAR_CACHE")]
    pub cache_dir: Option<PathBuf>,
    /// How cached outputs are put into the workspace: `copy` (a reflink where the file
    /// system has them, else a copy; editing the file never touches the cache) or
    /// `hardlink` (no extra space; the workspace file is the cache object).
    #[arg(long, global = true, env = "HANGAR_LINK", default_value = "copy")]
    pub link: LinkMode,
    /// Print one JSON object on stdout instead of text.
    #[arg(long, global = true)]
    pub json: bool,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(clap::Subcommand, Debug)]
pub enum Command {
    /// Run a pipeline: only the jobs whose inputs changed.
    Run(RunArgs),
    /// Runs one job spec on this host, or the task `SLURM_ARRAY_TASK_ID` of a recorded
    /// submission (the Slurm executor's batch scripts call it).
    #[command(hide = true)]
    ExecJob {
        #[arg(required_unless_present = "submission")]
        spec: Option<PathBuf>,
        #[arg(long, conflicts_with = "spec")]
        submission: Option<PathBuf>,
    },
    /// Per stage: jobs up to date, stale (and why), missing.
    Status {
        #[arg(default_value = DEFAULT_PIPELINE)]
        pipeline: PathBuf,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Upload what the pipeline's latest run produced (its `hangar.lock` entry) to the
    /// remote cache: objects first, then each job's record.
    Push(LockJobsArgs),
    /// Download what the pipeline's `hangar.lock` names from the remote cache into the
    /// local one (every object checked) and place the outputs in the workspace.
    Pull(LockJobsArgs),
    /// Print the stage graph.
    Dag {
        #[arg(default_value = DEFAULT_PIPELINE)]
        pipeline: PathBuf,
        #[arg(long, value_enum, default_value_t = DagFormatArg::Text)]
        format: DagFormatArg,
    },
    /// The runs recorded in the cache: when, what ran, what was cached, wall time.
    Log {
        /// Only the most recent N runs.
        #[arg(short = 'n', long, default_value_t = 20)]
        limit: usize,
        /// Each no-op run on its own line (unnamed ones in a row are one line by default).
        #[arg(long)]
        all: bool,
    },
    /// Recorded runs side by side: the params that differ and the metrics, with changes
    /// against the first run.
    Compare {
        /// Run ids, unique id prefixes or `--name`s, first one the baseline [default: the
        /// two latest runs].
        runs: Vec<String>,
        /// The table as CSV.
        #[arg(long)]
        csv: bool,
        /// Which stages' job keys differ between two runs, and why.
        #[arg(long, conflicts_with = "csv")]
        stages: bool,
        /// Every param and metric, the unchanged ones too.
        #[arg(long)]
        all: bool,
    },
    /// Put a recorded run's outputs back into the workspace from the cache (`hangar run`
    /// afterwards restores the pipeline's current ones).
    Checkout {
        /// A run id, unique id prefix or `--name`.
        run: String,
    },
    /// Write a static HTML report of a run (graph, stage counts and times, training
    /// curves, evaluation tables, renders, mesh-settings links): open <out>/index.html.
    Report {
        #[arg(default_value = DEFAULT_PIPELINE)]
        pipeline: PathBuf,
        /// A run id from `hangar log` [default: the pipeline's latest run].
        #[arg(long, conflicts_with = "compare")]
        run: Option<String>,
        /// Runs to put side by side instead (ids, id prefixes or `--name`s; two or more):
        /// their metrics, training curves overlaid, evaluation tables.
        #[arg(long, num_args = 2..)]
        compare: Vec<String>,
        /// Output folder (replaced as a whole).
        #[arg(short, long, default_value = "report")]
        out: PathBuf,
    },
    /// Drop cache entries and objects no pipeline's latest run refers to.
    Gc {
        /// Say what would go, run by run, and drop nothing.
        #[arg(short = 'n', long)]
        dry_run: bool,
        /// Named runs whose jobs are not kept this time (named runs are roots otherwise).
        #[arg(long, num_args = 1.., value_name = "NAME", conflicts_with = "remote")]
        unpin: Vec<String>,
        /// Collect the remote cache instead [URL: the configured one]: keep the records
        /// the listed pipelines' `hangar.lock` entries name, and their objects.
        #[arg(long, num_args = 0..=1, default_missing_value = "", value_name = "URL")]
        remote: Option<String>,
        /// With --remote: pipelines whose latest runs are kept.
        #[arg(long = "keep", num_args = 1.., default_value = DEFAULT_PIPELINE, requires = "remote")]
        pipelines: Vec<PathBuf>,
        /// With --remote: entries younger than this many seconds are kept whatever they
        /// are (another machine may be pushing them now).
        #[arg(long, default_value_t = 3600, requires = "remote")]
        grace_s: u64,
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
        /// Sampling density (0.1-20; 1 = default; 2 doubles points in each direction).
        #[arg(long, default_value_t = 1.0, value_parser = parse_density)]
        density: f64,
    },
    /// Render orthographic views of an aircraft to a PNG.
    Render {
        model: PathBuf,
        #[arg(short, long)]
        out: PathBuf,
        /// Sampling density (0.1-20; 1 = default).
        #[arg(long, default_value_t = 1.0, value_parser = parse_density)]
        density: f64,
        /// Colour by part label instead of by geom.
        #[arg(long)]
        by_part: bool,
        /// Image width in pixels (16-8192).
        #[arg(long, default_value_t = 1600, value_parser = clap::value_parser!(u32).range(16..=MAX_SIDE as i64))]
        width: u32,
        /// Image height in pixels (16-8192).
        #[arg(long, default_value_t = 1200, value_parser = clap::value_parser!(u32).range(16..=MAX_SIDE as i64))]
        height: u32,
    },
    /// Generate parametric variants of an aircraft: labelled meshes, CAD surfaces, IGES.
    Variants {
        aircraft: PathBuf,
        /// Variant spec (Data_Breakdown.json format, or the same content in YAML).
        #[arg(long)]
        spec: PathBuf,
        /// Perturbed variants to make, 0-10000 (variant 0, the base model, is written too).
        #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(0..=10_000))]
        count: u64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Sampling density (0.1-20; 1 = default).
        #[arg(long, default_value_t = 1.0, value_parser = parse_density)]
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

/// The remote cache of the commands that use one (`run`, `status`, `push`, `pull`).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct RemoteArgs {
    /// A shared remote cache: `s3://bucket/prefix` (any S3-compatible server; credentials
    /// from AWS_* or AWS_PROFILE) or `file:///folder` [default: `.hangar.yaml`, then
    /// ~/.config/hangar/config.yaml].
    #[arg(long, env = "HANGAR_REMOTE", value_name = "URL")]
    pub remote: Option<String>,
    /// How this machine uses the remote: `read` (look up, never upload), `write` (also
    /// upload what runs here) or `off` [default: the config file's, else read].
    #[arg(long, env = "HANGAR_REMOTE_MODE", value_name = "MODE")]
    pub remote_mode: Option<RemoteMode>,
}

/// `push` and `pull`: the jobs of a pipeline's `hangar.lock` entry.
#[derive(clap::Args, Debug)]
pub struct LockJobsArgs {
    #[arg(default_value = DEFAULT_PIPELINE)]
    pub pipeline: PathBuf,
    /// Only these stages' jobs.
    #[arg(long, num_args = 1..)]
    pub only: Vec<String>,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

// `hangar run`'s flags; its help text is the doc comment of `Command::Run`.
#[derive(clap::Args, Debug)]
pub struct RunArgs {
    #[arg(default_value = DEFAULT_PIPELINE)]
    pub pipeline: PathBuf,
    #[command(flatten)]
    pub remote: RemoteArgs,
    /// Cpu slots for concurrent jobs [default: the number of cores].
    #[arg(short, long)]
    pub jobs: Option<u32>,
    /// GPUs jobs may claim with `resources.gpus`.
    #[arg(long, default_value_t = 0)]
    pub gpus: u32,
    /// After a failure, keep running everything not downstream of it.
    #[arg(short, long)]
    pub keep_going: bool,
    /// Run these stages' jobs even when cached.
    #[arg(long, num_args = 1..)]
    pub force: Vec<String>,
    /// Run only these stages and the stages they depend on (the rest is left as it is).
    #[arg(long, num_args = 1..)]
    pub only: Vec<String>,
    /// Show what would run, and why, without running or restoring anything.
    #[arg(short = 'n', long)]
    pub dry_run: bool,
    /// Where jobs run: `local` processes, or `slurm` (jobs ready together go as job
    /// arrays; the cache must be on a file system the nodes share; --jobs, the cpus in
    /// flight, is then 512 unless given).
    #[arg(long, value_enum, default_value_t = ExecutorKind::Local)]
    pub executor: ExecutorKind,
    /// Slurm partition (`sbatch --partition`).
    #[arg(long)]
    pub partition: Option<String>,
    /// Slurm account (`sbatch --account`).
    #[arg(long)]
    pub account: Option<String>,
    /// An extra `sbatch` flag, passed as given (repeatable): `--slurm-arg=--qos=high`.
    #[arg(long = "slurm-arg", allow_hyphen_values = true)]
    pub slurm_args: Vec<String>,
    /// Seconds between Slurm status polls (one `squeue` call for all jobs in flight).
    #[arg(long, default_value_t = 1.0)]
    pub slurm_poll: f64,
    /// At most N tasks of one Slurm job array run at once (`--array=...%N`).
    #[arg(long, value_name = "N")]
    pub slurm_array_limit: Option<u32>,
    /// One `sbatch` per job instead of job arrays.
    #[arg(long)]
    pub no_slurm_arrays: bool,
    /// Override a param for this run (repeatable): `--set train.epochs=40`. The value keeps
    /// the kind of the file's (a number stays a number); only jobs reading it re-run.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Params to override from a YAML map file (`train: { epochs: 40 }`), before `--set`.
    #[arg(long, value_name = "FILE")]
    pub params_file: Option<PathBuf>,
    /// A name for this run, shown by `hangar log`.
    #[arg(long)]
    pub name: Option<String>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExecutorKind {
    Local,
    Slurm,
}

/// `--format` of `hangar dag`: the engine's [`DagFormat`] as clap lists it (the engine
/// does not depend on clap).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum DagFormatArg {
    Dot,
    Mermaid,
    Text,
}

impl From<DagFormatArg> for DagFormat {
    fn from(f: DagFormatArg) -> DagFormat {
        match f {
            DagFormatArg::Dot => DagFormat::Dot,
            DagFormatArg::Mermaid => DagFormat::Mermaid,
            DagFormatArg::Text => DagFormat::Text,
        }
    }
}

/// `hangar run`, validated.
pub struct RunOptions {
    pub pipeline: PathBuf,
    /// `--only`: these stages and what they depend on (empty: all).
    pub only: Vec<String>,
    pub sched: Options,
    /// `--executor slurm`.
    pub slurm: Option<SlurmConfig>,
    /// `--params-file` then `--set`, in order (a later one wins).
    pub overrides: Vec<Override>,
    /// `--name`.
    pub name: Option<String>,
}

impl RunArgs {
    /// Checks the flags (`--jobs` at least 1, `--slurm-poll` in range) and fills in the
    /// defaults that depend on the host and the executor; `json` quiets the progress display.
    pub fn validate(self, json: bool) -> Result<RunOptions, CliError> {
        let slurm = self.executor == ExecutorKind::Slurm;
        // Duration::from_secs_f64 panics past its range: a day is plenty.
        let poll = self.slurm_poll;
        if slurm && !(poll.is_finite() && poll > 0.0 && poll <= 86400.0) {
            return Err(CliError::usage("--slurm-poll must be a positive number of seconds, at most 86400 (a day)"));
        }
        if slurm && self.slurm_array_limit == Some(0) {
            return Err(CliError::usage("--slurm-array-limit must be at least 1"));
        }
        let slurm = slurm.then(|| {
            let hangar = std::env::current_exe().unwrap_or_else(|_| PathBuf::from("hangar"));
            SlurmConfig {
                partition: self.partition,
                account: self.account,
                extra: self.slurm_args,
                poll: std::time::Duration::from_secs_f64(poll).max(hangar_engine::exec::slurm::MIN_POLL),
                arrays: !self.no_slurm_arrays,
                array_limit: self.slurm_array_limit,
                ..SlurmConfig::new(hangar)
            }
        });
        let jobs = self.jobs.unwrap_or_else(|| {
            if slurm.is_some() {
                512
            } else {
                std::thread::available_parallelism().map(|n| n.get() as u32).unwrap_or(1)
            }
        });
        if jobs == 0 {
            return Err(CliError::usage("--jobs must be at least 1"));
        }
        let sched = Options {
            jobs,
            gpus: self.gpus,
            keep_going: self.keep_going,
            force: self.force,
            dry_run: self.dry_run,
            progress: if json { ProgressMode::Quiet } else { ProgressMode::Auto },
            partial: !self.only.is_empty(),
        };
        let mut overrides = match &self.params_file {
            Some(f) => hangar_engine::pipeline::overrides::read_params_file(f).map_err(override_error)?,
            None => vec![],
        };
        for arg in &self.set {
            overrides.push(hangar_engine::pipeline::overrides::parse_set(arg).map_err(override_error)?);
        }
        Ok(RunOptions { pipeline: self.pipeline, only: self.only, sched, slurm, overrides, name: self.name })
    }
}

fn override_error(e: hangar_engine::pipeline::overrides::OverrideError) -> CliError {
    CliError::from_hinted("usage", &e)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    fn run_args(args: &[&str]) -> RunArgs {
        let cli = Cli::try_parse_from([&["hangar", "run"], args].concat()).unwrap();
        match cli.command {
            Command::Run(r) => r,
            c => panic!("not run: {c:?}"),
        }
    }

    #[test]
    fn run_flags_are_checked_before_anything_opens() {
        assert_eq!(run_args(&["-j", "0"]).validate(false).err().map(|e| e.kind), Some("usage"));
        let e = run_args(&["--executor", "slurm", "--slurm-poll", "0"]).validate(false).err().unwrap();
        assert!(e.message.contains("--slurm-poll"), "{}", e.message);
        // The poll is only checked for Slurm.
        let o = run_args(&["--slurm-poll", "0", "--only", "a", "b"]).validate(true).ok().unwrap();
        assert!(o.sched.partial && o.slurm.is_none() && o.only == ["a", "b"]);
        assert_eq!(run_args(&["--executor", "slurm"]).validate(false).ok().unwrap().sched.jobs, 512);
    }

    #[test]
    fn dag_formats_map_one_to_one() {
        use clap::ValueEnum;
        for (arg, f) in DagFormatArg::value_variants().iter().zip(DagFormat::ALL) {
            assert_eq!(DagFormat::from(*arg), f);
            assert_eq!(arg.to_possible_value().unwrap().get_name(), f.name());
        }
    }
}
