//! `check` before `parse`: every length inside a record body fits in that body.
//!
//! `mcap::parse_record` reserves a string's declared length before reading it (up to 4 GiB
//! for a corrupt `u32`) and slices an attachment's body by its declared lengths (a panic if
//! they do not fit). [`check_record`] walks the record's layout first, allocating nothing,
//! so a corrupt length is an error naming the field instead.

use mcap::records::op;

/// One field of a record's layout.
#[derive(Clone, Copy)]
enum Field {
    /// A fixed-size field (or several), bytes.
    Fixed(usize),
    /// A string: `u32` length, then that many bytes.
    Str,
    /// A map of strings: `u32` byte length, then (string, string) pairs filling it.
    StrMap,
    /// Bytes (or fixed-size entries) parsed without allocating by length: `u32` byte length,
    /// then that many bytes.
    Bytes32,
    /// Bytes: `u64` length, then that many bytes.
    Bytes64,
}

/// The fields of the records whose bodies hold lengths (MCAP spec, version 0); `None` for
/// records without a known layout, which need no check.
fn layout(opcode: u8) -> Option<&'static [(&'static str, Field)]> {
    use Field::*;
    Some(match opcode {
        op::HEADER => &[("profile", Str), ("library", Str)],
        op::FOOTER => &[("offsets and CRC", Fixed(20))],
        op::SCHEMA => &[
            ("id", Fixed(2)),
            ("name", Str),
            ("encoding", Str),
            ("data", Bytes32),
        ],
        op::CHANNEL => &[
            ("ids", Fixed(4)),
            ("topic", Str),
            ("message encoding", Str),
            ("metadata", StrMap),
        ],
        op::MESSAGE => &[("header", Fixed(22))],
        op::CHUNK => &[
            ("times, size and CRC", Fixed(28)),
            ("compression", Str),
            ("compressed size", Fixed(8)),
        ],
        op::MESSAGE_INDEX => &[("channel id", Fixed(2)), ("entries", Bytes32)],
        op::CHUNK_INDEX => &[
            ("times and offsets", Fixed(32)),
            ("message index offsets", Bytes32),
            ("message index length", Fixed(8)),
            ("compression", Str),
            ("sizes", Fixed(16)),
        ],
        op::ATTACHMENT => &[
            ("times", Fixed(16)),
            ("name", Str),
            ("media type", Str),
            ("data", Bytes64),
            ("CRC", Fixed(4)),
        ],
        op::ATTACHMENT_INDEX => &[
            ("offsets, times and size", Fixed(40)),
            ("name", Str),
            ("media type", Str),
        ],
        op::STATISTICS => &[
            ("counts and times", Fixed(42)),
            ("channel message counts", Bytes32),
        ],
        op::METADATA => &[("name", Str), ("metadata", StrMap)],
        op::METADATA_INDEX => &[("offset and length", Fixed(16)), ("name", Str)],
        op::SUMMARY_OFFSET => &[("group", Fixed(17))],
        op::DATA_END => &[("data section CRC", Fixed(4))],
        _ => return None,
    })
}

/// Take `n` bytes off the front of `body`.
fn take<'a>(body: &mut &'a [u8], n: u64, field: &str) -> Result<&'a [u8], String> {
    if n > body.len() as u64 {
        return Err(format!(
            "its {field} needs {n} bytes, {} left in the record",
            body.len()
        ));
    }
    let (head, tail) = body.split_at(n as usize);
    *body = tail;
    Ok(head)
}

fn length(body: &mut &[u8], size: usize, field: &str) -> Result<u64, String> {
    let b = take(body, size as u64, &format!("{field} length"))?;
    let mut le = [0u8; 8];
    le[..size].copy_from_slice(b);
    Ok(u64::from_le_bytes(le))
}

/// Check that every length in the body of a record with `opcode` fits in `body`.
///
/// # Errors
/// Which field declares more bytes than are left.
pub(crate) fn check_record(opcode: u8, body: &[u8]) -> Result<(), String> {
    let Some(fields) = layout(opcode) else {
        return Ok(());
    };
    let mut rest = body;
    for &(name, field) in fields {
        match field {
            Field::Fixed(n) => {
                take(&mut rest, n as u64, name)?;
            }
            Field::Str | Field::Bytes32 => {
                let n = length(&mut rest, 4, name)?;
                take(&mut rest, n, name)?;
            }
            Field::Bytes64 => {
                let n = length(&mut rest, 8, name)?;
                take(&mut rest, n, name)?;
            }
            Field::StrMap => {
                let n = length(&mut rest, 4, name)?;
                let mut map = take(&mut rest, n, name)?;
                while !map.is_empty() {
                    for part in ["key", "value"] {
                        let what = format!("{name} {part}");
                        let n = length(&mut map, 4, &what)?;
                        take(&mut map, n, &what)?;
                    }
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string(s: &str) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s.as_bytes());
        v
    }

    #[test]
    fn good_records_pass_and_parse() {
        let mut channel = vec![1, 0, 0, 0];
        channel.extend(string("/control"));
        channel.extend(string("json"));
        let map = [string("k"), string("v")].concat();
        channel.extend((map.len() as u32).to_le_bytes());
        channel.extend(map);
        check_record(op::CHANNEL, &channel).unwrap();
        mcap::parse_record(op::CHANNEL, &channel).unwrap();
        let mut metadata = string("run");
        metadata.extend(0u32.to_le_bytes());
        check_record(op::METADATA, &metadata).unwrap();
        mcap::parse_record(op::METADATA, &metadata).unwrap();
        // Unknown opcodes have no layout.
        check_record(0x80, &[1, 2, 3]).unwrap();
    }

    #[test]
    fn a_string_length_past_the_body_is_an_error_not_a_reservation() {
        // A metadata record whose name declares 4 GiB - 1: the parser would reserve that.
        let mut metadata = u32::MAX.to_le_bytes().to_vec();
        metadata.extend_from_slice(b"run\0\0\0\0");
        let e = check_record(op::METADATA, &metadata).unwrap_err();
        assert!(e.contains("name needs 4294967295 bytes, 7 left"), "{e}");
        // A map entry that runs past the end of its map.
        let mut channel = vec![1, 0, 0, 0];
        channel.extend(string("/a"));
        channel.extend(string("json"));
        channel.extend(6u32.to_le_bytes());
        channel.extend(string("keys"));
        let e = check_record(op::CHANNEL, &channel).unwrap_err();
        assert!(e.contains("metadata key"), "{e}");
    }

    #[test]
    fn an_attachment_whose_lengths_do_not_fit_is_an_error() {
        // Times, name, media type, data length 0 and no room for the CRC: the parser slices
        // `body[header_len..len - 4]`, which panics when the header takes all but 3 bytes.
        let mut body = vec![0u8; 16];
        body.extend(string("config.toml"));
        body.extend(string("text/plain"));
        body.extend(0u64.to_le_bytes());
        body.extend([0, 0]);
        let e = check_record(op::ATTACHMENT, &body).unwrap_err();
        assert!(e.contains("CRC needs 4 bytes, 2 left"), "{e}");
        let parsed = std::panic::catch_unwind(|| mcap::parse_record(op::ATTACHMENT, &body).is_ok());
        assert!(
            parsed.is_err(),
            "mcap now copes with it: the attachment check can go"
        );
    }
}
