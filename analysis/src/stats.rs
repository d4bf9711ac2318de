//! Statistics of τ per window of Γ (paper, Sec. IV.C): the Γ range of the measured stages is
//! cut into N_w equal windows, ΔΓ = [max(Γ) − min(Γ)]/N_w; per window ⟨τ⟩, σ_τ (sample
//! standard deviation, n − 1), N_r and the standard error σ_τ/√N_r. For a Poisson process
//! (exponential τ) σ_τ = ⟨τ⟩.

use serde::{Deserialize, Serialize};

/// The statistics of one window of Γ. Times are in the report's τ unit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WindowStats {
    /// Lower edge of the window.
    pub gamma_lo: f64,
    /// Upper edge of the window.
    pub gamma_hi: f64,
    /// Mean Γ of the stages in the window (the abscissa of ⟨τ⟩(Γ)).
    pub gamma_mean: f64,
    /// Number of measured (uncensored) τ, N_r.
    pub n: usize,
    /// ⟨τ⟩.
    pub mean_tau: f64,
    /// σ_τ, `None` for N_r = 1.
    pub sigma_tau: Option<f64>,
    /// Standard error σ_τ/√N_r, `None` for N_r = 1.
    pub std_error: Option<f64>,
    /// σ_τ/⟨τ⟩: 1 for a Poisson process.
    pub sigma_over_mean: Option<f64>,
}

/// Statistics per window of Γ of the pairs (Γ, τ), `n_windows` equal windows over the Γ range;
/// empty windows are left out. With one distinct Γ there is one window.
pub fn windows(samples: &[(f64, f64)], n_windows: usize) -> Vec<WindowStats> {
    if samples.is_empty() || n_windows == 0 {
        return Vec::new();
    }
    let gmin = samples.iter().map(|s| s.0).fold(f64::INFINITY, f64::min);
    let gmax = samples
        .iter()
        .map(|s| s.0)
        .fold(f64::NEG_INFINITY, f64::max);
    let nw = if gmax > gmin { n_windows } else { 1 };
    let dg = if gmax > gmin {
        (gmax - gmin) / nw as f64
    } else {
        0.0
    };
    let mut groups: Vec<Vec<(f64, f64)>> = vec![Vec::new(); nw];
    for &(g, tau) in samples {
        let i = if dg > 0.0 {
            (((g - gmin) / dg) as usize).min(nw - 1)
        } else {
            0
        };
        groups[i].push((g, tau));
    }
    groups
        .iter()
        .enumerate()
        .filter(|(_, g)| !g.is_empty())
        .map(|(i, g)| {
            let n = g.len();
            let mean_tau = g.iter().map(|s| s.1).sum::<f64>() / n as f64;
            let gamma_mean = g.iter().map(|s| s.0).sum::<f64>() / n as f64;
            let sigma_tau = (n > 1).then(|| {
                (g.iter().map(|s| (s.1 - mean_tau).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
            });
            WindowStats {
                gamma_lo: gmin + i as f64 * dg,
                gamma_hi: gmin + (i + 1) as f64 * dg,
                gamma_mean,
                n,
                mean_tau,
                sigma_tau,
                std_error: sigma_tau.map(|s| s / (n as f64).sqrt()),
                sigma_over_mean: sigma_tau.filter(|_| mean_tau > 0.0).map(|s| s / mean_tau),
            }
        })
        .collect()
}

/// The slope k of σ_τ = k⟨τ⟩ through the origin (least squares over the windows with N_r ≥ 2);
/// k = 1 is the Poisson line. `None` without such windows.
pub fn poisson_slope(windows: &[WindowStats]) -> Option<f64> {
    let (num, den) = windows
        .iter()
        .filter_map(|w| w.sigma_tau.map(|s| (s, w.mean_tau)))
        .fold((0.0, 0.0), |(a, b), (s, m)| (a + s * m, b + m * m));
    (den > 0.0).then(|| num / den)
}
