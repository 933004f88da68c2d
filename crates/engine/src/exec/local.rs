//! The local executor: shell jobs as `sh` processes in their own process group (killed as
//! a group on timeout or cancel), built-in kinds on tokio's blocking threads.

use super::builtin::{BuiltinCtx, Cancel, Registry};
use super::{Attempt, BoxFuture, Executor, JobAction, JobSpec, Outcome};
use crate::cache::orphans::ProcessRegistry;
use std::collections::HashSet;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Commands longer than this are run from a script file: one `sh -c` argument is limited
/// to 128 KiB by Linux (MAX_ARG_STRLEN).
const INLINE_SCRIPT_MAX: usize = 64 * 1024;

pub struct LocalExecutor {
    registry: Arc<Registry>,
    running: Arc<Mutex<HashSet<i32>>>,
    host: String,
    /// Where running process groups are recorded, so a later hangar can stop them if this
    /// one is killed.
    processes: Option<ProcessRegistry>,
    watchdog: std::sync::Once,
    /// Set by [`Executor::cancel_all`]: the built-ins in flight see it in their context.
    cancel: Cancel,
    /// Set by [`Executor::kill_all`]: built-ins are no longer waited for.
    killed: Cancel,
}

/// How long a cancelled built-in is waited for before its attempt is given up (its thread
/// is abandoned; the kinds check their cancel token between steps well within this).
const BUILTIN_GRACE: std::time::Duration = std::time::Duration::from_secs(2);

/// Resolves once `c` is set (polled: a stop request is rare and 50 ms is soon enough).
async fn set(c: &Cancel) {
    while !c.is_cancelled() {
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
}

impl LocalExecutor {
    pub fn new(registry: Arc<Registry>) -> LocalExecutor {
        LocalExecutor {
            registry,
            running: Default::default(),
            host: crate::cache::hostname(),
            processes: None,
            watchdog: std::sync::Once::new(),
            cancel: Cancel::default(),
            killed: Cancel::default(),
        }
    }

    /// Records every shell job's process group in `processes`; the watchdog that kills
    /// those groups if this process dies starts with the first job ([`Executor::prepare`]).
    pub fn with_processes(mut self, processes: ProcessRegistry) -> LocalExecutor {
        self.processes = Some(processes);
        self
    }
}

fn kill_group(pgid: i32, sig: i32) {
    // SAFETY: plain syscall; a negative pid addresses the process group.
    unsafe {
        libc::kill(-pgid, sig);
    }
}

fn failed(message: impl Into<String>) -> Outcome {
    Outcome::Failed { exit_code: None, message: message.into() }
}

async fn run_shell(
    spec: Arc<JobSpec>,
    script: String,
    running: Arc<Mutex<HashSet<i32>>>,
    processes: Option<ProcessRegistry>,
) -> Outcome {
    let (out, err) = match (File::create(&spec.log_out), File::create(&spec.log_err)) {
        (Ok(o), Ok(e)) => (o, e),
        (Err(e), _) | (_, Err(e)) => return failed(format!("cannot create the job's log files: {e}")),
    };
    let mut cmd = match shell_command(&spec, script, out, processes.is_some()) {
        Ok(cmd) => cmd,
        Err(outcome) => return outcome,
    };
    let mut child = match cmd.spawn() {
        Ok(c) => c,
        Err(e) => return failed(format!("cannot start `sh`: {e}")),
    };
    let pid = child.id().map(|p| p as i32).unwrap_or(0);
    let stderr = child.stderr.take().map(|pipe| tokio::spawn(copy_stderr(pipe, err)));
    running.lock().unwrap().insert(pid);
    if let Some(r) = &processes {
        let _ = r.register(pid);
        // Recorded (or it could not be, as before after the wait): the shell may go on.
        if let Some(mut go) = child.stdin.take() {
            use tokio::io::AsyncWriteExt;
            let _ = go.write_all(b"\n").await;
        }
    }
    let status = match spec.timeout {
        Some(t) => tokio::time::timeout(t, child.wait()).await.ok(),
        None => Some(child.wait().await),
    };
    let outcome = match status {
        None => {
            kill_group(pid, libc::SIGKILL);
            let _ = child.wait().await;
            Outcome::TimedOut
        }
        Some(s) => exit_outcome(s),
    };
    // Reap anything the job left running in its group.
    kill_group(pid, libc::SIGKILL);
    running.lock().unwrap().remove(&pid);
    let outcome = with_lost_stderr(outcome, stderr).await;
    if let Some(r) = &processes {
        r.unregister(pid);
    }
    outcome
}

/// The `sh` running `script` for `spec` in its own process group, stdout into `out`,
/// stderr piped (for [`copy_stderr`]); a script too long for one argument is run from a
/// file in the staging folder. `registered`: the script first waits for the go-ahead line.
fn shell_command(
    spec: &JobSpec,
    script: String,
    out: File,
    registered: bool,
) -> Result<tokio::process::Command, Outcome> {
    // `sh` from hangar's PATH, found once (the search is an `execve` a PATH entry before
    // it, eight a job on a machine with a long PATH); from the job's own PATH when it sets one.
    let sets_path = spec.env.iter().any(|(k, _)| k == "PATH");
    let mut cmd = tokio::process::Command::new(if sets_path { Path::new("sh") } else { shell() });
    cmd.arg0("sh");
    // One plain command: the shell becomes it (one process fewer a job).
    let script = super::exec_form::exec_form(&script).unwrap_or(script);
    // With a registry, the shell first waits until hangar has recorded its group (or
    // hangar is gone): a kill between spawn and record leaves no unrecorded job.
    let script = if registered { format!("{REGISTERED_GUARD}\n{script}") } else { script };
    if script.len() > INLINE_SCRIPT_MAX {
        let path = spec.staging.join(".hangar-script.sh");
        if let Err(e) = std::fs::write(&path, &script) {
            return Err(failed(format!("cannot write the job script: {e}")));
        }
        cmd.arg(path);
    } else {
        cmd.arg("-c").arg(&script);
    }
    cmd.current_dir(&spec.workspace)
        .envs(spec.env.iter().map(|(k, v)| (k, v)))
        .env("HANGAR_JOB", &spec.id)
        .env("HANGAR_STAGE", &spec.stage)
        // The go-ahead line, when there is a registry; the script's own stdin is /dev/null.
        .stdin(if registered { std::process::Stdio::piped() } else { std::process::Stdio::null() })
        .stdout(out)
        .stderr(std::process::Stdio::piped())
        .process_group(0);
    Ok(cmd)
}

/// The `sh` the first directory of hangar's PATH holding one has, else plain `sh` (a PATH
/// search at every spawn, as before).
fn shell() -> &'static Path {
    static SH: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    SH.get_or_init(|| {
        use std::os::unix::fs::PermissionsExt;
        let path = std::env::var_os("PATH").unwrap_or_default();
        std::env::split_paths(&path)
            .filter(|d| d.is_absolute())
            .map(|d| d.join("sh"))
            .find(|p| std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0))
            .unwrap_or_else(|| PathBuf::from("sh"))
    })
}

/// The outcome of a shell that ended (or could not be waited for): success, its exit
/// status, or the signal that killed it.
fn exit_outcome(status: std::io::Result<std::process::ExitStatus>) -> Outcome {
    match status {
        Err(e) => failed(format!("waiting for the job failed: {e}")),
        Ok(s) if s.success() => Outcome::Success,
        Ok(s) => {
            use std::os::unix::process::ExitStatusExt;
            match s.signal() {
                Some(sig) => Outcome::Failed { exit_code: None, message: format!("killed by signal {sig}") },
                None => Outcome::Failed {
                    exit_code: s.code(),
                    message: format!("exited with status {}", s.code().unwrap_or(-1)),
                },
            }
        }
    }
}

/// Waits (5 s at most) for the stderr copy; when the log could not be written (a full
/// disk), a failure's message carries what it lost.
async fn with_lost_stderr(outcome: Outcome, stderr: Option<tokio::task::JoinHandle<StderrCopy>>) -> Outcome {
    let lost_tail = match stderr {
        Some(task) => match tokio::time::timeout(std::time::Duration::from_secs(5), task).await {
            Ok(Ok(StderrCopy { tail, log_failed: Some(e) })) => Some((tail, e)),
            _ => None,
        },
        None => None,
    };
    match (outcome, lost_tail) {
        (Outcome::Failed { exit_code, message }, Some((tail, e))) => {
            let tail = super::quoted_tail(&String::from_utf8_lossy(&tail), usize::MAX);
            let message = format!("{message} (its stderr log could not be written: {e})\n{tail}");
            Outcome::Failed { exit_code, message }
        }
        (o, _) => o,
    }
}

/// The first line of every local shell job: wait for hangar's go-ahead line on stdin,
/// written once this shell's process group is recorded; end of file instead means hangar
/// died first, and the job exits without running anything. Then stdin is /dev/null, as
/// it always was for the script. (It was a poll for the record with `sleep 0.01`: most
/// jobs lost 10 ms and a `sleep` process to it, a third of a cold run's wall time.)
const REGISTERED_GUARD: &str = r#"IFS= read -r _hangar_go || exit 137; unset _hangar_go; exec </dev/null"#;

/// Bytes of a job's stderr kept in memory, for when its log cannot be written.
const STDERR_TAIL_BYTES: usize = 2048;

struct StderrCopy {
    tail: Vec<u8>,
    log_failed: Option<std::io::Error>,
}

/// Copies a job's stderr into its log, keeping the last bytes in memory.
async fn copy_stderr(mut pipe: tokio::process::ChildStderr, mut log: File) -> StderrCopy {
    use tokio::io::AsyncReadExt;
    let mut tail: Vec<u8> = Vec::new();
    let mut log_failed = None;
    let mut buf = vec![0u8; 8192];
    while let Ok(n) = pipe.read(&mut buf).await {
        if n == 0 {
            break;
        }
        if log_failed.is_none() {
            if let Err(e) = log.write_all(&buf[..n]) {
                log_failed = Some(e);
            }
        }
        tail.extend_from_slice(&buf[..n]);
        if tail.len() > STDERR_TAIL_BYTES {
            tail.drain(..tail.len() - STDERR_TAIL_BYTES);
        }
    }
    StderrCopy { tail, log_failed }
}

fn run_builtin(registry: &Registry, spec: &JobSpec, kind: &str, with: &serde_json::Value, cancel: Cancel) -> Outcome {
    let Some(b) = registry.get(kind) else { return failed(format!("unknown built-in kind `{kind}`")) };
    let mut log = match File::create(&spec.log_out) {
        Ok(f) => f,
        Err(e) => return failed(format!("cannot create the job's log file: {e}")),
    };
    let _ = File::create(&spec.log_err);
    let mut ctx = BuiltinCtx {
        job: &spec.id,
        workspace: &spec.workspace,
        with,
        deps: &spec.deps,
        outs: spec.outs.iter().map(|o| (o.clone(), spec.staged(o))).collect(),
        log: &mut log,
        env: &spec.env,
        timeout: spec.timeout,
        cancel: cancel.clone(),
    };
    match b.run(&mut ctx) {
        Ok(()) => Outcome::Success,
        Err(_) if cancel.is_cancelled() => Outcome::Cancelled,
        Err(e) => {
            if let Ok(mut f) = std::fs::OpenOptions::new().append(true).open(&spec.log_err) {
                let _ = writeln!(f, "{e}");
            }
            Outcome::Failed { exit_code: Some(1), message: e.to_string() }
        }
    }
}

impl Executor for LocalExecutor {
    fn name(&self) -> &'static str {
        "local"
    }

    fn prepare(&self) {
        if let Some(p) = &self.processes {
            self.watchdog.call_once(|| p.start_watchdog());
        }
    }

    fn execute(&self, spec: Arc<JobSpec>) -> BoxFuture<Attempt> {
        let running = self.running.clone();
        let registry = self.registry.clone();
        let host = self.host.clone();
        let processes = self.processes.clone();
        let (cancel, killed) = (self.cancel.clone(), self.killed.clone());
        Box::pin(async move {
            let outcome = match spec.action.clone() {
                JobAction::Shell { script } => run_shell(spec, script, running, processes).await,
                JobAction::Builtin { kind, with } => {
                    let timeout = spec.timeout;
                    let c = cancel.clone();
                    let mut task = tokio::task::spawn_blocking(move || run_builtin(&registry, &spec, &kind, &with, c));
                    let panicked = |e: tokio::task::JoinError| failed(format!("the built-in panicked: {e}"));
                    let limit = async {
                        match timeout {
                            Some(t) => tokio::time::sleep(t).await,
                            None => std::future::pending().await,
                        }
                    };
                    // A built-in runs on a thread that cannot be killed: on timeout, or when
                    // it does not notice a cancel within the grace, its staging output is
                    // abandoned and the thread finishes on its own.
                    tokio::select! {
                        r = &mut task => r.unwrap_or_else(panicked),
                        _ = limit => Outcome::TimedOut,
                        _ = set(&cancel) => {
                            tokio::select! {
                                r = &mut task => r.unwrap_or_else(panicked),
                                _ = tokio::time::sleep(BUILTIN_GRACE) => Outcome::Cancelled,
                                _ = set(&killed) => Outcome::Cancelled,
                            }
                        }
                    }
                }
            };
            Attempt { outcome, host, executor_id: None }
        })
    }

    fn cancel_all(&self) {
        self.cancel.cancel();
        for pid in self.running.lock().unwrap().iter() {
            kill_group(*pid, libc::SIGTERM);
        }
    }

    fn kill_all(&self) {
        self.cancel.cancel();
        self.killed.cancel();
        for pid in self.running.lock().unwrap().iter() {
            kill_group(*pid, libc::SIGKILL);
        }
    }
}
