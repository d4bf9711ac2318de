//! The reader as it was before streaming (each file read whole, sorted, merged with what
//! was left of the previous ones): the reference order for the tests. Verbatim but for its
//! visibility.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use mcap::records::Record as R;

use crate::log::{End, Item, LogError, LogReader};
use crate::replay::{FileSummary, Filter, LogChannel, LogEvent, LogMessage, LogSummary, TimeBound};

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

/// Read the messages of `files` (one run, in rotation order; see
/// [`resolve_files`](super::resolve_files)) and hand them to `on`, in log-time order, with the
/// filter applied, and warnings for cut files.
///
/// # Errors
/// [`LogError`] for an unreadable, non-MCAP or malformed file, or the consumer's error.
pub(super) fn read_log(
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
