//! Pure parsers of the lock-ins' replies: line framing, comma-separated ASCII numbers,
//! decimal status registers, `*IDN?`. None of them panics, whatever the bytes.
//!
//! Replies are ASCII, one per line. The SR830 ends a reply with CR on RS-232 (LF on GPIB);
//! the SR860's RS-232 terminator is chosen on its front panel. So a reply ends at CR or LF,
//! and the empty line between the CR and LF of a CR LF pair is skipped (no reply is empty).

use super::model::{Model, StatusFlags};

/// Longest reply accepted, in bytes; longer is a protocol error.
pub const MAX_REPLY: usize = crate::link::MAX_LINE;

/// Most values a number list may hold (`SNAP?` returns at most 6).
pub const MAX_VALUES: usize = 16;

/// Why a reply is not what the protocol allows.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ReplyError {
    /// Nothing but white space.
    #[error("empty reply")]
    Empty,
    /// More than [`MAX_REPLY`] bytes without a terminator.
    #[error("reply longer than {MAX_REPLY} bytes")]
    TooLong,
    /// Not UTF-8 (the instruments send ASCII).
    #[error("reply is not text")]
    NotText,
    /// A field of a number list is not a decimal number.
    #[error("field {index} is not a number: {field:?}")]
    NotANumber {
        /// 0-based field number.
        index: usize,
        /// The field (at most 32 characters of it).
        field: String,
    },
    /// A field parses to an infinity or NaN.
    #[error("field {index} is not finite")]
    NotFinite {
        /// 0-based field number.
        index: usize,
    },
    /// The list has the wrong number of values.
    #[error("expected {expected} values, got {got}")]
    Count {
        /// Values the query asks for.
        expected: usize,
        /// Values in the reply (counted up to [`MAX_VALUES`] + 1).
        got: usize,
    },
    /// A frequency below zero.
    #[error("negative frequency {0} Hz")]
    NegativeFrequency(String),
    /// An integer reply (a register, an index) that is not a decimal integer in range.
    #[error("not an integer in 0..={max}: {reply:?}")]
    NotAnInteger {
        /// The reply (at most 32 characters of it).
        reply: String,
        /// Largest value allowed.
        max: u32,
    },
    /// `*IDN?` answered without the `maker,model,…` fields.
    #[error("not an identification: {0:?}")]
    NotAnIdentity(String),
}

fn excerpt(s: &str) -> String {
    s.chars().take(32).collect()
}

/// Take the next complete reply out of `buf` (bytes received so far), without its
/// terminator. `Ok(None)`: no complete reply yet (the bytes stay). A reply that is too long
/// or not text is consumed and reported.
pub fn take_reply(buf: &mut Vec<u8>) -> Result<Option<String>, ReplyError> {
    loop {
        let Some(end) = buf.iter().position(|&b| b == b'\r' || b == b'\n') else {
            if buf.len() > MAX_REPLY {
                buf.clear();
                return Err(ReplyError::TooLong);
            }
            return Ok(None);
        };
        let mut line: Vec<u8> = buf.drain(..=end).collect();
        line.pop();
        if line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        if line.len() > MAX_REPLY {
            return Err(ReplyError::TooLong);
        }
        return String::from_utf8(line)
            .map(Some)
            .map_err(|_| ReplyError::NotText);
    }
}

/// A comma-separated list of ASCII floating-point numbers, such as
/// `0.951359,0.0253297,1000.00,1.234` or `-1.234567e-009`. Surrounding white space (and
/// terminators) is ignored; every field must be a finite number.
pub fn parse_numbers(reply: &str) -> Result<Vec<f64>, ReplyError> {
    let reply = reply.trim();
    if reply.is_empty() {
        return Err(ReplyError::Empty);
    }
    let mut values = Vec::new();
    for (index, field) in reply.split(',').enumerate() {
        if index >= MAX_VALUES {
            return Err(ReplyError::Count {
                expected: MAX_VALUES,
                got: index + 1,
            });
        }
        let field = field.trim();
        let value: f64 = field.parse().map_err(|_| ReplyError::NotANumber {
            index,
            field: excerpt(field),
        })?;
        if !value.is_finite() {
            return Err(ReplyError::NotFinite { index });
        }
        values.push(value);
    }
    Ok(values)
}

/// The reply to the `SNAP?` query for R and the reference frequency: `(R in V rms,
/// frequency in Hz)`. Exactly two finite numbers, the frequency not negative.
pub fn parse_snapshot(reply: &str) -> Result<(f64, f64), ReplyError> {
    let values = parse_numbers(reply)?;
    let [r, f] = values[..] else {
        return Err(ReplyError::Count {
            expected: 2,
            got: values.len(),
        });
    };
    if f < 0.0 {
        return Err(ReplyError::NegativeFrequency(excerpt(reply.trim())));
    }
    Ok((r, f))
}

/// A decimal integer reply in `0..=max`: a status register (`LIAS?`, `ERRS?`, `*ESR?`) or a
/// setting's index (`OFLT?`). An optional leading `+` is accepted.
pub fn parse_integer(reply: &str, max: u32) -> Result<u32, ReplyError> {
    let trimmed = reply.trim();
    let bad = || ReplyError::NotAnInteger {
        reply: excerpt(trimmed),
        max,
    };
    let digits = trimmed.strip_prefix('+').unwrap_or(trimmed);
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad());
    }
    match digits.parse::<u32>() {
        Ok(v) if v <= max => Ok(v),
        _ => Err(bad()),
    }
}

/// The reply to `LIAS?` on `model`, decoded.
pub fn parse_status(model: Model, reply: &str) -> Result<StatusFlags, ReplyError> {
    parse_integer(reply, model.status_max()).map(|bits| model.decode_status(bits))
}

/// The fields of an `*IDN?` answer, e.g.
/// `Stanford_Research_Systems,SR830,s/n81768,ver1.07`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    /// Maker.
    pub manufacturer: String,
    /// Model (`SR830`, `SR860`).
    pub model: String,
    /// Serial number (may be empty).
    pub serial: String,
    /// Firmware version (may be empty).
    pub firmware: String,
}

/// Split an `*IDN?` answer into its fields; at least maker and model must be there.
pub fn parse_identity(reply: &str) -> Result<Identity, ReplyError> {
    let reply = reply.trim();
    let mut fields = reply.splitn(4, ',').map(str::trim);
    let manufacturer = fields.next().unwrap_or_default();
    let model = fields.next().unwrap_or_default();
    if manufacturer.is_empty() || model.is_empty() {
        return Err(ReplyError::NotAnIdentity(excerpt(reply)));
    }
    Ok(Identity {
        manufacturer: manufacturer.to_owned(),
        model: model.to_owned(),
        serial: fields.next().unwrap_or_default().to_owned(),
        firmware: fields.next().unwrap_or_default().to_owned(),
    })
}
