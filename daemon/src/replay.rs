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
//! be older than the previous file's last: each file's messages are sorted by log time (stable,
//! so equal times keep file order) and merged with what is left of the previous files. Memory
//! holds at most two files' messages (files rotate by `recorder.rotate_size_bytes`).
//!
//! # Rotated runs
//! The recorder names a run's files `{name}_{NNN}.mcap` (`NNN` = 000, 001, ...). [`resolve_files`]
//! turns the command line into that list: several files are taken as given (sorted by name), a
//! directory holding one run gives that run's files, and the first (or any) file of a run gives
//! all its siblings.
//!
//! # Time window
//! `--start`/`--end` are seconds from the start of the log (the earliest log time in the first
//! file, which for shakerd's device clock is ≈ 0), or, with `--absolute`, log times in seconds
//! (log time / 10⁹). The window is half open: start ≤ t < end, compared in integer ns.
//!
//! # Re-control
//! [`recontrol`] feeds the recorded `/samples` through a fresh [`GammaEstimator`] and a
//! [`Pid`] built from another configuration, following the recorded supervisor phases, modes
//! and setpoints from `/control`, and reports per cycle what that controller would have
//! commanded next to the recorded command. The plant is not simulated: Γ stays the recorded
//! one, so after the first differing command the what-if is open loop.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use mcap::records::Record as R;
use pid::{Mode, Pid};
use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::gamma::{CycleMeasurement, GammaEstimator};
use crate::log::{io_err, End, Item, LogReader};
use crate::records::{SamplesRecord, SAMPLE_BATCH_NAME};

pub use crate::log::LogError;

/// A channel of the log (deduplicated over files by topic, encodings and schema name).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogChannel {
    /// Topic, e.g. `/control`.
    pub topic: String,
    /// Message encoding (`json`, `protobuf`).
    pub message_encoding: String,
    /// Schema name (`shakerd.SampleBatch`), empty without a schema.
    pub schema_name: String,
    /// Schema encoding (`protobuf`, `jsonschema`), empty without a schema.
    pub schema_encoding: String,
}

/// One message, its payload undecoded.
#[derive(Debug, Clone)]
pub struct LogMessage {
    /// Index of its channel in [`LogSummary::channels`] (and the callback's channel).
    pub channel: usize,
    /// Sequence number written by the recorder.
    pub sequence: u32,
    /// Log time, ns (shakerd: device time).
    pub log_time: u64,
    /// Publish time, ns.
    pub publish_time: u64,
    /// The payload.
    pub data: Vec<u8>,
}

/// One bound of the time window, in s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TimeBound {
    /// Seconds after the start of the log.
    Relative(f64),
    /// A log time, s.
    Absolute(f64),
}

/// Which messages [`read_log`] hands over.
#[derive(Debug, Clone, Default)]
pub struct Filter {
    /// Only these topics (all if `None`).
    pub topics: Option<Vec<String>>,
    /// First log time included.
    pub start: Option<TimeBound>,
    /// First log time excluded.
    pub end: Option<TimeBound>,
}

/// What [`read_log`] hands to its consumer.
#[derive(Debug)]
pub enum LogEvent<'a> {
    /// A message, in log-time order.
    Message(&'a LogChannel, &'a LogMessage),
    /// Something was lost (a cut file): the reason, with the file and the bytes.
    Warning(&'a str),
}

/// Per file, what was read.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FileSummary {
    /// The file.
    pub path: PathBuf,
    /// Bytes in the file.
    pub bytes: u64,
    /// Chunks read.
    pub chunks: u64,
    /// Messages read (before the filter's time window; after its topics).
    pub messages: u64,
    /// Whether the file ended with its footer.
    pub complete: bool,
    /// What was lost, if the file was cut.
    pub warning: Option<String>,
}

/// What [`read_log`] read.
#[derive(Debug, Clone, Default)]
pub struct LogSummary {
    /// Every channel seen.
    pub channels: Vec<LogChannel>,
    /// Per file, in reading order.
    pub files: Vec<FileSummary>,
    /// Start of the log (earliest log time of the first file), ns.
    pub start_ns: Option<u64>,
    /// Messages handed over.
    pub delivered: u64,
}

/// Split `{name}_{NNN}.mcap` into `(name, NNN)`.
fn rotation_parts(path: &Path) -> Option<(String, u32)> {
    let stem = path.file_name()?.to_str()?.strip_suffix(".mcap")?;
    let (name, idx) = stem.rsplit_once('_')?;
    if idx.len() >= 3 && idx.bytes().all(|b| b.is_ascii_digit()) {
        Some((name.to_string(), idx.parse().ok()?))
    } else {
        None
    }
}

fn mcap_files_in(dir: &Path) -> Result<Vec<PathBuf>, LogError> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(io_err(dir))? {
        let p = e.map_err(io_err(dir))?.path();
        if p.extension().is_some_and(|x| x == "mcap") && p.is_file() {
            out.push(p);
        }
    }
    Ok(out)
}

/// The files of one run, in rotation order, from what the user named: several files (taken as
/// given, sorted by name), a directory holding one run's `{name}_{NNN}.mcap` files, or one
/// file of a rotated run (all its siblings). A single file that is not named like a rotated
/// file (or a `.recovered.mcap`) is taken alone.
///
/// # Errors
/// [`LogError::NoFiles`] for an empty directory or one with several runs; [`LogError::Io`].
pub fn resolve_files(args: &[PathBuf]) -> Result<Vec<PathBuf>, LogError> {
    let sort = |v: &mut Vec<PathBuf>| {
        v.sort_by_key(|p| {
            rotation_parts(p).map_or_else(|| (p.display().to_string(), 0), |(n, i)| (n, i))
        })
    };
    match args {
        [] => Err(LogError::NoFiles {
            path: String::new(),
            reason: "no file given".into(),
        }),
        [one] if one.is_dir() => {
            let files = mcap_files_in(one)?;
            let mut runs: Vec<String> = files
                .iter()
                .filter_map(|p| rotation_parts(p).map(|r| r.0))
                .collect();
            runs.sort();
            runs.dedup();
            let mut files: Vec<PathBuf> = match runs.as_slice() {
                [run] => files
                    .into_iter()
                    .filter(|p| rotation_parts(p).is_some_and(|r| &r.0 == run))
                    .collect(),
                [] if files.len() == 1 => files,
                [] => {
                    return Err(LogError::NoFiles {
                        path: one.display().to_string(),
                        reason: format!(
                            "{} .mcap files, none named like a run (NAME_NNN.mcap); name them",
                            files.len()
                        ),
                    })
                }
                _ => {
                    return Err(LogError::NoFiles {
                        path: one.display().to_string(),
                        reason: format!(
                            "the directory holds several runs ({}); name a file of one",
                            runs.join(", ")
                        ),
                    })
                }
            };
            if files.is_empty() {
                return Err(LogError::NoFiles {
                    path: one.display().to_string(),
                    reason: "no .mcap files in the directory".into(),
                });
            }
            sort(&mut files);
            Ok(files)
        }
        [one] => {
            let Some((name, _)) = rotation_parts(one) else {
                return Ok(vec![one.clone()]);
            };
            let dir = match one.parent() {
                Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
                _ => PathBuf::from("."),
            };
            if !one.exists() {
                return Err(LogError::Io {
                    path: one.display().to_string(),
                    source: std::io::Error::from(std::io::ErrorKind::NotFound),
                });
            }
            let mut files: Vec<PathBuf> = mcap_files_in(&dir)?
                .into_iter()
                .filter(|p| rotation_parts(p).is_some_and(|r| r.0 == name))
                .collect();
            if files.is_empty() {
                files.push(one.clone());
            }
            sort(&mut files);
            Ok(files)
        }
        many => {
            let mut files = many.to_vec();
            sort(&mut files);
            files.dedup();
            Ok(files)
        }
    }
}

/// The channels of all files, deduplicated.
#[derive(Default)]
struct Channels {
    list: Vec<LogChannel>,
    index: HashMap<(String, String, String, String), usize>,
}

impl Channels {
    fn intern(&mut self, c: LogChannel) -> usize {
        let key = (
            c.topic.clone(),
            c.message_encoding.clone(),
            c.schema_name.clone(),
            c.schema_encoding.clone(),
        );
        *self.index.entry(key).or_insert_with(|| {
            self.list.push(c);
            self.list.len() - 1
        })
    }
}

/// One file's messages, sorted by log time.
struct FileRead {
    summary: FileSummary,
    messages: Vec<LogMessage>,
    /// Earliest log time of any message (before the topic filter), ns.
    min_log_time: Option<u64>,
}

/// Per-file state of the record walk.
#[derive(Default)]
struct FileState {
    schemas: HashMap<u16, (String, String)>,
    /// File channel id → global channel index, `None` if the topic is filtered out.
    channels: HashMap<u16, Option<usize>>,
    messages: Vec<LogMessage>,
    min_log_time: Option<u64>,
}

impl FileState {
    /// Handle a schema, channel or message record (top level or inside a chunk).
    fn handle(
        &mut self,
        rec: R<'_>,
        all: &mut Channels,
        topics: Option<&[String]>,
    ) -> Result<(), String> {
        match rec {
            R::Schema { header, .. } => {
                self.schemas
                    .insert(header.id, (header.name, header.encoding));
            }
            R::Channel(ch) => {
                let (schema_name, schema_encoding) = if ch.schema_id == 0 {
                    (String::new(), String::new())
                } else {
                    self.schemas.get(&ch.schema_id).cloned().ok_or_else(|| {
                        format!(
                            "channel {} ({}) names schema {}, which was not defined before it",
                            ch.id, ch.topic, ch.schema_id
                        )
                    })?
                };
                let wanted = topics.is_none_or(|t| t.contains(&ch.topic));
                let idx = wanted.then(|| {
                    all.intern(LogChannel {
                        topic: ch.topic,
                        message_encoding: ch.message_encoding,
                        schema_name,
                        schema_encoding,
                    })
                });
                self.channels.insert(ch.id, idx);
            }
            R::Message { header, data } => {
                let idx = *self.channels.get(&header.channel_id).ok_or_else(|| {
                    format!(
                        "message on channel {}, which was not defined before it",
                        header.channel_id
                    )
                })?;
                self.min_log_time = Some(
                    self.min_log_time
                        .map_or(header.log_time, |m| m.min(header.log_time)),
                );
                if let Some(channel) = idx {
                    self.messages.push(LogMessage {
                        channel,
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data: data.into_owned(),
                    });
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// Handle what the reader hands out: a top-level record or a chunk's records.
    fn handle_item(
        &mut self,
        item: Item<'_>,
        all: &mut Channels,
        topics: Option<&[String]>,
    ) -> Result<(), String> {
        match item {
            Item::Record { record, .. } => self.handle(record, all, topics),
            Item::Chunk(chunk) => chunk
                .records
                .into_iter()
                .try_for_each(|r| self.handle(r, all, topics)),
        }
    }
}

fn read_file(
    path: &Path,
    all: &mut Channels,
    topics: Option<&[String]>,
) -> Result<FileRead, LogError> {
    let mut reader = LogReader::open(path)?;
    let mut st = FileState::default();
    while let Some(handled) = reader.read_next(|item| st.handle_item(item, all, topics))? {
        handled.map_err(|reason| reader.malformed(reason))?;
    }
    let mut summary = FileSummary {
        path: path.to_path_buf(),
        bytes: reader.file_len(),
        chunks: reader.chunks(),
        complete: matches!(reader.end(), Some(End::Complete)),
        ..FileSummary::default()
    };
    if let Some(End::Cut(cut)) = reader.end() {
        let last = st.messages.iter().map(|m| m.log_time).max();
        summary.warning = Some(format!(
            "{}: {cut}; read {} complete chunks and {} messages{}{}",
            path.display(),
            summary.chunks,
            st.messages.len(),
            if topics.is_some() {
                " of the selected topics"
            } else {
                ""
            },
            last.map_or(String::new(), |t| format!(
                ", up to log time {:.3} s",
                t as f64 * 1e-9
            )),
        ));
    }
    summary.messages = st.messages.len() as u64;
    st.messages.sort_by_key(|m| m.log_time);
    Ok(FileRead {
        summary,
        messages: st.messages,
        min_log_time: st.min_log_time,
    })
}

fn to_ns(seconds: f64) -> u64 {
    if seconds.is_finite() && seconds > 0.0 {
        (seconds * 1e9).round() as u64
    } else {
        0
    }
}

/// Read the messages of `files` (one run, in rotation order; see [`resolve_files`]) and hand
/// them to `on`, in log-time order, with the filter applied, and warnings for cut files.
///
/// # Errors
/// [`LogError`] for an unreadable, non-MCAP or malformed file, or the consumer's error.
pub fn read_log(
    files: &[PathBuf],
    filter: &Filter,
    mut on: impl FnMut(LogEvent<'_>) -> Result<(), LogError>,
) -> Result<LogSummary, LogError> {
    let mut channels = Channels::default();
    let mut summary = LogSummary::default();
    let mut pending: Vec<LogMessage> = Vec::new();
    let mut window: Option<(u64, u64)> = None;
    let topics = filter.topics.as_deref();
    let resolve = |b: Option<TimeBound>, t0: u64, default: u64| match b {
        None => default,
        Some(TimeBound::Relative(s)) if s < 0.0 => t0.saturating_sub(to_ns(-s)),
        Some(TimeBound::Relative(s)) => t0.saturating_add(to_ns(s)),
        Some(TimeBound::Absolute(s)) => to_ns(s),
    };
    let emit = |msgs: &[LogMessage],
                window: (u64, u64),
                channels: &Channels,
                on: &mut dyn FnMut(LogEvent<'_>) -> Result<(), LogError>,
                delivered: &mut u64|
     -> Result<(), LogError> {
        for m in msgs {
            if m.log_time >= window.0 && m.log_time < window.1 {
                on(LogEvent::Message(&channels.list[m.channel], m))?;
                *delivered += 1;
            }
        }
        Ok(())
    };
    for path in files {
        let fr = read_file(path, &mut channels, topics)?;
        if let Some(w) = &fr.summary.warning {
            on(LogEvent::Warning(w))?;
        }
        if window.is_none() {
            if let Some(t0) = fr.min_log_time {
                summary.start_ns = Some(t0);
                window = Some((
                    resolve(filter.start, t0, 0),
                    resolve(filter.end, t0, u64::MAX),
                ));
            }
        }
        summary.files.push(fr.summary);
        let mut incoming = fr.messages;
        if let (Some(w), Some(first)) = (window, incoming.first()) {
            // Everything older than the new file's first message is final.
            let split = pending.partition_point(|m| m.log_time < first.log_time);
            emit(
                &pending[..split],
                w,
                &channels,
                &mut on,
                &mut summary.delivered,
            )?;
            let tail = pending.split_off(split);
            pending = merge(tail, std::mem::take(&mut incoming));
        } else {
            pending = merge(pending, incoming);
        }
    }
    if let Some(w) = window {
        emit(&pending, w, &channels, &mut on, &mut summary.delivered)?;
    }
    summary.channels = channels.list;
    Ok(summary)
}

/// Stable merge of two sorted vectors (ties: `a` first).
fn merge(a: Vec<LogMessage>, b: Vec<LogMessage>) -> Vec<LogMessage> {
    if a.is_empty() {
        return b;
    }
    if b.is_empty() {
        return a;
    }
    let mut out = Vec::with_capacity(a.len() + b.len());
    let mut a = a.into_iter().peekable();
    let mut b = b.into_iter().peekable();
    loop {
        match (a.peek(), b.peek()) {
            (Some(x), Some(y)) => {
                if y.log_time < x.log_time {
                    out.extend(b.next());
                } else {
                    out.extend(a.next());
                }
            }
            (Some(_), None) => out.extend(a.by_ref()),
            (None, Some(_)) => out.extend(b.by_ref()),
            (None, None) => break,
        }
    }
    out
}

#[derive(Serialize)]
struct SamplesJson<'a> {
    first_index: u64,
    dt_s: f64,
    host_time_ns: u64,
    lost_before: u64,
    accel: &'a [f32],
    #[serde(rename = "ref")]
    reference: &'a [f32],
}

/// Write one message as a JSON line: `{"topic", "log_time", "publish_time", "sequence",
/// "message"}` (log and publish time in ns); JSON payloads verbatim, `/samples` batches
/// decoded to numbers (`first_index`, `dt_s`, `host_time_ns`, `lost_before`, `accel`, `ref`);
/// a payload that does not decode gives `"message": null` and an `"error"`.
///
/// # Errors
/// The writer's.
pub fn write_json_line(
    out: &mut impl Write,
    channel: &LogChannel,
    msg: &LogMessage,
) -> std::io::Result<()> {
    out.write_all(b"{\"topic\":")?;
    serde_json::to_writer(&mut *out, &channel.topic)?;
    write!(
        out,
        ",\"log_time\":{},\"publish_time\":{},\"sequence\":{},\"message\":",
        msg.log_time, msg.publish_time, msg.sequence
    )?;
    let mut error: Option<String> = None;
    if channel.message_encoding == "json" {
        match serde_json::from_slice::<serde::de::IgnoredAny>(&msg.data) {
            Ok(_) => out.write_all(msg.data.trim_ascii())?,
            Err(e) => {
                out.write_all(b"null")?;
                error = Some(format!("invalid JSON payload: {e}"));
            }
        }
    } else if channel.message_encoding == "protobuf" && channel.schema_name == SAMPLE_BATCH_NAME {
        match SamplesRecord::decode(&msg.data) {
            Some(r) => serde_json::to_writer(
                &mut *out,
                &SamplesJson {
                    first_index: r.first_index,
                    dt_s: r.dt_s,
                    host_time_ns: r.host_time_ns,
                    lost_before: r.lost_before,
                    accel: &r.accel,
                    reference: &r.reference,
                },
            )?,
            None => {
                out.write_all(b"null")?;
                error = Some(format!(
                    "{} payload of {} bytes does not decode",
                    SAMPLE_BATCH_NAME,
                    msg.data.len()
                ));
            }
        }
    } else {
        out.write_all(b"null")?;
        error = Some(format!(
            "no decoder for encoding {:?} with schema {:?} ({} bytes)",
            channel.message_encoding,
            channel.schema_name,
            msg.data.len()
        ));
    }
    if let Some(e) = error {
        out.write_all(b",\"error\":")?;
        serde_json::to_writer(&mut *out, &e)?;
    }
    out.write_all(b"}\n")
}

// ---------------------------------------------------------------------------------------------
// Re-control.

/// The recorded `/control` fields re-control needs.
#[derive(Debug, Clone, Deserialize)]
pub struct RecordedCycle {
    /// End of the cycle, s.
    pub t_s: f64,
    /// Cycle number.
    pub cycle: u64,
    /// Recorded Γ.
    pub gamma: f64,
    /// Setpoint in force.
    pub setpoint: f64,
    /// Drive applied after the cycle, V peak.
    pub drive_v: f64,
    /// PID output at its last update, V peak.
    pub pid_output_v: f64,
    /// Whether the PID ran.
    pub pid_update: bool,
    /// `manual` or `automatic`.
    pub mode: String,
    /// Supervisor phase.
    pub phase: String,
}

/// One cycle of a re-control: what the other controller would have done and what was done.
#[derive(Debug, Clone, Serialize)]
pub struct RecontrolRow {
    /// End of the cycle (replayed estimator), s.
    pub t_s: f64,
    /// Cycle number (replayed estimator).
    pub cycle: u64,
    /// Recorded supervisor phase (empty if the cycle has no `/control` record).
    pub phase: String,
    /// Γ of the replayed estimator.
    pub gamma: f64,
    /// Recorded Γ.
    pub recorded_gamma: Option<f64>,
    /// Setpoint used (recorded).
    pub setpoint: f64,
    /// Whether the other controller updated on this cycle.
    pub pid_update: bool,
    /// What it commanded (after amplitude and slew limits), V peak; its last command on
    /// cycles without an update.
    pub command_v: f64,
    /// Its PID output before the limits of the drive path, V.
    pub pid_output_v: f64,
    /// Its P, I, D terms, V.
    pub p: f64,
    /// I term, V.
    pub i: f64,
    /// D term, V.
    pub d: f64,
    /// Recorded drive, V peak.
    pub recorded_drive_v: Option<f64>,
    /// Whether the recorded PID ran.
    pub recorded_pid_update: Option<bool>,
}

/// Summary of a re-control.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RecontrolSummary {
    /// Cycles measured by the replayed estimator.
    pub cycles: u64,
    /// Cycles paired with a recorded `/control` record.
    pub paired: u64,
    /// Updates of the other controller.
    pub updates: u64,
    /// Largest |Γ replayed − Γ recorded|.
    pub max_gamma_diff: f64,
    /// Largest |command − recorded drive| over the updates, V.
    pub max_command_diff_v: f64,
    /// RMS of command − recorded drive over the updates, V.
    pub rms_command_diff_v: f64,
}

/// The recorded samples, batch by batch, through a fresh Γ estimator: the cycles it measures.
#[derive(Debug)]
pub struct SampleFeed {
    sensor: crate::config::SensorConfig,
    est: Option<GammaEstimator>,
    next: Option<u64>,
    /// The cycles measured so far, in order.
    pub cycles: Vec<CycleMeasurement>,
}

impl SampleFeed {
    /// A feed with `cfg`'s `[sensor]` settings.
    pub fn new(cfg: &Config) -> SampleFeed {
        SampleFeed {
            sensor: cfg.sensor.clone(),
            est: None,
            next: None,
            cycles: Vec::new(),
        }
    }

    /// Feed one `/samples` batch (in log order). A gap in the sample index or frames lost
    /// before the batch restart the estimator's cycle, as the control thread does.
    ///
    /// # Errors
    /// A batch with a non-positive or non-finite sample period.
    pub fn push(&mut self, s: &SamplesRecord) -> anyhow::Result<()> {
        if !(s.dt_s.is_finite() && s.dt_s > 0.0) {
            anyhow::bail!(
                "a /samples batch (first index {}) has a sample period of {} s",
                s.first_index,
                s.dt_s
            );
        }
        let est = self
            .est
            .get_or_insert_with(|| GammaEstimator::new(&self.sensor, 1.0 / s.dt_s));
        if self.next.is_some_and(|n| n != s.first_index) || s.lost_before > 0 {
            est.reset();
        }
        self.next = Some(s.first_index + s.accel.len() as u64);
        for (k, (&a, &r)) in s.accel.iter().zip(&s.reference).enumerate() {
            if let Some(m) = est.push(s.first_index + k as u64, a, r) {
                self.cycles.push(m);
            }
        }
        Ok(())
    }
}

/// Run the cycles measured from the recorded samples (`cycles`, from a [`SampleFeed`]) and
/// the recorded controller states (`recorded`: `/control`, in order) through the PID and
/// drive limits of `cfg`; `row` gets one [`RecontrolRow`] per measured cycle.
///
/// # Errors
/// A PID that refuses `cfg`'s gains or its input; `row`'s error.
pub fn recontrol(
    cfg: &Config,
    cycles: &[CycleMeasurement],
    recorded: &[RecordedCycle],
    mut row: impl FnMut(&RecontrolRow) -> anyhow::Result<()>,
) -> anyhow::Result<RecontrolSummary> {
    let mut out = RecontrolSummary::default();
    let gains = cfg.gains();
    let mut pid = Pid::new(gains).context("the PID refuses the configuration's gains")?;
    pid.set_mode(Mode::Manual);
    let initial = recorded
        .first()
        .map_or(cfg.supervisor.initial_amplitude_v, |r| r.drive_v);
    pid.reset(initial)?;
    let mut drive = initial;
    let mut last_cmd_t = 0.0;
    let mut prev_phase = String::from("starting");
    let mut setpoint = cfg.control.setpoint;
    let (mut acc_n, mut acc_g, mut acc_dt) = (0u32, 0.0f64, 0.0f64);
    let mut last = pid::Output {
        value: initial,
        terms: pid::Terms {
            p: 0.0,
            i: initial,
            d: 0.0,
        },
        limit: pid::Limit::None,
        unlimited: initial,
    };
    let mut sq = 0.0;
    let mut rec_iter = recorded.iter().peekable();
    for m in cycles {
        out.cycles += 1;
        // Pair with the recorded cycle ending within a quarter period.
        let tol = 0.25 / m.frequency_hz.max(1e-9);
        while rec_iter.peek().is_some_and(|r| r.t_s < m.end_s - tol) {
            rec_iter.next();
        }
        let rec = rec_iter
            .next_if(|r| (r.t_s - m.end_s).abs() <= tol)
            .cloned();
        let phase = rec.as_ref().map_or(prev_phase.clone(), |r| r.phase.clone());
        if let Some(r) = &rec {
            out.paired += 1;
            setpoint = r.setpoint;
            out.max_gamma_diff = out.max_gamma_diff.max((r.gamma - m.gamma).abs());
        }
        // An open-loop run's constant drive is a manual one for the PID.
        let manual = rec
            .as_ref()
            .is_some_and(|r| r.mode == "manual" || r.mode == "open_loop");
        let mut updated = false;
        match phase.as_str() {
            "soft_start" | "running" if prev_phase == "starting" => {
                // The cycle that closed the loop: bumpless from the drive in force.
                pid.reset(drive)?;
                pid.set_mode(Mode::Automatic);
                acc_n = 0;
                acc_g = 0.0;
                acc_dt = 0.0;
            }
            "soft_start" | "running" => {
                if manual && pid.mode() == Mode::Automatic {
                    pid.set_mode(Mode::Manual);
                } else if !manual && pid.mode() == Mode::Manual {
                    pid.set_mode(Mode::Automatic);
                }
                acc_n += 1;
                acc_g += m.gamma;
                acc_dt += m.end_s - m.start_s;
                if acc_n >= cfg.control.cycles_per_update {
                    let g = acc_g / f64::from(acc_n);
                    let dt = acc_dt;
                    acc_n = 0;
                    acc_g = 0.0;
                    acc_dt = 0.0;
                    let want = if manual {
                        rec.as_ref().map_or(drive, |r| r.drive_v)
                    } else {
                        match pid.update(setpoint, g, dt) {
                            Ok(o) => {
                                last = o;
                                o.value
                            }
                            Err(e) => anyhow::bail!("PID at t = {:.4} s: {e}", m.end_s),
                        }
                    };
                    // The drive path of `Controller::apply`: its limiter.
                    let v = crate::control::DriveLimiter::new(&cfg.limits).limit(
                        want,
                        drive,
                        m.end_s - last_cmd_t,
                    );
                    drive = v;
                    last_cmd_t = m.end_s;
                    if pid.mode() == Mode::Automatic {
                        pid.track(v)?;
                    } else {
                        pid.set_manual_output(v)?;
                    }
                    updated = true;
                    out.updates += 1;
                    if let Some(r) = &rec {
                        let d = v - r.drive_v;
                        sq += d * d;
                        out.max_command_diff_v = out.max_command_diff_v.max(d.abs());
                    }
                }
            }
            _ => {
                // Starting, stopping, safe: the supervisor drives, not the PID.
                pid.set_mode(Mode::Manual);
                if let Some(r) = &rec {
                    drive = r.drive_v;
                    if phase == "starting" {
                        last_cmd_t = 0.0;
                    }
                }
            }
        }
        prev_phase = phase.clone();
        row(&RecontrolRow {
            t_s: m.end_s,
            cycle: m.index,
            phase,
            gamma: m.gamma,
            recorded_gamma: rec.as_ref().map(|r| r.gamma),
            setpoint,
            pid_update: updated,
            command_v: drive,
            pid_output_v: last.unlimited,
            p: last.terms.p,
            i: last.terms.i,
            d: last.terms.d,
            recorded_drive_v: rec.as_ref().map(|r| r.drive_v),
            recorded_pid_update: rec.as_ref().map(|r| r.pid_update),
        })?;
    }
    if out.updates > 0 {
        out.rms_command_diff_v = (sq / out.updates as f64).sqrt();
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Command line.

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
        return recontrol_main(args, &files, cfg_path);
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

/// Columns of `--recontrol --csv`, in the order of [`RecontrolRow`]'s fields.
const CSV_HEADER: &str = "t_s,cycle,phase,gamma,recorded_gamma,setpoint,pid_update,command_v,\
pid_output_v,p,i,d,recorded_drive_v,recorded_pid_update";

fn write_csv_row(out: &mut impl Write, r: &RecontrolRow) -> std::io::Result<()> {
    let opt = |v: Option<f64>| v.map_or(String::new(), |x| x.to_string());
    writeln!(
        out,
        "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
        r.t_s,
        r.cycle,
        r.phase,
        r.gamma,
        opt(r.recorded_gamma),
        r.setpoint,
        r.pid_update,
        r.command_v,
        r.pid_output_v,
        r.p,
        r.i,
        r.d,
        opt(r.recorded_drive_v),
        r.recorded_pid_update
            .map_or(String::new(), |b| b.to_string()),
    )
}

fn recontrol_main(
    args: &ReplayArgs,
    files: &[PathBuf],
    cfg_path: &Path,
) -> anyhow::Result<ExitCode> {
    let cfg = Config::load(cfg_path)?;
    let mut filter = filter_from(args)?;
    filter.topics = Some(vec!["/samples".into(), "/control".into()]);
    let mut feed = SampleFeed::new(&cfg);
    let mut batches = 0u64;
    let mut feed_error: Option<anyhow::Error> = None;
    let mut recorded = Vec::new();
    let mut bad = 0u64;
    read_log(files, &filter, |ev| {
        match ev {
            LogEvent::Warning(w) => warn(w),
            LogEvent::Message(ch, m) => {
                if ch.topic == "/samples" {
                    match SamplesRecord::decode(&m.data) {
                        Some(s) => {
                            batches += 1;
                            if let Err(e) = feed.push(&s) {
                                feed_error.get_or_insert(e);
                            }
                        }
                        None => bad += 1,
                    }
                } else if ch.topic == "/control" {
                    match serde_json::from_slice::<RecordedCycle>(&m.data) {
                        Ok(r) => recorded.push(r),
                        Err(_) => bad += 1,
                    }
                }
            }
        }
        Ok(())
    })?;
    if bad > 0 {
        warn(&format!(
            "{bad} /samples or /control messages did not decode and were skipped"
        ));
    }
    if let Some(e) = feed_error {
        return Err(e);
    }
    if batches == 0 {
        anyhow::bail!("the log has no /samples messages in the window: nothing to re-control");
    }
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let summary = if args.csv {
        writeln!(out, "{}", CSV_HEADER)?;
        recontrol(&cfg, &feed.cycles, &recorded, |r| {
            write_csv_row(&mut out, r)?;
            Ok(())
        })?
    } else {
        recontrol(&cfg, &feed.cycles, &recorded, |r| {
            serde_json::to_writer(&mut out, r)?;
            out.write_all(b"\n")?;
            Ok(())
        })?
    };
    out.flush()?;
    eprintln!(
        "recontrol with {}: {} cycles ({} paired with /control), {} updates; command − recorded \
         drive: max {:.3e} V, rms {:.3e} V; Γ replayed − recorded: max {:.3e}",
        cfg_path.display(),
        summary.cycles,
        summary.paired,
        summary.updates,
        summary.max_command_diff_v,
        summary.rms_command_diff_v,
        summary.max_gamma_diff
    );
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch(dir: &Path, names: &[&str]) {
        for n in names {
            std::fs::write(dir.join(n), b"").unwrap();
        }
    }

    #[test]
    fn rotated_files_are_found_and_ordered() {
        let dir = std::env::temp_dir().join(format!("shakerd-resolve-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        touch(
            &dir,
            &[
                "run_a_002.mcap",
                "run_a_000.mcap",
                "run_a_001.mcap",
                "notes.txt",
            ],
        );
        let want: Vec<PathBuf> = ["run_a_000.mcap", "run_a_001.mcap", "run_a_002.mcap"]
            .iter()
            .map(|n| dir.join(n))
            .collect();
        assert_eq!(resolve_files(std::slice::from_ref(&dir)).unwrap(), want);
        assert_eq!(resolve_files(&[dir.join("run_a_000.mcap")]).unwrap(), want);
        assert_eq!(
            resolve_files(&[want[2].clone(), want[0].clone(), want[1].clone()]).unwrap(),
            want
        );
        // A recovered file is taken alone; two runs in a directory are ambiguous.
        touch(&dir, &["run_b_000.mcap", "run_a_000.recovered.mcap"]);
        let r = dir.join("run_a_000.recovered.mcap");
        assert_eq!(resolve_files(std::slice::from_ref(&r)).unwrap(), vec![r]);
        let e = resolve_files(std::slice::from_ref(&dir))
            .unwrap_err()
            .to_string();
        assert!(e.contains("several runs") && e.contains("run_b"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn msg(t: u64, seq: u32) -> LogMessage {
        LogMessage {
            channel: 0,
            sequence: seq,
            log_time: t,
            publish_time: t,
            data: Vec::new(),
        }
    }

    #[test]
    fn merge_is_stable_and_sorted() {
        let a = vec![msg(1, 0), msg(3, 1), msg(3, 2), msg(7, 3)];
        let b = vec![msg(0, 10), msg(3, 11), msg(8, 12)];
        let m: Vec<(u64, u32)> = merge(a, b)
            .iter()
            .map(|m| (m.log_time, m.sequence))
            .collect();
        assert_eq!(
            m,
            vec![(0, 10), (1, 0), (3, 1), (3, 2), (3, 11), (7, 3), (8, 12)]
        );
    }
}
