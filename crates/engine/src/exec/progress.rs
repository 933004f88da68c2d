//! Progress: one indicatif bar per stage on a terminal, plain log lines otherwise, nothing
//! in `--json` mode.

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;

pub enum Progress {
    Bars { multi: MultiProgress, bars: Vec<ProgressBar> },
    Lines,
    Quiet,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgressMode {
    Auto,
    Quiet,
}

impl Progress {
    pub fn new(mode: ProgressMode, stages: &[String]) -> Progress {
        if mode == ProgressMode::Quiet {
            return Progress::Quiet;
        }
        if !std::io::stderr().is_terminal() {
            return Progress::Lines;
        }
        let multi = MultiProgress::with_draw_target(ProgressDrawTarget::stderr_with_hz(8));
        let width = stages.iter().map(|s| s.len()).max().unwrap_or(8);
        let style = ProgressStyle::with_template(&format!(
            "{{prefix:>{width}.bold}} [{{bar:30.cyan/blue}}] {{pos}}/{{len}} {{msg}} (eta {{eta}})"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
        let bars = stages
            .iter()
            .map(|s| {
                let b = multi.add(ProgressBar::new(0));
                b.set_style(style.clone());
                b.set_prefix(s.clone());
                b
            })
            .collect();
        Progress::Bars { multi, bars }
    }

    /// `n` more jobs became known in `stage`.
    pub fn add_jobs(&self, stage: usize, n: u64) {
        if let Progress::Bars { bars, .. } = self {
            bars[stage].inc_length(n);
        }
    }

    /// A job finished; `what` is `ran`, `cached`, `restored`, `failed`, `skipped`.
    pub fn job_done(&self, stage: usize, job: &str, what: &str, secs: f64) {
        match self {
            Progress::Bars { bars, .. } => {
                bars[stage].inc(1);
                if what == "failed" {
                    bars[stage].set_message(format!("{} failed", hangar_util::text::terminal_safe(job)));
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
    }
}
