//! The DAQ's framed binary protocol (device → host), byte by byte in `drivers/PROTOCOLS.md`.
//!
//! ```text
//! 0   2  sync 0xA5 0x5A
//! 2   1  type: 0x01 samples, 0x02 reply text
//! 3   1  flags: bit 0 = the device's buffer overflowed before this frame
//! 4   4  sequence number, u32 LE, +1 per frame of any type, wrapping
//! 8   2  payload length L, u16 LE
//! 10  L  payload
//! 10+L 4 CRC-32 (ISO-HDLC, as zlib) of bytes 2 .. 10+L, u32 LE
//! ```
//! Samples payload: first sample index u64 LE, volts per LSB f32 LE, channel count u8,
//! reserved u8 (0), frames F u16 LE, then F × C samples i16 LE, interleaved by frame.
//!
//! Decoding follows `check` (cheap, no allocation) then `parse`; a corrupt frame is counted
//! and skipped to the next sync word, never a panic.

/// The two sync bytes that start every frame.
pub const SYNC: [u8; 2] = [0xA5, 0x5A];
/// Bytes before the payload.
pub const HEADER_LEN: usize = 10;
/// Bytes after the payload (the CRC).
pub const TRAILER_LEN: usize = 4;
/// Bytes of the samples payload before the samples.
pub const SAMPLES_HEADER_LEN: usize = 16;
/// Frame type of a samples frame.
pub const TYPE_SAMPLES: u8 = 0x01;
/// Frame type of a reply-text frame.
pub const TYPE_REPLY: u8 = 0x02;
/// Flag: the device's buffer overflowed before this frame (samples were lost on the device).
pub const FLAG_OVERFLOW: u8 = 0x01;

/// A decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    /// Samples of all channels.
    Samples(SamplesFrame),
    /// A reply to a command, as text (`OK`, `ERR <reason>`, `IDN <identity>`).
    Reply {
        /// Sequence number.
        sequence: u32,
        /// The text.
        text: String,
    },
}

/// A samples frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SamplesFrame {
    /// Sequence number.
    pub sequence: u32,
    /// The device's buffer overflowed before this frame.
    pub overflow: bool,
    /// Device sample index of the first frame of samples (the device timestamp).
    pub first_index: u64,
    /// Volts per ADC code.
    pub volts_per_lsb: f32,
    /// Channels per frame of samples.
    pub channels: u8,
    /// Interleaved ADC codes.
    pub codes: Vec<i16>,
}

/// Why bytes at the head of the buffer are not a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum FrameError {
    /// The buffer does not start with the sync word.
    #[error("no sync word")]
    NoSync,
    /// The CRC does not match.
    #[error("CRC mismatch")]
    Crc,
    /// Unknown frame type.
    #[error("unknown frame type {0:#04x}")]
    UnknownType(u8),
    /// A samples payload whose length does not match its header.
    #[error("samples payload inconsistent with its header")]
    BadPayload,
    /// A reply that is not UTF-8.
    #[error("reply text is not UTF-8")]
    BadText,
}

/// Check whether `buf` starts with a complete, intact frame: `Ok(Some(len))` if so,
/// `Ok(None)` if more bytes are needed, `Err` if the head is not a frame.
pub fn check(buf: &[u8]) -> Result<Option<usize>, FrameError> {
    if buf.len() < SYNC.len() {
        return if buf.first().is_none_or(|&b| b == SYNC[0]) {
            Ok(None)
        } else {
            Err(FrameError::NoSync)
        };
    }
    if buf[..2] != SYNC {
        return Err(FrameError::NoSync);
    }
    if buf.len() < HEADER_LEN {
        return Ok(None);
    }
    let kind = buf[2];
    if kind != TYPE_SAMPLES && kind != TYPE_REPLY {
        return Err(FrameError::UnknownType(kind));
    }
    let payload = usize::from(u16::from_le_bytes([buf[8], buf[9]]));
    let total = HEADER_LEN + payload + TRAILER_LEN;
    if buf.len() < total {
        return Ok(None);
    }
    let body = &buf[2..HEADER_LEN + payload];
    let crc = u32::from_le_bytes([
        buf[total - 4],
        buf[total - 3],
        buf[total - 2],
        buf[total - 1],
    ]);
    if crc32fast::hash(body) != crc {
        return Err(FrameError::Crc);
    }
    if kind == TYPE_SAMPLES {
        if payload < SAMPLES_HEADER_LEN {
            return Err(FrameError::BadPayload);
        }
        let p = &buf[HEADER_LEN..HEADER_LEN + payload];
        let channels = usize::from(p[12]);
        let frames = usize::from(u16::from_le_bytes([p[14], p[15]]));
        if channels == 0 || payload != SAMPLES_HEADER_LEN + 2 * channels * frames {
            return Err(FrameError::BadPayload);
        }
    }
    Ok(Some(total))
}

/// Parse a frame that [`check`] accepted (`buf` holds exactly that frame).
pub fn parse(buf: &[u8]) -> Result<Frame, FrameError> {
    let sequence = u32::from_le_bytes([buf[4], buf[5], buf[6], buf[7]]);
    let payload = &buf[HEADER_LEN..buf.len() - TRAILER_LEN];
    match buf[2] {
        TYPE_SAMPLES => {
            let first_index = u64::from_le_bytes(
                payload[0..8]
                    .try_into()
                    .map_err(|_| FrameError::BadPayload)?,
            );
            let volts_per_lsb = f32::from_le_bytes(
                payload[8..12]
                    .try_into()
                    .map_err(|_| FrameError::BadPayload)?,
            );
            let codes = payload[SAMPLES_HEADER_LEN..]
                .chunks_exact(2)
                .map(|b| i16::from_le_bytes([b[0], b[1]]))
                .collect();
            Ok(Frame::Samples(SamplesFrame {
                sequence,
                overflow: buf[3] & FLAG_OVERFLOW != 0,
                first_index,
                volts_per_lsb,
                channels: payload[12],
                codes,
            }))
        }
        TYPE_REPLY => {
            let text = std::str::from_utf8(payload).map_err(|_| FrameError::BadText)?;
            Ok(Frame::Reply {
                sequence,
                text: text.to_owned(),
            })
        }
        other => Err(FrameError::UnknownType(other)),
    }
}

fn finish(kind: u8, flags: u8, sequence: u32, payload: &[u8], out: &mut Vec<u8>) {
    let start = out.len();
    out.extend_from_slice(&SYNC);
    out.push(kind);
    out.push(flags);
    out.extend_from_slice(&sequence.to_le_bytes());
    // Callers keep payloads below 64 KiB (checked in `encode_samples`).
    out.extend_from_slice(&(payload.len() as u16).to_le_bytes());
    out.extend_from_slice(payload);
    let crc = crc32fast::hash(&out[start + 2..]);
    out.extend_from_slice(&crc.to_le_bytes());
}

/// Most samples (frames × channels) one frame can carry.
pub const MAX_SAMPLES_PER_FRAME: usize = (u16::MAX as usize - SAMPLES_HEADER_LEN) / 2;

/// Append a samples frame to `out`. `codes.len()` must be a multiple of `channels` and at
/// most [`MAX_SAMPLES_PER_FRAME`]; returns `false` (and appends nothing) otherwise.
pub fn encode_samples(frame: &SamplesFrame, out: &mut Vec<u8>) -> bool {
    let channels = usize::from(frame.channels);
    if channels == 0
        || !frame.codes.len().is_multiple_of(channels)
        || frame.codes.len() > MAX_SAMPLES_PER_FRAME
    {
        return false;
    }
    let frames = (frame.codes.len() / channels) as u16;
    let mut payload = Vec::with_capacity(SAMPLES_HEADER_LEN + 2 * frame.codes.len());
    payload.extend_from_slice(&frame.first_index.to_le_bytes());
    payload.extend_from_slice(&frame.volts_per_lsb.to_le_bytes());
    payload.push(frame.channels);
    payload.push(0);
    payload.extend_from_slice(&frames.to_le_bytes());
    for code in &frame.codes {
        payload.extend_from_slice(&code.to_le_bytes());
    }
    let flags = if frame.overflow { FLAG_OVERFLOW } else { 0 };
    finish(TYPE_SAMPLES, flags, frame.sequence, &payload, out);
    true
}

/// Append a reply frame carrying `text` (at most 65535 bytes; longer text is cut).
pub fn encode_reply(sequence: u32, text: &str, out: &mut Vec<u8>) {
    let mut end = text.len().min(usize::from(u16::MAX));
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    finish(TYPE_REPLY, 0, sequence, &text.as_bytes()[..end], out);
}

/// Counters of what the decoder threw away.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeStats {
    /// Frames decoded.
    pub frames: u64,
    /// Frames that had a sync word and a length but failed their CRC or payload check.
    pub corrupt_frames: u64,
    /// Bytes skipped while looking for a sync word (garbage plus corrupt frames' bytes).
    pub skipped_bytes: u64,
}

/// A stream decoder: push bytes in, take frames out; keeps leftover bytes between calls.
#[derive(Debug, Default)]
pub struct Decoder {
    buf: Vec<u8>,
    start: usize,
    stats: DecodeStats,
}

impl Decoder {
    /// An empty decoder.
    pub fn new() -> Decoder {
        Decoder::default()
    }

    /// What was decoded and skipped so far.
    pub fn stats(&self) -> DecodeStats {
        self.stats
    }

    /// Append received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        if self.start > 0 && self.start >= self.buf.len() / 2 {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// The next frame in the bytes pushed so far, or `None` if more bytes are needed.
    /// Corrupt frames and garbage are counted in [`Decoder::stats`] and skipped.
    pub fn next_frame(&mut self) -> Option<Frame> {
        loop {
            let head = &self.buf[self.start..];
            match check(head) {
                Ok(None) => return None,
                Ok(Some(len)) => {
                    let parsed = parse(&head[..len]);
                    match parsed {
                        Ok(frame) => {
                            self.start += len;
                            self.stats.frames += 1;
                            return Some(frame);
                        }
                        Err(_) => self.skip_corrupt(),
                    }
                }
                Err(FrameError::NoSync) => {
                    // Skip to the next byte that could start a sync word.
                    let skip = head[1..]
                        .iter()
                        .position(|&b| b == SYNC[0])
                        .map_or(head.len(), |p| p + 1);
                    self.start += skip;
                    self.stats.skipped_bytes += skip as u64;
                }
                Err(_) => self.skip_corrupt(),
            }
        }
    }

    fn skip_corrupt(&mut self) {
        self.stats.corrupt_frames += 1;
        // The sync word may have been payload bytes: resync from the byte after it.
        self.start += 1;
        self.stats.skipped_bytes += 1;
    }
}
