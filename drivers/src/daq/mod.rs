//! A microcontroller ADC streamer as the sample source.
//!
//! Commands go out as text lines (`CONF:RATE 20000`, `START`, …); everything the device sends
//! back is framed (see [`frame`]): replies as text frames, samples as binary frames carrying
//! their device sample index. The driver checks that index against the count of samples
//! received, so a lost or corrupt frame is a counted gap ([`SampleBatch::lost_before`]),
//! never a silent shift of the time base.

pub mod frame;

use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

use crate::link::LinkError;
use crate::samples::{ChannelInfo, SampleBatch, SampleSource, StreamInfo};
use frame::{Decoder, Frame, SamplesFrame};

/// How the DAQ is set up.
#[derive(Debug, Clone, PartialEq)]
pub struct DaqConfig {
    /// Frames per second, in Hz.
    pub sample_rate_hz: f64,
    /// The channels, in the order the device interleaves them.
    pub channels: Vec<ChannelInfo>,
    /// Input range, ± volts full scale.
    pub range_v: f64,
    /// Frames of samples per binary frame.
    pub block_frames: u16,
    /// Deadline for each command reply.
    pub reply_timeout: Duration,
    /// Longest silence of the sample stream before `read_batch` reports a timeout.
    pub data_timeout: Duration,
}

/// What the stream lost or skipped, for the log.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamStats {
    /// Sample frames received.
    pub samples: u64,
    /// Sample frames lost in sequence gaps (device index jumped ahead).
    pub lost_samples: u64,
    /// Binary frames that arrived with an index behind the stream (duplicates), dropped and
    /// counted.
    pub stale_frames: u64,
    /// Frames flagged by the device as following a buffer overflow.
    pub overflows: u64,
    /// Corrupt frames skipped by the decoder.
    pub corrupt_frames: u64,
    /// Garbage bytes skipped by the decoder.
    pub skipped_bytes: u64,
    /// Replies that arrived when none was awaited.
    pub unsolicited_replies: u64,
}

/// The DAQ on a byte stream.
#[derive(Debug)]
pub struct DaqStream<P: Write> {
    port: P,
    device: String,
    config: DaqConfig,
    info: StreamInfo,
    decoder: Decoder,
    next_index: u64,
    stats: StreamStats,
    streaming: bool,
}

/// A stream dropped while the device streams (a run that failed, a lost source retired)
/// tells it to stop: `STOP` is written, its reply not waited for (nobody is left to read it,
/// and a dead port must not hold up the drop).
impl<P: Write> Drop for DaqStream<P> {
    fn drop(&mut self) {
        if self.streaming {
            // No flush: on a serial port it waits for the line to drain, without a timeout;
            // the port's write timeout bounds the write.
            let _ = self.port.write_all(b"STOP\n");
        }
    }
}

impl DaqStream<Box<dyn serialport::SerialPort>> {
    /// Open the DAQ on the serial device `path` at `baud`, configure it and start streaming.
    pub fn open_serial(path: &str, baud: u32, config: DaqConfig) -> Result<Self, LinkError> {
        let port = crate::link::open_serial(path, baud, Duration::from_millis(20))?;
        let mut daq = DaqStream::new(port, path, config)?;
        daq.start()?;
        Ok(daq)
    }
}

impl<P: Read + Write> DaqStream<P> {
    /// Configure the DAQ on `port` (whose reads must time out on their own), not yet started.
    pub fn new(port: P, device: impl Into<String>, config: DaqConfig) -> Result<Self, LinkError> {
        let device = device.into();
        let bad = |what: String| LinkError::InvalidArgument {
            device: device.clone(),
            what,
        };
        if !(config.sample_rate_hz.is_finite() && config.sample_rate_hz > 0.0) {
            return Err(bad(format!(
                "sample rate {} Hz must be positive",
                config.sample_rate_hz
            )));
        }
        if config.channels.is_empty() || config.channels.len() > usize::from(u8::MAX) {
            return Err(bad(format!(
                "{} channels: must be 1 to 255",
                config.channels.len()
            )));
        }
        if config.block_frames == 0
            || usize::from(config.block_frames) * config.channels.len()
                > frame::MAX_SAMPLES_PER_FRAME
        {
            return Err(bad(format!(
                "block of {} frames does not fit a frame",
                config.block_frames
            )));
        }
        if !(config.range_v.is_finite() && config.range_v > 0.0) {
            return Err(bad(format!(
                "input range {} V must be positive",
                config.range_v
            )));
        }
        let info = StreamInfo {
            sample_rate_hz: config.sample_rate_hz,
            channels: config.channels.clone(),
        };
        let mut daq = DaqStream {
            port,
            device,
            config,
            info,
            decoder: Decoder::new(),
            next_index: 0,
            stats: StreamStats::default(),
            streaming: false,
        };
        daq.command("STOP")?;
        let setup = [
            format!("CONF:RATE {}", daq.config.sample_rate_hz),
            format!("CONF:CHAN {}", daq.config.channels.len()),
            format!("CONF:RANGE {}", daq.config.range_v),
            format!("CONF:BLOCK {}", daq.config.block_frames),
        ];
        for command in &setup {
            daq.command(command)?;
        }
        Ok(daq)
    }

    /// The device's identity (`*IDN?`).
    pub fn identity(&mut self) -> Result<String, LinkError> {
        let reply = self.query("*IDN?")?;
        Ok(reply.strip_prefix("IDN ").unwrap_or(&reply).to_owned())
    }

    /// Start streaming from sample index 0.
    pub fn start(&mut self) -> Result<(), LinkError> {
        self.command("START")?;
        self.next_index = 0;
        self.streaming = true;
        Ok(())
    }

    /// Stop streaming.
    pub fn stop(&mut self) -> Result<(), LinkError> {
        self.streaming = false;
        self.command("STOP")
    }

    /// Counters of received, lost and skipped data.
    pub fn stats(&self) -> StreamStats {
        let d = self.decoder.stats();
        StreamStats {
            corrupt_frames: d.corrupt_frames,
            skipped_bytes: d.skipped_bytes,
            ..self.stats
        }
    }

    /// Send `command` and expect `OK`; `ERR …` is returned as [`LinkError::Rejected`].
    fn command(&mut self, command: &str) -> Result<(), LinkError> {
        let reply = self.query(command)?;
        if reply == "OK" {
            Ok(())
        } else if let Some(reason) = reply.strip_prefix("ERR") {
            Err(LinkError::Rejected {
                device: self.device.clone(),
                command: command.to_owned(),
                reply: reason.trim().to_owned(),
            })
        } else {
            Err(LinkError::Protocol {
                device: self.device.clone(),
                command: command.to_owned(),
                reply,
            })
        }
    }

    /// Send `command` and return the text of the next reply frame. Sample frames that arrive
    /// meanwhile (a device still streaming) are dropped and counted as lost.
    fn query(&mut self, command: &str) -> Result<String, LinkError> {
        let line = format!("{command}\n");
        self.port
            .write_all(line.as_bytes())
            .and_then(|()| self.port.flush())
            .map_err(|source| self.io(format!("sending `{command}`"), source))?;
        let deadline = Instant::now() + self.config.reply_timeout;
        loop {
            while let Some(frame) = self.decoder.next_frame() {
                match frame {
                    Frame::Reply { text, .. } => return Ok(text),
                    Frame::Samples(s) => {
                        self.stats.lost_samples +=
                            (s.codes.len() / usize::from(s.channels.max(1))) as u64
                    }
                }
            }
            if Instant::now() >= deadline {
                return Err(LinkError::Timeout {
                    device: self.device.clone(),
                    command: command.to_owned(),
                    timeout: self.config.reply_timeout,
                });
            }
            self.fill(command)?;
        }
    }

    fn fill(&mut self, context: &str) -> Result<usize, LinkError> {
        let mut chunk = [0u8; 4096];
        let n = crate::link::read_available(&mut self.port, &mut chunk)
            .map_err(|e| self.io(format!("reading ({context})"), e))?;
        self.decoder.push(&chunk[..n]);
        Ok(n)
    }

    fn io(&self, context: String, source: io::Error) -> LinkError {
        LinkError::Io {
            device: self.device.clone(),
            context,
            source,
        }
    }

    /// Accept a samples frame into `batch`; `false` if it was stale and dropped.
    fn accept(&mut self, s: SamplesFrame, batch: &mut SampleBatch) -> Result<bool, LinkError> {
        let channels = self.info.channels.len();
        if usize::from(s.channels) != channels {
            return Err(LinkError::Protocol {
                device: self.device.clone(),
                command: "stream".into(),
                reply: format!("frame with {} channels, configured {channels}", s.channels),
            });
        }
        let frames = (s.codes.len() / channels) as u64;
        if s.first_index < self.next_index {
            self.stats.stale_frames += 1;
            return Ok(false);
        }
        if s.overflow {
            self.stats.overflows += 1;
        }
        let lost = s.first_index - self.next_index;
        self.stats.lost_samples += lost;
        self.stats.samples += frames;
        self.next_index = s.first_index + frames;
        batch.first_index = s.first_index;
        batch.channels = channels;
        batch.lost_before = lost;
        batch.data.clear();
        batch
            .data
            .extend(s.codes.iter().map(|&c| f32::from(c) * s.volts_per_lsb));
        Ok(true)
    }
}

impl<P: Read + Write> SampleSource for DaqStream<P> {
    type Error = LinkError;

    fn stream_info(&self) -> &StreamInfo {
        &self.info
    }

    fn read_batch(&mut self, batch: &mut SampleBatch) -> Result<bool, LinkError> {
        let mut last_data = Instant::now();
        loop {
            while let Some(frame) = self.decoder.next_frame() {
                match frame {
                    Frame::Samples(s) => {
                        if self.accept(s, batch)? {
                            return Ok(true);
                        }
                    }
                    Frame::Reply { .. } => self.stats.unsolicited_replies += 1,
                }
            }
            if self.fill("stream")? > 0 {
                last_data = Instant::now();
            } else if last_data.elapsed() >= self.config.data_timeout {
                return Err(LinkError::Timeout {
                    device: self.device.clone(),
                    command: "stream".into(),
                    timeout: self.config.data_timeout,
                });
            }
        }
    }
}
