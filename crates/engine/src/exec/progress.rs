//! Progress: one indicatif bar per stage on a terminal, plain log lines otherwise, nothing
//! in `--json` mode. A built-in reports its own steps (epochs, meshes) through
//! [`report_step`]; the bar of its stage shows them with an ETA from the pace so far (a
//! one-job stage would otherwise sit at 0/1 for the whole training).

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::collections::HashMap;
use std::io::IsTerminal;
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

pub(crate) enum Progress {
    Bars { multi: MultiProgress, bars: Vec<ProgressBar>, started: Instant },
    Lines,
    Quiet,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgressMode {
    Auto,
    Quiet,
}

/// Where step reports go: the display of the run in progress (one per process, as the
/// terminal is one), set while its [`Progress`] lives.
type StepSink = Arc<dyn Fn(&str, &str, u64, u64, &str) + Send + Sync>;
static STEP_SINK: RwLock<Option<StepSink>> = RwLock::new(None);

/// Built-in job `job` of stage `stage` has done `done` of its `total` `unit`s (`epoch`,
/// `mesh`). Shown on its stage's bar, or as a line at each tenth on a log; nothing without
/// a display. Cheap enough to call at every step.
pub(crate) fn report_step(stage: &str, job: &str, done: u64, total: u64, unit: &str) {
    if let Some(sink) = STEP_SINK.read().ok().and_then(|s| s.clone()) {
        sink(stage, job, done, total, unit);
    }
}

/// `12m 5s`, `1h 2m`, `40s`: a duration as a person reads an ETA.
pub(crate) fn short_duration(d: Duration) -> String {
    let s = d.as_secs();
    match s {
        0..=59 => format!("{s}s"),
        60..=3599 => format!("{}m {}s", s / 60, s % 60),
        _ => format!("{}h {}m", s / 3600, (s % 3600) / 60),
    }
}

/// Per job: when its first step was reported, and the tenth last printed (log lines).
#[derive(Default)]
struct Pace {
    jobs: HashMap<String, (Instant, u64, u64)>,
}

impl Pace {
    /// `unit done/total, eta T` for `job`, the ETA from its pace since its first report,
    /// and whether a log line is due (a new tenth reached).
    fn describe(&mut self, job: &str, done: u64, total: u64, unit: &str) -> (String, bool) {
        let now = Instant::now();
        let (first, first_done, shown) = self.jobs.entry(job.to_string()).or_insert((now, done, u64::MAX));
        let tenth = (done * 10).checked_div(total).unwrap_or(0);
        let due = *shown != tenth;
        *shown = tenth;
        let paced = done.saturating_sub(*first_done);
        let eta = if paced > 0 && total > done {
            let per = now.duration_since(*first).as_secs_f64() / paced as f64;
            format!(", eta {}", short_duration(Duration::from_secs_f64(per * (total - done) as f64)))
        } else {
            String::new()
        };
        (format!("{unit} {done}/{total}{eta}"), due)
    }
}

impl Progress {
    pub fn new(mode: ProgressMode, stages: &[String]) -> Progress {
        if mode == ProgressMode::Quiet {
            return Progress::Quiet;
        }
        let pace = Mutex::new(Pace::default());
        if !std::io::stderr().is_terminal() {
            let sink: StepSink = Arc::new(move |_stage, job, done, total, unit| {
                let (line, due) = pace.lock().unwrap_or_else(|e| e.into_inner()).describe(job, done, total, unit);
                if due {
                    hangar_util::errln!("[{}] {line}", hangar_util::text::terminal_safe(job));
                }
            });
            *STEP_SINK.write().unwrap_or_else(|e| e.into_inner()) = Some(sink);
            return Progress::Lines;
        }
        let multi = MultiProgress::with_draw_target(ProgressDrawTarget::stderr_with_hz(8));
        let width = stages.iter().map(|s| s.len()).max().unwrap_or(8);
        let style = ProgressStyle::with_template(&format!(
            "{{prefix:>{width}.bold}} [{{bar:30.cyan/blue}}] {{pos}}/{{len}} {{msg}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
        let bars: Vec<ProgressBar> = stages
            .iter()
            .map(|s| {
                let b = multi.add(ProgressBar::new(0));
                b.set_style(style.clone());
                b.set_prefix(s.clone());
                b
            })
            .collect();
        let by_stage: HashMap<String, ProgressBar> = stages.iter().cloned().zip(bars.iter().cloned()).collect();
        let sink: StepSink = Arc::new(move |stage, job, done, total, unit| {
            let (line, _) = pace.lock().unwrap_or_else(|e| e.into_inner()).describe(job, done, total, unit);
            if let Some(b) = by_stage.get(stage) {
                b.set_message(hangar_util::text::terminal_safe(&line).into_owned());
            }
        });
        *STEP_SINK.write().unwrap_or_else(|e| e.into_inner()) = Some(sink);
        Progress::Bars { multi, bars, started: Instant::now() }
    }

    /// `n` more jobs became known in `stage`.
    pub fn add_jobs(&self, stage: usize, n: u64) {
        if let Progress::Bars { bars, .. } = self {
            bars[stage].inc_length(n);
        }
    }

    /// `n` more jobs of `stage` known and done at once, cached (a no-op the memo decided).
    pub fn all_done(&self, stage: usize, n: u64) {
        if let Progress::Bars { bars, .. } = self {
            bars[stage].inc_length(n);
            bars[stage].inc(n);
        }
    }

    /// A job finished; `what` is `ran`, `cached`, `restored`, `failed`, `skipped`.
    pub fn job_done(&self, stage: usize, job: &str, what: &str, secs: f64) {
        match self {
            Progress::Bars { bars, started, .. } => {
                let b = &bars[stage];
                b.inc(1);
                if what == "failed" {
                    b.set_message(format!("{} failed", hangar_util::text::terminal_safe(job)));
                } else if what == "ran" && b.position() < b.length().unwrap_or(0) {
                    // The stage's pace so far: its jobs that ran, since the run started.
                    let per = started.elapsed().as_secs_f64() / b.position() as f64;
                    let left = b.length().unwrap_or(0) - b.position();
                    b.set_message(format!("eta {}", short_duration(Duration::from_secs_f64(per * left as f64))));
                } else {
                    b.set_message("");
                }
            }
            Progress::Lines if what == "ran" || what == "failed" => hangar_util::errln!("[{what}] {job} ({secs:.2}s)"),
            Progress::Lines if what == "restored" => hangar_util::errln!("[restored] {job}"),
            _ => {}
        }
    }

    pub fn message(&self, text: &str) {
        match self {
            Progress::Bars { multi, .. } => {
                let _ = multi.println(hangar_util::text::terminal_safe(text));
            }
            // Quiet (--json) silences the per-job lines, not what the user must know:
            // stdout holds the JSON, stderr stays free.
            Progress::Lines | Progress::Quiet => hangar_util::errln!("{text}"),
        }
    }

    pub fn finish(&self) {
        if let Progress::Bars { bars, .. } = self {
            for b in bars {
                b.finish();
            }
        }
        if !matches!(self, Progress::Quiet) {
            *STEP_SINK.write().unwrap_or_else(|e| e.into_inner()) = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_reads_with_an_eta_from_the_pace_since_the_first_report() {
        let mut pace = Pace::default();
        let (first, due) = pace.describe("train", 1, 40, "epoch");
        assert_eq!((first.as_str(), due), ("epoch 1/40", true), "no pace yet, no ETA");
        pace.jobs.get_mut("train").unwrap().0 -= Duration::from_secs(10);
        let (line, due) = pace.describe("train", 2, 40, "epoch");
        // One epoch in 10 s since the first report: 38 to go.
        assert_eq!((line.as_str(), due), ("epoch 2/40, eta 6m 20s", false));
        assert!(pace.describe("train", 4, 40, "epoch").1, "a new tenth is due on a log");
        assert_eq!(short_duration(Duration::from_secs(3725)), "1h 2m");
    }
}
