//! What the Slurm executor asks of the cluster outside a submission: the preflight (client
//! commands, partition, `MaxArraySize`), task states (`squeue`, `sacct`), a job id by name,
//! and the parsers of those commands' output.

use super::*;

/// Whether `prog` is an executable on PATH.
pub fn on_path(prog: &str) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::env::var_os("PATH").is_some_and(|p| {
        std::env::split_paths(&p)
            .any(|d| std::fs::metadata(d.join(prog)).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0))
    })
}

/// Why a Slurm run cannot start ([`preflight`]); each message is the whole text for the user.
#[derive(Debug, thiserror::Error)]
pub enum PreflightError {
    #[error(
        "`{0}` is not on PATH: the Slurm executor needs Slurm's client commands \
         (install slurm-client, or load your cluster's slurm module)"
    )]
    NotOnPath(&'static str),
    #[error("cannot run `scontrol show partition {partition}`: {source}")]
    Scontrol { partition: String, source: std::io::Error },
    /// `known` is what `sinfo` lists (empty when it says nothing).
    #[error(
        "Slurm partition `{partition}` does not exist{}",
        if known.is_empty() { String::new() } else { format!(" (partitions: {})", known.join(", ")) }
    )]
    NoPartition { partition: String, known: Vec<String> },
    /// `scontrol` failed otherwise; `output` is what it printed, trimmed.
    #[error("cannot ask Slurm about partition `{partition}`: {output}")]
    Partition { partition: String, output: String },
}

/// Checks before a run: the client commands exist, the controller answers, and the
/// partition (if one is given) exists; reads the cluster's `MaxArraySize` into `cfg`.
pub fn preflight(cfg: &mut SlurmConfig) -> Result<(), PreflightError> {
    for prog in ["sbatch", "squeue", "scancel"] {
        if !on_path(prog) {
            return Err(PreflightError::NotOnPath(prog));
        }
    }
    if let Some(p) = &cfg.partition {
        let out = std::process::Command::new("scontrol")
            .args(["show", "partition", p])
            .output()
            .map_err(|source| PreflightError::Scontrol { partition: p.clone(), source })?;
        if !out.status.success() {
            let err = String::from_utf8_lossy(&out.stderr);
            let text = format!("{}{err}", String::from_utf8_lossy(&out.stdout));
            if text.contains("not found") {
                let known = std::process::Command::new("sinfo")
                    .args(["-h", "-o", "%R"])
                    .output()
                    .map(|o| String::from_utf8_lossy(&o.stdout).split_whitespace().map(str::to_string).collect())
                    .unwrap_or_default();
                return Err(PreflightError::NoPartition { partition: p.clone(), known });
            }
            return Err(PreflightError::Partition { partition: p.clone(), output: text.trim().to_string() });
        }
    }
    if let Ok(out) = std::process::Command::new("scontrol").args(["show", "config"]).output() {
        if let Some(n) = max_array_size(&String::from_utf8_lossy(&out.stdout)) {
            cfg.max_array_size = n;
        }
    }
    Ok(())
}

/// `MaxArraySize = N` in `scontrol show config` output.
pub fn max_array_size(config: &str) -> Option<u32> {
    config.lines().find_map(|l| {
        let (k, v) = l.split_once('=')?;
        (k.trim() == "MaxArraySize").then(|| v.trim().parse().ok())?
    })
}

/// Base ids per `squeue`/`sacct` call: command lines stay far below the kernel's limits.
pub(super) const IDS_PER_CALL: usize = 1000;

/// The `squeue -r` states of the arrays (and jobs) `ids` belong to: task id -> (state,
/// node); `None` when Slurm could not be asked. Tasks Slurm has forgotten are absent.
pub fn task_states(ids: &[String]) -> Option<HashMap<String, (String, String)>> {
    let mut all = HashMap::new();
    for chunk in accounting::distinct_bases(ids).chunks(IDS_PER_CALL) {
        let o = std::process::Command::new("squeue").args(squeue_args(chunk)).output().ok()?;
        let err = String::from_utf8_lossy(&o.stderr);
        if !o.status.success() && !err.contains("Invalid job id") {
            return None;
        }
        all.extend(parse_states(&String::from_utf8_lossy(&o.stdout)));
    }
    Some(all)
}

/// `squeue` asked for every task of the arrays (and jobs) `bases`: `id|state|node` lines.
pub(super) fn squeue_args(bases: &[String]) -> Vec<String> {
    let jobs = format!("--jobs={}", bases.join(","));
    ["-r", "-h", "--states=all", "-o", "%i|%T|%N", &jobs].map(String::from).to_vec()
}

/// Whether a `squeue`/`sacct` state word is pending or running (not a final state).
pub(super) fn is_active(state: &str) -> bool {
    !matches!(classify(state), SlurmState::Done(_))
}

/// The array (or job) id Slurm gave the submission named `name`: `squeue`, then `sacct`.
/// `Ok(None)`: neither knows it (it was never submitted); `Err`: Slurm could not be asked.
pub fn lookup_name(name: &str) -> Result<Option<String>, String> {
    let first_id = |out: &[u8]| {
        String::from_utf8_lossy(out)
            .lines()
            .map(|l| accounting::base_id(l.trim()).to_string())
            .find(|l| !l.is_empty() && l.chars().all(|c| c.is_ascii_digit()))
    };
    let name_arg = format!("--name={name}");
    let q = std::process::Command::new("squeue")
        .args(["-h", "--states=all", &name_arg, "-o", "%F"])
        .output()
        .map_err(|e| format!("cannot run squeue: {e}"))?;
    if !q.status.success() {
        return Err(format!("squeue failed: {}", String::from_utf8_lossy(&q.stderr).trim()));
    }
    if let Some(id) = first_id(&q.stdout) {
        return Ok(Some(id));
    }
    let a = std::process::Command::new("sacct")
        .args(["-n", "-X", "-P", "--starttime=now-30days", &name_arg, "-o", "JobID"])
        .output()
        .map_err(|e| format!("cannot run sacct: {e}"))?;
    if !a.status.success() {
        let err = String::from_utf8_lossy(&a.stderr);
        // Without accounting, squeue's answer (MinJobAge) is all there is.
        if err.contains("accounting storage is disabled") {
            return Ok(None);
        }
        return Err(format!("sacct failed: {}", err.trim()));
    }
    Ok(first_id(&a.stdout))
}

/// Parses `squeue -h -o '%i|%T|%N'` (or `sacct -n -P -o JobID,State`) lines.
pub fn parse_states(text: &str) -> HashMap<String, (String, String)> {
    let mut m = HashMap::new();
    for line in text.lines() {
        let mut f = line.split('|');
        let (Some(id), Some(state)) = (f.next(), f.next()) else { continue };
        let id = id.trim();
        if id.is_empty() || id.contains('.') {
            continue; // job steps (sacct without -X)
        }
        m.insert(id.to_string(), (state.trim().to_string(), f.next().unwrap_or("").trim().to_string()));
    }
    m
}

/// The job id in `sbatch --parsable` output (`id` or `id;cluster`).
pub fn parse_job_id(stdout: &str) -> Option<String> {
    let line = stdout.lines().map(str::trim).find(|l| !l.is_empty())?;
    let id = line.split(';').next()?.trim();
    (!id.is_empty() && id.chars().all(|c| c.is_ascii_digit() || c == '_')).then(|| id.to_string())
}
