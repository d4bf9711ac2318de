//! The reader on logs written by the `mcap` crate, cut and corrupted; the reference for what a
//! prefix holds is the `mcap` crate's own parser ([`holds`]).

use std::collections::BTreeMap;
use std::io::{Cursor, Read, Seek, SeekFrom};

use mcap::records::{op, Record};
use mcap::Compression;

use super::*;
use crate::log::testlog::{chunk_at, holds, top_level, write_log, Holds};

/// Read all of `buf` as `name`: what was handed out (as [`Holds`], `end` = where the readable
/// part ends), and the end or the error.
fn walk(buf: &[u8], name: &str) -> (Holds, Result<End, LogError>) {
    walk_input(Cursor::new(buf), buf.len() as u64, name)
}

/// [`walk_one`] with the chunks decompressed on the caller's thread and ahead on two threads:
/// the same items, end and error either way.
fn walk_input<R: Read + Seek + Clone>(
    input: R,
    total: u64,
    name: &str,
) -> (Holds, Result<End, LogError>) {
    let inline = walk_one(input.clone(), total, name, 1);
    let ahead = walk_one(input, total, name, 2);
    assert_eq!(
        format!("{inline:?}"),
        format!("{ahead:?}"),
        "{name}: read ahead on two threads, the walk differs"
    );
    inline
}

fn walk_one<R: Read + Seek>(
    input: R,
    total: u64,
    name: &str,
    threads: usize,
) -> (Holds, Result<End, LogError>) {
    let mut h = Holds::default();
    let mut reader = match LogReader::new(input, total, name) {
        Ok(r) => r.decompress_ahead(threads),
        Err(e) => return (h, Err(e)),
    };
    let mut topics = BTreeMap::new();
    let mut count = |h: &mut Holds, r: &Record<'_>| match r {
        Record::Channel(c) => {
            topics.insert(c.id, c.topic.clone());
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
    let result = loop {
        match reader.read_next(|item| match item {
            Item::Record { record, .. } => count(&mut h, &record),
            Item::Chunk(c) => {
                h.chunks += 1;
                assert_eq!(c.number, h.chunks);
                c.records.iter().for_each(|r| count(&mut h, r));
            }
        }) {
            Ok(Some(())) => {}
            Ok(None) => break Ok(reader.end().cloned().expect("an end after the walk")),
            Err(e) => break Err(e),
        }
    };
    h.end = match &result {
        Ok(End::Cut(c)) => c.offset as usize,
        _ => total as usize,
    };
    // An error ends the walk for good.
    assert!(reader.read_next(|_| ()).unwrap().is_none());
    (h, result)
}

fn data_end(buf: &[u8]) -> usize {
    top_level(buf)
        .into_iter()
        .find(|r| r.1 == op::DATA_END)
        .unwrap()
        .0
}

#[test]
fn a_complete_file_reads_to_its_footer() {
    for compression in [Some(Compression::Zstd), None] {
        let buf = write_log(300, 512, compression);
        let (got, end) = walk(&buf, "good.mcap");
        assert_eq!(end.unwrap(), End::Complete);
        let want = holds(&buf, buf.len());
        assert!(want.chunks > 10, "{} chunks", want.chunks);
        assert_eq!(want.messages(), 300);
        assert_eq!((got.metadata, got.attachments), (2, 1));
        assert_eq!(
            got,
            Holds {
                end: got.end,
                ..want
            }
        );
    }
}

#[test]
fn a_file_cut_at_any_byte_reads_every_complete_record_and_says_where() {
    let buf = write_log(120, 512, Some(Compression::Zstd));
    let summary = data_end(&buf);
    // The end magic is not needed.
    let footer_end = buf.len() - 8;
    for cut in 8..buf.len() {
        let (got, end) = walk(&buf[..cut], "cut.mcap");
        let end = end.unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
        if cut >= footer_end {
            assert_eq!(end, End::Complete, "cut at {cut}");
            continue;
        }
        let End::Cut(c) = &end else {
            panic!("cut at {cut}: {end:?}")
        };
        assert_eq!(c.total, cut as u64);
        let want = holds(&buf, cut);
        if cut <= summary {
            // Exactly the complete records, and the cut is where they end.
            assert_eq!(got, want, "cut at {cut}");
            let at = want.end;
            let says = if at == cut {
                format!("ends at byte {cut} after a complete record, without a footer")
            } else {
                format!("cut at byte {at} of {cut} inside a")
            };
            assert!(c.reason.contains(&says), "cut at {cut}: {}", c.reason);
        } else {
            // In the summary section: every message was read.
            assert_eq!(got.per_topic, want.per_topic, "cut at {cut}");
        }
    }
    // Uncompressed chunks, every 7th byte.
    let buf = write_log(120, 512, None);
    for cut in (8..data_end(&buf)).step_by(7) {
        let (got, end) = walk(&buf[..cut], "cut.mcap");
        assert!(matches!(end, Ok(End::Cut(_))), "cut at {cut}: {end:?}");
        assert_eq!(got, holds(&buf, cut), "cut at {cut}");
    }
}

#[test]
fn a_file_shorter_than_the_magic_or_without_it_is_not_mcap() {
    let buf = write_log(10, 512, None);
    for (bytes, says) in [
        (&buf[..0], "the file is empty"),
        (&buf[..5], "bad magic at byte 0"),
        (&b"PK\x03\x04 not mcap at all"[..], "bad magic at byte 0"),
    ] {
        let e = walk(bytes, "x.mcap").1.unwrap_err();
        assert!(matches!(e, LogError::NotMcap { .. }), "{e}");
        let e = e.to_string();
        assert!(
            e.contains("x.mcap: not an MCAP file") && e.contains(says),
            "{e}"
        );
    }
}

#[test]
fn a_chunk_declaring_a_terabyte_uncompressed_is_malformed_at_its_offset() {
    for compression in [Some(Compression::Zstd), None] {
        let mut buf = write_log(300, 512, compression);
        let at = chunk_at(&buf, 2);
        // Record header (9), start and end times (16), then the uncompressed size.
        let field = at + 9 + 16;
        buf[field..field + 8].copy_from_slice(&(1u64 << 40).to_le_bytes());
        let (got, end) = walk(&buf, "huge.mcap");
        let e = end.unwrap_err().to_string();
        assert!(
            e.contains(&format!(
                "huge.mcap: malformed chunk #2 (chunk record) at byte {at}: declares \
                 1099511627776 uncompressed bytes"
            )),
            "{e}"
        );
        // Everything before it was handed out.
        assert_eq!(got.per_topic, holds(&buf, at).per_topic);
    }
}

#[test]
fn a_chunk_holding_more_than_it_declares_is_malformed_whatever_buffer_it_lands_in() {
    // Chunk #3 comes after two that left the reader a buffer larger than it declares; read
    // ahead, it lands in a fresh one: the same message either way (`walk` compares them).
    for compression in [Some(Compression::Zstd), None] {
        let mut buf = write_log(300, 512, compression);
        let at = chunk_at(&buf, 3);
        let field = at + 9 + 16;
        buf[field..field + 8].copy_from_slice(&100u64.to_le_bytes());
        let (got, end) = walk(&buf, "short.mcap");
        let e = end.unwrap_err().to_string();
        assert!(
            e.contains(&format!(
                "short.mcap: malformed chunk #3 (chunk record) at byte {at}: decompresses to \
                 more than the 100 bytes its header says"
            )),
            "{compression:?}: {e}"
        );
        assert_eq!(got.per_topic, holds(&buf, at).per_topic);
    }
}

#[test]
fn a_chunk_declaring_more_than_it_holds_allocates_what_it_holds() {
    // 900 MB, under the limit: the decompression reserves what the data holds, not that.
    let mut buf = write_log(300, 512, Some(Compression::Zstd));
    let at = chunk_at(&buf, 3);
    let field = at + 9 + 16;
    buf[field..field + 8].copy_from_slice(&900_000_000u64.to_le_bytes());
    let e = walk(&buf, "big.mcap").1.unwrap_err().to_string();
    assert!(
        e.contains(&format!("malformed chunk #3 (chunk record) at byte {at}"))
            && e.contains("header says 900000000"),
        "{e}"
    );
}

#[test]
fn a_record_length_of_u64_max_is_a_cut_whose_length_was_never_written() {
    // What a writer killed inside a chunk leaves: the placeholder length, the rest present.
    let good = write_log(300, 512, Some(Compression::Zstd));
    let at = chunk_at(&good, 3);
    let mut buf = good.clone();
    buf[at + 1..at + 9].copy_from_slice(&u64::MAX.to_le_bytes());
    let (got, end) = walk(&buf, "killed.mcap");
    let Ok(End::Cut(c)) = end else {
        panic!("{end:?}")
    };
    assert_eq!(c.offset, at as u64);
    let len = buf.len();
    assert!(
        c.reason.starts_with(&format!(
            "cut at byte {at} of {len} inside a chunk record whose length was never written"
        )),
        "{}",
        c.reason
    );
    assert_eq!(got, holds(&good, at));
    assert_eq!(got.chunks, 2);

    // Any other record: the length it declares, and what is present.
    let mut buf = write_log(30, 512, None);
    let (meta, _, _) = *top_level(&buf)
        .iter()
        .find(|r| r.1 == op::METADATA)
        .unwrap();
    buf[meta + 1..meta + 9].copy_from_slice(&(u64::MAX - 1).to_le_bytes());
    let Ok(End::Cut(c)) = walk(&buf, "m.mcap").1 else {
        panic!()
    };
    let present = buf.len() - meta - 9;
    assert!(
        c.reason.contains(&format!(
            "cut at byte {meta} of {} inside a metadata record that declares {} bytes, \
             {present} present",
            buf.len(),
            u64::MAX - 1
        )),
        "{}",
        c.reason
    );
}

/// A file of `total` bytes: `prefix`, then zeros, never held in memory.
#[derive(Clone)]
struct Sparse {
    prefix: Vec<u8>,
    total: u64,
    pos: u64,
}

impl Read for Sparse {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = (buf.len() as u64).min(self.total - self.pos) as usize;
        for (k, b) in buf[..n].iter_mut().enumerate() {
            *b = self
                .prefix
                .get((self.pos as usize).saturating_add(k))
                .copied()
                .unwrap_or(0);
        }
        self.pos += n as u64;
        Ok(n)
    }
}

impl Seek for Sparse {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        let SeekFrom::Start(p) = to else {
            unimplemented!()
        };
        self.pos = p;
        Ok(p)
    }
}

#[test]
fn a_record_longer_than_the_limit_is_malformed_even_if_the_file_holds_it() {
    // A 4 GiB file whose metadata record declares 2 GiB: an error before anything is loaded.
    let buf = write_log(30, 512, None);
    let (meta, _, _) = *top_level(&buf)
        .iter()
        .find(|r| r.1 == op::METADATA)
        .unwrap();
    let mut prefix = buf[..meta + 9].to_vec();
    prefix[meta + 1..meta + 9].copy_from_slice(&(2u64 << 30).to_le_bytes());
    let total = 4u64 << 30;
    let input = Sparse {
        prefix,
        total,
        pos: 0,
    };
    let e = walk_input(input, total, "big.mcap")
        .1
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&format!(
            "big.mcap: malformed metadata record at byte {meta}: declares 2147483648 bytes, \
             more than the limit of 1073741824"
        )),
        "{e}"
    );
}

#[test]
fn a_corrupt_chunk_is_malformed_at_its_offset_before_its_records_are_parsed() {
    for compression in [Some(Compression::Zstd), None] {
        let mut buf = write_log(300, 512, compression);
        let at = chunk_at(&buf, 4);
        // Inside the compressed records, past the chunk header.
        let inside = at + 9 + 40 + 20;
        buf[inside] ^= 0x5a;
        let (got, end) = walk(&buf, "corrupt.mcap");
        let e = end.unwrap_err().to_string();
        assert!(
            e.starts_with(&format!(
                "corrupt.mcap: malformed chunk #4 (chunk record) at byte {at}: "
            )),
            "{e}"
        );
        if compression.is_none() {
            assert!(e.ends_with("Chunk CRC failed (uncompressed data)"), "{e}");
        }
        assert_eq!(got.per_topic, holds(&buf, at).per_topic);
    }
}

#[test]
fn a_corrupt_length_inside_a_record_is_malformed_not_a_reservation() {
    // The metadata record's name declares 4 GiB - 1 bytes.
    let mut buf = write_log(30, 512, None);
    let (meta, _, _) = *top_level(&buf)
        .iter()
        .find(|r| r.1 == op::METADATA)
        .unwrap();
    buf[meta + 9..meta + 13].copy_from_slice(&u32::MAX.to_le_bytes());
    let e = walk(&buf, "m.mcap").1.unwrap_err().to_string();
    assert!(
        e.contains(&format!(
            "m.mcap: malformed metadata record at byte {meta}: its name needs 4294967295 bytes"
        )),
        "{e}"
    );
    // Inside a chunk without a CRC, a message's record length.
    let mut buf = write_log(30, 512, None);
    let at = chunk_at(&buf, 1);
    buf[at + 9 + 24..at + 9 + 28].copy_from_slice(&0u32.to_le_bytes());
    // An uncompressed chunk's header is 40 bytes.
    let records = at + 9 + 40;
    let first = u64::from_le_bytes(buf[records + 1..records + 9].try_into().unwrap()) as usize;
    let second = records + 9 + first;
    buf[second + 1..second + 9].copy_from_slice(&u64::MAX.to_le_bytes());
    let e = walk(&buf, "c.mcap").1.unwrap_err().to_string();
    assert!(
        e.contains(&format!(
            "c.mcap: malformed chunk #1 (chunk record) at byte {at}: "
        )) && e.contains(&format!("declares {} bytes", u64::MAX)),
        "{e}"
    );
}
