//! A calibration tone as a backend for the virtual instruments: channel 0 a sine at the drive
//! frequency whose amplitude is the drive's, the other channels the unit phase reference, and
//! a trigger output that fires each armed pulse when the sample clock passes it.
//!
//! It stands in for the plant where the protocols and their throughput are under test rather
//! than the physics (the drivers' pty tests, the DAQ throughput measurement).

use std::convert::Infallible;

use drivers::{
    ChannelInfo, ChannelRole, DriveOutput, FiredTrigger, SampleBatch, SampleSource, StreamInfo,
    TriggerOutput, TriggerPattern,
};

/// The tone source.
#[derive(Debug, Clone)]
pub struct Tone {
    info: StreamInfo,
    frequency_hz: f64,
    frames_per_batch: usize,
    index: u64,
    amplitude: f64,
    pattern: Option<(TriggerPattern, u32)>,
    fired: Vec<FiredTrigger>,
}

impl Tone {
    /// `channels` channels (at least 1) at `rate_hz`, a tone at `frequency_hz`, batches of
    /// `frames_per_batch` frames.
    pub fn new(rate_hz: f64, channels: usize, frequency_hz: f64, frames_per_batch: usize) -> Tone {
        let channel = |name: String, role| ChannelInfo {
            name,
            role,
            unit: "V".into(),
        };
        let mut list = vec![channel("accel".into(), ChannelRole::Acceleration)];
        list.push(channel("ref".into(), ChannelRole::PhaseReference));
        list.extend((2..channels).map(|k| channel(format!("aux{k}"), ChannelRole::Other)));
        list.truncate(channels.max(1));
        Tone {
            info: StreamInfo {
                sample_rate_hz: rate_hz,
                channels: list,
            },
            frequency_hz,
            frames_per_batch: frames_per_batch.max(1),
            index: 0,
            amplitude: 0.0,
            pattern: None,
            fired: Vec::new(),
        }
    }
}

impl SampleSource for Tone {
    type Error = Infallible;

    fn stream_info(&self) -> &StreamInfo {
        &self.info
    }

    fn read_batch(&mut self, batch: &mut SampleBatch) -> Result<bool, Infallible> {
        let channels = self.info.channels.len();
        let rate = self.info.sample_rate_hz;
        batch.first_index = self.index;
        batch.channels = channels;
        batch.lost_before = 0;
        batch.data.clear();
        for k in 0..self.frames_per_batch as u64 {
            let t = (self.index + k) as f64 / rate;
            let s = (std::f64::consts::TAU * self.frequency_hz * t).sin();
            batch.data.push((self.amplitude * s) as f32);
            batch
                .data
                .extend(std::iter::repeat_n(s as f32, channels - 1));
        }
        self.index += self.frames_per_batch as u64;
        let now = self.index as f64 / rate;
        if let Some((p, next)) = &mut self.pattern {
            while *next < p.pulses() && p.pulse_time(*next) <= now {
                self.fired.push(FiredTrigger {
                    pulse: *next,
                    device_time_s: p.pulse_time(*next),
                });
                *next += 1;
            }
        }
        Ok(true)
    }
}

impl DriveOutput for Tone {
    type Error = Infallible;

    fn set_amplitude(&mut self, volts_peak: f64) -> Result<(), Infallible> {
        self.amplitude = volts_peak;
        Ok(())
    }
}

impl TriggerOutput for Tone {
    type Error = Infallible;

    fn arm(&mut self, pattern: &TriggerPattern) -> Result<(), Infallible> {
        self.pattern = Some((*pattern, 0));
        Ok(())
    }

    fn disarm(&mut self) -> Result<(), Infallible> {
        self.pattern = None;
        Ok(())
    }

    fn poll_fired(&mut self, out: &mut Vec<FiredTrigger>) -> Result<(), Infallible> {
        out.append(&mut self.fired);
        Ok(())
    }
}
