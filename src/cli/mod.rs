//! The command line: [`args`] parses and validates it, one module per command does the
//! work (wiring the built-in registry and the local or Slurm executor into the engine) and
//! renders the result for people or, with `--json`, as one JSON object on stdout.
//!
//! Exit codes: 0 success, 1 a job failed (or `verify` found damage), 2 bad pipeline,
//! usage, or a cache that cannot be opened, 130 a cancelled run.

#[macro_use]
mod out;
mod aircraft;
mod args;
mod bench;
mod bench_domain;
mod bench_slurm;
mod checkout;
mod compare;
mod compare_stages;
mod conformal;
mod context;
mod dag;
mod error;
mod log;
mod output;
mod predict;
mod remote;
mod report;
mod rules;
mod run;
mod status;
mod store;

pub use error::CliError;

use args::{Cli, Command};
use clap::Parser;
use context::Env;

/// Whether `args` (the words after `hangar`) is a command line `hangar` accepts, and
/// clap's message when not: what the README's examples are checked with.
pub fn parses(args: &[&str]) -> Result<(), String> {
    Cli::try_parse_from(std::iter::once("hangar").chain(args.iter().copied())).map(drop).map_err(|e| e.to_string())
}

/// Runs the CLI; returns the process exit code.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // `--help > /dev/full`: the help was the point, so failing to write it fails.
            let code = if e.use_stderr() { 2 } else { 0 };
            let written = e.print().and_then(|()| std::io::Write::flush(&mut std::io::stdout()));
            return match written {
                Err(w) if code == 0 && w.kind() != std::io::ErrorKind::BrokenPipe => 2,
                _ => code,
            };
        }
    };
    let json = cli.json;
    let code = dispatch(cli).unwrap_or_else(|e| {
        e.print(json);
        e.code
    });
    match out::finish() {
        None => code,
        // The reader closed the pipe (`| head -1`): it had what it wanted; quiet, and the
        // command's own exit code stands.
        Some(e) if e.kind() == std::io::ErrorKind::BrokenPipe => code,
        Some(e) => {
            hangar_util::errln!("error: cannot write to standard output: {e}");
            2
        }
    }
}

fn dispatch(cli: Cli) -> Result<i32, CliError> {
    let env = Env::new(&cli)?;
    match cli.command {
        Command::Run(a) => {
            let env = env.with_remote(&a.remote);
            run::run(&env, a.validate(env.json)?)
        }
        Command::ExecJob { spec, submission } => {
            let registry = hangar_stages::shared_registry();
            Ok(match (submission, spec) {
                (Some(file), _) => hangar_engine::exec::slurm::exec_submission(&file, registry),
                (None, Some(spec)) => hangar_engine::exec::slurm::exec_job(&spec, registry),
                (None, None) => 2,
            })
        }
        Command::Status { pipeline, remote } => status::status(&env.with_remote(&remote), &pipeline),
        Command::Push(a) => remote::push(&env.with_remote(&a.remote), &a.pipeline, &a.only),
        Command::Pull(a) => remote::pull(&env.with_remote(&a.remote), &a.pipeline, &a.only),
        Command::Dag { pipeline, format } => dag::dag(&env, &pipeline, format.into()),
        Command::Log { limit, all } => log::log(&env, limit, all),
        Command::Compare { runs, csv, stages, all } => compare::compare(&env, &runs, csv, stages, all),
        Command::Checkout { run } => checkout::checkout(&env, &run),
        Command::Report { pipeline, run, compare, out } => {
            if compare.is_empty() {
                report::report(&env, &pipeline, run.as_deref(), &out)
            } else {
                report::compare(&env, &pipeline, &compare, &out)
            }
        }
        Command::Gc { dry_run, remote: None, unpin, .. } => store::gc(&env, dry_run, &unpin),
        Command::Gc { dry_run, remote: Some(url), pipelines, grace_s, .. } => {
            let env = env.with_remote(&args::RemoteArgs { remote: Some(url), remote_mode: None });
            remote::gc(&env, &pipelines, dry_run, std::time::Duration::from_secs(grace_s))
        }
        Command::Verify { repair } => store::verify(&env, repair),
        Command::Bench { which } => bench::run(which, env.json),
        Command::Conformal { cmd } => conformal::run(cmd, env.json),
        Command::Predict { checkpoint, mesh, out, device } => predict::predict(&checkpoint, &mesh, &out, &device),
        Command::Rules { cmd } => rules::run(cmd, env.json),
        Command::Variants { aircraft, spec, count, seed, density, out } => {
            aircraft::variants(&aircraft, &spec, count as usize, seed, density, &out, env.json)
        }
        Command::Inspect { model, params, geom } => aircraft::inspect(&model, params, geom.as_deref(), env.json),
        Command::Mesh { model, out, density } => aircraft::mesh(&model, &out, density, env.json),
        Command::Render { model, out, density, by_part, width, height } => {
            aircraft::render(&model, &out, density, by_part, width, height)
        }
    }
}
