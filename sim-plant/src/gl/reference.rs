//! The paper's scheme, used as the reference.
//!
//! One step of length Δt:
//! 1. **Local and noise terms, Euler–Maruyama in real space**:
//!    K* = K + Δt (−εK + K² − K³) + √(Γ_n K) ξ √Δt / Δx, with ξ ~ N(0, 1) independent per
//!    site: the lattice white noise η = ξ / √(Δx² Δt) integrated over the step (Itô: √K taken
//!    at the start of the step).
//! 2. **Laplacian, Crank–Nicolson in Fourier space**: K̂ ← K̂* (1 − DΔtλ/2)/(1 + DΔtλ/2), λ the
//!    Laplacian's eigenvalue of the mode (spectral |k|² by default).
//! 3. **Clamping**: K < 0 (from the noise, the Euler step or the undamped high modes of
//!    Crank–Nicolson) is set to 0. Every clamped site and the K it removed are counted in
//!    [`SchemeStats`]: the clamping adds mass and biases the absorbing transition.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::spectral::{crank_nicolson_factor, diffusion_multiplier, Spectral2d};
use super::{Laplacian, Numerics, Params, SchemeStats};

/// The precomputed coefficients of the reference step.
#[derive(Debug, Clone)]
pub struct ReferenceStep {
    params: Params,
    dt: f64,
    cell_area: f64,
    noise_amp: f64,
    cn: Vec<f64>,
}

impl ReferenceStep {
    /// The step for `params` on the grid of `numerics` (Laplacian spectral unless chosen).
    pub fn new(params: Params, numerics: Numerics) -> Self {
        let lap = numerics.laplacian.unwrap_or(Laplacian::Spectral);
        let dx = numerics.dx();
        Self {
            params,
            dt: numerics.dt,
            cell_area: dx * dx,
            noise_amp: (params.noise * numerics.dt).sqrt() / dx,
            cn: diffusion_multiplier(
                lap,
                numerics.n,
                params.diff * numerics.dt,
                crank_nicolson_factor,
            ),
        }
    }

    /// The Crank–Nicolson multiplier, layout of [`Spectral2d::spectrum`].
    pub fn multiplier(&self) -> &[f64] {
        &self.cn
    }

    /// Advances `k` (N² values, ≥ 0) by one step, counting clamps in `stats`.
    pub fn step(
        &self,
        k: &mut [f64],
        spectral: &mut Spectral2d,
        rng: &mut ChaCha8Rng,
        stats: &mut SchemeStats,
    ) {
        let dt = self.dt;
        if self.noise_amp > 0.0 {
            for v in k.iter_mut() {
                let xi: f64 = rng.sample(StandardNormal);
                *v += dt * self.params.reaction(*v) + self.noise_amp * v.sqrt() * xi;
            }
        } else {
            for v in k.iter_mut() {
                *v += dt * self.params.reaction(*v);
            }
        }
        if self.params.diff > 0.0 {
            spectral.apply_multiplier(k, &self.cn);
        }
        let mut clamped = 0u64;
        let mut removed = 0.0;
        for v in k.iter_mut() {
            // NaN too: it would otherwise poison √K.
            if v.is_nan() || *v < 0.0 {
                clamped += 1;
                if v.is_finite() {
                    removed -= *v;
                }
                *v = 0.0;
            }
        }
        stats.steps += 1;
        if clamped > 0 {
            stats.steps_with_clamp += 1;
            stats.clamped_sites += clamped;
            stats.clamped_mass += removed * self.cell_area;
        }
    }
}
