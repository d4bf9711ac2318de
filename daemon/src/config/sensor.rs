//! `[sensor]`: how the acceleration and phase-reference channels are interpreted.

use serde::{Deserialize, Serialize};

/// `[sensor]`: the measurement chain as the daemon sees it.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Accelerometer sensitivity at the DAQ input, in V per g (g = 9.80665 m/s²); Γ is the
    /// fundamental acceleration amplitude in volts divided by it. Default 0.1 V/g.
    pub accel_sensitivity_v_per_g: f64,
    /// Nominal drive frequency, in Hz. A cycle of the phase reference whose frequency is off
    /// by more than `frequency_tolerance` (relative) is rejected. Default 70 Hz.
    pub drive_frequency_hz: f64,
    /// Accepted relative deviation of a reference cycle's frequency from
    /// `drive_frequency_hz`. Default 0.2.
    pub frequency_tolerance: f64,
    /// Hysteresis of the reference's zero-crossing detector, as a fraction of the previous
    /// cycle's peak amplitude. Default 0.1.
    pub ref_hysteresis_fraction: f64,
    /// Smallest hysteresis of the reference's zero-crossing detector, in V; a reference
    /// below it gives no cycles. Default 0.005 V.
    pub ref_min_hysteresis_v: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            accel_sensitivity_v_per_g: 0.1,
            drive_frequency_hz: 70.0,
            frequency_tolerance: 0.2,
            ref_hysteresis_fraction: 0.1,
            ref_min_hysteresis_v: 0.005,
        }
    }
}
