//! [`LogReader`]: one MCAP file, record by record, in bounded memory, tolerant of a cut end.
//!
//! The framing is the `mcap` crate's streaming reader
//! ([`mcap::sans_io::linear_reader::LinearReader`]) with whole chunk records emitted and a
//! [`MAX_RECORD_BYTES`] limit on any record. Around it, this reader
//! - counts the bytes of every record it hands out, so it knows each one's byte offset;
//! - feeds the crate's reader at most the bytes the file had when it was opened, so when the
//!   crate's reader asks for more after the last byte, the file was cut (or has no footer):
//!   that is an [`End::Cut`] saying where and inside which record, not an error;
//! - decompresses each chunk itself (the crate's reader does not say where a chunk starts),
//!   with the memory bounded by what the data really holds, and checks its CRC before any of
//!   its records is parsed;
//! - checks every length inside a record before `mcap::parse_record` sees it.
//!
//! Memory: the largest record (at most [`MAX_RECORD_BYTES`]) plus one chunk decompressed (at
//! most [`MAX_CHUNK_BYTES`](super::MAX_CHUNK_BYTES)) and its parsed records, whatever the
//! size of the file; with [`LogReader::decompress_ahead`], plus the chunks in flight.
//!
//! Decompression is most of the cost of reading a log (the recorder's samples compress only
//! about 1.5:1, so zstd spends its time on literals): [`LogReader::decompress_ahead`] moves it
//! to threads of their own, a few chunks ahead, the items and errors unchanged.

use std::borrow::Cow;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use mcap::records::{op, ChunkHeader, Record};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::McapError;

use super::check::check_record;
use super::chunk;
use super::error::{io_err, LogError};

mod ahead;

use ahead::{Ahead, Pending};
pub use ahead::{MAX_AHEAD_BYTES, MAX_AHEAD_THREADS};

/// Largest record accepted, bytes (the chunk records the recorder writes are about 1 MiB).
pub const MAX_RECORD_BYTES: u64 = 1 << 30;

/// Bytes read from the file at a time, at least.
const READ_BYTES: usize = 1 << 16;

/// Opcode (1 byte) and length (8 bytes) in front of every record.
const RECORD_HEADER: u64 = 9;

/// The name of a record type, for messages.
pub(crate) fn op_name(opcode: u8) -> &'static str {
    match opcode {
        op::HEADER => "header record",
        op::FOOTER => "footer record",
        op::SCHEMA => "schema record",
        op::CHANNEL => "channel record",
        op::MESSAGE => "message record",
        op::CHUNK => "chunk record",
        op::MESSAGE_INDEX => "message index record",
        op::CHUNK_INDEX => "chunk index record",
        op::ATTACHMENT => "attachment record",
        op::ATTACHMENT_INDEX => "attachment index record",
        op::STATISTICS => "statistics record",
        op::METADATA => "metadata record",
        op::METADATA_INDEX => "metadata index record",
        op::SUMMARY_OFFSET => "summary offset record",
        op::DATA_END => "data end record",
        _ => "record of unknown opcode",
    }
}

/// A chunk, decompressed, its CRC checked and its records parsed.
#[derive(Debug)]
pub struct Chunk<'a> {
    /// Byte offset of the chunk record's opcode in the file.
    pub offset: u64,
    /// Its number in the file: 1 for the first chunk.
    pub number: u64,
    /// Its header (times, sizes, compression, CRC).
    pub header: ChunkHeader,
    /// Its records (schemas, channels, messages), in order.
    pub records: Vec<Record<'a>>,
}

/// One step through a file's data section: a top-level record or a whole chunk. Records
/// after the data end record (the summary section, an index of what came before) are checked
/// and parsed but not handed out; the footer ends the walk.
#[derive(Debug)]
pub enum Item<'a> {
    /// A top-level record other than a chunk (header, schema, channel, message, metadata,
    /// attachment, message index, ...).
    Record {
        /// Byte offset of its opcode in the file.
        offset: u64,
        /// The record.
        record: Record<'a>,
    },
    /// A chunk and its records.
    Chunk(Chunk<'a>),
}

impl Item<'_> {
    /// Byte offset of the record (or chunk record) in the file.
    pub fn offset(&self) -> u64 {
        match self {
            Item::Record { offset, .. } => *offset,
            Item::Chunk(c) => c.offset,
        }
    }

    /// What it is, for messages: `metadata record`, `chunk #3 (chunk record)`.
    pub fn describe(&self) -> String {
        match self {
            Item::Record { record, .. } => op_name(record.opcode()).to_string(),
            Item::Chunk(c) => format!("chunk #{} (chunk record)", c.number),
        }
    }
}

/// Where a file that did not end with its footer stops being readable.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cut {
    /// Byte offset of the first byte not read: the end of the last complete record.
    pub offset: u64,
    /// Bytes in the file.
    pub total: u64,
    /// What was found there and what was dropped, e.g. `cut at byte 4107 of 5000 inside a
    /// chunk record that declares 2000 bytes, 884 present; ...`.
    pub reason: String,
}

impl std::fmt::Display for Cut {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.reason)
    }
}

/// How a file's walk ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum End {
    /// At the footer: the file is complete.
    Complete,
    /// At the end of the last complete record: the writer did not finish (a cut file or one
    /// still being written).
    Cut(Cut),
}

enum State {
    Reading,
    Done(End),
    Failed,
}

/// Reads one MCAP file front to back (see the [module](self) documentation).
///
/// ```no_run
/// # fn main() -> Result<(), daemon::log::LogError> {
/// use daemon::log::{Item, LogReader};
/// let mut reader = LogReader::open("run_000.mcap".as_ref())?;
/// let mut messages = 0;
/// while let Some(()) = reader.read_next(|item| match item {
///     Item::Chunk(c) => messages += c.records.len(),
///     Item::Record { .. } => {}
/// })? {}
/// println!("{messages} records in chunks; {:?}", reader.end());
/// # Ok(())
/// # }
/// ```
pub struct LogReader<R> {
    framing: Framing<R>,
    /// The current chunk, decompressed (kept between chunks to reuse its memory).
    plain: Vec<u8>,
    /// The zstd context, made at the first compressed chunk and kept.
    zstd: Option<chunk::Zstd>,
    /// Chunks decompressed ahead on threads of their own, if asked for.
    ahead: Option<Ahead>,
    /// Chunks handed out.
    chunks: u64,
    /// Offset and description of the item last handed out.
    last: (u64, String),
    /// An error was handed out: the walk is over.
    failed: bool,
}

/// The file's records, framed by the crate's reader and parsed, chunks still compressed.
struct Framing<R> {
    input: R,
    path: String,
    /// The file's size when opened, or where it was found to end.
    total: u64,
    /// Bytes of the file read (the magic included).
    fed: u64,
    /// Byte offset of the next top-level record.
    offset: u64,
    records: LinearReader,
    /// Chunks framed.
    chunks: u64,
    /// Past the data end record.
    summary: bool,
    state: State,
}

/// A top-level record or a chunk still compressed, as framed.
enum Raw<'a> {
    Record {
        offset: u64,
        record: Record<'a>,
        /// Its length in the file (header included).
        bytes: usize,
    },
    Chunk {
        offset: u64,
        number: u64,
        header: ChunkHeader,
        data: Cow<'a, [u8]>,
    },
}

impl<R> std::fmt::Debug for LogReader<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogReader")
            .field("path", &self.framing.path)
            .field("total", &self.framing.total)
            .field("offset", &self.framing.offset)
            .finish_non_exhaustive()
    }
}

impl LogReader<File> {
    /// Open `path` and check its magic. Its size now is its end: a file still being written is
    /// read up to here.
    ///
    /// # Errors
    /// [`LogError::Io`], [`LogError::NotMcap`].
    pub fn open(path: &Path) -> Result<Self, LogError> {
        let file = File::open(path).map_err(io_err(path))?;
        let total = file.metadata().map_err(io_err(path))?.len();
        LogReader::new(file, total, &path.display().to_string())
    }
}

impl<R: Read + Seek> LogReader<R> {
    /// A reader of `total` bytes of `input`, from its current position, which must be the
    /// start of the file; `path` names it in messages. Reads and checks the magic.
    ///
    /// # Errors
    /// [`LogError::Io`], [`LogError::NotMcap`].
    pub fn new(mut input: R, total: u64, path: &str) -> Result<Self, LogError> {
        let mut magic = [0u8; 8];
        let n_magic = total.min(8) as usize;
        input
            .read_exact(&mut magic[..n_magic])
            .map_err(io_err(Path::new(path)))?;
        if n_magic < 8 || magic != mcap::MAGIC {
            return Err(LogError::NotMcap {
                path: path.to_string(),
                reason: if total == 0 {
                    "the file is empty".into()
                } else {
                    format!(
                        "bad magic at byte 0: {:02x?} instead of {:02x?}",
                        &magic[..n_magic],
                        mcap::MAGIC
                    )
                },
            });
        }
        let options = LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_emit_chunks(true)
            .with_record_length_limit(MAX_RECORD_BYTES as usize);
        Ok(LogReader {
            framing: Framing {
                input,
                path: path.to_string(),
                total,
                fed: 8,
                offset: 8,
                records: LinearReader::new_with_options(options),
                chunks: 0,
                summary: false,
                state: State::Reading,
            },
            plain: Vec::new(),
            zstd: None,
            ahead: None,
            chunks: 0,
            last: (0, String::new()),
            failed: false,
        })
    }

    /// Decompress chunks ahead of the consumer on `threads` threads of their own (at most
    /// [`MAX_AHEAD_THREADS`]; 0 or 1 keeps decompressing on the caller's thread), up to
    /// `2 × threads` chunks and [`MAX_AHEAD_BYTES`] of top-level records ahead. The items, their
    /// order, the end and the errors are the same: only the work moves. Memory grows by the
    /// chunks in flight, compressed and decompressed.
    /// Call it before the first [`Self::read_next`] (it starts a new queue).
    #[must_use]
    pub fn decompress_ahead(mut self, threads: usize) -> Self {
        debug_assert!(
            self.framing.offset == 8,
            "decompress_ahead after the walk began"
        );
        let threads = threads.min(MAX_AHEAD_THREADS);
        self.ahead = (threads > 1).then(|| Ahead::new(threads));
        self
    }

    /// The file, as given.
    pub fn path(&self) -> &str {
        &self.framing.path
    }

    /// Bytes in the file (its size when opened).
    pub fn file_len(&self) -> u64 {
        self.framing.total
    }

    /// Chunks handed out so far.
    pub fn chunks(&self) -> u64 {
        self.chunks
    }

    /// How the walk ended; `None` while reading, or after an error.
    pub fn end(&self) -> Option<&End> {
        if self.failed || self.ahead.as_ref().is_some_and(|a| !a.queue.is_empty()) {
            return None;
        }
        match &self.framing.state {
            State::Done(end) => Some(end),
            _ => None,
        }
    }

    /// A [`LogError::Malformed`] at the item last handed out by [`Self::read_next`], for a
    /// consumer that finds a record parsed but makes no sense (e.g. a message on a channel
    /// that was not defined before it).
    pub fn malformed(&self, reason: impl Into<String>) -> LogError {
        LogError::Malformed {
            path: self.framing.path.clone(),
            offset: self.last.0,
            record: self.last.1.clone(),
            reason: reason.into(),
        }
    }

    /// Hand the next item to `f` and return what it returns; `Ok(None)` at the end of the
    /// walk (then see [`Self::end`]).
    ///
    /// # Errors
    /// [`LogError::Io`]; [`LogError::Malformed`] for a complete record that does not parse, a
    /// chunk that does not decompress or fails its CRC, a length past the limits. After an
    /// error the walk is over: further calls return `Ok(None)`.
    pub fn read_next<T>(&mut self, f: impl FnOnce(Item<'_>) -> T) -> Result<Option<T>, LogError> {
        let result = self.step(f);
        if result.is_err() {
            self.failed = true;
        }
        result
    }

    fn step<T>(&mut self, f: impl FnOnce(Item<'_>) -> T) -> Result<Option<T>, LogError> {
        if self.failed {
            return Ok(None);
        }
        let Some(ahead) = &mut self.ahead else {
            let (plain, zstd) = (&mut self.plain, &mut self.zstd);
            let (chunks, last) = (&mut self.chunks, &mut self.last);
            // A chunk that does not open: its offset, number and the reason.
            type Fault = (u64, u64, String);
            let next = self.framing.next(|raw| -> Result<T, Fault> {
                // Outlives `item`: an uncompressed chunk's records borrow it.
                let chunk_data;
                let item = match raw {
                    Raw::Record { offset, record, .. } => Item::Record { offset, record },
                    Raw::Chunk {
                        offset,
                        number,
                        header,
                        data,
                    } => {
                        chunk_data = data;
                        let fault = |reason| (offset, number, reason);
                        let plain =
                            chunk::decompress(&header, &chunk_data, plain, zstd).map_err(fault)?;
                        let records = chunk::records(plain).map_err(fault)?;
                        Item::Chunk(Chunk {
                            offset,
                            number,
                            header,
                            records,
                        })
                    }
                };
                Ok(hand_out(item, chunks, last, f))
            })?;
            return match next {
                None => Ok(None),
                Some(Ok(t)) => Ok(Some(t)),
                Some(Err((offset, number, reason))) => {
                    Err(malformed_chunk(&self.framing.path, offset, number, reason))
                }
            };
        };
        ahead.fill(&mut self.framing);
        let item = match ahead.queue.pop_front() {
            None => return Ok(None),
            Some(Pending::Failed(e)) => return Err(e),
            Some(Pending::Record {
                offset,
                record,
                bytes,
            }) => {
                ahead.record_bytes -= bytes;
                Item::Record { offset, record }
            }
            Some(Pending::Chunk {
                offset,
                number,
                header,
                opened,
            }) => {
                ahead.chunks -= 1;
                let path = &self.framing.path;
                let malformed = |reason| malformed_chunk(path, offset, number, reason);
                let opened = opened.recv().map_err(|_| {
                    malformed("its decompression thread stopped before it was done".into())
                })?;
                ahead.give_back(opened.spare);
                let plain = opened.plain.map_err(malformed)?;
                ahead.give_back(std::mem::replace(&mut self.plain, plain));
                let records = chunk::records(&self.plain).map_err(malformed)?;
                Item::Chunk(Chunk {
                    offset,
                    number,
                    header,
                    records,
                })
            }
        };
        Ok(Some(hand_out(item, &mut self.chunks, &mut self.last, f)))
    }
}

/// Count `item` and remember what it was (for [`LogReader::malformed`]), then hand it to `f`.
fn hand_out<T>(
    item: Item<'_>,
    chunks: &mut u64,
    last: &mut (u64, String),
    f: impl FnOnce(Item<'_>) -> T,
) -> T {
    if matches!(item, Item::Chunk(_)) {
        *chunks += 1;
    }
    *last = (item.offset(), item.describe());
    f(item)
}

/// A [`LogError::Malformed`] for chunk `number` at `offset` of `path`.
fn malformed_chunk(path: &str, offset: u64, number: u64, reason: String) -> LogError {
    LogError::Malformed {
        path: path.to_string(),
        offset,
        record: format!("chunk #{number} (chunk record)"),
        reason,
    }
}

impl<R: Read + Seek> Framing<R> {
    /// Hand the next top-level record or chunk of the data section to `f` and return what it
    /// returns; `Ok(None)` at the end. After an error the walk is over.
    fn next<T>(&mut self, f: impl FnOnce(Raw<'_>) -> T) -> Result<Option<T>, LogError> {
        let result = self.frame(f);
        if result.is_err() {
            self.state = State::Failed;
        }
        result
    }

    fn frame<T>(&mut self, f: impl FnOnce(Raw<'_>) -> T) -> Result<Option<T>, LogError> {
        loop {
            if !matches!(self.state, State::Reading) {
                return Ok(None);
            }
            let (opcode, data) = match self.records.next_event() {
                Some(Ok(LinearReadEvent::Record { opcode, data })) => (opcode, data),
                Some(Ok(LinearReadEvent::ReadRequest(n))) => {
                    if !self.feed(n)? {
                        let cut = self.cut()?;
                        self.state = State::Done(End::Cut(cut));
                    }
                    continue;
                }
                Some(Err(e)) => {
                    let cut = self.framing_error(e)?;
                    self.state = State::Done(End::Cut(cut));
                    continue;
                }
                // The crate's reader ends after the footer (where this walk stops) or once told
                // the input ended (which this reader never does): defensive only.
                None => {
                    let cut = self.cut()?;
                    self.state = State::Done(End::Cut(cut));
                    continue;
                }
            };
            let offset = self.offset;
            self.offset += RECORD_HEADER + data.len() as u64;
            let path = &self.path;
            let malformed = |record: String, reason: String| LogError::Malformed {
                path: path.clone(),
                offset,
                record,
                reason,
            };
            let name = || op_name(opcode).to_string();
            check_record(opcode, data).map_err(|r| malformed(name(), r))?;
            let record =
                mcap::parse_record(opcode, data).map_err(|e| malformed(name(), e.to_string()))?;
            let raw = match record {
                Record::Footer(_) => {
                    self.state = State::Done(End::Complete);
                    continue;
                }
                Record::DataEnd(_) => {
                    self.summary = true;
                    continue;
                }
                _ if self.summary => continue,
                Record::Chunk { header, data } => {
                    self.chunks += 1;
                    Raw::Chunk {
                        offset,
                        number: self.chunks,
                        header,
                        data,
                    }
                }
                record => Raw::Record {
                    offset,
                    record,
                    bytes: RECORD_HEADER as usize + data.len(),
                },
            };
            return Ok(Some(f(raw)));
        }
    }

    /// Hand the crate's reader at least `n` more bytes, or what is left of the file: `false`
    /// if nothing is left.
    fn feed(&mut self, n: usize) -> Result<bool, LogError> {
        let left = self.total - self.fed;
        if left == 0 {
            return Ok(false);
        }
        // Bounded: `want` is at most what is left of the file, and the crate's reader asks
        // for a record's bytes only after checking its length against `MAX_RECORD_BYTES`.
        let want = (n.max(READ_BYTES) as u64).min(left) as usize;
        let buf = self.records.insert(want);
        let mut got = 0;
        while got < want {
            match self.input.read(&mut buf[got..]) {
                Ok(0) => break,
                Ok(k) => got += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(io_err(Path::new(&self.path))(e)),
            }
        }
        if got < want {
            // The file shrank since it was opened: it ends here.
            self.total = self.fed + got as u64;
        }
        if got == 0 {
            return Ok(false);
        }
        self.records.notify_read(got);
        self.fed += got as u64;
        Ok(true)
    }

    /// The crate's reader failed on the record at `self.offset`: a cut if the record's length
    /// runs past the end of the file, else a malformed record.
    fn framing_error(&mut self, e: McapError) -> Result<Cut, LogError> {
        let (opcode, reason) = match e {
            McapError::RecordTooLarge { opcode, len } => {
                let avail = self.total.saturating_sub(self.offset + RECORD_HEADER);
                if len > avail {
                    return Ok(self.cut_inside(opcode, len, avail));
                }
                (
                    opcode,
                    format!(
                        "declares {len} bytes, more than the limit of {MAX_RECORD_BYTES} for one \
                         record: corrupt length"
                    ),
                )
            }
            other => (self.peek_header()?.0, other.to_string()),
        };
        Err(LogError::Malformed {
            path: self.path.clone(),
            offset: self.offset,
            record: op_name(opcode).to_string(),
            reason,
        })
    }

    /// The opcode and declared length of the record at `self.offset`, read again from the
    /// file (the walk is over when this is needed).
    fn peek_header(&mut self) -> Result<(u8, u64), LogError> {
        let mut head = [0u8; RECORD_HEADER as usize];
        self.input
            .seek(SeekFrom::Start(self.offset))
            .and_then(|_| self.input.read_exact(&mut head))
            .map_err(io_err(Path::new(&self.path)))?;
        let mut len = [0u8; 8];
        len.copy_from_slice(&head[1..]);
        Ok((head[0], u64::from_le_bytes(len)))
    }

    /// Every byte of the file was read and the crate's reader wants more: describe the cut.
    fn cut(&mut self) -> Result<Cut, LogError> {
        let (offset, total) = (self.offset, self.total);
        let left = total - offset;
        if left == 0 {
            return Ok(Cut {
                offset,
                total,
                reason: format!(
                    "ends at byte {total} after a complete record, without a footer (the writer \
                     did not finish); nothing after that point was written"
                ),
            });
        }
        if left < RECORD_HEADER {
            return Ok(Cut {
                offset,
                total,
                reason: format!(
                    "cut at byte {offset} of {total} inside a record header: the last {left} \
                     bytes were dropped"
                ),
            });
        }
        let (opcode, len) = self.peek_header()?;
        let avail = left - RECORD_HEADER;
        if len <= avail {
            return Err(LogError::Malformed {
                path: self.path.clone(),
                offset,
                record: op_name(opcode).to_string(),
                reason: format!(
                    "the record's {len} bytes are all in the file, yet it did not read as one"
                ),
            });
        }
        Ok(self.cut_inside(opcode, len, avail))
    }

    /// The file ends inside the record at `self.offset`, which declares `len` bytes of which
    /// `avail` are present.
    fn cut_inside(&self, opcode: u8, len: u64, avail: u64) -> Cut {
        let (offset, total) = (self.offset, self.total);
        let declared = if len == u64::MAX {
            "whose length was never written: the writer was still filling it".to_string()
        } else {
            format!("that declares {len} bytes, {avail} present")
        };
        Cut {
            offset,
            total,
            reason: format!(
                "cut at byte {offset} of {total} inside a {} {declared}; the last {} bytes \
                 (the incomplete record and anything after it) were dropped",
                op_name(opcode),
                total - offset
            ),
        }
    }
}

#[cfg(test)]
mod tests;
