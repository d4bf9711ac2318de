//! A chunk's records: decompressed with the memory bounded by what the data really holds,
//! CRC-checked, then framed and parsed, each length checked before it is used.

use std::io::Read;

use mcap::records::{ChunkHeader, Record};

use super::check::check_record;
use super::reader::op_name;

/// Largest uncompressed chunk accepted, bytes (the recorder writes 1 MiB chunks by default).
pub const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// Room reserved for a chunk's decompressed bytes before decompressing. A chunk that declares
/// less is decompressed in one call into that room (one more byte tells "too long" from
/// "exactly right"); a larger one streams, its memory growing only as the data really
/// decompresses, so a corrupt size reserves at most this much.
const INITIAL_RESERVE: u64 = 16 << 20;

/// The zstd context, kept between chunks (its tables and window are allocated once).
pub(crate) struct Zstd(zstd::bulk::Decompressor<'static>);

impl Zstd {
    /// The context kept in `slot`, made there the first time.
    pub(crate) fn kept(slot: &mut Option<Zstd>) -> Result<&mut Zstd, String> {
        if slot.is_none() {
            let made = zstd::bulk::Decompressor::new().map_err(|e| format!("zstd: {e}"))?;
            *slot = Some(Zstd(made));
        }
        Ok(slot.as_mut().expect("made above"))
    }
}

/// The records field of a chunk, uncompressed: `data` itself, or decompressed into `plain`.
///
/// # Errors
/// A size past [`MAX_CHUNK_BYTES`], an unsupported compression, data that does not
/// decompress to the declared size, a CRC mismatch.
pub(crate) fn decompress<'a>(
    header: &ChunkHeader,
    data: &'a [u8],
    plain: &'a mut Vec<u8>,
    zstd: &mut Option<Zstd>,
) -> Result<&'a [u8], String> {
    let want = header.uncompressed_size;
    if want > MAX_CHUNK_BYTES {
        return Err(format!(
            "declares {want} uncompressed bytes (more than {MAX_CHUNK_BYTES}): corrupt header"
        ));
    }
    let out: &[u8] = match header.compression.as_str() {
        "" => data,
        "zstd" if want < INITIAL_RESERVE => {
            plain.clear();
            plain.reserve(want as usize + 1);
            // zstd fills at most the buffer's capacity, which a buffer reused from a larger
            // chunk has more of: past `want` either way, the same message.
            Zstd::kept(zstd)?
                .0
                .decompress_to_buffer(data, plain)
                .map_err(|e| {
                    if e.to_string().contains("buffer is too small") {
                        more_than(want)
                    } else {
                        format!("zstd: {e}")
                    }
                })?;
            plain
        }
        "zstd" => {
            plain.clear();
            plain.reserve(INITIAL_RESERVE as usize);
            let decoder =
                zstd::stream::read::Decoder::with_buffer(data).map_err(|e| format!("zstd: {e}"))?;
            // One byte more than declared tells "too long" from "exactly right".
            decoder
                .take(want + 1)
                .read_to_end(plain)
                .map_err(|e| format!("zstd: {e}"))?;
            plain
        }
        other => return Err(format!("unsupported compression {other:?}")),
    };
    if out.len() as u64 != want {
        return Err(if out.len() as u64 > want {
            more_than(want)
        } else {
            format!("decompresses to {} bytes, header says {want}", out.len())
        });
    }
    if header.uncompressed_crc != 0 && crc32fast::hash(out) != header.uncompressed_crc {
        return Err("Chunk CRC failed (uncompressed data)".into());
    }
    Ok(out)
}

fn more_than(want: u64) -> String {
    format!("decompresses to more than the {want} bytes its header says")
}

/// Parse every record of a chunk's uncompressed records field.
///
/// # Errors
/// A record that runs past the end, or does not check or parse: what and where (offset in
/// the uncompressed records).
pub(crate) fn records(plain: &[u8]) -> Result<Vec<Record<'_>>, String> {
    let mut out = Vec::new();
    let mut rest = plain;
    let mut at = 0u64;
    while !rest.is_empty() {
        let Some((head, after)) = rest.split_first_chunk::<9>() else {
            return Err(format!(
                "{} bytes left at byte {at} of its records, too few for a record header",
                rest.len()
            ));
        };
        let opcode = head[0];
        let mut len = [0u8; 8];
        len.copy_from_slice(&head[1..]);
        let len = u64::from_le_bytes(len);
        let fail =
            |reason: String| format!("{} at byte {at} of its records: {reason}", op_name(opcode));
        if len > after.len() as u64 {
            return Err(fail(format!(
                "declares {len} bytes, {} left in the chunk",
                after.len()
            )));
        }
        let (body, tail) = after.split_at(len as usize);
        check_record(opcode, body).map_err(fail)?;
        let record = mcap::parse_record(opcode, body).map_err(|e| fail(e.to_string()))?;
        out.push(record);
        at += 9 + len;
        rest = tail;
    }
    Ok(out)
}
