//! The local executor: shell jobs in their own process group (killed as a group on timeout
//! or cancel), a plain command started directly, any other script by `sh`
//! (`plain_command`); built-in kinds on tokio's blocking threads.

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
    let (out, mut err) = match (File::create(&spec.log_out), File::create(&spec.log_err)) {
        (Ok(o), Ok(e)) => (o, e),
        (Err(e), _) | (_, Err(e)) => return failed(format!("cannot create the job's log files: {e}")),
    };
    let token = processes.as_ref().map(|_| ProcessRegistry::token());
    // Without any PATH the shell's own default path applies: left to the shell.
    let has_path = job_var(&spec, "PATH").is_some();
    let plain = super::plain_command::plain_command(&script).filter(|_| has_path);
    let mut cmd = match &plain {
        Some(p) => match program_command(&spec, p, out, &mut err, token) {
            Ok(cmd) => cmd,
            Err(outcome) => return outcome,
        },
        None => match shell_command(&spec, script.clone(), out, token) {
            Ok(cmd) => cmd,
            Err(outcome) => return outcome,
        },
    };
    let spawned = match cmd.spawn() {
        // A program the kernel will not start as it is (a script without `#!`, which `sh`
        // runs itself; arguments over the kernel's limits): the shell runs the script.
        Err(e) if plain.is_some() && matches!(e.raw_os_error(), Some(libc::ENOEXEC | libc::E2BIG)) => {
            let script = super::plain_command::exec_form(&script).unwrap_or(script);
            match File::create(&spec.log_out) {
                Ok(out) => match shell_command(&spec, script, out, token) {
                    Ok(mut cmd) => cmd.spawn().map_err(|e| ("sh".to_string(), e)),
                    Err(outcome) => return outcome,
                },
                Err(e) => return failed(format!("cannot create the job's log file: {e}")),
            }
        }
        Err(e) => Err((plain.as_ref().map_or("sh".to_string(), |p| p.argv[0].clone()), e)),
        Ok(c) => Ok(c),
    };
    let mut child = match spawned {
        Ok(c) => c,
        Err((program, e)) => return failed(format!("cannot start `{program}`: {e}")),
    };
    let pid = child.id().map(|p| p as i32).unwrap_or(0);
    let stderr = child.stderr.take().map(|pipe| tokio::spawn(copy_stderr(pipe, err)));
    running.lock().unwrap().insert(pid);
    if let Some(r) = &processes {
        // A job this record misses (hangar killed in between) carries the run's token,
        // by which the watchdog and the next lock holder find it (`cache::orphans`).
        let _ = r.register(pid);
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

/// What every job's process gets besides the stage's `env:`: its id and stage, and the
/// run's token when there is a registry.
fn job_env(cmd: &mut tokio::process::Command, spec: &JobSpec, token: Option<&str>) {
    cmd.envs(spec.env.iter().map(|(k, v)| (k, v))).env("HANGAR_JOB", &spec.id).env("HANGAR_STAGE", &spec.stage);
    if let Some(t) = token {
        cmd.env(crate::cache::orphans::TOKEN_VAR, t);
    }
}

/// The `sh` running `script` for `spec` in its own process group, stdout into `out`,
/// stderr piped (for [`copy_stderr`]); a script too long for one argument is run from a
/// file in the staging folder.
fn shell_command(
    spec: &JobSpec,
    script: String,
    out: File,
    token: Option<&str>,
) -> Result<tokio::process::Command, Outcome> {
    // `sh` from hangar's PATH, found once (the search is an `execve` a PATH entry before
    // it, eight a job on a machine with a long PATH); from the job's own PATH when it sets one.
    let sets_path = spec.env.iter().any(|(k, _)| k == "PATH");
    let mut cmd = tokio::process::Command::new(if sets_path { Path::new("sh") } else { shell() });
    cmd.arg0("sh");
    if script.len() > INLINE_SCRIPT_MAX {
        let path = spec.staging.join(".hangar-script.sh");
        if let Err(e) = std::fs::write(&path, &script) {
            return Err(failed(format!("cannot write the job script: {e}")));
        }
        cmd.arg(path);
    } else {
        cmd.arg("-c").arg(&script);
    }
    cmd.current_dir(&spec.workspace);
    job_env(&mut cmd, spec, token);
    cmd.stdin(std::process::Stdio::null()).stdout(out).stderr(std::process::Stdio::piped()).process_group(0);
    Ok(cmd)
}

/// The program of the plain command `p` started as `sh` would start it (`exec` after its
/// redirections): in its own process group, found along PATH, its redirections opened in
/// order from the workspace, stdout into `out` and stderr piped unless redirected, `PWD`
/// set as `sh` sets it. A target that cannot be opened, or a program not found, fails the
/// job with the shell's status and message (also written to the job's stderr log).
fn program_command(
    spec: &JobSpec,
    p: &super::plain_command::PlainCommand,
    out: File,
    err: &mut File,
    token: Option<&str>,
) -> Result<tokio::process::Command, Outcome> {
    let mut refuse = |status: i32, message: String| {
        let _ = writeln!(err, "hangar: {message}");
        Outcome::Failed { exit_code: Some(status), message: format!("{message} (exit status {status})") }
    };
    let path_var = job_var(spec, "PATH").unwrap_or_default();
    let (mut stdin, mut stdout, mut stderr) = (None, Some(out), None);
    for r in &p.redirections {
        let path = spec.workspace.join(&r.path);
        let mut o = std::fs::OpenOptions::new();
        if r.fd == 0 {
            o.read(true);
        } else {
            o.write(true).create(true).append(r.append).truncate(!r.append);
        }
        let file = o.open(&path).map_err(|e| {
            let what = if r.fd == 0 { "open" } else { "create" };
            refuse(2, format!("cannot {what} `{}`: {}", r.path, os_reason(&e)))
        })?;
        match r.fd {
            0 => stdin = Some(file),
            1 => stdout = Some(file),
            _ => stderr = Some(file),
        }
    }
    // After the redirections, as `sh` opens them before it looks the command up.
    let program = find_program(&p.argv[0], &path_var, &spec.workspace).map_err(|(s, m)| refuse(s, m))?;
    let mut cmd = tokio::process::Command::new(program);
    cmd.arg0(&p.argv[0]).args(&p.argv[1..]).current_dir(&spec.workspace);
    job_env(&mut cmd, spec, token);
    cmd.env("PWD", shell_pwd(&spec.workspace, job_var(spec, "PWD")));
    cmd.stdin(stdin.map_or_else(std::process::Stdio::null, Into::into))
        .stdout(stdout.map_or_else(std::process::Stdio::null, Into::into))
        .stderr(stderr.map_or_else(std::process::Stdio::piped, Into::into))
        .process_group(0);
    Ok(cmd)
}

/// The job's variable `name`: its stage's `env:` value, else hangar's own.
fn job_var(spec: &JobSpec, name: &str) -> Option<std::ffi::OsString> {
    match spec.env.iter().rev().find(|(k, _)| k == name) {
        Some((_, v)) => Some(v.into()),
        None => std::env::var_os(name),
    }
}

/// An I/O error as the shell words it: its reason, without Rust's `(os error N)`.
fn os_reason(e: &std::io::Error) -> String {
    let text = e.to_string();
    match text.find(" (os error ") {
        Some(i) => text[..i].to_string(),
        None => text,
    }
}

/// The program `word` names, as `sh` finds it: a word with a `/` is a path from the
/// workspace (the job's working directory), any other the first executable file of that
/// name along `path_var` (an empty entry is the working directory). Found programs are
/// remembered for the process's life, as a shell's hash table remembers them. Not found:
/// the shell's status 127 (126 when only a file that cannot be executed has the name).
fn find_program(word: &str, path_var: &std::ffi::OsStr, workspace: &Path) -> Result<PathBuf, (i32, String)> {
    use std::os::unix::fs::PermissionsExt;
    let executable = |p: &Path| std::fs::metadata(p).map(|m| m.is_file() && m.permissions().mode() & 0o111 != 0);
    if word.contains('/') {
        let path = workspace.join(word);
        return match executable(&path) {
            Ok(true) => Ok(path),
            Ok(false) => Err((126, format!("`{word}`: permission denied"))),
            Err(_) => Err((127, format!("`{word}`: not found"))),
        };
    }
    type Found = Mutex<std::collections::HashMap<(String, std::ffi::OsString, PathBuf), PathBuf>>;
    static FOUND: std::sync::OnceLock<Found> = std::sync::OnceLock::new();
    let key = (word.to_string(), path_var.to_os_string(), workspace.to_path_buf());
    if let Some(p) = FOUND.get_or_init(Default::default).lock().unwrap().get(&key) {
        return Ok(p.clone());
    }
    let mut denied = false;
    for dir in std::env::split_paths(path_var) {
        let candidate = workspace.join(dir).join(word);
        match executable(&candidate) {
            Ok(true) => {
                FOUND.get_or_init(Default::default).lock().unwrap().insert(key, candidate.clone());
                return Ok(candidate);
            }
            Ok(false) => denied = true,
            Err(_) => {}
        }
    }
    Err(if denied {
        (126, format!("`{word}`: permission denied"))
    } else {
        (127, format!("`{word}`: not found (searched PATH)"))
    })
}

/// `PWD` as `sh` sets it for what it runs: the inherited value when it names the working
/// directory (the same file), else the directory's physical path (remembered per value).
fn shell_pwd(workspace: &Path, inherited: Option<std::ffi::OsString>) -> std::ffi::OsString {
    use std::os::unix::fs::MetadataExt;
    type Pwds = Mutex<std::collections::HashMap<(PathBuf, Option<std::ffi::OsString>), std::ffi::OsString>>;
    static PWDS: std::sync::OnceLock<Pwds> = std::sync::OnceLock::new();
    let key = (workspace.to_path_buf(), inherited.clone());
    if let Some(p) = PWDS.get_or_init(Default::default).lock().unwrap().get(&key) {
        return p.clone();
    }
    let same = |a: &Path| {
        let (Ok(x), Ok(y)) = (std::fs::metadata(a), std::fs::metadata(workspace)) else { return false };
        (x.dev(), x.ino()) == (y.dev(), y.ino())
    };
    let pwd = match inherited {
        Some(p) if Path::new(&p).is_absolute() && same(Path::new(&p)) => p,
        _ => std::fs::canonicalize(workspace).unwrap_or_else(|_| workspace.to_path_buf()).into_os_string(),
    };
    PWDS.get_or_init(Default::default).lock().unwrap().insert(key, pwd.clone());
    pwd
}

/// The `sh` the first directory of hangar's PATH holding one has, else plain `sh` (a PATH
/// search at every spawn, as before).
pub(crate) fn shell() -> &'static Path {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs `script` as a job of a workspace `ws` (no registry): its outcome's exit code.
    fn run_job(ws: &Path, script: &str) -> Option<i32> {
        let logs = ws.join(".logs");
        std::fs::create_dir_all(&logs).unwrap();
        let spec = Arc::new(JobSpec {
            id: "j".into(),
            stage: "s".into(),
            action: JobAction::Shell { script: script.into() },
            workspace: ws.to_path_buf(),
            staging: logs.clone(),
            outs: vec![],
            deps: Arc::new(vec![]),
            env: vec![("FROM_THE_STAGE".into(), "1".into())],
            log_out: logs.join("out"),
            log_err: logs.join("err"),
            timeout: None,
            resources: Default::default(),
            python_env: None,
            key: String::new(),
        });
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        match rt.block_on(run_shell(spec, script.into(), Default::default(), None)) {
            Outcome::Success => Some(0),
            Outcome::Failed { exit_code, .. } => exit_code,
            other => panic!("{script:?}: {other:?}"),
        }
    }

    /// A job's files, its stdout log and its environment as a set (`env`'s order is the
    /// shell's or the spawner's), after `script` ran by `run` in a fresh copy of one
    /// workspace.
    fn outcome(script: &str, run: impl Fn(&Path, &str) -> Option<i32>) -> (Option<i32>, Vec<(String, String)>) {
        use std::os::unix::fs::PermissionsExt;
        let d = tempfile::tempdir().unwrap();
        let ws = d.path();
        std::fs::write(ws.join("in.txt"), "abc\n").unwrap();
        std::fs::write(ws.join("no-shebang"), "echo from a script without a shebang\n").unwrap();
        std::fs::set_permissions(ws.join("no-shebang"), std::fs::Permissions::from_mode(0o755)).unwrap();
        std::fs::write(ws.join("not-executable"), "#!/bin/sh\necho x\n").unwrap();
        let code = run(ws, script);
        let mut files = vec![];
        for name in ["out.txt", "err.txt", "env.txt", ".logs/out"] {
            if let Ok(mut text) = std::fs::read_to_string(ws.join(name)) {
                if name == "env.txt" {
                    // Each run has a workspace of its own.
                    let text_here = text.replace(&*ws.canonicalize().unwrap().to_string_lossy(), "<ws>");
                    let mut lines: Vec<&str> = text_here.lines().collect();
                    lines.sort();
                    text = lines.join("\n");
                }
                files.push((name.to_string(), text));
            }
        }
        (code, files)
    }

    /// What `sh -c script` does in the same workspace, with the environment a job gets.
    fn under_sh(ws: &Path, script: &str) -> Option<i32> {
        std::fs::create_dir_all(ws.join(".logs")).unwrap();
        let out = std::fs::File::create(ws.join(".logs/out")).unwrap();
        let status = std::process::Command::new("sh")
            .arg("-c")
            .arg(script)
            .current_dir(ws)
            .env("FROM_THE_STAGE", "1")
            .env("HANGAR_JOB", "j")
            .env("HANGAR_STAGE", "s")
            .stdin(std::process::Stdio::null())
            .stdout(out)
            .stderr(std::process::Stdio::null())
            .status()
            .unwrap();
        status.code()
    }

    /// A plain command started without the shell does what `sh` does with the script: the
    /// same status, files, output and environment, also when a redirection cannot be
    /// opened, the program is missing, not executable or a script without `#!`.
    #[test]
    fn a_plain_command_started_directly_behaves_as_under_sh() {
        for script in [
            "tr a-z A-Z < in.txt > out.txt",
            "tr a-z A-Z < in.txt",
            "tr a-z A-Z < missing.txt > out.txt",
            "tr a-z A-Z < in.txt > no/such/dir.txt",
            "cat in.txt missing.txt > out.txt 2> err.txt",
            "cat in.txt >> out.txt > err.txt",
            "no-such-command-here < in.txt > out.txt",
            "./not-executable > out.txt",
            "./no-shebang > out.txt",
            "env > env.txt",
            "HANGAR_REF_0=in.txt # item\ncat \"${HANGAR_REF_0}\" \"${HANGAR_REF_0}\" > out.txt",
        ] {
            assert!(super::super::plain_command::plain_command(script).is_some(), "{script:?} is not a plain command");
            assert_eq!(outcome(script, run_job), outcome(script, under_sh), "{script:?}");
        }
    }
}
