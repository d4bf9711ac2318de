//! A small discrete plant for closed-loop tests: first order plus a delay of whole updates,
//! like the amplitude response of a shaker seen by a Γ loop that updates every few cycles.

#![allow(dead_code)]

use std::collections::VecDeque;

use pid::{Gains, Pid};

/// Update period of the Γ loop used in the tests: 4 drive cycles at 70 Hz, in s.
pub const DT: f64 = 4.0 / 70.0;

/// y[k+1] = a·y[k] + (1 − a)·gain·u[k − delay], with a = exp(−dt/tau).
pub struct Fopdt {
    /// Static gain (Γ per V).
    pub gain: f64,
    a: f64,
    y: f64,
    pipeline: VecDeque<f64>,
}

impl Fopdt {
    /// A plant at rest (y = 0, no input in the pipeline).
    pub fn new(gain: f64, tau: f64, delay: usize, dt: f64) -> Fopdt {
        Fopdt {
            gain,
            a: (-dt / tau).exp(),
            y: 0.0,
            pipeline: std::iter::repeat_n(0.0, delay).collect(),
        }
    }

    /// The current output.
    pub fn y(&self) -> f64 {
        self.y
    }

    /// Feed the input for this update and advance one update.
    pub fn step(&mut self, u: f64) -> f64 {
        self.pipeline.push_back(u);
        let delayed = self.pipeline.pop_front().unwrap_or(u);
        self.y = self.a * self.y + (1.0 - self.a) * self.gain * delayed;
        self.y
    }
}

/// The Γ-loop tuning the figures are reported for: a PI on a plant of 1.1 Γ/V, τ = 0.1 s.
pub fn gamma_loop_gains() -> Gains {
    Gains::pid(0.35, 0.12, 0.0)
        .with_limits(0.0, 5.0)
        .with_slew_rate(f64::INFINITY)
}

/// Figures of merit of a closed-loop scenario.
#[derive(Debug, Clone, Copy)]
pub struct Figures {
    /// Updates after the step until |e| stays within 2 % of the step.
    pub settle_updates: usize,
    /// Largest overshoot beyond the setpoint, as a fraction of the step.
    pub overshoot: f64,
    /// |error| at the end of the step phase, in measurement units.
    pub final_error: f64,
    /// Largest deviation after the 5 % gain drop, as a fraction of the setpoint.
    pub drop_dip: f64,
    /// Updates after the gain drop until |e| stays within 0.5 % of the setpoint.
    pub recover_updates: usize,
    /// |error| at the end, in measurement units.
    pub recovered_error: f64,
}

fn settled_after(errors: &[f64], tol: f64) -> usize {
    errors
        .iter()
        .rposition(|e| e.abs() > tol)
        .map_or(0, |k| k + 1)
}

/// Step from rest to `setpoint`, hold `hold` updates, then drop the plant gain by 5 % and
/// hold `hold` updates more.
pub fn step_and_drop(gains: Gains, delay: usize, setpoint: f64, hold: usize) -> Figures {
    let mut plant = Fopdt::new(1.1, 0.1, delay, DT);
    let mut pid = Pid::new(gains).expect("valid gains");
    let mut errors = Vec::with_capacity(hold);
    let mut overshoot: f64 = 0.0;
    for _ in 0..hold {
        let y = plant.y();
        let u = pid.update(setpoint, y, DT).expect("finite inputs").value;
        let y = plant.step(u);
        errors.push(setpoint - y);
        overshoot = overshoot.max((y - setpoint) / setpoint);
    }
    let settle_updates = settled_after(&errors, 0.02 * setpoint);
    let final_error = errors.last().copied().unwrap_or(f64::NAN).abs();
    plant.gain *= 0.95;
    errors.clear();
    let mut dip: f64 = 0.0;
    for _ in 0..hold {
        let y = plant.y();
        let u = pid.update(setpoint, y, DT).expect("finite inputs").value;
        let y = plant.step(u);
        errors.push(setpoint - y);
        dip = dip.max((setpoint - y).abs() / setpoint);
    }
    Figures {
        settle_updates,
        overshoot,
        final_error,
        drop_dip: dip,
        recover_updates: settled_after(&errors, 0.005 * setpoint),
        recovered_error: errors.last().copied().unwrap_or(f64::NAN).abs(),
    }
}
