//! `[control]`: the Γ loop: setpoint, PID gains and cadence.

use serde::{Deserialize, Serialize};

/// `[control]`: the Γ loop.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// Γ setpoint (dimensionless) held after the soft start when the protocol is empty.
    /// Default 2.29: where the paper's experiment holds it (App. A), and where the embedded
    /// MD plant's fluid is metastable since its identification (`configs/sim.toml`;
    /// `sim-plant/REPRODUCTION.md`, Sec. 4).
    pub setpoint: f64,
    /// Lowest setpoint the protocol or the API may ask for. Default 0.5.
    pub setpoint_min: f64,
    /// Highest setpoint the protocol or the API may ask for; must stay below
    /// `limits.gamma_abort`. Default 3.0.
    pub setpoint_max: f64,
    /// The PID runs every this many drive cycles, on their mean Γ. Default 1.
    pub cycles_per_update: u32,
    /// Proportional gain, in V per unit Γ error. Default 1.0 V: tuned by hand on an earlier
    /// calibration of the embedded MD plant (kp 1.5 oscillated). On today's (Γ = 2.29, 300 s
    /// with transitions, 4 seeds) it gives a Γ std of 0.21–0.27 % of the setpoint; the
    /// relay's Ziegler–Nichols gains (`shakerd tune`: kp 0.684, ti 0.0476 s) 0.21–0.22 %
    /// (README, "Tuning the loop").
    pub kp: f64,
    /// Integral time, in s; `0` = no integral action. Default 0.1 s.
    pub ti_s: f64,
    /// Derivative time, in s; `0` = none. Default 0.
    pub td_s: f64,
    /// Derivative filter time constant, in s. Default 0.01 s.
    pub tf_s: f64,
    /// Setpoint weight of the P term (0..=1). Default 1.
    pub b: f64,
    /// Anti-windup tracking time, in s. Default 0.1 s (= `ti_s`, as for a PI).
    pub tt_s: f64,
    /// Rate of the ramp an operator's setpoint step is turned into, in Γ per s (> 0), so a
    /// step never jumps at once. Default 0.5 /s.
    pub setpoint_rate_per_s: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig {
            setpoint: 2.29,
            setpoint_min: 0.5,
            setpoint_max: 3.0,
            cycles_per_update: 1,
            kp: 1.0,
            ti_s: 0.1,
            td_s: 0.0,
            tf_s: 0.01,
            b: 1.0,
            tt_s: 0.1,
            setpoint_rate_per_s: 0.5,
        }
    }
}
