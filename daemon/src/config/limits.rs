//! `[limits]`: the drive limits and the abort limits on Γ and on a raw sample.

use serde::{Deserialize, Serialize};

/// `[limits]`: what the drive may never do.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    /// Largest drive amplitude, in V peak at the amplifier input. Default 5 V.
    pub amplitude_max_v: f64,
    /// Largest rate of change of the drive amplitude, in V/s. Default 5 V/s.
    pub slew_rate_v_per_s: f64,
    /// Γ above which the run aborts: the drive goes to its safe state at once. Default 4.
    pub gamma_abort: f64,
    /// Largest |a| of a raw accelerometer sample, in g (the sample in volts divided by
    /// `sensor.accel_sensitivity_v_per_g`); one sample above it aborts the run, whatever the
    /// Γ estimator says. Must exceed `limits.gamma_abort`. Default 10 g.
    pub accel_peak_max_g: f64,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        LimitsConfig {
            amplitude_max_v: 5.0,
            slew_rate_v_per_s: 5.0,
            gamma_abort: 4.0,
            accel_peak_max_g: 10.0,
        }
    }
}
