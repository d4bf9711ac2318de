//! The sample source: a DAQ streaming interleaved frames of all its channels.

use crate::error::Error;

/// What a channel carries, so the daemon knows which one to demodulate against which.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ChannelRole {
    /// The accelerometer on the cell, in volts at the DAQ input.
    Acceleration,
    /// The phase reference: the amplifier output monitor or the generator's sync, in volts.
    PhaseReference,
    /// Any other signal, recorded but not used by the control loop.
    Other,
}

/// One channel of a stream.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelInfo {
    /// Short name, used as the log's field name (`accel`, `ref`).
    pub name: String,
    /// What the channel carries.
    pub role: ChannelRole,
    /// Physical unit of the samples as delivered (normally `"V"`).
    pub unit: String,
}

/// The fixed description of a stream, known before the first batch.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamInfo {
    /// Frames per second on the device clock, in Hz.
    pub sample_rate_hz: f64,
    /// The channels, in the order they are interleaved in a frame.
    pub channels: Vec<ChannelInfo>,
}

impl ChannelInfo {
    /// The two channels every shakerd stream carries, in this order: `accel`
    /// ([`ChannelRole::Acceleration`]) and `ref` ([`ChannelRole::PhaseReference`]), in volts.
    pub fn accel_and_reference() -> Vec<ChannelInfo> {
        let volts = |name: &str, role| ChannelInfo {
            name: name.into(),
            role,
            unit: "V".into(),
        };
        vec![
            volts("accel", ChannelRole::Acceleration),
            volts("ref", ChannelRole::PhaseReference),
        ]
    }
}

impl StreamInfo {
    /// Index of the first channel with `role`, if any.
    pub fn channel(&self, role: ChannelRole) -> Option<usize> {
        self.channels.iter().position(|c| c.role == role)
    }
}

/// A run of consecutive frames. Buffers are reused: a source overwrites `data` in place.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SampleBatch {
    /// Device sample index of the first frame of this batch (0 at the start of the stream).
    pub first_index: u64,
    /// Channels per frame.
    pub channels: usize,
    /// Interleaved samples: frame `k`, channel `c` is `data[k * channels + c]`.
    pub data: Vec<f32>,
    /// Frames the source knows were lost between the previous batch and this one (a sequence
    /// gap on the wire). `first_index` already accounts for them.
    pub lost_before: u64,
}

impl SampleBatch {
    /// Number of complete frames in the batch.
    pub fn frames(&self) -> usize {
        self.data.len().checked_div(self.channels).unwrap_or(0)
    }

    /// The samples of channel `c`, frame by frame.
    pub fn channel(&self, c: usize) -> impl Iterator<Item = f32> + '_ {
        self.data
            .iter()
            .skip(c)
            .step_by(self.channels.max(1))
            .copied()
    }
}

/// A stream of sample batches.
pub trait SampleSource {
    /// The driver's error type.
    type Error: Error;

    /// The stream's rate and channels.
    fn stream_info(&self) -> &StreamInfo;

    /// Overwrite `batch` with the next frames. Blocks until at least one frame is available
    /// (a paced or hardware source) or produces them (a virtual-time plant). Returns
    /// `Ok(false)` when the stream has ended cleanly and `batch` holds nothing.
    fn read_batch(&mut self, batch: &mut SampleBatch) -> Result<bool, Self::Error>;
}

impl<T: SampleSource + ?Sized> SampleSource for &mut T {
    type Error = T::Error;

    fn stream_info(&self) -> &StreamInfo {
        T::stream_info(self)
    }

    fn read_batch(&mut self, batch: &mut SampleBatch) -> Result<bool, Self::Error> {
        T::read_batch(self, batch)
    }
}
