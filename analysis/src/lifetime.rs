//! Fits of the mean fluidization time against Γ (paper, Sec. IV.C and `fig.tauvsA`):
//!
//! ```text
//! double exponential:  ⟨τ⟩ = exp[a + exp(c (Γ0 − Γ))]
//! single exponential:  ⟨τ⟩ = a + exp[c (Γ0 − Γ)]
//! ```
//!
//! Weighted by the standard errors σ_τ/√N_r of the windows. Both models have 3 parameters, so
//! AIC and χ² rank them alike; the one with the lower χ² "fits better". Starting values come
//! from a scan over c: for fixed c both models are linear in (a, B = e^{cΓ0}) — in ln⟨τ⟩ for
//! the double exponential, in ⟨τ⟩ for the single one — so each c gets its best (a, B) by linear
//! least squares and the best c of the scan starts Levenberg–Marquardt.

use serde::{Deserialize, Serialize};

use crate::error::AnalysisError;
use crate::fit::{fit, FitResult, Model, MAX_CHUNKS};

/// One point of ⟨τ⟩(Γ) with its standard error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LifetimePoint {
    /// Γ (dimensionless).
    pub gamma: f64,
    /// ⟨τ⟩, in the report's τ unit.
    pub mean_tau: f64,
    /// Its standard error, same unit, > 0.
    pub std_error: f64,
}

/// Which law fits ⟨τ⟩(Γ) better.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LifetimeLaw {
    /// exp[a + exp(c (Γ0 − Γ))].
    DoubleExponential,
    /// a + exp[c (Γ0 − Γ)].
    SingleExponential,
}

/// Both fits of ⟨τ⟩(Γ) and the verdict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LifetimeFits {
    /// The points fitted.
    pub points: Vec<LifetimePoint>,
    /// Double exponential, parameters `a`, `c`, `Gamma0`.
    pub double_exponential: Option<FitResult>,
    /// Single exponential, parameters `a` (τ unit), `c`, `Gamma0`.
    pub single_exponential: Option<FitResult>,
    /// The law with the lower χ² (AIC), if either fit succeeded.
    pub better: Option<LifetimeLaw>,
    /// Why a fit is missing, if one is.
    pub notes: Vec<String>,
}

/// ⟨τ⟩ = exp[a + exp(c (Γ0 − Γ))], `p = [a, c, Γ0]`.
pub fn double_exponential(gamma: f64, p: &[f64]) -> f64 {
    (p[0] + (p[1] * (p[2] - gamma)).min(700.0).exp())
        .min(700.0)
        .exp()
}

/// ⟨τ⟩ = a + exp[c (Γ0 − Γ)], `p = [a, c, Γ0]`.
pub fn single_exponential(gamma: f64, p: &[f64]) -> f64 {
    p[0] + (p[1] * (p[2] - gamma)).min(700.0).exp()
}

struct Double;
struct Single;

impl Model for Double {
    fn n_params(&self) -> usize {
        3
    }
    fn value(&self, x: f64, p: &[f64]) -> f64 {
        double_exponential(x, p)
    }
    fn gradient(&self, x: f64, p: &[f64], g: &mut [f64]) {
        let e = (p[1] * (p[2] - x)).min(700.0).exp();
        let f = double_exponential(x, p);
        g[0] = f;
        g[1] = f * e * (p[2] - x);
        g[2] = f * e * p[1];
    }
}

impl Model for Single {
    fn n_params(&self) -> usize {
        3
    }
    fn value(&self, x: f64, p: &[f64]) -> f64 {
        single_exponential(x, p)
    }
    fn gradient(&self, x: f64, p: &[f64], g: &mut [f64]) {
        let e = (p[1] * (p[2] - x)).min(700.0).exp();
        g[0] = 1.0;
        g[1] = e * (p[2] - x);
        g[2] = e * p[1];
    }
}

const NAMES: [&str; 3] = ["a", "c", "Gamma0"];

/// Weighted linear least squares of y ≈ a + B z; returns (a, B, χ²).
fn linear(z: &[f64], y: &[f64], w: &[f64]) -> Option<(f64, f64, f64)> {
    let (mut sw, mut sz, mut sy, mut szz, mut szy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for ((&zi, &yi), &wi) in z.iter().zip(y).zip(w) {
        sw += wi;
        sz += wi * zi;
        sy += wi * yi;
        szz += wi * zi * zi;
        szy += wi * zi * yi;
    }
    let det = sw * szz - sz * sz;
    if !(det.abs() > 1e-300) {
        return None;
    }
    let b = (sw * szy - sz * sy) / det;
    let a = (sy - b * sz) / sw;
    let chi2 = z
        .iter()
        .zip(y)
        .zip(w)
        .map(|((&zi, &yi), &wi)| wi * (yi - a - b * zi).powi(2))
        .sum();
    chi2_ok(chi2).then_some((a, b, chi2))
}

fn chi2_ok(c: f64) -> bool {
    c.is_finite()
}

/// Scan of c (both signs, |c| from 0.1 to 300 over the Γ range) for the start (a, c, Γ0).
fn start(points: &[LifetimePoint], log: bool) -> Option<[f64; 3]> {
    let gmin = points.iter().map(|p| p.gamma).fold(f64::INFINITY, f64::min);
    let gmax = points
        .iter()
        .map(|p| p.gamma)
        .fold(f64::NEG_INFINITY, f64::max);
    let range = (gmax - gmin).max(1e-12);
    let gref = 0.5 * (gmin + gmax);
    let (y, w): (Vec<f64>, Vec<f64>) = points
        .iter()
        .map(|p| {
            if log {
                (
                    p.mean_tau.max(f64::MIN_POSITIVE).ln(),
                    (p.mean_tau / p.std_error).powi(2),
                )
            } else {
                (p.mean_tau, p.std_error.powi(-2))
            }
        })
        .unzip();
    let mut best: Option<(f64, [f64; 3])> = None;
    for sign in [1.0, -1.0] {
        for k in 0..120 {
            let c = sign * 10f64.powf(-1.0 + 3.5 * k as f64 / 119.0) / range;
            // z = exp(−c (Γ − Γref)) keeps z of order one; B = e^{c (Γ0 − Γref)}.
            let z: Vec<f64> = points
                .iter()
                .map(|p| (-c * (p.gamma - gref)).exp())
                .collect();
            if let Some((a, b, chi2)) = linear(&z, &y, &w) {
                if b > 0.0 && best.is_none_or(|(bc, _)| chi2 < bc) {
                    best = Some((chi2, [a, c, gref + b.ln() / c]));
                }
            }
        }
    }
    best.map(|(_, p)| p)
}

/// Fits both laws to the points (at least 4, each with a positive standard error).
///
/// # Errors
/// [`AnalysisError::FitFailed`] when there are fewer than 4 usable points.
pub fn fit_lifetime(points: &[LifetimePoint]) -> Result<LifetimeFits, AnalysisError> {
    let pts: Vec<LifetimePoint> = points
        .iter()
        .copied()
        .filter(|p| {
            p.std_error > 0.0 && p.mean_tau > 0.0 && p.gamma.is_finite() && p.std_error.is_finite()
        })
        .collect();
    if pts.len() < 4 {
        return Err(AnalysisError::FitFailed {
            what: "⟨τ⟩(Γ)",
            reason: format!(
                "{} windows with N_r ≥ 2 and a positive standard error; at least 4 are needed for 3 parameters",
                pts.len()
            ),
        });
    }
    let x: Vec<f64> = pts.iter().map(|p| p.gamma).collect();
    let y: Vec<f64> = pts.iter().map(|p| p.mean_tau).collect();
    let s: Vec<f64> = pts.iter().map(|p| p.std_error).collect();
    let mut notes = Vec::new();
    let mut run = |what: &'static str, log: bool| -> Option<FitResult> {
        let Some(p0) = start(&pts, log) else {
            notes.push(format!(
                "{what}: no starting point (the data do not vary monotonically with Γ)"
            ));
            return None;
        };
        let r = if log {
            fit(what, &Double, &NAMES, &x, &y, &s, &p0, MAX_CHUNKS)
        } else {
            fit(what, &Single, &NAMES, &x, &y, &s, &p0, MAX_CHUNKS)
        };
        r.map_err(|e| notes.push(e.to_string())).ok()
    };
    let double_exponential = run("double exponential", true);
    let single_exponential = run("single exponential", false);
    let better = match (&double_exponential, &single_exponential) {
        (Some(d), Some(s)) => Some(if d.aic <= s.aic {
            LifetimeLaw::DoubleExponential
        } else {
            LifetimeLaw::SingleExponential
        }),
        (Some(_), None) => Some(LifetimeLaw::DoubleExponential),
        (None, Some(_)) => Some(LifetimeLaw::SingleExponential),
        (None, None) => None,
    };
    Ok(LifetimeFits {
        points: pts,
        double_exponential,
        single_exponential,
        better,
        notes,
    })
}
