//! Jobs left running by a dead hangar. Every shell job runs in a process group of its
//! own; the executor records the group here (`running/<hangar pid>/<pgid>`, holding the
//! leader's start time) once it has started it, and every job carries the run's token in
//! its environment (`HANGAR_RUN_TOKEN`, also in `running/<hangar pid>/.token`), which
//! finds a job the record missed (hangar killed between the start and the record) and a
//! descendant that left the group. Whoever takes the cache lock next knows that the
//! previous holder is gone, so any group still recorded, and any process carrying its
//! token, is an orphan: it is stopped (SIGTERM, then SIGKILL) before anything is started
//! again, so two processes never write the same staging output.
//!
//! While hangar lives, a watchdog (one `sh` per run, which learns that hangar died, however
//! it died, when the pipe only hangar writes to reaches its end) kills the recorded groups
//! and the processes carrying the token at once; the reaping at the next lock is the
//! fallback. A per-job `PR_SET_PDEATHSIG` would need `fork` for every job (a `pre_exec`
//! closure rules out `posix_spawn`), which cost about 1 ms a job; so would holding a job
//! back until its record is written, which needs a shell (or another program) in front of
//! the job's own.
//!
//! Linux never hands out a pid that is still in use as a process group id, so a recorded
//! group that still exists is the job's; a leader that exists with another start time is
//! a reused pid, and is left alone.

use std::io;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The environment variable every job of a run carries, holding [`ProcessRegistry::token`].
pub const TOKEN_VAR: &str = "HANGAR_RUN_TOKEN";

/// The file of a registry folder holding its owner's token.
const TOKEN_FILE: &str = ".token";

#[derive(Debug, Clone)]
pub struct ProcessRegistry {
    /// `running/`: one folder per hangar process that ran jobs, named by its pid.
    root: PathBuf,
    /// This process's folder.
    dir: PathBuf,
    /// The watchdog, once started (shared by the registry's clones).
    watchdog: std::sync::Arc<std::sync::Mutex<Option<std::process::Child>>>,
}

/// What `/proc/PID/stat` says of a process: its state letter, process group and start
/// time (clock ticks since boot, field 22); `None` when it is gone.
pub struct ProcStat {
    pub state: char,
    pub pgrp: i32,
    pub start_time: u64,
}

impl ProcStat {
    pub fn read(pid: i32) -> Option<ProcStat> {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
        // The command name (field 2) is in parentheses and may hold spaces.
        let fields: Vec<&str> = stat[stat.rfind(')')? + 2..].split(' ').collect();
        Some(ProcStat {
            state: fields.first()?.chars().next()?,
            pgrp: fields.get(2)?.parse().ok()?,
            start_time: fields.get(19)?.parse().ok()?,
        })
    }

    /// Runs (or sleeps): neither gone nor a zombie waiting to be reaped.
    pub fn running(pid: i32) -> bool {
        ProcStat::read(pid).is_some_and(|s| s.state != 'Z')
    }
}

fn start_time(pid: i32) -> Option<u64> {
    ProcStat::read(pid).map(|s| s.start_time)
}

fn group_exists(pgid: i32) -> bool {
    // SAFETY: signal 0 only checks for existence; a negative pid addresses the group.
    unsafe { libc::kill(-pgid, 0) == 0 }
}

/// Whether a member of group `pgid` still runs (zombies, which wait only for their new
/// parent to reap them, do not count).
fn group_alive(pgid: i32) -> bool {
    if !group_exists(pgid) {
        return false;
    }
    let Ok(procs) = std::fs::read_dir("/proc") else { return true };
    procs
        .flatten()
        .filter_map(|p| p.file_name().to_str().and_then(|s| s.parse::<i32>().ok()))
        .any(|pid| ProcStat::read(pid).is_some_and(|s| s.pgrp == pgid && s.state != 'Z'))
}

/// SIGTERM to `target` (a pid, or a process group as `-pgid`), then SIGKILL if `alive`
/// still holds 2 s later, then up to `after_kill` for it to end.
fn terminate(target: i32, alive: impl Fn() -> bool, after_kill: Duration) {
    let gone_within = |limit: Duration| {
        let t = Instant::now();
        while alive() {
            if t.elapsed() > limit {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        true
    };
    // SAFETY: plain syscalls on a process or group this cache recorded, or that carries a
    // dead holder's token.
    unsafe { libc::kill(target, libc::SIGTERM) };
    if !gone_within(Duration::from_secs(2)) {
        // SAFETY: as above.
        unsafe { libc::kill(target, libc::SIGKILL) };
        gone_within(after_kill);
    }
}

/// SIGTERM to group `pgid`, then SIGKILL if it has not ended within 2 s.
fn stop_group(pgid: i32) {
    terminate(-pgid, || group_alive(pgid), Duration::from_secs(5));
}

/// The processes whose environment holds `token` as [`TOKEN_VAR`] (the jobs of the run it
/// names and what they started), each with its process group. A group one of them leads
/// (a job, or a descendant that made a group of its own) is the run's to stop; one in
/// another's group is stopped alone: that group may not be the run's.
fn carrying(token: &str) -> Vec<(i32, i32)> {
    let wanted = format!("{TOKEN_VAR}={token}");
    let mut found = Vec::new();
    let Ok(procs) = std::fs::read_dir("/proc") else { return found };
    for pid in procs.flatten().filter_map(|p| p.file_name().to_str().and_then(|s| s.parse::<i32>().ok())) {
        let Ok(env) = std::fs::read(format!("/proc/{pid}/environ")) else { continue };
        if env.split(|b| *b == 0).any(|v| v == wanted.as_bytes()) {
            if let Some(s) = ProcStat::read(pid).filter(|s| s.state != 'Z') {
                found.push((pid, s.pgrp));
            }
        }
    }
    found
}

/// SIGTERM to process `pid`, then SIGKILL if it still runs 2 s later.
fn stop_process(pid: i32) {
    terminate(pid, || ProcStat::running(pid), Duration::ZERO);
}

impl ProcessRegistry {
    pub fn new(cache_dir: &Path) -> ProcessRegistry {
        let root = cache_dir.join("running");
        let dir = root.join(std::process::id().to_string());
        ProcessRegistry { root, dir, watchdog: Default::default() }
    }

    /// This process's folder of recorded groups.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// This process's token, unique on this machine while it runs: its pid and its start
    /// time (clock ticks since boot), which no later process has with the same pid.
    pub fn token() -> &'static str {
        static TOKEN: std::sync::OnceLock<String> = std::sync::OnceLock::new();
        TOKEN.get_or_init(|| {
            let pid = std::process::id();
            format!("{pid}-{}", start_time(pid as i32).unwrap_or(0))
        })
    }

    /// Writes this process's token into its folder and starts the watchdog: a shell that
    /// reads from a pipe whose other end only this process holds. When this process dies,
    /// however it dies, the kernel closes that end and the shell reads the end of the file:
    /// it then SIGKILLs every group recorded in this process's folder (never another
    /// hangar's) and every process carrying the token. [`ProcessRegistry::close`] writes
    /// `exit` first, and the shell ends without acting.
    ///
    /// Neither a `pre_exec` (a parent-death signal needs one, so `fork` instead of
    /// `posix_spawn`: the page tables of a run of 10^5 jobs copied) nor a word from the
    /// shell before going on (nothing is lost if this process dies before the shell reads:
    /// the end of the file waits in the pipe) is needed. The pipe's end is close-on-exec,
    /// so no job holds it open.
    pub fn start_watchdog(&self) {
        use std::os::unix::process::CommandExt;
        // Ctrl-C in the terminal, or a SIGTERM to the whole group, reaches the watchdog
        // too: it ignores them and waits for hangar's end, which hangar decides.
        const SCRIPT: &str = r#"dir=$1 token=$2
trap '' INT HUP QUIT TERM
while read -r word; do [ "$word" = exit ] && exit 0; done
for f in "$dir"/*; do [ -f "$f" ] && kill -9 "-${f##*/}" 2>/dev/null; done
grep -lzx "HANGAR_RUN_TOKEN=$token" /proc/[0-9]*/environ 2>/dev/null | while read -r e; do
  p=${e#/proc/}; p=${p%/environ}; kill -9 "-$p" 2>/dev/null || kill -9 "$p" 2>/dev/null
done
rm -rf "$dir""#;
        let _ = std::fs::create_dir_all(&self.dir);
        let _ = hangar_util::atomic::replace_with(&self.dir.join(TOKEN_FILE), "reg", |tmp| {
            std::fs::write(tmp, ProcessRegistry::token())
        });
        let mut cmd = std::process::Command::new(crate::exec::local::shell());
        cmd.arg0("sh");
        cmd.arg("-c").arg(SCRIPT).arg("hangar-watchdog").arg(&self.dir).arg(ProcessRegistry::token());
        cmd.stdin(std::process::Stdio::piped()).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
        // Without it, the next lock holder still stops the orphans.
        let Ok(child) = cmd.spawn() else { return };
        *self.watchdog.lock().unwrap_or_else(|e| e.into_inner()) = Some(child);
    }

    /// Ends the watchdog (waited for: no process of the run's is left touching the cache
    /// when hangar exits) and removes this process's folder, once every job it ran has
    /// ended. A group still recorded keeps both (the watchdog then acts at this process's end).
    pub fn close(&self) {
        let recorded = std::fs::read_dir(&self.dir)
            .map(|d| d.flatten().any(|e| e.file_name().to_str().is_some_and(|n| n.parse::<i32>().is_ok())))
            .unwrap_or(false);
        if recorded {
            return;
        }
        if let Some(mut child) = self.watchdog.lock().unwrap_or_else(|e| e.into_inner()).take() {
            // The word, then the end of the file (the pipe's end dropped): it exits.
            if let Some(mut pipe) = child.stdin.take() {
                let _ = std::io::Write::write_all(&mut pipe, b"exit\n");
            }
            let _ = child.wait();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }

    /// Records the process group `pgid` (whose leader is `pgid`) as running, with the
    /// leader's start time; written whole, so a reaper never reads half a record.
    pub fn register(&self, pgid: i32) -> io::Result<()> {
        let t = start_time(pgid).map(|t| t.to_string()).unwrap_or_default();
        let write = || {
            hangar_util::atomic::replace_with(&self.dir.join(pgid.to_string()), "reg", |tmp| std::fs::write(tmp, &t))
        };
        // The folder exists from the watchdog's start on; made here only when it does not.
        match write() {
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                std::fs::create_dir_all(&self.dir)?;
                write()
            }
            r => r,
        }
    }

    pub fn unregister(&self, pgid: i32) {
        let _ = std::fs::remove_file(self.dir.join(pgid.to_string()));
    }

    /// Stops every recorded group that still runs; returns the pgids stopped. Called with
    /// the cache lock held, so every folder belongs to a hangar that is gone.
    pub fn reap(&self) -> Vec<i32> {
        let mut stopped = Vec::new();
        let Ok(owners) = std::fs::read_dir(&self.root) else { return stopped };
        for owner in owners.flatten() {
            if owner.path() == self.dir {
                continue;
            }
            let Ok(entries) = std::fs::read_dir(owner.path()) else {
                let _ = std::fs::remove_file(owner.path());
                continue;
            };
            if let Ok(token) = std::fs::read_to_string(owner.path().join(TOKEN_FILE)) {
                let found = carrying(token.trim());
                for &(pid, pgrp) in &found {
                    if pid == pgrp && !stopped.contains(&pid) {
                        stop_group(pid);
                        stopped.push(pid);
                    }
                }
                // Alone in a group not the run's: the process, not its group.
                for &(pid, pgrp) in &found {
                    if pid != pgrp && !stopped.contains(&pgrp) && ProcStat::running(pid) {
                        stop_process(pid);
                        stopped.push(pid);
                    }
                }
            }
            for e in entries.flatten() {
                let path = e.path();
                let pgid = e.file_name().to_str().and_then(|s| s.parse::<i32>().ok()).filter(|p| *p > 1);
                let recorded: Option<u64> = std::fs::read_to_string(&path).ok().and_then(|s| s.trim().parse().ok());
                // Only a group whose leader is the very process recorded (same start
                // time) or gone (the group outlives it, and Linux reuses no pid that is a
                // live group's id) is ours.
                if let (Some(pgid), Some(then)) = (pgid, recorded) {
                    let ours = start_time(pgid).is_none_or(|now| now == then);
                    if ours && group_alive(pgid) && !stopped.contains(&pgid) {
                        stop_group(pgid);
                        stopped.push(pgid);
                    }
                }
                let _ = std::fs::remove_file(&path);
            }
            let _ = std::fs::remove_dir_all(owner.path());
        }
        stopped
    }
}
