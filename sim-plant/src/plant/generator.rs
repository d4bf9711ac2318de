//! The function generator: a sine of programmed amplitude at a fixed frequency.
//!
//! # Amplitude changes
//! A programmed amplitude takes effect either at the **next zero crossing** of the sine
//! ([`AmplitudeUpdate::ZeroCrossing`], the default: the output stays continuous, which is how
//! the DDS generators of this class behave when the amplitude is changed through the
//! attenuator path without re-phasing) or **immediately** ([`AmplitudeUpdate::Immediate`]: the
//! output jumps by `(new − old)·sin ωt`). The phase never resets: the sine is `sin(2π f t)`
//! on the DAQ clock in both cases.
//!
//! # Output-load setting
//! The generator's source has an output impedance `Z_out` (50 Ω). Set for a 50 Ω load it
//! doubles its internal EMF so that a 50 Ω load sees the programmed voltage; driving the
//! amplifier's high-impedance input it then puts out `2·Z_in/(Z_in + Z_out)` times the
//! programmed voltage, nearly twice. Set for high Z, the factor is `Z_in/(Z_in + Z_out)`.

use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// The generator's output-load setting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OutputLoad {
    /// Set for a 50 Ω load (the instrument's power-on default).
    FiftyOhm,
    /// Set for a high-impedance load.
    HighZ,
}

/// When a newly programmed amplitude reaches the output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AmplitudeUpdate {
    /// At the next zero crossing of the sine (rising or falling): the output stays continuous.
    ZeroCrossing,
    /// At once: the output may jump.
    Immediate,
}

/// Generator parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeneratorParams {
    /// Sine frequency, in Hz.
    pub frequency_hz: f64,
    /// Source (output) impedance, in Ω.
    pub output_impedance_ohm: f64,
    /// The output-load setting.
    pub load_setting: OutputLoad,
    /// When amplitude changes take effect.
    pub amplitude_update: AmplitudeUpdate,
    /// Largest programmable amplitude, in volts peak (in the instrument's own, load-setting
    /// dependent, units).
    pub max_programmed_v: f64,
    /// Amplitude of the sync (TTL) output, in volts.
    pub sync_high_v: f64,
}

/// The function generator driving an input of impedance `input_impedance_ohm`.
#[derive(Debug, Clone, PartialEq)]
pub struct Generator {
    params: GeneratorParams,
    factor: f64,
    programmed_v: f64,
    current_real_v: f64,
    pending: Option<(f64, f64)>,
}

impl Generator {
    /// A generator at zero amplitude driving an input of `input_impedance_ohm` (Ω).
    pub fn new(params: GeneratorParams, input_impedance_ohm: f64) -> Self {
        let divider = input_impedance_ohm / (input_impedance_ohm + params.output_impedance_ohm);
        let factor = match params.load_setting {
            OutputLoad::FiftyOhm => 2.0 * divider,
            OutputLoad::HighZ => divider,
        };
        Generator {
            params,
            factor,
            programmed_v: 0.0,
            current_real_v: 0.0,
            pending: None,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &GeneratorParams {
        &self.params
    }

    /// Real output volts per programmed volt at the driven input (≈ 2 for a 50 Ω setting
    /// into a high-impedance input).
    pub fn real_per_programmed(&self) -> f64 {
        self.factor
    }

    /// The last programmed amplitude, in the instrument's volts peak.
    pub fn programmed_v(&self) -> f64 {
        self.programmed_v
    }

    /// Program an amplitude (instrument volts peak) at time `now_s`. Returns the time at
    /// which it reaches the output, in s. Out-of-range values are clamped to
    /// `[0, max_programmed_v]`; callers validate first.
    pub fn program(&mut self, programmed_v: f64, now_s: f64) -> f64 {
        let v = programmed_v.clamp(0.0, self.params.max_programmed_v);
        self.programmed_v = v;
        let at = match self.params.amplitude_update {
            AmplitudeUpdate::Immediate => now_s,
            AmplitudeUpdate::ZeroCrossing => self.next_zero_crossing(now_s),
        };
        self.pending = Some((at, v * self.factor));
        at
    }

    /// First zero crossing of the sine at or after `t_s`, in s.
    pub fn next_zero_crossing(&self, t_s: f64) -> f64 {
        let half = 0.5 / self.params.frequency_hz;
        (t_s / half).ceil() * half
    }

    /// Real peak amplitude at the driven input in effect at `t_s`, in V.
    pub fn amplitude_at(&self, t_s: f64) -> f64 {
        match self.pending {
            Some((at, v)) if t_s >= at => v,
            _ => self.current_real_v,
        }
    }

    /// The amplitude (real volts peak at the driven input) if it is the same over the whole
    /// interval `[t0_s, t1_s]`, i.e. no programmed change takes effect inside it.
    pub fn steady_amplitude(&self, t0_s: f64, t1_s: f64) -> Option<f64> {
        match self.pending {
            None => Some(self.current_real_v),
            Some((at, v)) if at <= t0_s => Some(v),
            Some((at, _)) if at > t1_s => Some(self.current_real_v),
            Some((_, v)) if v == self.current_real_v => Some(v),
            Some(_) => None,
        }
    }

    /// Phase of the sine at `t_s`, in rad in `[0, 2π)`: the output is
    /// `amplitude·sin(phase)`.
    pub fn phase_rad(&self, t_s: f64) -> f64 {
        TAU * (self.params.frequency_hz * t_s).fract()
    }

    /// Main output at the driven input at `t_s`, in V.
    pub fn output(&self, t_s: f64) -> f64 {
        self.amplitude_at(t_s) * self.phase_rad(t_s).sin()
    }

    /// Sync output (high during the positive half of the sine) at `t_s`, in V.
    pub fn sync(&self, t_s: f64) -> f64 {
        if (self.params.frequency_hz * t_s).fract() < 0.5 {
            self.params.sync_high_v
        } else {
            0.0
        }
    }

    /// Make a pending amplitude current once `t_s` has passed its switch time.
    pub fn commit(&mut self, t_s: f64) {
        if let Some((at, v)) = self.pending {
            if t_s >= at {
                self.current_real_v = v;
                self.pending = None;
            }
        }
    }
}
