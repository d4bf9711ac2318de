//! Chunks decompressed ahead of the consumer, on threads of their own
//! ([`LogReader::decompress_ahead`](super::LogReader::decompress_ahead)).
//!
//! The framing stays on the caller's thread and in file order: each chunk, still compressed,
//! goes to the next worker in turn with a reply channel of its own, and takes its place in the
//! queue with the top-level records around it (owned, since the crate's reader reuses its
//! buffer). The consumer takes the queue in order, waiting for a chunk's reply when it gets
//! there, so the items and their order are the same as without read-ahead; an error of the
//! framing is queued in its place and ends the read-ahead.

use std::collections::VecDeque;
use std::io::{Read, Seek};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::thread::JoinHandle;

use mcap::records::{ChunkHeader, Record};

use super::{chunk, Framing, LogError, Raw};

/// Decompression threads, at most.
pub const MAX_AHEAD_THREADS: usize = 8;

/// Top-level records held ahead of the consumer, at most, bytes in the file (a file of
/// top-level messages without chunks is read ahead about this far, plus one record).
pub const MAX_AHEAD_BYTES: usize = 4 << 20;

/// A chunk's decompressed records field, or why it is unreadable; and a buffer to reuse.
pub(super) struct Opened {
    pub(super) plain: Result<Vec<u8>, String>,
    pub(super) spare: Vec<u8>,
}

/// One chunk to decompress (its data, and a buffer for the result), and where the reply goes.
struct Job {
    header: ChunkHeader,
    data: Vec<u8>,
    out: Vec<u8>,
    reply: SyncSender<Opened>,
}

/// An item read ahead, in file order.
pub(super) enum Pending {
    Record {
        offset: u64,
        record: Record<'static>,
        /// Its bytes in the file, for [`MAX_AHEAD_BYTES`].
        bytes: usize,
    },
    Chunk {
        offset: u64,
        number: u64,
        header: ChunkHeader,
        opened: Receiver<Opened>,
    },
    Failed(LogError),
}

/// The workers and the queue.
pub(super) struct Ahead {
    /// Per worker, where its jobs go (dropped first, which ends the worker).
    jobs: Vec<SyncSender<Job>>,
    workers: Vec<JoinHandle<()>>,
    /// The worker that gets the next chunk.
    turn: usize,
    pub(super) queue: VecDeque<Pending>,
    /// Chunks in the queue.
    pub(super) chunks: usize,
    /// Bytes in the file of the top-level records in the queue.
    pub(super) record_bytes: usize,
    /// The zstd context of [`Ahead::submit`] when no worker is left.
    zstd: Option<chunk::Zstd>,
    /// Buffers to reuse (a chunk's data, a decompressed chunk), at most [`Self::max_chunks`]
    /// × 2 + 2: a few MiB, and no page faults of a fresh allocation per chunk.
    spare: Vec<Vec<u8>>,
}

impl Ahead {
    /// `threads` workers; a worker that cannot be started leaves the others (and with none,
    /// the chunks are decompressed on the caller's thread: see [`Ahead::submit`]).
    pub(super) fn new(threads: usize) -> Self {
        let mut jobs = Vec::new();
        let mut workers = Vec::new();
        for i in 0..threads {
            let (tx, rx) = sync_channel::<Job>(2);
            let spawned = std::thread::Builder::new()
                .name(format!("log_zstd_{i}"))
                .spawn(move || work(&rx));
            if let Ok(handle) = spawned {
                jobs.push(tx);
                workers.push(handle);
            }
        }
        Ahead {
            jobs,
            workers,
            turn: 0,
            queue: VecDeque::new(),
            chunks: 0,
            record_bytes: 0,
            zstd: None,
            spare: Vec::new(),
        }
    }

    /// Keep `buf` for a later chunk.
    pub(super) fn give_back(&mut self, buf: Vec<u8>) {
        if self.spare.len() < 2 * self.max_chunks() + 2 && buf.capacity() > 0 {
            self.spare.push(buf);
        }
    }

    /// Chunks in flight, at most.
    fn max_chunks(&self) -> usize {
        2 * self.jobs.len().max(1)
    }

    /// Frame records into the queue until it holds [`Self::max_chunks`] chunks or
    /// [`MAX_AHEAD_BYTES`] of top-level records, or the framing ends.
    pub(super) fn fill<R: Read + Seek>(&mut self, framing: &mut Framing<R>) {
        while self.chunks < self.max_chunks() && self.record_bytes < MAX_AHEAD_BYTES {
            let next = framing.next(|raw| match raw {
                Raw::Record {
                    offset,
                    record,
                    bytes,
                } => Pending::Record {
                    offset,
                    record: record.into_owned(),
                    bytes,
                },
                Raw::Chunk {
                    offset,
                    number,
                    header,
                    data,
                } => {
                    let mut buf = self.spare.pop().unwrap_or_default();
                    buf.clear();
                    buf.extend_from_slice(&data);
                    Pending::Chunk {
                        offset,
                        number,
                        opened: self.submit(header.clone(), buf),
                        header,
                    }
                }
            });
            match next {
                Ok(Some(p)) => {
                    match &p {
                        Pending::Record { bytes, .. } => self.record_bytes += bytes,
                        Pending::Chunk { .. } => self.chunks += 1,
                        Pending::Failed(_) => {}
                    }
                    self.queue.push_back(p);
                }
                Ok(None) => break,
                Err(e) => {
                    self.queue.push_back(Pending::Failed(e));
                    break;
                }
            }
        }
    }

    /// Hand a chunk to the next worker (decompress it here if none is left).
    fn submit(&mut self, header: ChunkHeader, data: Vec<u8>) -> Receiver<Opened> {
        let (reply, opened) = sync_channel(1);
        let mut job = Job {
            header,
            data,
            out: self.spare.pop().unwrap_or_default(),
            reply,
        };
        while !self.jobs.is_empty() {
            let i = self.turn % self.jobs.len();
            match self.jobs[i].send(job) {
                Ok(()) => {
                    self.turn = i + 1;
                    return opened;
                }
                // That worker is gone (it cannot be, short of a panic): the others take it.
                Err(e) => {
                    job = e.0;
                    self.jobs.remove(i);
                }
            }
        }
        let (opened_here, reply) = open(job, &mut self.zstd);
        let _ = reply.send(opened_here);
        opened
    }
}

impl Drop for Ahead {
    fn drop(&mut self) {
        self.jobs.clear();
        self.queue.clear();
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

/// A worker: decompress and check each chunk it is given, with one zstd context kept.
fn work(jobs: &Receiver<Job>) {
    let mut zstd = None;
    for job in jobs {
        let (opened, reply) = open(job, &mut zstd);
        // A consumer gone has nothing to be told.
        let _ = reply.send(opened);
    }
}

/// The records field of the job's chunk, decompressed and CRC-checked (see
/// `chunk::decompress`), and where it goes.
fn open(job: Job, zstd: &mut Option<chunk::Zstd>) -> (Opened, SyncSender<Opened>) {
    let Job {
        header,
        data,
        mut out,
        reply,
    } = job;
    let checked = chunk::decompress(&header, &data, &mut out, zstd).map(|_| ());
    // An uncompressed chunk's records are its data itself.
    let (plain, spare) = if header.compression.is_empty() {
        (data, out)
    } else {
        (out, data)
    };
    (
        Opened {
            plain: checked.map(|()| plain),
            spare,
        },
        reply,
    )
}
