//! Kinetic-energy series: the synthetic K_V from the drive voltage (paper, Appendix A) and
//! K_n from camera frame pairs (Sec. IV.C).

use serde::{Deserialize, Serialize};

use crate::error::AnalysisError;
use crate::series::{check_finite, UniformSeries};

/// The paper's voltage-to-energy factor a_v, V⁻¹ (Appendix A, `fig.voltagePID`).
pub const DEFAULT_A_V_PER_VOLT: f64 = 5.0;

/// Synthetic kinetic energy from the drive voltage under PID control,
/// K_V = a_v [max(V_s) − V_s] (dimensionless), with `a_v_per_volt` in V⁻¹ and `vs_volt` the
/// drive voltage amplitude in V (one value per drive cycle or per sample).
///
/// When the grains fall into the absorbing state they dissipate more, the PID raises V_s to
/// hold Γ, and K_V drops: K_V tracks K/(m A² ω²). The maximum is taken over the whole slice,
/// so call this once per run, not per block.
///
/// # Errors
/// [`AnalysisError::TooShort`] for an empty slice, [`AnalysisError::NonFinite`] naming the
/// first bad sample, [`AnalysisError::InvalidConfig`] for a non-finite or non-positive a_v.
pub fn synthetic_k_from_voltage(
    vs_volt: &[f64],
    a_v_per_volt: f64,
) -> Result<Vec<f64>, AnalysisError> {
    if !(a_v_per_volt.is_finite() && a_v_per_volt > 0.0) {
        return Err(AnalysisError::InvalidConfig {
            field: "a_v",
            value: a_v_per_volt.to_string(),
            reason: "a_v must be finite and > 0 (V⁻¹)",
        });
    }
    if vs_volt.is_empty() {
        return Err(AnalysisError::TooShort {
            what: "drive voltage series".into(),
            len: 0,
            needed: 1,
        });
    }
    check_finite("drive voltage series", vs_volt)?;
    let max = vs_volt.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Ok(vs_volt.iter().map(|v| a_v_per_volt * (max - v)).collect())
}

/// The drive that sets the energy scale m A² ω² of K_n.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DriveScale {
    /// Vibration amplitude A, in the length unit of the grain positions (e.g. m).
    pub amplitude: f64,
    /// Drive frequency f = ω/2π, Hz.
    pub frequency_hz: f64,
}

/// Positions of the same grains in two camera frames taken `dt_s` apart.
///
/// `first[j]` and `second[j]` are the horizontal position (x, y) of grain `j`, in the length
/// unit of [`DriveScale::amplitude`]. A grain not found in a frame is marked by a non-finite
/// coordinate and skipped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FramePair {
    /// Time of the pair (its first frame), s.
    pub time_s: f64,
    /// Time between the two frames, s (4 ms on the paper's rig).
    pub dt_s: f64,
    /// Grain positions in the first frame.
    pub first: Vec<[f64; 2]>,
    /// The same grains' positions in the second frame.
    pub second: Vec<[f64; 2]>,
}

/// K_n per frame pair: velocities by finite differences v = (r₂ − r₁)/δt, then
/// K_n = K/(m A² ω²) = ⟨½ |v|²⟩ / (A ω)², the mean over the grains seen in both frames (the
/// mass cancels). Returns `(time_s, K_n)` per pair.
///
/// # Errors
/// [`AnalysisError::FramePair`] naming the pair when its δt is not positive, its two frames
/// have different grain counts, or no grain is seen in both frames;
/// [`AnalysisError::InvalidConfig`] for a non-positive amplitude or frequency.
pub fn k_from_frame_pairs(
    pairs: &[FramePair],
    scale: DriveScale,
) -> Result<Vec<(f64, f64)>, AnalysisError> {
    if !(scale.amplitude.is_finite() && scale.amplitude > 0.0) {
        return Err(AnalysisError::InvalidConfig {
            field: "amplitude",
            value: scale.amplitude.to_string(),
            reason: "the vibration amplitude must be finite and > 0",
        });
    }
    if !(scale.frequency_hz.is_finite() && scale.frequency_hz > 0.0) {
        return Err(AnalysisError::InvalidConfig {
            field: "frequency_hz",
            value: scale.frequency_hz.to_string(),
            reason: "the drive frequency must be finite and > 0",
        });
    }
    let v_scale = scale.amplitude * 2.0 * std::f64::consts::PI * scale.frequency_hz;
    pairs
        .iter()
        .enumerate()
        .map(|(pair, p)| {
            if !(p.dt_s.is_finite() && p.dt_s > 0.0) {
                return Err(AnalysisError::FramePair {
                    pair,
                    reason: format!("δt = {} s, must be finite and > 0", p.dt_s),
                });
            }
            if !p.time_s.is_finite() {
                return Err(AnalysisError::FramePair {
                    pair,
                    reason: format!("time {} s is not finite", p.time_s),
                });
            }
            if p.first.len() != p.second.len() {
                return Err(AnalysisError::FramePair {
                    pair,
                    reason: format!(
                        "{} grains in the first frame, {} in the second: positions must be matched grain by grain",
                        p.first.len(),
                        p.second.len()
                    ),
                });
            }
            let (sum, n) = p
                .first
                .iter()
                .zip(&p.second)
                .filter(|(a, b)| a.iter().chain(b.iter()).all(|c| c.is_finite()))
                .fold((0.0, 0usize), |(s, n), (a, b)| {
                    let vx = (b[0] - a[0]) / p.dt_s;
                    let vy = (b[1] - a[1]) / p.dt_s;
                    (s + 0.5 * (vx * vx + vy * vy), n + 1)
                });
            if n == 0 {
                return Err(AnalysisError::FramePair {
                    pair,
                    reason: "no grain seen in both frames".into(),
                });
            }
            let k_n = sum / n as f64 / (v_scale * v_scale);
            check_finite("K_n from frame pairs", &[k_n])?;
            Ok((p.time_s, k_n))
        })
        .collect()
}

/// [`k_from_frame_pairs`] as a [`UniformSeries`]: the pairs must be evenly spaced in time
/// (every step within `rel_tol` of the median, e.g. 0.01; the paper's camera takes a pair every
/// 200 ms, so 5 Hz).
///
/// # Errors
/// As [`k_from_frame_pairs`] and [`UniformSeries::from_times`].
pub fn k_series_from_frame_pairs(
    pairs: &[FramePair],
    scale: DriveScale,
    rel_tol: f64,
) -> Result<UniformSeries, AnalysisError> {
    let (t, k): (Vec<f64>, Vec<f64>) = k_from_frame_pairs(pairs, scale)?.into_iter().unzip();
    UniformSeries::from_times(&t, k, rel_tol)
}
