//! The DAQ: an anti-alias filter per channel, sampling, clipping and quantisation.
//!
//! Each channel passes an analogue two-pole Butterworth low-pass (cut-off
//! `antialias_cutoff_hz`), then is sampled at `sample_rate_hz` and quantised by an ADC with
//! `bits` over `±range_v`. The filter is simulated exactly for an input held constant over
//! each sample period (zero-order-hold discretisation): exact for the accelerometer, whose
//! input is constant over each coupling step, and second order for the smooth reference
//! (evaluated at the middle of each sample period). Identical filters on both channels keep
//! their relative phase.

use nalgebra::{Matrix2, Matrix3, Vector2};
use serde::{Deserialize, Serialize};

/// What the phase-reference channel records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReferenceSource {
    /// The amplifier's output monitor (`monitor_v_per_v` × output voltage).
    AmplifierMonitor,
    /// The generator's TTL sync output.
    GeneratorSync,
}

/// DAQ parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaqParams {
    /// Frames per second, in Hz.
    pub sample_rate_hz: f64,
    /// Input range, ± volts.
    pub range_v: f64,
    /// ADC resolution, in bits (1..=24).
    pub bits: u32,
    /// Anti-alias filter cut-off (−3 dB), in Hz.
    pub antialias_cutoff_hz: f64,
    /// Frames per batch delivered by the sample source.
    pub batch_frames: usize,
    /// What the second channel records.
    pub reference: ReferenceSource,
}

impl DaqParams {
    /// One least significant bit, in V.
    pub fn lsb_v(&self) -> f64 {
        2.0 * self.range_v / f64::from(1u32 << self.bits.min(30))
    }

    /// Clip to the input range and quantise to the ADC grid (mid-tread), in V.
    pub fn quantise(&self, v: f64) -> f32 {
        let lsb = self.lsb_v();
        let half = f64::from(1u32 << (self.bits.min(30) - 1));
        let code = (v / lsb).round().clamp(-half, half - 1.0);
        (code * lsb) as f32
    }
}

/// A two-pole Butterworth low-pass discretised exactly for a piecewise-constant input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AntiAliasFilter {
    phi: Matrix2<f64>,
    gamma: Vector2<f64>,
    state: Vector2<f64>,
}

impl AntiAliasFilter {
    /// A filter with cut-off `cutoff_hz` stepped every `dt_s` seconds, at rest.
    pub fn new(cutoff_hz: f64, dt_s: f64) -> Self {
        let wc = std::f64::consts::TAU * cutoff_hz;
        // x = [y, ẏ]; ÿ = wc²(u − y) − √2·wc·ẏ.
        #[rustfmt::skip]
        let aug = Matrix3::new(
            0.0, 1.0, 0.0,
            -wc * wc, -std::f64::consts::SQRT_2 * wc, wc * wc,
            0.0, 0.0, 0.0,
        ) * dt_s;
        let e = aug.exp();
        AntiAliasFilter {
            phi: Matrix2::new(e[(0, 0)], e[(0, 1)], e[(1, 0)], e[(1, 1)]),
            gamma: Vector2::new(e[(0, 2)], e[(1, 2)]),
            state: Vector2::zeros(),
        }
    }

    /// The filter output now.
    pub fn output(&self) -> f64 {
        self.state[0]
    }

    /// Advance one period with the input held at `u`.
    pub fn advance(&mut self, u: f64) {
        self.state = self.phi * self.state + self.gamma * u;
    }

    /// Put the filter in the steady state of a constant input `u`.
    pub fn settle(&mut self, u: f64) {
        self.state = Vector2::new(u, 0.0);
    }
}
