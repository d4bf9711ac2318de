//! The trigger output: fires the high-speed camera in pairs of frames.

use crate::error::Error;

/// A trigger pattern: `pairs` pairs of pulses, the two pulses of a pair `pair_spacing_s`
/// apart, pairs `period_s` apart, the first pulse at `start_s` on the DAQ clock.
///
/// The paper's camera protocol is δt = 4 ms, Δt = 200 ms, at most 300 s (1500 pairs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriggerPattern {
    /// Time of the first pulse, in seconds on the DAQ clock.
    pub start_s: f64,
    /// Spacing of the two pulses of a pair (δt), in seconds.
    pub pair_spacing_s: f64,
    /// Spacing of successive pairs (Δt), in seconds.
    pub period_s: f64,
    /// Number of pairs.
    pub pairs: u32,
}

impl TriggerPattern {
    /// Commanded time of pulse `k` (0-based, two per pair), in seconds on the DAQ clock.
    pub fn pulse_time(&self, k: u32) -> f64 {
        let pair = f64::from(k / 2);
        let second = f64::from(k % 2);
        self.start_s + pair * self.period_s + second * self.pair_spacing_s
    }

    /// Total number of pulses.
    pub fn pulses(&self) -> u32 {
        self.pairs.saturating_mul(2)
    }
}

/// The device's report of one pulse it fired.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FiredTrigger {
    /// Pulse number within the armed pattern (0-based).
    pub pulse: u32,
    /// When the device fired it, in seconds on the DAQ clock.
    pub device_time_s: f64,
}

/// A trigger box.
pub trait TriggerOutput {
    /// The driver's error type.
    type Error: Error;

    /// Arm `pattern`, replacing any pattern still running.
    fn arm(&mut self, pattern: &TriggerPattern) -> Result<(), Self::Error>;

    /// Stop firing. Pulses already fired are still reported by [`Self::poll_fired`].
    fn disarm(&mut self) -> Result<(), Self::Error>;

    /// Append the reports of pulses fired since the last call to `out`, oldest first.
    fn poll_fired(&mut self, out: &mut Vec<FiredTrigger>) -> Result<(), Self::Error>;
}

impl<T: TriggerOutput + ?Sized> TriggerOutput for &mut T {
    type Error = T::Error;

    fn arm(&mut self, pattern: &TriggerPattern) -> Result<(), Self::Error> {
        T::arm(self, pattern)
    }

    fn disarm(&mut self) -> Result<(), Self::Error> {
        T::disarm(self)
    }

    fn poll_fired(&mut self, out: &mut Vec<FiredTrigger>) -> Result<(), Self::Error> {
        T::poll_fired(self, out)
    }
}
