//! The high-speed camera: on each trigger pulse it takes a top view of the grains.
//!
//! A frame holds the horizontal grain centres in metres (with optional Gaussian position
//! noise, the sub-pixel tracking error), the pulse number and the device time. Velocities,
//! and so the horizontal kinetic energy K, are measured as in the experiment, by finite
//! differences over the two frames of a pair ([`measured_kinetic_energy`]).

use rand::RngExt;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Camera parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraParams {
    /// Gaussian noise on each measured coordinate, in m (0 for exact positions).
    pub position_noise_m: f64,
    /// Largest number of frames kept until taken by the user; older frames are dropped
    /// (and counted).
    pub max_buffered_frames: usize,
}

/// One camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Pulse number within the armed pattern.
    pub pulse: u32,
    /// Exposure time on the DAQ clock, in s.
    pub time_s: f64,
    /// Measured horizontal grain centres `[x, y]`, in m, in the grains' order.
    pub positions_m: Vec<[f64; 2]>,
    /// Ground truth: horizontal kinetic energy per grain at the exposure, in J.
    pub true_kinetic_energy_j: f64,
}

/// Horizontal kinetic energy per grain measured from two frames, `½·m·⟨|Δr/Δt|²⟩`, in J.
/// `None` unless both frames hold the same, non-zero number of grains and `b` is later.
pub fn measured_kinetic_energy(a: &Frame, b: &Frame, grain_mass_kg: f64) -> Option<f64> {
    let dt = b.time_s - a.time_s;
    if a.positions_m.len() != b.positions_m.len()
        || a.positions_m.is_empty()
        || dt.is_nan()
        || dt <= 0.0
    {
        return None;
    }
    let sum: f64 = a
        .positions_m
        .iter()
        .zip(&b.positions_m)
        .map(|(p, q)| {
            let vx = (q[0] - p[0]) / dt;
            let vy = (q[1] - p[1]) / dt;
            vx * vx + vy * vy
        })
        .sum();
    Some(0.5 * grain_mass_kg * sum / a.positions_m.len() as f64)
}

/// Build a frame from MD positions (σ units), scaling by `sigma_m` and adding noise.
pub(crate) fn take_frame<R: rand::Rng + ?Sized>(
    params: &CameraParams,
    pulse: u32,
    time_s: f64,
    md_positions: &[[f64; 3]],
    sigma_m: f64,
    true_kinetic_energy_j: f64,
    rng: &mut R,
) -> Frame {
    let noise = params.position_noise_m;
    let positions_m = md_positions
        .iter()
        .map(|p| {
            let mut q = [p[0] * sigma_m, p[1] * sigma_m];
            if noise > 0.0 {
                for c in &mut q {
                    let z: f64 = rng.sample(StandardNormal);
                    *c += noise * z;
                }
            }
            q
        })
        .collect();
    Frame {
        pulse,
        time_s,
        positions_m,
        true_kinetic_energy_j,
    }
}
