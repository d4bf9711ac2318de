//! `nucleus`: the critical radius of an absorbing nucleus in the fluid background.
//!
//! A disc of radius R at K = 0 is placed in K ≡ K₁(ε) and the field is evolved (Γ_n = 0 as in
//! the paper, unless chosen otherwise) until it is absorbing everywhere (max K ≤ K₂/2) or fluid
//! everywhere (min K ≥ (K₁ + K₂)/2); without noise both levels are final by the comparison
//! principle. Bisection on R between 0 (fluid) and R_max = √2/2 (the whole box, absorbing)
//! brackets the critical radius R_c(ε).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::run::{check_time, evolve, Ending, Evolution, StopLevels};
use super::Progress;
use crate::gl::field::covered_area_fraction;
use crate::gl::{Field, GlError, Numerics, Params, Scheme, Solver};

/// The largest useful radius, √2/2: a disc this large covers the whole unit periodic square.
pub const R_MAX: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// What to run (ε is given per call).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NucleusConfig {
    /// Diffusion coefficient D (box side² per time unit).
    pub diff: f64,
    /// Noise intensity Γ_n (0 in the paper).
    pub noise: f64,
    /// Discretisation.
    pub numerics: Numerics,
    /// Scheme.
    pub scheme: Scheme,
    /// Longest time per probe (time units); a probe still undecided then stops the bisection.
    pub t_max: f64,
    /// Bisection stops when the bracket on R is narrower than this (box sides).
    pub tol: f64,
    /// Seed (only used with noise).
    pub seed: u64,
}

/// One nucleus run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Probe {
    /// Nucleus radius (box sides).
    pub radius: f64,
    /// The final state.
    pub ending: Ending,
    /// When it was reached (time units).
    pub t_end: f64,
    /// Reference scheme: clamped (site, step) pairs.
    pub clamped_sites: u64,
    /// Reference scheme: K added by clamping (K · box area).
    pub clamped_mass: f64,
}

/// The critical nucleus at one ε.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NucleusResult {
    /// Bifurcation parameter ε.
    pub eps: f64,
    /// Fluid state K₁.
    pub k1: f64,
    /// Barrier state K₂ (`None` for ε ≤ 0).
    pub k2: Option<f64>,
    /// Largest probed radius that healed (box sides).
    pub r_fluid: f64,
    /// Smallest probed radius that took over (box sides).
    pub r_absorbing: f64,
    /// The bracket's midpoint, if the bisection finished.
    pub r_c: Option<f64>,
    /// π R_c², the paper's relative area (exceeds 1 for R_c > 1/√π).
    pub area_disc: Option<f64>,
    /// The fraction of the periodic box the critical nucleus actually covers.
    pub area_covered: Option<f64>,
    /// The probes in bisection order.
    pub probes: Vec<Probe>,
}

/// Runs one nucleus of radius `radius` at `eps`; returns the evolution (with the requested
/// snapshots).
pub fn probe(
    config: &NucleusConfig,
    eps: f64,
    radius: f64,
    snapshot_times: &[f64],
    sample_every: f64,
    progress: Progress,
) -> Result<Evolution, GlError> {
    check_time("t-max", config.t_max)?;
    let params = Params {
        eps,
        diff: config.diff,
        noise: config.noise,
    };
    let states = params.states();
    let k1 = states.fluid(eps)?;
    let mut solver = Solver::new(
        params,
        config.numerics,
        config.scheme,
        Field::nucleus(config.numerics.n, radius, 0.0, k1),
        config.seed,
        radius.to_bits(),
    )?;
    Ok(evolve(
        &mut solver,
        config.t_max,
        StopLevels {
            absorbing: states.absorbing_level(),
            fluid: states.fluid_level(),
        },
        sample_every,
        snapshot_times,
        progress,
    ))
}

/// Bisection on R for the critical radius at `eps`. Progress is counted in probes.
pub fn critical_radius(
    config: &NucleusConfig,
    eps: f64,
    progress: Progress,
) -> Result<NucleusResult, GlError> {
    if !(config.tol.is_finite() && config.tol > 0.0) {
        return Err(GlError::InvalidParameter {
            name: "tol",
            value: config.tol,
            reason: "must be finite and > 0",
        });
    }
    let states = Params {
        eps,
        diff: config.diff,
        noise: config.noise,
    }
    .states();
    let k1 = states.fluid(eps)?;
    let (mut lo, mut hi) = (0.0, R_MAX);
    let mut probes = Vec::new();
    let mut finished = true;
    while hi - lo > config.tol {
        let r = 0.5 * (lo + hi);
        let e = probe(config, eps, r, &[], 0.0, &super::no_progress)?;
        probes.push(Probe {
            radius: r,
            ending: e.ending,
            t_end: e.t_end,
            clamped_sites: e.stats.clamped_sites,
            clamped_mass: e.stats.clamped_mass,
        });
        progress(1);
        match e.ending {
            Ending::Absorbing => hi = r,
            Ending::Fluid => lo = r,
            Ending::Undecided => {
                finished = false;
                break;
            }
        }
    }
    let r_c = finished.then_some(0.5 * (lo + hi));
    Ok(NucleusResult {
        eps,
        k1,
        k2: states.k2,
        r_fluid: lo,
        r_absorbing: hi,
        r_c,
        area_disc: r_c.map(|r| std::f64::consts::PI * r * r),
        area_covered: r_c.map(covered_area_fraction),
        probes,
    })
}

/// Upper bound on the probes of one bisection, for progress bars.
pub fn probes_per_bisection(tol: f64) -> u64 {
    if tol > 0.0 && tol.is_finite() {
        (R_MAX / tol).log2().ceil().max(0.0) as u64
    } else {
        0
    }
}

/// [`critical_radius`] for each ε, in parallel.
pub fn critical_radii(
    config: &NucleusConfig,
    eps: &[f64],
    progress: Progress,
) -> Result<Vec<NucleusResult>, GlError> {
    eps.par_iter()
        .map(|&e| critical_radius(config, e, progress))
        .collect()
}
