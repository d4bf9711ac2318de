//! `shakerd replay`: the messages of one run's MCAP files in log-time order, as JSON lines,
//! and `--recontrol`, the recorded samples through another controller.
//!
//! # Reading
//! [`read_log`] reads each file with [`crate::log::LogReader`], which knows the byte offset of
//! every record: a file cut by a killed writer (no footer, a chunk whose declared length runs
//! past the end) is read up to its last complete record with a [`LogEvent::Warning`] that says
//! what was lost; a record that is complete but does not parse (or a chunk that does not
//! decompress) is a [`LogError::Malformed`] naming the file, the byte offset and the record.
//!
//! Within a file the recorder writes a `/samples` message (log time = its first frame) after
//! the `/control` messages of the cycles it contains, and a rotated file's first messages may
//! be older than the previous file's last: the messages are sorted by log time (stable, so
//! equal times keep file and write order) as they stream in, chunk by chunk, in a reorder
//! window that holds about one chunk's messages (see [`read_log`] for how, and for the
//! warning when a log goes back in time further than that). Memory does not grow with the
//! length of the log.
//!
//! # Rotated runs
//! The recorder names a run's files `{name}_{NNN}.mcap` (`NNN` = 000, 001, ...). [`resolve_files`]
//! turns the command line into that list: several files are taken as given (sorted by name), a
//! directory holding one run gives that run's files, and the first (or any) file of a run gives
//! all its siblings.
//!
//! # Time window
//! `--start`/`--end` are seconds from the start of the log (the earliest log time in the first
//! file: the run's start, device time ≈ 0), or, with `--absolute`, log times in seconds (log
//! time / 10⁹: seconds since the Unix epoch for shakerd's logs, device seconds for logs written
//! before log times were on the wall clock). The window is half open: start ≤ t < end,
//! compared in integer ns.
//!
//! # Re-control
//! [`recontrol`](fn@recontrol) feeds the recorded `/samples` through a fresh
//! [`GammaEstimator`](crate::control::gamma::GammaEstimator) and a [`Pid`](pid::Pid) built
//! from another configuration, following the recorded supervisor phases, modes and setpoints
//! from `/control`, and reports per cycle what that controller would have commanded next to
//! the recorded command. The plant is not simulated: Γ stays the recorded
//! one, so after the first differing command the what-if is open loop.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

mod files;
mod json;
mod read;
mod recontrol;

pub use crate::log::LogError;
pub use files::resolve_files;
pub use json::write_json_line;
pub use read::{
    read_log, FileSummary, Filter, LogChannel, LogEvent, LogMessage, LogSummary, TimeBound,
};
pub use recontrol::{recontrol, RecontrolRow, RecontrolSummary, RecordedCycle, SampleFeed};

/// `shakerd replay` arguments.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The log: one or more files of a run, a directory holding one run, or one file of a
    /// rotated run (`NAME_NNN.mcap`; its siblings are read too).
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Only these topics, comma-separated (e.g. `/control,/events`).
    #[arg(long, value_delimiter = ',')]
    pub topics: Option<Vec<String>>,
    /// First log time included, in s from the start of the log (or a log time in s with
    /// `--absolute`).
    #[arg(long, allow_negative_numbers = true)]
    pub start: Option<f64>,
    /// First log time excluded, in s from the start of the log (or a log time with
    /// `--absolute`).
    #[arg(long, allow_negative_numbers = true)]
    pub end: Option<f64>,
    /// `--start` and `--end` are log times (log time / 10⁹ s), not offsets from the start.
    #[arg(long)]
    pub absolute: bool,
    /// Pace the output: 1 = real time, 2 = twice as fast; default as fast as possible.
    #[arg(long)]
    pub rate: Option<f64>,
    /// Instead of the messages: run the recorded samples through this configuration's Γ
    /// estimator and PID (`[sensor]`, `[control]`, `[limits]`) and print per cycle what it
    /// would have commanded next to the recorded command.
    #[arg(long, value_name = "CONFIG")]
    pub recontrol: Option<PathBuf>,
    /// With `--recontrol`: CSV instead of JSON lines.
    #[arg(long, requires = "recontrol")]
    pub csv: bool,
}

fn bound(v: Option<f64>, absolute: bool) -> anyhow::Result<Option<TimeBound>> {
    match v {
        None => Ok(None),
        Some(s) if !s.is_finite() => anyhow::bail!("time bounds must be finite, got {s}"),
        Some(s) if absolute => Ok(Some(TimeBound::Absolute(s))),
        Some(s) => Ok(Some(TimeBound::Relative(s))),
    }
}

/// Build the reader's filter from the arguments.
fn filter_from(args: &ReplayArgs) -> anyhow::Result<Filter> {
    Ok(Filter {
        topics: args.topics.clone(),
        start: bound(args.start, args.absolute)?,
        end: bound(args.end, args.absolute)?,
    })
}

fn warn(w: &str) {
    eprintln!("shakerd: warning: {w}");
}

/// `shakerd replay`.
///
/// # Errors
/// Bad arguments, an unreadable or malformed log, a failed output.
pub fn main(args: &ReplayArgs) -> anyhow::Result<ExitCode> {
    if let Some(r) = args.rate {
        if !(r.is_finite() && r > 0.0) {
            anyhow::bail!("--rate must be finite and > 0 (1 = real time), got {r}");
        }
    }
    let files = resolve_files(&args.files)?;
    if let Some(cfg_path) = &args.recontrol {
        return recontrol::recontrol_main(args, &files, cfg_path);
    }
    let filter = filter_from(args)?;
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::with_capacity(1 << 16, stdout.lock());
    let mut pace: Option<(Instant, u64)> = None;
    let summary = read_log(&files, &filter, |ev| {
        match ev {
            LogEvent::Warning(w) => warn(w),
            LogEvent::Message(ch, m) => {
                if let Some(rate) = args.rate {
                    let (wall0, log0) = *pace.get_or_insert((Instant::now(), m.log_time));
                    let due = Duration::from_secs_f64(
                        m.log_time.saturating_sub(log0) as f64 * 1e-9 / rate,
                    );
                    let now = wall0.elapsed();
                    if due > now {
                        out.flush().map_err(|e| LogError::Output(e.to_string()))?;
                        std::thread::sleep(due - now);
                    }
                }
                write_json_line(&mut out, ch, m).map_err(|e| LogError::Output(e.to_string()))?;
                if args.rate.is_some() {
                    out.flush().map_err(|e| LogError::Output(e.to_string()))?;
                }
            }
        }
        Ok(())
    })?;
    out.flush()?;
    let cut = summary.files.iter().filter(|f| !f.complete).count();
    tracing::info!(
        files = summary.files.len(),
        delivered = summary.delivered,
        cut,
        "replay done"
    );
    Ok(ExitCode::SUCCESS)
}
