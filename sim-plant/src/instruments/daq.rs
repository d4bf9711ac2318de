//! A virtual ADC streamer (`drivers/PROTOCOLS.md` §1) over a sample source.

use drivers::daq::frame::{self, SamplesFrame};
use drivers::{SampleBatch, SampleSource};

/// The virtual DAQ's state. Its rate and channel count are the source's: a `CONF:RATE` or
/// `CONF:CHAN` that differs is refused, as a real device refuses an unsupported setting.
#[derive(Debug, Clone)]
pub struct VirtualDaq {
    rate_hz: f64,
    channels: usize,
    range_v: f64,
    block: usize,
    running: bool,
    sequence: u32,
    /// Source index of device index 0 (set at `START`).
    origin: u64,
    /// Samples waiting to fill a block, and the device index of the first of them.
    pending: Vec<i16>,
    pending_index: u64,
    /// Device index just past the last frame taken from the source.
    produced: u64,
    /// Frames the source itself reported lost.
    pub source_lost: u64,
}

impl VirtualDaq {
    /// A stopped DAQ for a source of `channels` channels at `rate_hz`.
    pub fn new(rate_hz: f64, channels: usize) -> VirtualDaq {
        VirtualDaq {
            rate_hz,
            channels,
            range_v: 10.0,
            block: 100,
            running: false,
            sequence: 0,
            origin: 0,
            pending: Vec::new(),
            pending_index: 0,
            produced: 0,
            source_lost: 0,
        }
    }

    /// Whether `START` is in force.
    pub fn running(&self) -> bool {
        self.running
    }

    /// Source sample index of device index 0 (what the trigger box counts from).
    pub fn origin(&self) -> u64 {
        self.origin
    }

    /// Device frames produced since `START`.
    pub fn produced(&self) -> u64 {
        self.produced
    }

    fn reply(&mut self, text: &str, out: &mut Vec<u8>) {
        frame::encode_reply(self.sequence, text, out);
        self.sequence = self.sequence.wrapping_add(1);
    }

    /// Handle a command line, appending the reply frame to `out`. `next_source_index` is the
    /// source index the next batch will start at (device index 0 after `START`).
    pub fn handle(&mut self, line: &str, next_source_index: u64, out: &mut Vec<u8>) {
        let line = line.trim();
        let (head, arg) = line
            .split_once(' ')
            .map_or((line, ""), |(h, a)| (h, a.trim()));
        let number = arg.parse::<f64>().ok().filter(|v| v.is_finite());
        let reply = match head {
            "*IDN?" => "IDN shakerd,virtual-adc,0,1.0".to_owned(),
            "START" => {
                self.running = true;
                self.origin = next_source_index;
                self.pending.clear();
                self.pending_index = 0;
                self.produced = 0;
                "OK".into()
            }
            "STOP" => {
                self.running = false;
                "OK".into()
            }
            h if h.starts_with("CONF:") && self.running => "ERR running".into(),
            "CONF:RATE" => match number {
                Some(r) if (r - self.rate_hz).abs() <= 1e-9 * self.rate_hz => "OK".into(),
                Some(_) => format!("ERR rate fixed at {} Hz", self.rate_hz),
                None => "ERR bad number".into(),
            },
            "CONF:CHAN" => match number {
                Some(c) if c == self.channels as f64 => "OK".into(),
                Some(_) => format!("ERR {} channels", self.channels),
                None => "ERR bad number".into(),
            },
            "CONF:RANGE" => match number {
                Some(r) if r > 0.0 => {
                    self.range_v = r;
                    "OK".into()
                }
                _ => "ERR bad range".into(),
            },
            "CONF:BLOCK" => match number {
                Some(b)
                    if b >= 1.0
                        && b * self.channels as f64 <= frame::MAX_SAMPLES_PER_FRAME as f64
                        && b.fract() == 0.0 =>
                {
                    self.block = b as usize;
                    "OK".into()
                }
                _ => "ERR bad block size".into(),
            },
            _ => "ERR unknown command".into(),
        };
        self.reply(&reply, out);
    }

    /// Take one batch from the source (already read by the caller) into blocks, appending
    /// complete frames to `out`. Samples outside ±range clip to the ADC's extreme codes.
    pub fn take(&mut self, batch: &SampleBatch, out: &mut Vec<u8>) {
        if !self.running || batch.first_index < self.origin {
            return;
        }
        let first = batch.first_index - self.origin;
        if first != self.produced {
            // The source skipped frames: flush what is pending and restart at its index, so
            // the gap shows on the wire as an index jump.
            self.source_lost += first.saturating_sub(self.produced);
            self.flush(out);
            self.pending_index = first;
        }
        let lsb = self.range_v / 32768.0;
        for &v in &batch.data {
            let code = (f64::from(v) / lsb).round().clamp(-32768.0, 32767.0) as i16;
            self.pending.push(code);
            if self.pending.len() == self.block * self.channels {
                self.flush(out);
            }
        }
        self.produced = first + batch.frames() as u64;
    }

    fn flush(&mut self, out: &mut Vec<u8>) {
        if self.pending.is_empty() {
            return;
        }
        let frames = (self.pending.len() / self.channels) as u64;
        let f = SamplesFrame {
            sequence: self.sequence,
            overflow: false,
            first_index: self.pending_index,
            volts_per_lsb: (self.range_v / 32768.0) as f32,
            channels: self.channels as u8,
            codes: std::mem::take(&mut self.pending),
        };
        frame::encode_samples(&f, out);
        self.sequence = self.sequence.wrapping_add(1);
        self.pending_index += frames;
    }

    /// Read batches from `source` until at least `due` device frames exist, encoding them.
    pub fn produce<S: SampleSource>(
        &mut self,
        source: &mut S,
        due: u64,
        batch: &mut SampleBatch,
        out: &mut Vec<u8>,
    ) -> Result<bool, S::Error> {
        while self.running && self.produced < due {
            if !source.read_batch(batch)? {
                self.flush(out);
                return Ok(false);
            }
            self.take(batch, out);
        }
        Ok(true)
    }
}
