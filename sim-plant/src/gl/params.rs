//! Model parameters, numerics and the homogeneous states.

use serde::{Deserialize, Serialize};

use super::GlError;

/// The three dimensionless control parameters of the model (the paper's ε, D, Γ_n).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Params {
    /// Bifurcation parameter ε (dimensionless): K = 0 is linearly stable for ε > 0, the fluid
    /// state K₁ exists up to ε = 1/4.
    pub eps: f64,
    /// Diffusion coefficient D (box side² per time unit). The paper's nuclei use D = 0.05.
    pub diff: f64,
    /// Noise intensity Γ_n (K · box side² per time unit). The paper's spontaneous transitions
    /// use 2.4 × 10⁻⁴.
    pub noise: f64,
}

impl Params {
    /// Checks that ε, D and Γ_n are finite and D, Γ_n non-negative.
    pub fn validate(&self) -> Result<(), GlError> {
        if !self.eps.is_finite() {
            return Err(GlError::InvalidParameter {
                name: "eps",
                value: self.eps,
                reason: "must be finite",
            });
        }
        if !(self.diff.is_finite() && self.diff >= 0.0) {
            return Err(GlError::InvalidParameter {
                name: "diff",
                value: self.diff,
                reason: "must be finite and >= 0",
            });
        }
        if !(self.noise.is_finite() && self.noise >= 0.0) {
            return Err(GlError::InvalidParameter {
                name: "noise",
                value: self.noise,
                reason: "must be finite and >= 0",
            });
        }
        Ok(())
    }

    /// The local (reaction) term R(K) = −εK + K² − K³ (K per time unit).
    #[inline]
    pub fn reaction(&self, k: f64) -> f64 {
        k * (-self.eps + k - k * k)
    }

    /// The homogeneous stationary states for this ε.
    pub fn states(&self) -> HomogeneousStates {
        HomogeneousStates::new(self.eps)
    }
}

/// Which symbol of the Laplacian the diffusion sub-step uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Laplacian {
    /// The pseudo-spectral symbol −|k|², k = 2π(m, n) for the lattice's Fourier modes (the
    /// paper's choice).
    #[default]
    Spectral,
    /// The symbol of the 5-point lattice Laplacian, −(4/Δx²)(sin²(k_xΔx/2) + sin²(k_yΔx/2)).
    /// Its heat semigroup is a positive kernel, which the positivity-preserving scheme needs
    /// when D Δt/Δx² is large.
    Lattice,
}

/// The discretisation: an N × N grid on the unit periodic square, time step Δt.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Numerics {
    /// Grid points per side (the paper: 100).
    pub n: usize,
    /// Time step Δt (time units; the paper: 0.01).
    pub dt: f64,
    /// The Laplacian's symbol; `None` takes each scheme's default (spectral for the reference
    /// scheme, lattice for the positivity-preserving one).
    pub laplacian: Option<Laplacian>,
}

impl Default for Numerics {
    /// The paper's discretisation: 100 × 100, Δt = 0.01.
    fn default() -> Self {
        Self {
            n: 100,
            dt: 0.01,
            laplacian: None,
        }
    }
}

impl Numerics {
    /// Grid spacing Δx = 1/N (box sides).
    pub fn dx(&self) -> f64 {
        1.0 / self.n as f64
    }

    /// Checks N ≥ 4 and Δt finite and positive.
    pub fn validate(&self) -> Result<(), GlError> {
        if self.n < 4 {
            return Err(GlError::InvalidParameter {
                name: "n",
                value: self.n as f64,
                reason: "the grid needs at least 4 points per side",
            });
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(GlError::InvalidParameter {
                name: "dt",
                value: self.dt,
                reason: "must be finite and > 0",
            });
        }
        Ok(())
    }
}

/// The homogeneous stationary states of −εK + K² − K³ = 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HomogeneousStates {
    /// The absorbing state K₀ = 0.
    pub k0: f64,
    /// The fluid state K₁ = (1 + √(1 − 4ε))/2, if ε ≤ 1/4.
    pub k1: Option<f64>,
    /// The unstable state K₂ = (1 − √(1 − 4ε))/2, if 0 < ε ≤ 1/4 (it is the barrier between
    /// K₀ and K₁).
    pub k2: Option<f64>,
}

impl HomogeneousStates {
    /// The states for bifurcation parameter `eps`.
    pub fn new(eps: f64) -> Self {
        let disc = 1.0 - 4.0 * eps;
        if disc.is_nan() || disc < 0.0 {
            return Self {
                k0: 0.0,
                k1: None,
                k2: None,
            };
        }
        let s = disc.sqrt();
        let k1 = 0.5 * (1.0 + s);
        // K₂ = ε/K₁ (Vieta) avoids the cancellation in (1 − √(1 − 4ε))/2 at small ε.
        let k2 = eps / k1;
        Self {
            k0: 0.0,
            k1: Some(k1),
            k2: (eps > 0.0).then_some(k2),
        }
    }

    /// The fluid state K₁, or an error naming ε if it does not exist (ε > 1/4).
    pub fn fluid(&self, eps: f64) -> Result<f64, GlError> {
        self.k1.ok_or(GlError::InvalidParameter {
            name: "eps",
            value: eps,
            reason: "the fluid state K1 exists only for eps <= 1/4",
        })
    }

    /// The level below which the whole field counts as absorbed: K₂/2 for ε > 0 (below K₂ the
    /// noiseless dynamics decays to 0 by the comparison principle), else exactly 0.
    pub fn absorbing_level(&self) -> f64 {
        self.k2.map_or(0.0, |k2| 0.5 * k2)
    }

    /// The level above which the whole field counts as fluid for the noiseless dynamics:
    /// halfway between K₂ and K₁ (above K₂ it grows to K₁ by the comparison principle), or
    /// K₁/2 for ε ≤ 0; `None` if K₁ does not exist.
    pub fn fluid_level(&self) -> Option<f64> {
        self.k1.map(|k1| 0.5 * (k1 + self.k2.unwrap_or(0.0)))
    }
}
