//! The controller state and its update.

use crate::error::{finite, PidError};
use crate::gains::Gains;

/// Who sets the output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    /// The operator (or the supervisor) sets the output through [`Pid::set_manual_output`];
    /// the controller keeps its integrator aligned so that going back to automatic is bumpless.
    Manual,
    /// The control law sets the output.
    Automatic,
}

/// Which constraint shaped the last output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Limit {
    /// None: the output is the control law's (or the manual) value.
    None,
    /// Clamped to [`Gains::out_min`].
    Low,
    /// Clamped to [`Gains::out_max`].
    High,
    /// Cut by [`Gains::slew_rate`].
    Slew,
}

/// The three terms of the control law at the last update, in output units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Terms {
    /// Proportional term `kp (b r − y)`.
    pub p: f64,
    /// Integral term (as it entered this update's output).
    pub i: f64,
    /// Filtered derivative term.
    pub d: f64,
}

/// The result of one update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    /// The output to apply, in output units: within the limits and the slew bound.
    pub value: f64,
    /// What the control law (or the manual setting) asked for before the limits.
    pub unlimited: f64,
    /// The terms of the control law.
    pub terms: Terms,
    /// Which constraint, if any, shaped `value`.
    pub limit: Limit,
}

/// A discrete two-degree-of-freedom PID controller (see the [crate] docs for the law).
///
/// The derivative is discretised by a backward difference, stable for every `tf ≥ 0`; the
/// integral by forward Euler; the back-calculation with the exact gain `1 − exp(−dt/tt)`, so
/// a tracking time shorter than the update never makes the integrator overshoot.
#[derive(Debug, Clone)]
pub struct Pid {
    gains: Gains,
    mode: Mode,
    /// Integral term, in output units (so retuning `kp` or `ti` does not rescale it).
    integral: f64,
    /// Derivative filter state, in output units.
    derivative: f64,
    /// The last output applied (reported by `track` or produced by `update`).
    output: f64,
    /// The value the operator asked for in manual mode.
    manual: f64,
    /// Inputs of the last update; `None` until the first update after a reset.
    last: Option<LastUpdate>,
}

#[derive(Debug, Clone, Copy)]
struct LastUpdate {
    setpoint: f64,
    measurement: f64,
    /// The output the update produced (before any `track`).
    produced: f64,
    /// Back-calculation gain `1 − exp(−dt/tt)` used in that update.
    tracking_gain: f64,
}

impl Pid {
    /// A controller in automatic mode whose output starts at 0 (or the nearest limit).
    pub fn new(gains: Gains) -> Result<Pid, PidError> {
        gains.validate()?;
        let output = gains.clamp(0.0);
        Ok(Pid {
            gains,
            mode: Mode::Automatic,
            integral: 0.0,
            derivative: 0.0,
            output,
            manual: output,
            last: None,
        })
    }

    /// The current gains.
    pub fn gains(&self) -> &Gains {
        &self.gains
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The last output applied, in output units.
    pub fn output(&self) -> f64 {
        self.output
    }

    /// One step of the controller: `setpoint` and `measurement` in measurement units, `dt`
    /// the time since the previous update, in s.
    ///
    /// The integral term starts at 0 after [`Pid::new`] and at the given output after
    /// [`Pid::reset`]. On error nothing changes.
    pub fn update(&mut self, setpoint: f64, measurement: f64, dt: f64) -> Result<Output, PidError> {
        let r = finite("setpoint", setpoint)?;
        let y = finite("measurement", measurement)?;
        let dt = finite("dt", dt)?;
        if dt <= 0.0 {
            return Err(PidError::NonPositiveDt(dt));
        }
        let g = self.gains;
        let p = g.kp * (g.b * r - y);
        let derivative = match self.last {
            Some(last) if g.td > 0.0 => {
                let change = (g.c * r - y) - (g.c * last.setpoint - last.measurement);
                (g.tf * self.derivative + g.kp * g.td * change) / (g.tf + dt)
            }
            _ => 0.0,
        };
        let law = p + self.integral + derivative;
        let wanted = match self.mode {
            Mode::Automatic => law,
            Mode::Manual => self.manual,
        };
        let (value, limit) = self.limit(wanted, dt);
        let terms = Terms {
            p,
            i: self.integral,
            d: derivative,
        };
        let tracking_gain = -(-dt / g.tt).exp_m1();
        let integral = match self.mode {
            Mode::Manual => value - p - derivative,
            Mode::Automatic if g.ti.is_finite() => {
                self.integral + g.kp * dt / g.ti * (r - y) + tracking_gain * (value - law)
            }
            Mode::Automatic => self.integral,
        };
        // Guard against an overflow to infinity from extreme but finite inputs: refuse rather
        // than store a state that would poison every later output.
        finite("integral term", integral)?;
        finite("controller output", value)?;
        finite("derivative term", derivative)?;
        self.integral = integral;
        self.derivative = derivative;
        self.output = value;
        self.last = Some(LastUpdate {
            setpoint: r,
            measurement: y,
            produced: value,
            tracking_gain,
        });
        Ok(Output {
            value,
            unlimited: wanted,
            terms,
            limit,
        })
    }

    /// Report the output that was really applied after the last update (a drive limit, a
    /// saturation or a supervisor outside the controller may have changed it), in output
    /// units. The integrator back-calculates against it and the slew limit starts from it.
    pub fn track(&mut self, actual_output: f64) -> Result<(), PidError> {
        let actual = finite("tracked output", actual_output)?;
        if let Some(last) = self.last {
            match self.mode {
                Mode::Manual => self.integral += actual - last.produced,
                Mode::Automatic if self.gains.ti.is_finite() => {
                    self.integral += last.tracking_gain * (actual - last.produced)
                }
                Mode::Automatic => {}
            }
            self.last = Some(LastUpdate {
                produced: actual,
                ..last
            });
        }
        self.output = actual;
        Ok(())
    }

    /// Retune without a bump: the integrator absorbs the change of the proportional term at
    /// the last inputs, so the next output moves only as the new law moves it. New limits
    /// apply from the next update (an output outside them is clamped then, even against the
    /// slew limit: the amplitude limit is the safety bound).
    pub fn set_gains(&mut self, gains: Gains) -> Result<(), PidError> {
        gains.validate()?;
        if let Some(last) = self.last {
            let old = self.gains.kp * (self.gains.b * last.setpoint - last.measurement);
            let new = gains.kp * (gains.b * last.setpoint - last.measurement);
            self.integral += old - new;
        }
        self.gains = gains;
        Ok(())
    }

    /// Switch mode without a bump. Going to manual, the manual output starts at the current
    /// output; going to automatic, the integrator already tracks the manual output.
    pub fn set_mode(&mut self, mode: Mode) {
        if mode == Mode::Manual && self.mode == Mode::Automatic {
            self.manual = self.output;
        }
        self.mode = mode;
    }

    /// The output wanted in manual mode, in output units; reached from the current output
    /// within the limits and at most at the slew rate. Ignored in automatic mode until the
    /// next switch to manual (which starts from the current output instead).
    pub fn set_manual_output(&mut self, value: f64) -> Result<(), PidError> {
        self.manual = finite("manual output", value)?;
        Ok(())
    }

    /// Forget the history (derivative, last inputs) and continue from `output` (clamped to
    /// the limits), which becomes the integral term: at zero error the next output is `output`.
    pub fn reset(&mut self, output: f64) -> Result<(), PidError> {
        let output = self.gains.clamp(finite("reset output", output)?);
        self.integral = output;
        self.derivative = 0.0;
        self.output = output;
        self.manual = output;
        self.last = None;
        Ok(())
    }

    /// Apply the amplitude limits, then the slew bound from the last output, then the
    /// amplitude limits again (they win over the slew bound).
    fn limit(&self, wanted: f64, dt: f64) -> (f64, Limit) {
        let g = &self.gains;
        let clamped = g.clamp(wanted);
        let step = g.slew_rate * dt;
        let slewed = clamped.clamp(self.output - step, self.output + step);
        let value = g.clamp(slewed);
        let limit = if value != slewed {
            if value == g.out_min {
                Limit::Low
            } else {
                Limit::High
            }
        } else if slewed != clamped {
            Limit::Slew
        } else if clamped < wanted {
            Limit::High
        } else if clamped > wanted {
            Limit::Low
        } else {
            Limit::None
        };
        (value, limit)
    }
}
