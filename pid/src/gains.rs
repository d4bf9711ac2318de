//! Gains and limits as plain data.
//!
//! Typical values are given for the Γ loop of shakerd: the measurement is the dimensionless
//! acceleration Γ = Aω²/g (about 2.2), the output the drive amplitude in volts peak at the
//! amplifier input (a few volts), and the controller updates every few drive cycles (4 cycles
//! at 70 Hz: dt ≈ 57 ms). The shaker's amplitude answers the drive within a few cycles, so the
//! loop sees a plant of gain ≈ 1 Γ/V with a lag of one or two updates.

use crate::error::PidError;

/// The controller's gains, setpoint weights, derivative filter and output limits.
///
/// A value type: copy it, change a field, hand it to [`Pid::set_gains`](crate::Pid::set_gains),
/// which retunes without a bump in the output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// Proportional gain, output units per measurement unit (V per unit of Γ).
    /// Typical Γ loop: 0.35 V on a shaker that gives ≈ 1.1 Γ per volt (about 0.4 divided by
    /// the plant's static gain).
    pub kp: f64,
    /// Integral time, in s; `f64::INFINITY` switches integral action off.
    /// Typical Γ loop: 0.12 s, close to the shaker's amplitude time constant (a few updates).
    pub ti: f64,
    /// Derivative time, in s; 0 switches derivative action off. The Γ estimate is noisy at
    /// the cycle rate, so the Γ loop normally runs as PI: typical 0.
    pub td: f64,
    /// Time constant of the first-order filter on the derivative, in s (≥ 0). A common choice
    /// is `td / 10`. Typical Γ loop: 0.05 s if `td > 0`.
    pub tf: f64,
    /// Setpoint weight of the proportional term (dimensionless, usually in `0..=1`). 1 gives
    /// the fastest setpoint response, smaller values less overshoot. Typical: 1.
    pub b: f64,
    /// Setpoint weight of the derivative term (dimensionless). 0 puts the derivative on the
    /// measurement only, so a setpoint step causes no derivative kick. Typical: 0.
    pub c: f64,
    /// Tracking time of the back-calculation anti-windup, in s (> 0). The integrator follows
    /// the applied output with this time constant while the output is limited. Rule of thumb:
    /// between `√(ti·td)` and `ti`. Typical Γ loop: 0.12 s (= `ti` for a PI).
    pub tt: f64,
    /// Lowest output, in output units (V). Typical Γ loop: 0 V.
    pub out_min: f64,
    /// Highest output, in output units (V): the amplitude the rig must never exceed.
    /// Typical Γ loop: 5 V.
    pub out_max: f64,
    /// Largest output change per second, in output units per s (V/s); `f64::INFINITY` for
    /// none. Typical Γ loop: 2 V/s.
    pub slew_rate: f64,
}

impl Gains {
    /// A PID with the usual defaults for the other fields: `b = 1`, `c = 0`, `tf = td / 10`,
    /// `tt = √(ti·td)` (or `ti` for a PI, or 1 s for a pure P), unlimited output and slew.
    pub fn pid(kp: f64, ti: f64, td: f64) -> Gains {
        let tt = if td > 0.0 && ti.is_finite() {
            (ti * td).sqrt()
        } else if ti.is_finite() {
            ti
        } else {
            1.0
        };
        Gains {
            kp,
            ti,
            td,
            tf: td / 10.0,
            b: 1.0,
            c: 0.0,
            tt,
            out_min: f64::NEG_INFINITY,
            out_max: f64::INFINITY,
            slew_rate: f64::INFINITY,
        }
    }

    /// The same gains with output limits `[out_min, out_max]`.
    pub fn with_limits(self, out_min: f64, out_max: f64) -> Gains {
        Gains {
            out_min,
            out_max,
            ..self
        }
    }

    /// The same gains with a slew-rate limit, in output units per second.
    pub fn with_slew_rate(self, slew_rate: f64) -> Gains {
        Gains { slew_rate, ..self }
    }

    /// Check every field; the error names the first one out of range.
    pub fn validate(&self) -> Result<(), PidError> {
        let bad = |field, value, reason| {
            Err(PidError::InvalidGains {
                field,
                value,
                reason,
            })
        };
        if !self.kp.is_finite() {
            return bad("kp", self.kp, "must be finite");
        }
        if self.ti.is_nan() || self.ti <= 0.0 {
            return bad(
                "ti",
                self.ti,
                "must be positive (infinity: no integral action)",
            );
        }
        if !self.td.is_finite() || self.td < 0.0 {
            return bad("td", self.td, "must be finite and non-negative");
        }
        if !self.tf.is_finite() || self.tf < 0.0 {
            return bad("tf", self.tf, "must be finite and non-negative");
        }
        if !self.b.is_finite() {
            return bad("b", self.b, "must be finite");
        }
        if !self.c.is_finite() {
            return bad("c", self.c, "must be finite");
        }
        if !self.tt.is_finite() || self.tt <= 0.0 {
            return bad("tt", self.tt, "must be finite and positive");
        }
        if self.out_min.is_nan() || self.out_min == f64::INFINITY {
            return bad("out_min", self.out_min, "must be a number below +infinity");
        }
        if self.out_max.is_nan() || self.out_max == f64::NEG_INFINITY {
            return bad("out_max", self.out_max, "must be a number above -infinity");
        }
        if self.out_min > self.out_max {
            return bad("out_min", self.out_min, "must not exceed out_max");
        }
        if self.slew_rate.is_nan() || self.slew_rate <= 0.0 {
            return bad(
                "slew_rate",
                self.slew_rate,
                "must be positive (infinity: no limit)",
            );
        }
        Ok(())
    }

    /// `x` clamped to the output limits.
    pub fn clamp(&self, x: f64) -> f64 {
        x.clamp(self.out_min, self.out_max)
    }
}
