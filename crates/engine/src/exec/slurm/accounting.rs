//! What Slurm says finished jobs cost: `sacct` (slurmdbd) when the cluster keeps
//! accounting, else `scontrol show job` (state, exit code and run time of the jobs the
//! controller still remembers; no memory figures). Pure parsers plus the two calls.

use std::collections::HashMap;
use std::process::Command;
use std::time::Duration;

/// One finished job (or array task) as Slurm accounted it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Accounted {
    pub state: String,
    /// `code:signal`, as Slurm prints it.
    pub exit_code: String,
    pub elapsed_s: f64,
    /// Allocated core-seconds (elapsed x cpus): what a cluster charges.
    pub cpu_s: f64,
    /// Peak resident memory over the job's steps (sacct only).
    pub max_rss_bytes: Option<u64>,
}

/// Where the figures came from.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    Sacct,
    /// No accounting database: why, in Slurm's words.
    Scontrol(String),
}

impl Source {
    pub fn describe(&self) -> String {
        match self {
            Source::Sacct => "sacct".into(),
            Source::Scontrol(why) => format!("scontrol (no accounting: {why}; MaxRSS unknown)"),
        }
    }
}

/// Columns asked of `sacct`, in this order.
pub(crate) const SACCT_FORMAT: &str = "JobID,State,ExitCode,ElapsedRaw,CPUTimeRAW,MaxRSS";

/// `sacct -n -P -o SACCT_FORMAT` output -> task id -> figures. The allocation line gives
/// state, exit code and times; its steps (`id.batch`, `id.0`) the memory peak.
pub(crate) fn parse_sacct(text: &str) -> HashMap<String, Accounted> {
    let mut m: HashMap<String, Accounted> = HashMap::new();
    for line in text.lines() {
        let f: Vec<&str> = line.split('|').map(str::trim).collect();
        if f.len() < 6 || f[0].is_empty() {
            continue;
        }
        let (id, step) = match f[0].split_once('.') {
            Some((id, step)) => (id, Some(step)),
            None => (f[0], None),
        };
        let e = m.entry(id.to_string()).or_default();
        if let Some(rss) = parse_rss(f[5]) {
            e.max_rss_bytes = Some(e.max_rss_bytes.map_or(rss, |r| r.max(rss)));
        }
        if step.is_none() {
            e.state = f[1].split_whitespace().next().unwrap_or("").to_string();
            e.exit_code = f[2].to_string();
            e.elapsed_s = f[3].parse().unwrap_or(0.0);
            e.cpu_s = f[4].parse().unwrap_or(0.0);
        }
    }
    m.retain(|_, a| !a.state.is_empty());
    m
}

/// `123456K`, `12M`, `1.5G` (sacct's units are powers of 1024) -> bytes.
pub(crate) fn parse_rss(s: &str) -> Option<u64> {
    let s = s.trim();
    if s.is_empty() {
        return None;
    }
    let (num, mult) = match s.as_bytes()[s.len() - 1] {
        b'K' => (&s[..s.len() - 1], 1u64 << 10),
        b'M' => (&s[..s.len() - 1], 1 << 20),
        b'G' => (&s[..s.len() - 1], 1 << 30),
        b'T' => (&s[..s.len() - 1], 1 << 40),
        _ => (s, 1),
    };
    let v: f64 = num.parse().ok()?;
    Some((v * mult as f64) as u64)
}

/// `[D-]HH:MM:SS` or `MM:SS` -> seconds.
pub(crate) fn parse_duration(s: &str) -> Option<f64> {
    let (days, rest) = match s.split_once('-') {
        Some((d, r)) => (d.parse::<f64>().ok()?, r),
        None => (0.0, s),
    };
    let parts: Vec<f64> = rest.split(':').map(|p| p.parse::<f64>().ok()).collect::<Option<_>>()?;
    let secs = match parts.as_slice() {
        [h, m, s] => h * 3600.0 + m * 60.0 + s,
        [m, s] => m * 60.0 + s,
        [s] => *s,
        _ => return None,
    };
    Some(days * 86400.0 + secs)
}

/// `scontrol -o show job` output (one job per line, `Key=Value` words) -> task id -> figures.
pub(crate) fn parse_scontrol(text: &str) -> HashMap<String, Accounted> {
    let mut m = HashMap::new();
    for line in text.lines() {
        let kv: HashMap<&str, &str> = line.split_whitespace().filter_map(|w| w.split_once('=')).collect();
        let Some(job_id) = kv.get("JobId") else { continue };
        let id = match (kv.get("ArrayJobId"), kv.get("ArrayTaskId")) {
            (Some(a), Some(t)) if t.chars().all(|c| c.is_ascii_digit()) => format!("{a}_{t}"),
            _ => job_id.to_string(),
        };
        let elapsed = kv.get("RunTime").and_then(|t| parse_duration(t)).unwrap_or(0.0);
        let cpus: f64 = kv.get("NumCPUs").and_then(|c| c.parse().ok()).unwrap_or(1.0);
        m.insert(
            id,
            Accounted {
                state: kv.get("JobState").copied().unwrap_or("").to_string(),
                exit_code: kv.get("ExitCode").copied().unwrap_or("").to_string(),
                elapsed_s: elapsed,
                cpu_s: elapsed * cpus,
                max_rss_bytes: None,
            },
        );
    }
    m
}

/// The array job (or job) id of a task id: `123_4` -> `123`.
pub(crate) fn base_id(task: &str) -> &str {
    task.split('_').next().unwrap_or(task)
}

/// The distinct array (or job) ids of task ids `ids`, sorted.
pub(crate) fn distinct_bases(ids: &[String]) -> Vec<String> {
    let mut v: Vec<String> = ids.iter().map(|i| base_id(i).to_string()).collect();
    v.sort();
    v.dedup();
    v
}

/// Figures for `ids` (task ids): from `sacct`, asked again for a few seconds while
/// slurmdbd has not yet heard of every job's end; from `scontrol` when sacct is unusable.
pub fn collect(ids: &[String]) -> (Source, HashMap<String, Accounted>) {
    if ids.is_empty() {
        return (Source::Sacct, HashMap::new());
    }
    let bases = distinct_bases(ids);
    let mut why = String::new();
    for attempt in 0..10 {
        let mut all = HashMap::new();
        let mut ok = true;
        // Bounded command lines: a few hundred arrays per call.
        for chunk in bases.chunks(500) {
            let out = Command::new("sacct")
                .args(["-n", "-P", "-o", SACCT_FORMAT, &format!("--jobs={}", chunk.join(","))])
                .output();
            match out {
                Ok(o) if o.status.success() => all.extend(parse_sacct(&String::from_utf8_lossy(&o.stdout))),
                Ok(o) => {
                    why = String::from_utf8_lossy(&o.stderr).trim().to_string();
                    ok = false;
                }
                Err(e) => {
                    why = format!("cannot run sacct: {e}");
                    ok = false;
                }
            }
        }
        if !ok {
            break;
        }
        let settled = ids
            .iter()
            .all(|id| all.get(id).is_some_and(|a| matches!(super::classify(&a.state), super::SlurmState::Done(_))));
        if settled || attempt == 9 {
            return (Source::Sacct, all);
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    // `scontrol show job` takes one id: ask for every job the controller has, once.
    let wanted: std::collections::HashSet<&String> = ids.iter().collect();
    let mut all = HashMap::new();
    if let Ok(o) = Command::new("scontrol").args(["-o", "show", "job"]).output() {
        all = parse_scontrol(&String::from_utf8_lossy(&o.stdout));
        all.retain(|id, _| wanted.contains(id));
    }
    if why.is_empty() {
        why = "sacct failed".into();
    }
    (Source::Scontrol(why), all)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sacct_lines_merge_steps() {
        let text =
            "298_0|COMPLETED|0:0|2|4||\n298_0.batch|COMPLETED|0:0|2|4|66216K|\n298_0.0|COMPLETED|0:0|1|2|1.5M|\n\
                    298_1|FAILED|3:0|7|7||\n298_1.batch|FAILED|3:0|7|7|1G|\n299|CANCELLED by 0|0:15|0|0||\n";
        let m = parse_sacct(text);
        assert_eq!(m.len(), 3);
        let a = &m["298_0"];
        assert_eq!((a.state.as_str(), a.exit_code.as_str(), a.elapsed_s, a.cpu_s), ("COMPLETED", "0:0", 2.0, 4.0));
        assert_eq!(a.max_rss_bytes, Some(66216 * 1024));
        assert_eq!(m["298_1"].state, "FAILED");
        assert_eq!(m["298_1"].max_rss_bytes, Some(1 << 30));
        assert_eq!(m["299"].state, "CANCELLED");
        assert_eq!(m["299"].max_rss_bytes, None);
    }

    #[test]
    fn units_and_durations() {
        assert_eq!(parse_rss("0"), Some(0));
        assert_eq!(parse_rss("2048K"), Some(2 << 20));
        assert_eq!(parse_rss(""), None);
        assert_eq!(parse_rss("x"), None);
        assert_eq!(parse_duration("00:01:05"), Some(65.0));
        assert_eq!(parse_duration("1-00:00:01"), Some(86401.0));
        assert_eq!(parse_duration("02:03"), Some(123.0));
        assert_eq!(parse_duration("a:b"), None);
    }

    #[test]
    fn scontrol_lines_name_array_tasks() {
        let text = "JobId=301 ArrayJobId=300 ArrayTaskId=1 JobName=x JobState=COMPLETED Reason=None ExitCode=0:0 RunTime=00:00:03 NumCPUs=2\n\
                    JobId=305 JobName=y JobState=FAILED ExitCode=1:0 RunTime=00:01:00 NumCPUs=1\n";
        let m = parse_scontrol(text);
        assert_eq!(m["300_1"].elapsed_s, 3.0);
        assert_eq!(m["300_1"].cpu_s, 6.0);
        assert_eq!(m["305"].state, "FAILED");
        assert_eq!(m["305"].exit_code, "1:0");
        assert_eq!(base_id("300_1"), "300");
        assert_eq!(base_id("305"), "305");
    }
}
