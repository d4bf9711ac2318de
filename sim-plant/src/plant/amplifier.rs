//! The power amplifier, in voltage mode or in constant-RMS-power mode.
//!
//! - [`AmplifierMode::Voltage`]: `V_out = G·V_in`.
//! - [`AmplifierMode::ConstantPower`]: the amplifier measures the real power it delivers,
//!   `P = ⟨V_out·i⟩`, and the mean square of its input, `⟨V_in²⟩`, with first-order RMS
//!   detectors of averaging time `detector_time_s`, and turns its internal gain so that
//!   `P = G_P·⟨V_in²⟩`: `d ln G/dt = ln(G_P⟨V_in²⟩/P)/(2·τ_reg)` (P ∝ G², so `ln G` relaxes
//!   with the time constant `τ_reg`). The input still sets the level, so a controller moving
//!   `V_s` still moves Γ; what is held is the power at a given `V_s`, as on the paper's rig
//!   without PID. While the input is silent the gain is held.
//!
//! The output is clipped at `±max_output_v`. A dead amplifier (fault injection) outputs 0.

use serde::{Deserialize, Serialize};

/// Operating mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AmplifierMode {
    /// Fixed voltage gain.
    Voltage,
    /// Regulated RMS output power, set by the input level.
    ConstantPower,
}

/// Amplifier parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AmplifierParams {
    /// Operating mode.
    pub mode: AmplifierMode,
    /// Voltage gain in voltage mode, and the starting gain in power mode, in V/V.
    pub voltage_gain: f64,
    /// Power per input mean square in power mode, `G_P`, in W/V².
    pub power_gain_w_per_v2: f64,
    /// Averaging time of the power and input RMS detectors, in s.
    pub detector_time_s: f64,
    /// Regulation time constant of the power loop, in s.
    pub regulation_time_s: f64,
    /// Largest internal gain the power loop may reach, in V/V.
    pub max_gain: f64,
    /// Output clipping level, in volts peak.
    pub max_output_v: f64,
    /// Input impedance, in Ω (what the generator drives).
    pub input_impedance_ohm: f64,
    /// Output-monitor ratio, in V per output volt.
    pub monitor_v_per_v: f64,
}

/// The amplifier's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Amplifier {
    params: AmplifierParams,
    gain: f64,
    power_w: f64,
    input_ms_v2: f64,
    primed: bool,
    dead: bool,
}

impl Amplifier {
    /// An amplifier at its configured starting gain.
    pub fn new(params: AmplifierParams) -> Self {
        Amplifier {
            params,
            gain: params.voltage_gain,
            power_w: 0.0,
            input_ms_v2: 0.0,
            primed: false,
            dead: false,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &AmplifierParams {
        &self.params
    }

    /// Current internal gain, in V/V.
    pub fn gain(&self) -> f64 {
        self.gain
    }

    /// The power detector's reading, in W.
    pub fn measured_power_w(&self) -> f64 {
        self.power_w
    }

    /// The input RMS detector's reading (mean square), in V².
    pub fn measured_input_ms_v2(&self) -> f64 {
        self.input_ms_v2
    }

    /// Kill (or revive) the output stage (fault injection).
    pub fn set_dead(&mut self, dead: bool) {
        self.dead = dead;
    }

    /// Whether the output stage is dead.
    pub fn is_dead(&self) -> bool {
        self.dead
    }

    /// Output voltage for input `v_in`, in V.
    pub fn output(&self, v_in: f64) -> f64 {
        if self.dead {
            return 0.0;
        }
        let m = self.params.max_output_v;
        (self.gain * v_in).clamp(-m, m)
    }

    /// The gain from input to output, in V/V, if it is linear (no clipping) for inputs up
    /// to `input_peak_v` volts peak: the internal gain, or 0 when dead.
    pub fn linear_gain(&self, input_peak_v: f64) -> Option<f64> {
        if self.dead {
            return Some(0.0);
        }
        (self.gain * input_peak_v.abs() <= self.params.max_output_v).then_some(self.gain)
    }

    /// Feed the detectors with the step's mean output power `power_w` (W) and mean input
    /// square `input_ms_v2` (V²) over `h` seconds, and regulate the gain in power mode.
    pub fn update(&mut self, h: f64, power_w: f64, input_ms_v2: f64) {
        if self.primed {
            let alpha = -(-h / self.params.detector_time_s).exp_m1();
            self.power_w += alpha * (power_w - self.power_w);
            self.input_ms_v2 += alpha * (input_ms_v2 - self.input_ms_v2);
        } else {
            self.power_w = power_w;
            self.input_ms_v2 = input_ms_v2;
            self.primed = true;
        }
        if self.params.mode != AmplifierMode::ConstantPower || self.dead {
            return;
        }
        let target = self.params.power_gain_w_per_v2 * self.input_ms_v2;
        if target.is_nan() || target <= 1e-12 {
            return;
        }
        let ratio = (target / self.power_w.max(1e-12))
            .ln()
            .clamp(-10f64.ln(), 10f64.ln());
        let ln_g = self.gain.max(1e-9).ln() + h / (2.0 * self.params.regulation_time_s) * ratio;
        self.gain = ln_g.exp().min(self.params.max_gain);
    }
}
