//! Small logs written with the `mcap` crate's writer, and what they hold according to the
//! `mcap` crate's own parser, for the tests of this module.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::PathBuf;

use mcap::records::{op, MessageHeader, Metadata, Record};
use mcap::{Attachment, Compression, WriteOptions};

/// A log of `n` messages on `/a` (with a schema) and `/b` (without), chunks of about
/// `chunk_size` bytes, metadata `run` before the messages and `midway` in the middle, and an
/// attachment `config.toml`.
pub(crate) fn write_log(n: u32, chunk_size: u64, compression: Option<Compression>) -> Vec<u8> {
    let mut w = WriteOptions::new()
        .compression(compression)
        .chunk_size(Some(chunk_size))
        .create(Cursor::new(Vec::new()))
        .unwrap();
    let schema = w.add_schema("shakerd.Test", "jsonschema", b"{}").unwrap();
    let a = w
        .add_channel(schema, "/a", "json", &BTreeMap::new())
        .unwrap();
    let b = w.add_channel(0, "/b", "json", &BTreeMap::new()).unwrap();
    let metadata = |name: &str| Metadata {
        name: name.into(),
        metadata: BTreeMap::from([("seed".to_string(), "1".to_string())]),
    };
    w.write_metadata(&metadata("run")).unwrap();
    w.attach(&Attachment {
        log_time: 0,
        create_time: 0,
        name: "config.toml".into(),
        media_type: "application/toml".into(),
        data: Cow::Borrowed(b"[run]\nseed = 1\n"),
    })
    .unwrap();
    for i in 0..n {
        let payload = format!("{{\"i\":{i},\"pad\":\"{}\"}}", "x".repeat(i as usize % 17));
        let header = MessageHeader {
            channel_id: if i % 3 == 2 { b } else { a },
            sequence: i,
            log_time: u64::from(i) * 1_000_000,
            publish_time: u64::from(i) * 1_000_000,
        };
        w.write_to_known_channel(&header, payload.as_bytes())
            .unwrap();
        if i == n / 2 {
            w.write_metadata(&metadata("midway")).unwrap();
        }
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}

/// The top-level records of a good file: (offset, opcode, bytes with opcode and length).
pub(crate) fn top_level(buf: &[u8]) -> Vec<(usize, u8, usize)> {
    let mut out = Vec::new();
    let mut off = 8;
    while off + 9 <= buf.len() {
        let len = u64::from_le_bytes(buf[off + 1..off + 9].try_into().unwrap());
        let Some(end) = usize::try_from(len)
            .ok()
            .and_then(|l| (off + 9).checked_add(l))
        else {
            break;
        };
        out.push((off, buf[off], end - off));
        off = end;
    }
    out
}

/// What a prefix of a good file holds in whole records, by the `mcap` crate's parser.
#[derive(Debug, Default, PartialEq, Eq)]
pub(crate) struct Holds {
    /// Messages per topic.
    pub per_topic: BTreeMap<String, u64>,
    /// Metadata records.
    pub metadata: u64,
    /// Attachments.
    pub attachments: u64,
    /// Complete chunks.
    pub chunks: u64,
    /// Where the last complete data-section record ends.
    pub end: usize,
}

impl Holds {
    /// All messages.
    pub fn messages(&self) -> u64 {
        self.per_topic.values().sum()
    }
}

/// What the first `upto` bytes of the good file `buf` hold in complete data-section records.
/// The offset of chunk `k` (1 = the first) in a good file.
pub(crate) fn chunk_at(buf: &[u8], k: usize) -> usize {
    top_level(buf)
        .into_iter()
        .filter(|r| r.1 == op::CHUNK)
        .nth(k - 1)
        .unwrap()
        .0
}

pub(crate) fn holds(buf: &[u8], upto: usize) -> Holds {
    let mut h = Holds {
        end: 8,
        ..Holds::default()
    };
    let mut topics = BTreeMap::new();
    for (off, opcode, len) in top_level(buf) {
        if off + len > upto || opcode == op::DATA_END {
            break;
        }
        h.end = off + len;
        let body = &buf[off + 9..off + len];
        let mut count = |r: Record<'_>| match r {
            Record::Channel(c) => {
                topics.insert(c.id, c.topic);
            }
            Record::Message { header, .. } => {
                *h.per_topic
                    .entry(topics[&header.channel_id].clone())
                    .or_insert(0) += 1;
            }
            Record::Metadata(_) => h.metadata += 1,
            Record::Attachment { .. } => h.attachments += 1,
            _ => {}
        };
        match mcap::parse_record(opcode, body).unwrap() {
            Record::Chunk { header, data } => {
                h.chunks += 1;
                for r in mcap::read::ChunkReader::new(header, &data).unwrap() {
                    count(r.unwrap());
                }
            }
            r => count(r),
        }
    }
    h
}

/// A fresh, empty directory for one test.
pub(crate) fn tmp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir()
        .join(format!("shakerd-log-tests-{}", std::process::id()))
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
