//! The piezoelectric accelerometer on the cell base, with its conditioner.
//!
//! It turns the table acceleration (which, in the plant, is the constant acceleration of each
//! coupling step) into volts, `V = S·a/g + noise`. A piezoelectric sensor does not see
//! gravity (no DC response), so `a` is the acceleration in the lab frame with g removed. The
//! noise is white, referred to the sensor in g rms per DAQ sample (it is what the
//! conditioner and the sensor put into the DAQ's band); it is added after the anti-alias
//! filter, at the sample.

use rand::RngExt;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Accelerometer parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AccelerometerParams {
    /// Sensitivity, in V/g (with the conditioner's gain).
    pub sensitivity_v_per_g: f64,
    /// White noise per sample, in g rms.
    pub noise_g_rms: f64,
}

/// The accelerometer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accelerometer {
    params: AccelerometerParams,
}

impl Accelerometer {
    /// An accelerometer with `params`.
    pub fn new(params: AccelerometerParams) -> Self {
        Accelerometer { params }
    }

    /// The parameters.
    pub fn params(&self) -> &AccelerometerParams {
        &self.params
    }

    /// Noise-free output for acceleration `a_g` (in g), in V.
    pub fn volts(&self, a_g: f64) -> f64 {
        self.params.sensitivity_v_per_g * a_g
    }

    /// One noise sample, in V.
    pub fn noise<R: rand::Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        if self.params.noise_g_rms == 0.0 {
            return 0.0;
        }
        let z: f64 = rng.sample(StandardNormal);
        self.params.sensitivity_v_per_g * self.params.noise_g_rms * z
    }
}
