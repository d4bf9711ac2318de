//! Reading a run's log into messages in log-time order: the channels deduplicated over files,
//! each file's record walk, the merge in a bounded reorder window across rotated files, and
//! the time and topic filter.
//!
//! See [`read_log`] for the order, the memory and the warnings.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::mpsc::SyncSender;

use mcap::records::Record as R;
use serde::Serialize;

use crate::log::{End, Item, LogError, LogReader};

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
    /// Start of the log (earliest log time of the first file with messages), ns.
    pub start_ns: Option<u64>,
    /// Messages handed over.
    pub delivered: u64,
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

/// Payload bytes of top-level messages (a file without chunks) taken in as one batch, at most
/// (about a chunk of the recorder's).
const LOOSE_BATCH_BYTES: usize = 1 << 20;

/// Messages read together: one chunk's, or a run of top-level messages.
#[derive(Default)]
struct Batch {
    /// The selected topics' messages, in write order.
    messages: Vec<LogMessage>,
    /// Earliest log time of any of its messages (every topic), ns.
    min: Option<u64>,
    /// Payload bytes of its messages (every topic).
    bytes: usize,
    /// What it is, for warnings: `chunk #3 (chunk record) at byte 4107`.
    origin: String,
}

/// Per-file state of the record walk.
#[derive(Default)]
struct FileState {
    schemas: HashMap<u16, (String, String)>,
    /// File channel id → global channel index, `None` if the topic is filtered out.
    channels: HashMap<u16, Option<usize>>,
    /// The chunk just read.
    chunk: Batch,
    /// Top-level messages not yet taken in.
    loose: Batch,
    /// Messages of the selected topics read.
    messages: u64,
    /// Latest log time of those, ns.
    last: Option<u64>,
    /// Earliest log time of any message (before the topic filter), ns.
    min: Option<u64>,
}

/// What the reader handed out, for [`walk`]'s loop.
#[derive(PartialEq, Eq)]
enum Step {
    /// A chunk: its messages are in [`FileState::chunk`].
    Chunk,
    /// A top-level record.
    Record,
}

impl FileState {
    /// Handle a schema, channel or message record (top level or inside a chunk); a message
    /// goes to the chunk's batch or (top level) to the loose one.
    fn handle(
        &mut self,
        rec: R<'_>,
        in_chunk: bool,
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
                let t = header.log_time;
                self.min = Some(self.min.map_or(t, |m| m.min(t)));
                let batch = if in_chunk {
                    &mut self.chunk
                } else {
                    &mut self.loose
                };
                batch.min = Some(batch.min.map_or(t, |m| m.min(t)));
                batch.bytes += data.len();
                if let Some(channel) = idx {
                    self.messages += 1;
                    self.last = Some(self.last.map_or(t, |m| m.max(t)));
                    batch.messages.push(LogMessage {
                        channel,
                        sequence: header.sequence,
                        log_time: t,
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
    ) -> Result<Step, String> {
        match item {
            Item::Record { offset, record } => {
                if matches!(record, R::Message { .. }) && self.loose.min.is_none() {
                    self.loose.origin = format!("the top-level messages from byte {offset}");
                }
                self.handle(record, false, all, topics)?;
                Ok(Step::Record)
            }
            Item::Chunk(chunk) => {
                self.chunk.origin = format!(
                    "chunk #{} (chunk record) at byte {}",
                    chunk.number, chunk.offset
                );
                for r in chunk.records {
                    self.handle(r, true, all, topics)?;
                }
                Ok(Step::Chunk)
            }
        }
    }
}

/// Messages of a file handed over out of log-time order.
#[derive(Default)]
struct Late {
    /// Batches that held some.
    batches: u64,
    /// How many.
    messages: u64,
}

/// The consumer: `read_log`'s callback.
type On<'a> = dyn FnMut(LogEvent<'_>) -> Result<(), LogError> + 'a;

/// The most the reorder window lags behind the chunks' earliest log times, ns: 5 s, fifty
/// `/samples` batches. A file that goes back further (not one the recorder wrote) is read
/// with a warning rather than held in memory whole.
const MAX_LATENESS_NS: u64 = 5_000_000_000;

/// The reorder window over all files (see [`read_log`]).
struct Merge<'f> {
    filter: &'f Filter,
    /// Messages read and not yet final: sorted by log time, equal times in reading order.
    pending: VecDeque<LogMessage>,
    /// Every message read with a log time below it has been handed over (or left out by the
    /// time window), ns.
    frontier: u64,
    /// The largest log time read so far, in file and write order, ns.
    latest: Option<u64>,
    /// How far a message's log time has been below [`Merge::latest`] when it was read, at most,
    /// ns: the recorder writes a `/samples` batch after the cycles it spans, so about one
    /// batch's span. The frontier stays this far behind the chunks' earliest times.
    lateness: u64,
    /// Log time of the last message handed over, ns.
    last: Option<u64>,
    /// The start of the log for the window: the earliest log time of the first file with
    /// messages, as read so far; and that file's index.
    t0: Option<(u64, usize)>,
    /// The time window, `[start, end)` in ns, resolved when the first message is due.
    window: Option<(u64, u64)>,
    /// Whether the warning about an earlier start of the log was given.
    t0_warned: bool,
    /// Messages handed over.
    delivered: u64,
}

fn to_ns(seconds: f64) -> u64 {
    if seconds.is_finite() && seconds > 0.0 {
        (seconds * 1e9).round() as u64
    } else {
        0
    }
}

fn resolve(b: Option<TimeBound>, t0: u64, default: u64) -> u64 {
    match b {
        None => default,
        Some(TimeBound::Relative(s)) if s < 0.0 => t0.saturating_sub(to_ns(-s)),
        Some(TimeBound::Relative(s)) => t0.saturating_add(to_ns(s)),
        Some(TimeBound::Absolute(s)) => to_ns(s),
    }
}

impl<'f> Merge<'f> {
    fn new(filter: &'f Filter) -> Self {
        Merge {
            filter,
            pending: VecDeque::new(),
            frontier: 0,
            latest: None,
            lateness: 0,
            last: None,
            t0: None,
            window: None,
            t0_warned: false,
            delivered: 0,
        }
    }

    fn window(&mut self) -> (u64, u64) {
        if let Some(w) = self.window {
            return w;
        }
        let t0 = self.t0.map_or(0, |t| t.0);
        let w = (
            resolve(self.filter.start, t0, 0),
            resolve(self.filter.end, t0, u64::MAX),
        );
        self.window = Some(w);
        w
    }

    /// Hand `m` over if it is in the time window.
    fn deliver(
        &mut self,
        m: &LogMessage,
        channels: &[LogChannel],
        on: &mut On<'_>,
    ) -> Result<(), LogError> {
        let (start, end) = self.window();
        if m.log_time >= start && m.log_time < end {
            on(LogEvent::Message(&channels[m.channel], m))?;
            self.delivered += 1;
            self.last = Some(m.log_time);
        }
        Ok(())
    }

    /// Hand over the pending messages below `below` (all of them for `None`).
    fn release(
        &mut self,
        below: Option<u64>,
        channels: &[LogChannel],
        on: &mut On<'_>,
    ) -> Result<(), LogError> {
        while self
            .pending
            .front()
            .is_some_and(|m| below.is_none_or(|b| m.log_time < b))
        {
            let m = self.pending.pop_front().expect("a front message");
            self.deliver(&m, channels, on)?;
        }
        Ok(())
    }

    /// Take in the batch just read from file number `file` (`path`).
    fn add(
        &mut self,
        batch: &mut Batch,
        file: usize,
        path: &Path,
        late: &mut Late,
        channels: &[LogChannel],
        on: &mut On<'_>,
    ) -> Result<(), LogError> {
        let mut messages = std::mem::take(&mut batch.messages);
        let origin = std::mem::take(&mut batch.origin);
        let min = batch.min.take();
        batch.bytes = 0;
        let Some(min) = min else {
            return Ok(());
        };
        match self.t0 {
            None => self.t0 = Some((min, file)),
            Some((t0, f)) if f == file && min < t0 => {
                if self.window.is_none() {
                    self.t0 = Some((min, file));
                } else if !self.t0_warned
                    && [self.filter.start, self.filter.end]
                        .iter()
                        .any(|b| matches!(b, Some(TimeBound::Relative(_))))
                {
                    self.t0_warned = true;
                    let w = format!(
                        "{}: {origin} holds log time {:.3} s, before the start of the log taken \
                         for the time window, {:.3} s (the file's chunks are not in log-time \
                         order): the window stays relative to {:.3} s",
                        path.display(),
                        min as f64 * 1e-9,
                        t0 as f64 * 1e-9,
                        t0 as f64 * 1e-9,
                    );
                    on(LogEvent::Warning(&w))?;
                }
            }
            Some(_) => {}
        }
        for m in &messages {
            match self.latest {
                Some(l) if m.log_time < l => {
                    self.lateness = self.lateness.max((l - m.log_time).min(MAX_LATENESS_NS));
                }
                _ => self.latest = Some(m.log_time),
            }
        }
        // Stable: equal log times keep the write order.
        messages.sort_by_key(|m| m.log_time);
        let frontier = min.saturating_sub(self.lateness);
        if frontier > self.frontier {
            self.release(Some(frontier), channels, on)?;
            self.frontier = frontier;
        }
        // Below the frontier (a chunk going back in time): before everything pending.
        let early = messages.partition_point(|m| m.log_time < self.frontier);
        let rest = messages.split_off(early);
        if early > 0 {
            let (start, _) = self.window();
            let behind =
                |m: &&LogMessage| m.log_time >= start && self.last.is_some_and(|l| m.log_time < l);
            let n = messages.iter().filter(behind).count() as u64;
            if n > 0 {
                if late.batches == 0 {
                    let first = messages.iter().find(behind).map_or(0, |m| m.log_time);
                    let w = format!(
                        "{}: {origin} holds {n} messages from log time {:.3} s that are earlier \
                         than log time {:.3} s, already handed over: they follow it, out of \
                         log-time order (the file's chunks go back in time further than the \
                         reorder window of one chunk)",
                        path.display(),
                        first as f64 * 1e-9,
                        self.last.unwrap_or(0) as f64 * 1e-9,
                    );
                    on(LogEvent::Warning(&w))?;
                }
                late.batches += 1;
                late.messages += n;
            }
            for m in &messages {
                self.deliver(m, channels, on)?;
            }
        }
        merge_into(&mut self.pending, rest);
        Ok(())
    }
}

/// Merge the sorted `incoming` into the sorted `pending` (stable: equal times, `pending` first).
fn merge_into(pending: &mut VecDeque<LogMessage>, incoming: Vec<LogMessage>) {
    let Some(first) = incoming.first() else {
        return;
    };
    let keep = pending.partition_point(|m| m.log_time <= first.log_time);
    if keep == pending.len() {
        pending.extend(incoming);
    } else {
        let tail: Vec<LogMessage> = pending.drain(keep..).collect();
        pending.extend(merge(tail, incoming));
    }
}

/// Batches read ahead of the consumer, at most (each about a chunk's messages).
const IN_FLIGHT: usize = 4;

/// What the reading thread hands to the merge, with the channels seen since the last one.
struct Fed {
    /// Channels new since the last `Fed`, in the order of [`LogSummary::channels`].
    channels: Vec<LogChannel>,
    what: FedKind,
}

enum FedKind {
    /// The messages of a chunk (or of a run of top-level messages).
    Batch(Batch),
    /// The end of a file: its summary (with the warning if it was cut) and its earliest log
    /// time (every topic).
    FileEnd(FileSummary, Option<u64>),
    /// A file could not be read: the walk is over.
    Failed(LogError),
}

/// Threads that decompress chunks ahead of the reading thread: one per core, so that on two
/// cores the decompression (most of the reading) runs beside the consumer's decoding.
fn ahead_threads() -> usize {
    std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
}

/// The reading thread: walk `files` and send what they hold to `tx`, until the end, an error
/// or a consumer gone.
fn walk(files: &[PathBuf], topics: Option<&[String]>, tx: &SyncSender<Fed>) {
    let mut channels = Channels::default();
    let mut sent = 0;
    let mut send = |channels: &Channels, what: FedKind| {
        let new = channels.list[sent..].to_vec();
        sent = channels.list.len();
        tx.send(Fed {
            channels: new,
            what,
        })
        .is_ok()
    };
    for path in files {
        let mut reader = match LogReader::open(path) {
            Ok(r) => r.decompress_ahead(ahead_threads()),
            Err(e) => {
                send(&channels, FedKind::Failed(e));
                return;
            }
        };
        let mut st = FileState::default();
        loop {
            let step = match reader.read_next(|item| st.handle_item(item, &mut channels, topics)) {
                Ok(Some(Ok(step))) => step,
                Ok(None) => break,
                Ok(Some(Err(reason))) => {
                    send(&channels, FedKind::Failed(reader.malformed(reason)));
                    return;
                }
                Err(e) => {
                    send(&channels, FedKind::Failed(e));
                    return;
                }
            };
            if (step == Step::Chunk || st.loose.bytes >= LOOSE_BATCH_BYTES)
                && st.loose.min.is_some()
                && !send(&channels, FedKind::Batch(std::mem::take(&mut st.loose)))
            {
                return;
            }
            if step == Step::Chunk
                && !send(&channels, FedKind::Batch(std::mem::take(&mut st.chunk)))
            {
                return;
            }
        }
        if st.loose.min.is_some() && !send(&channels, FedKind::Batch(std::mem::take(&mut st.loose)))
        {
            return;
        }
        let mut fs = FileSummary {
            path: path.to_path_buf(),
            bytes: reader.file_len(),
            chunks: reader.chunks(),
            messages: st.messages,
            complete: matches!(reader.end(), Some(End::Complete)),
            warning: None,
        };
        if let Some(End::Cut(cut)) = reader.end() {
            fs.warning = Some(format!(
                "{}: {cut}; read {} complete chunks and {} messages{}{}",
                path.display(),
                fs.chunks,
                st.messages,
                if topics.is_some() {
                    " of the selected topics"
                } else {
                    ""
                },
                st.last.map_or(String::new(), |t| format!(
                    ", up to log time {:.3} s",
                    t as f64 * 1e-9
                )),
            ));
        }
        if !send(&channels, FedKind::FileEnd(fs, st.min)) {
            return;
        }
    }
}

/// Read the messages of `files` (one run, in rotation order; see
/// [`resolve_files`](super::resolve_files)) and hand them to `on`, in log-time order, with the
/// filter applied, and warnings for cut files.
///
/// # Streaming in log-time order
/// The files are walked in rotation order with [`LogReader`], one chunk at a time (in a file
/// without chunks, a run of top-level messages of up to 1 MiB counts as one chunk), on a thread
/// of its own that reads a few chunks ahead of `on` (which is called on the caller's thread),
/// with the chunks decompressed on one more thread per core
/// ([`LogReader::decompress_ahead`]). Only the messages that a message not yet read could
/// still precede are held: the *frontier* is the largest earliest log time (over every topic) of
/// the chunks read so far, less the largest *lateness* seen so far (how far below the latest log
/// time read a message has come, in file and write order); every message held below it is
/// final and handed over, the others wait, sorted, for the next chunk or the end of the last
/// file. This relies on no message coming later than the lateness already seen, which is how
/// the recorder writes: a `/samples` batch (stamped with its first frame) is written after the
/// `/control` cycles it spans, so the lateness is one batch's span from the first batch on,
/// whether or not a chunk is shorter than a batch (a chunk closed by the flush timer after a
/// slow stretch of the plant, or the first of a rotated file); and a rotated file goes on where
/// the previous one ended, possibly slightly before its last message. The lateness counted is
/// at most 5 s, which bounds what is held. Memory is then about one chunk's messages of the
/// selected topics and those of one lateness (one `/samples` batch's span for the recorder's
/// logs), a few chunks in flight and the reader's one chunk decompressed, whatever the length
/// of the log.
///
/// The messages come in the order of reading everything first and sorting by log time, equal
/// times in file order and, within a file, in write order. A chunk that goes back in time is
/// taken as it comes: those of its messages that are below the frontier but not below the last
/// log time handed over still come in their place; any below that (a file whose chunks are not
/// in log-time order, e.g. one written by another tool) cannot: they are handed over at once,
/// after what was already handed over, never dropped, and a [`LogEvent::Warning`] says so
/// before them (once per file, naming the first such chunk; at the file's end a count if more
/// chunks were). Likewise, the start of the log for a relative time window is the earliest log
/// time of the first file with messages as read when the first message is due; a later, earlier
/// message of that file gives a warning ([`LogSummary::start_ns`] is the whole file's earliest).
///
/// A cut file's warning comes when its end is reached, so after those of its messages that
/// were already final. A malformed file ends the read with its error, after the messages handed
/// over before it.
///
/// # Errors
/// [`LogError`] for an unreadable, non-MCAP or malformed file, or the consumer's error.
pub fn read_log(
    files: &[PathBuf],
    filter: &Filter,
    mut on: impl FnMut(LogEvent<'_>) -> Result<(), LogError>,
) -> Result<LogSummary, LogError> {
    let on: &mut On<'_> = &mut on;
    let topics = filter.topics.as_deref();
    std::thread::scope(|scope| {
        let (tx, rx) = std::sync::mpsc::sync_channel(IN_FLIGHT);
        std::thread::Builder::new()
            .name("read_log".into())
            .spawn_scoped(scope, move || walk(files, topics, &tx))
            .map_err(|e| LogError::Io {
                path: files
                    .first()
                    .map_or_else(String::new, |p| p.display().to_string()),
                source: e,
            })?;
        let mut channels: Vec<LogChannel> = Vec::new();
        let mut summary = LogSummary::default();
        let mut merge = Merge::new(filter);
        let mut late = Late::default();
        // `rx` ends when the thread is done; returning early drops it, which stops the thread.
        for fed in rx {
            channels.extend(fed.channels);
            let file = summary.files.len();
            let path = files.get(file).map_or(Path::new(""), PathBuf::as_path);
            match fed.what {
                FedKind::Batch(mut batch) => {
                    merge.add(&mut batch, file, path, &mut late, &channels, on)?;
                }
                FedKind::FileEnd(fs, min) => {
                    if late.batches > 1 {
                        let w = format!(
                            "{}: in all {} messages of {} chunks were handed over out of \
                             log-time order",
                            path.display(),
                            late.messages,
                            late.batches
                        );
                        on(LogEvent::Warning(&w))?;
                    }
                    late = Late::default();
                    if let Some(w) = &fs.warning {
                        on(LogEvent::Warning(w))?;
                    }
                    if summary.start_ns.is_none() {
                        summary.start_ns = min;
                    }
                    summary.files.push(fs);
                }
                FedKind::Failed(e) => return Err(e),
            }
        }
        merge.release(None, &channels, on)?;
        summary.delivered = merge.delivered;
        summary.channels = channels;
        Ok(summary)
    })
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

#[cfg(test)]
mod tests;
