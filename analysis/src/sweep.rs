//! Statistics and fits of MD sweeps (paper, Sec. III): pure functions on plain numbers, for a
//! campaign that has collected the outcome of every realization.
//!
//! - [`censored_times`]: transition times of the homogeneous protocol (Sec. III.B), where a
//!   realization is either absorbed at τ or still fluid at t_max (right-censored): naive
//!   statistics of the absorbed τ and the maximum-likelihood exponential mean with censoring.
//! - [`fit_tau_of_n`]: the double exponential ⟨τ⟩/T = exp[a + exp(c (N − N0))] (Eq. `fit.sims`),
//!   by the ⟨τ⟩(Γ) fit of [`lifetime`](crate::lifetime) at Γ = −N.
//! - [`fit_tanh`]: λ(R) = ½[tanh((R − R_c)/Δ) + 1] of the seeded-nucleus protocol (Sec. III.C,
//!   Eq. `eq.fitlambdaR`), refused with a reason ([`NoTransition`]) when the radii do not
//!   resolve a transition.
//!
//! Units: τ, t_max and every time in drive periods T; N in grains; R, R_c and Δ in grain
//! diameters σ; λ dimensionless.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::error::AnalysisError;
use crate::fit::{fit, Model, Param, MAX_CHUNKS};
use crate::lifetime::{double_exponential, fit_lifetime, LifetimePoint};

/// Why a sweep statistic or fit cannot be computed.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum SweepError {
    /// A time is NaN, infinite or negative.
    #[error("{what}: value {index} is {value} (times must be finite and ≥ 0)")]
    InvalidTime {
        /// Which input (`absorbed` or `censored`).
        what: &'static str,
        /// Zero-based index in that input.
        index: usize,
        /// The value found.
        value: f64,
    },
    /// No realizations at all.
    #[error("no realizations: both the absorbed and the censored times are empty")]
    NoRuns,
    /// A point of a fit is not usable.
    #[error("{what}: point {index}: {reason}")]
    InvalidPoint {
        /// Which fit.
        what: &'static str,
        /// Zero-based index of the point.
        index: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// The λ(R) data do not determine R_c: the fit is refused rather than extrapolated.
    #[error("λ(R) fit refused: {0}")]
    NoTransition(NoTransition),
    /// The fit itself failed.
    #[error(transparent)]
    Fit(#[from] AnalysisError),
}

// ---------------------------------------------------------------------------------------------
// Censored transition times.

/// A closed interval [lo, hi], in the unit of the quantity it bounds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

/// Statistics of the transition times of one sweep point (one N, one model variant): every
/// realization either reached the absorbing state at τ or was stopped at t_max without a
/// transition (a right-censored observation). All times in drive periods T.
///
/// The naive statistics use the absorbed τ only and are biased low when some realizations
/// are censored (the long ones are missing). The maximum-likelihood estimate assumes
/// exponentially distributed τ (a Poisson process, as the paper finds for large ⟨τ⟩) and uses
/// the censored time as well: τ̂ = (Σ τ_absorbed + Σ t_censored) / k, k the absorbed count.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CensoredTimes {
    /// Realizations, absorbed and censored.
    pub runs: usize,
    /// Realizations that reached the absorbing state, k.
    pub absorbed: usize,
    /// k / runs.
    pub absorbed_fraction: f64,
    /// Mean of the absorbed τ, T (`None` when k = 0).
    pub mean_absorbed: Option<f64>,
    /// Sample standard deviation σ_τ of the absorbed τ (n − 1 in the denominator), T
    /// (`None` when k < 2).
    pub std_absorbed: Option<f64>,
    /// Standard error σ_τ/√k of `mean_absorbed`, T (`None` when k < 2); the paper's error
    /// bars of ⟨τ⟩.
    pub std_error_absorbed: Option<f64>,
    /// σ_τ/⟨τ⟩ of the absorbed τ: 1 on the Poisson line σ_τ = ⟨τ⟩ (`None` when k < 2).
    pub sigma_over_mean: Option<f64>,
    /// Total time at risk Σ τ_absorbed + Σ t_censored, T.
    pub exposure: f64,
    /// Maximum-likelihood exponential mean with censoring, τ̂ = exposure / k, T (`None` when
    /// k = 0: the likelihood grows without bound, see `lower_bound_95`).
    pub mle_mean: Option<f64>,
    /// Its standard error from the Fisher information, τ̂/√k, T.
    pub mle_std_error: Option<f64>,
    /// 95 % confidence interval of the exponential mean, T: the chi-square interval of a
    /// time-terminated test, [2Σt / χ²_{2k+2}(0.975), 2Σt / χ²_{2k}(0.025)] (quantiles of
    /// the chi-square distribution with 2k + 2 and 2k degrees of freedom). Exact for type-II
    /// censoring at the upper end, conservative at the lower end for type-I censoring (fixed
    /// t_max), where no exact closed form exists. `None` when k = 0.
    pub mle_ci95: Option<Interval>,
    /// When k = 0, the one-sided 95 % lower bound of the exponential mean,
    /// 2Σt / χ²_2(0.95) = Σt / (−ln 0.05) ≈ Σt / 3.0, T (the same rule as `mle_ci95`'s lower
    /// end with k = 0, one-sided); `None` when k > 0.
    pub lower_bound_95: Option<f64>,
}

/// The statistics of one sweep point from the transition times of the absorbed realizations
/// (`absorbed`, τ in T) and the stop times of the censored ones (`censored`, t_max in T, one
/// per realization that did not transit; they may differ between realizations).
///
/// # Errors
/// [`SweepError::InvalidTime`] for a NaN, infinite or negative time,
/// [`SweepError::NoRuns`] when both slices are empty.
pub fn censored_times(absorbed: &[f64], censored: &[f64]) -> Result<CensoredTimes, SweepError> {
    for (what, xs) in [("absorbed", absorbed), ("censored", censored)] {
        if let Some(index) = xs.iter().position(|&t| !(t.is_finite() && t >= 0.0)) {
            return Err(SweepError::InvalidTime {
                what,
                index,
                value: xs[index],
            });
        }
    }
    let k = absorbed.len();
    let runs = k + censored.len();
    if runs == 0 {
        return Err(SweepError::NoRuns);
    }
    let sum_absorbed: f64 = absorbed.iter().sum();
    let exposure = sum_absorbed + censored.iter().sum::<f64>();
    let mean_absorbed = (k > 0).then(|| sum_absorbed / k as f64);
    let std_absorbed = mean_absorbed
        .filter(|_| k > 1)
        .map(|m| (absorbed.iter().map(|t| (t - m).powi(2)).sum::<f64>() / (k - 1) as f64).sqrt());
    let mle_mean = (k > 0).then(|| exposure / k as f64);
    Ok(CensoredTimes {
        runs,
        absorbed: k,
        absorbed_fraction: k as f64 / runs as f64,
        mean_absorbed,
        std_absorbed,
        std_error_absorbed: std_absorbed.map(|s| s / (k as f64).sqrt()),
        sigma_over_mean: std_absorbed
            .zip(mean_absorbed)
            .filter(|&(_, m)| m > 0.0)
            .map(|(s, m)| s / m),
        exposure,
        mle_mean,
        mle_std_error: mle_mean.map(|m| m / (k as f64).sqrt()),
        mle_ci95: (k > 0).then(|| Interval {
            lo: 2.0 * exposure / chi2_even_quantile(k + 1, 0.975),
            hi: 2.0 * exposure / chi2_even_quantile(k, 0.025),
        }),
        lower_bound_95: (k == 0).then(|| 2.0 * exposure / chi2_even_quantile(1, 0.95)),
    })
}

/// P(χ²_{2m} ≤ x) = P(Poisson(x/2) ≥ m), for m ≥ 1.
fn chi2_even_cdf(m: usize, x: f64) -> f64 {
    if !(x > 0.0) {
        return 0.0;
    }
    let lam = 0.5 * x;
    let ln_lam = lam.ln();
    let mut ln_fact = 0.0;
    let mut below = 0.0;
    for j in 0..m {
        if j > 0 {
            ln_fact += (j as f64).ln();
        }
        // Each Poisson term in log space: e^{−λ} underflows long before the terms near the
        // mode do.
        below += (-lam + j as f64 * ln_lam - ln_fact).exp();
    }
    (1.0 - below).clamp(0.0, 1.0)
}

/// The p-quantile of the chi-square distribution with 2m degrees of freedom (m ≥ 1), by
/// bisection of [`chi2_even_cdf`] (relative precision 10⁻¹²).
fn chi2_even_quantile(m: usize, p: f64) -> f64 {
    let mut hi = 2.0 * m as f64 + 10.0;
    while chi2_even_cdf(m, hi) < p {
        hi *= 2.0;
    }
    let mut lo = 0.0;
    while hi - lo > 1e-12 * hi {
        let mid = 0.5 * (lo + hi);
        if chi2_even_cdf(m, mid) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

// ---------------------------------------------------------------------------------------------
// ⟨τ⟩(N).

/// One point of ⟨τ⟩(N).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TauOfNPoint {
    /// Number of grains N.
    pub n: f64,
    /// ⟨τ⟩ (the naive mean or the censored maximum-likelihood one, the caller's choice), T.
    pub mean_tau: f64,
    /// Its standard error, T, > 0 (points without one are left out of the fit).
    pub std_error: f64,
}

impl From<(f64, f64, f64)> for TauOfNPoint {
    /// From `(N, ⟨τ⟩, standard error)`.
    fn from((n, mean_tau, std_error): (f64, f64, f64)) -> Self {
        Self {
            n,
            mean_tau,
            std_error,
        }
    }
}

/// The law ⟨τ⟩/T = exp[a + exp(c (N − N0))] (paper, Eq. `fit.sims`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TauOfNLaw {
    /// a (dimensionless): ln(⟨τ⟩/T) far below N0 is a, at N0 it is a + 1.
    pub a: f64,
    /// c, per grain.
    pub c: f64,
    /// N0, grains.
    pub n0: f64,
}

impl TauOfNLaw {
    /// The paper's fit of its MD runs: a = 6.13 ± 0.02, c = 0.0394 ± 0.0007,
    /// N0 = 5127 ± 1.
    pub const PAPER: Self = Self {
        a: 6.13,
        c: 0.0394,
        n0: 5127.0,
    };

    /// ⟨τ⟩ at N grains, T (saturates at e^700 instead of overflowing).
    pub fn tau(&self, n: f64) -> f64 {
        double_exponential(-n, &[self.a, self.c, -self.n0])
    }
}

/// The double-exponential fit of ⟨τ⟩(N).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TauOfNFit {
    /// a (dimensionless), with its standard uncertainty.
    pub a: Param,
    /// c, per grain.
    pub c: Param,
    /// N0, grains.
    pub n0: Param,
    /// χ² at the optimum (weighted by the standard errors).
    pub chi2: f64,
    /// Degrees of freedom, points − 3.
    pub dof: usize,
    /// χ²/ν (`None` when ν = 0).
    pub reduced_chi2: Option<f64>,
    /// Whether Levenberg–Marquardt converged.
    pub converged: bool,
    /// The points fitted (those with a positive ⟨τ⟩ and standard error).
    pub points: Vec<TauOfNPoint>,
}

impl TauOfNFit {
    /// The fitted law.
    pub fn law(&self) -> TauOfNLaw {
        TauOfNLaw {
            a: self.a.value,
            c: self.c.value,
            n0: self.n0.value,
        }
    }
}

/// Fits ⟨τ⟩/T = exp[a + exp(c (N − N0))] to the points, weighted by their standard errors.
///
/// It is the ⟨τ⟩(Γ) double exponential exp[a + exp(c (Γ0 − Γ))] of
/// [`fit_lifetime`] at Γ = −N, Γ0 = −N0, with the same start
/// (a scan of c) and the same Levenberg–Marquardt; the uncertainties are its
/// √(C_kk) with C = (JᵀJ)⁻¹ χ²/ν. Points with a non-positive or non-finite ⟨τ⟩ or standard
/// error are left out; at least 4 must remain.
///
/// # Errors
/// [`SweepError::Fit`] when fewer than 4 points are usable or the fit fails.
pub fn fit_tau_of_n(points: &[TauOfNPoint]) -> Result<TauOfNFit, SweepError> {
    let what = "⟨τ⟩(N)";
    let pts: Vec<TauOfNPoint> = points
        .iter()
        .copied()
        .filter(|p| {
            p.n.is_finite()
                && p.mean_tau.is_finite()
                && p.mean_tau > 0.0
                && p.std_error.is_finite()
                && p.std_error > 0.0
        })
        .collect();
    if pts.len() < 4 {
        return Err(AnalysisError::FitFailed {
            what,
            reason: format!(
                "{} points with a positive ⟨τ⟩ and standard error; at least 4 are needed for 3 parameters",
                pts.len()
            ),
        }
        .into());
    }
    let as_gamma: Vec<LifetimePoint> = pts
        .iter()
        .map(|p| LifetimePoint {
            gamma: -p.n,
            mean_tau: p.mean_tau,
            std_error: p.std_error,
        })
        .collect();
    let fits = fit_lifetime(&as_gamma)?;
    let Some(d) = fits.double_exponential else {
        return Err(AnalysisError::FitFailed {
            what,
            reason: format!("as ⟨τ⟩(Γ = −N): {}", fits.notes.join("; ")),
        }
        .into());
    };
    let get = |name: &str, renamed: &str, sign: f64| {
        let p = d
            .param(name)
            .expect("the double exponential has a, c, Gamma0");
        Param {
            name: renamed.to_string(),
            value: sign * p.value,
            sigma: p.sigma,
        }
    };
    Ok(TauOfNFit {
        a: get("a", "a", 1.0),
        c: get("c", "c", 1.0),
        n0: get("Gamma0", "N0", -1.0),
        chi2: d.chi2,
        dof: d.dof,
        reduced_chi2: d.reduced_chi2,
        converged: d.converged,
        points: pts,
    })
}

// ---------------------------------------------------------------------------------------------
// λ(R).

/// The outcome of the seeded-nucleus runs at one radius.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TanhPoint {
    /// Nucleus radius R, σ.
    pub radius: f64,
    /// Realizations that reached the absorbing state within t_nucl.
    pub absorbed: usize,
    /// Realizations run, ≥ 1.
    pub runs: usize,
}

impl TanhPoint {
    /// λ = absorbed / runs.
    pub fn lambda(&self) -> f64 {
        self.absorbed as f64 / self.runs as f64
    }

    /// The binomial standard uncertainty of λ from the observed count (the first weights of
    /// [`fit_tanh`], the error bars of the λ(R) figure): √(λ̃(1 − λ̃)/runs) with λ̃ = (absorbed + ½)/(runs + 1). Close to √(λ(1 − λ)/runs) for
    /// 0 < λ < 1; for λ = 0 or 1 it is the floor ≈ 0.7/runs, so such points still count.
    pub fn sigma(&self) -> f64 {
        binomial_sigma(self.absorbed as f64, self.runs)
    }
}

/// Reweightings of the λ(R) fit at most (it settles in two or three).
const REWEIGHTINGS: usize = 5;

/// √(λ̃(1 − λ̃)/runs) with λ̃ = (k + ½)/(runs + 1), k the (observed or expected) count.
fn binomial_sigma(k: f64, runs: usize) -> f64 {
    let n = runs as f64;
    let l = (k + 0.5) / (n + 1.0);
    (l * (1.0 - l) / n).sqrt()
}

/// The law λ(R) = ½[tanh((R − R_c)/Δ) + 1] (paper, Eq. `eq.fitlambdaR`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TanhLaw {
    /// Critical radius R_c, σ: λ(R_c) = ½.
    pub r_c: f64,
    /// Transition width Δ, σ.
    pub delta: f64,
}

impl TanhLaw {
    /// λ at radius `r` (σ).
    pub fn lambda(&self, r: f64) -> f64 {
        0.5 * (((r - self.r_c) / self.delta).tanh() + 1.0)
    }
}

/// The fit of λ(R).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TanhFit {
    /// R_c, σ, with its standard uncertainty.
    pub r_c: Param,
    /// Δ, σ, with its standard uncertainty.
    pub delta: Param,
    /// χ² at the optimum, with the binomial weights of the fitted λ(R_i) (see [`fit_tanh`]).
    pub chi2: f64,
    /// Degrees of freedom, points − 2.
    pub dof: usize,
    /// χ²/ν (`None` when ν = 0).
    pub reduced_chi2: Option<f64>,
    /// Whether Levenberg–Marquardt converged.
    pub converged: bool,
    /// The points fitted.
    pub points: Vec<TanhPoint>,
}

impl TanhFit {
    /// The fitted law.
    pub fn law(&self) -> TanhLaw {
        TanhLaw {
            r_c: self.r_c.value,
            delta: self.delta.value,
        }
    }
}

/// Why λ(R) data do not determine R_c (radii in σ).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Error)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum NoTransition {
    /// Fewer than two distinct radii.
    #[error("{radii} distinct radii; at least 2 are needed for R_c and Δ")]
    TooFewRadii {
        /// Distinct radii given.
        radii: usize,
    },
    /// λ = 0 at every radius: no realization was absorbed.
    #[error("λ = 0 at every radius up to {r_max} σ: no transition in range, R_c is above the radii sampled (if there is one)")]
    AllFluidized {
        /// The largest radius, σ.
        r_max: f64,
    },
    /// λ = 1 at every radius: every realization was absorbed.
    #[error("λ = 1 at every radius down to {r_min} σ: no transition in range, R_c is below the radii sampled")]
    AllAbsorbed {
        /// The smallest radius, σ.
        r_min: f64,
    },
    /// λ < ½ at every radius: only the foot of the transition is seen.
    #[error("λ < ½ at every radius (at most {lambda_max} at R ≤ {r_max} σ): R_c is above the radii sampled and would be an extrapolation")]
    BelowHalf {
        /// The largest radius, σ.
        r_max: f64,
        /// The largest λ.
        lambda_max: f64,
    },
    /// λ > ½ at every radius: only the top of the transition is seen.
    #[error("λ > ½ at every radius (at least {lambda_min} at R ≥ {r_min} σ): R_c is below the radii sampled and would be an extrapolation")]
    AboveHalf {
        /// The smallest radius, σ.
        r_min: f64,
        /// The smallest λ.
        lambda_min: f64,
    },
    /// The fluidized and the absorbed realizations do not overlap in R: λ = 0 below
    /// `fluidized_up_to`, λ = 1 above `absorbed_from`, at most the two ends in between. The
    /// least-squares (and the maximum-likelihood) Δ then goes to 0 and R_c to wherever one
    /// point sits, so neither is determined.
    #[error("the transition is not resolved: no realization was absorbed below R = {absorbed_from} σ and none fluidized above R = {fluidized_up_to} σ, so Δ → 0 and R_c is not determined (the data are a step); sample more radii around there or run more realizations per radius")]
    Unresolved {
        /// The largest radius with a fluidized realization (λ < 1), σ.
        fluidized_up_to: f64,
        /// The smallest radius with an absorbed realization (λ > 0), σ.
        absorbed_from: f64,
    },
    /// λ falls with R (the fit gives Δ ≤ 0, or every absorbed realization sits below every
    /// fluidized one).
    #[error("λ does not rise with R: the absorbed realizations are at smaller radii than the fluidized ones")]
    NotIncreasing,
}

struct Tanh;

impl Model for Tanh {
    fn n_params(&self) -> usize {
        2
    }
    fn value(&self, r: f64, p: &[f64]) -> f64 {
        0.5 * (((r - p[0]) / p[1]).tanh() + 1.0)
    }
    fn gradient(&self, r: f64, p: &[f64], g: &mut [f64]) {
        let u = (r - p[0]) / p[1];
        let half_sech2 = 0.5 * (1.0 - u.tanh().powi(2));
        g[0] = -half_sech2 / p[1];
        g[1] = -half_sech2 * u / p[1];
    }
}

/// Checks that λ(R) data bracket a transition that the radii resolve (the conditions of
/// [`NoTransition`], in that order).
fn bracket(points: &[TanhPoint]) -> Result<(), NoTransition> {
    let mut radii: Vec<f64> = points.iter().map(|p| p.radius).collect();
    radii.sort_by(f64::total_cmp);
    radii.dedup();
    if radii.len() < 2 {
        return Err(NoTransition::TooFewRadii { radii: radii.len() });
    }
    let (r_min, r_max) = (radii[0], radii[radii.len() - 1]);
    if points.iter().all(|p| p.absorbed == 0) {
        return Err(NoTransition::AllFluidized { r_max });
    }
    if points.iter().all(|p| p.absorbed == p.runs) {
        return Err(NoTransition::AllAbsorbed { r_min });
    }
    let lambdas = || points.iter().map(TanhPoint::lambda);
    let lambda_max = lambdas().fold(f64::NEG_INFINITY, f64::max);
    let lambda_min = lambdas().fold(f64::INFINITY, f64::min);
    if lambda_max < 0.5 {
        return Err(NoTransition::BelowHalf { r_max, lambda_max });
    }
    if lambda_min > 0.5 {
        return Err(NoTransition::AboveHalf { r_min, lambda_min });
    }
    let fluid = || {
        points
            .iter()
            .filter(|p| p.absorbed < p.runs)
            .map(|p| p.radius)
    };
    let absorbed = || points.iter().filter(|p| p.absorbed > 0).map(|p| p.radius);
    let fluidized_up_to = fluid().fold(f64::NEG_INFINITY, f64::max);
    let absorbed_from = absorbed().fold(f64::INFINITY, f64::min);
    if fluidized_up_to <= absorbed_from {
        return Err(NoTransition::Unresolved {
            fluidized_up_to,
            absorbed_from,
        });
    }
    if absorbed().fold(f64::NEG_INFINITY, f64::max) <= fluid().fold(f64::INFINITY, f64::min) {
        return Err(NoTransition::NotIncreasing);
    }
    Ok(())
}

/// Fits λ(R) = ½[tanh((R − R_c)/Δ) + 1] to the outcomes of the seeded-nucleus runs.
///
/// Method: weighted least squares (the Levenberg–Marquardt of [`fit`](crate::fit)) of λ_i
/// with binomial uncertainties √(λ̃(1 − λ̃)/runs), λ̃ = (k + ½)/(runs + 1), whose floor
/// (≈ 0.7/runs at k = 0 or runs) keeps the λ = 0 and λ = 1 points in the fit. The first fit
/// takes k from the observed counts ([`TanhPoint::sigma`]); it is then refitted up to 5 times
/// with k = runs · λ(R_i) from the previous fit (iteratively reweighted, the minimum
/// Pearson-χ² estimate, asymptotically the binomial maximum likelihood), because observed
/// weights give a point that came out near 0 or 1 by chance too much weight (with 10 runs per
/// radius the pulls of R_c then have a standard deviation of 1.2 instead of 1.0). The
/// uncertainties of R_c and Δ are √(C_kk) with C = (JᵀJ)⁻¹ · max(1, χ²/ν): the binomial
/// weights set the scale, inflated when the points scatter more than binomially (χ²/ν > 1),
/// never shrunk by a lucky χ². Δ's distribution is skewed with few runs per radius: read its
/// uncertainty as a scale. Starting values come from a grid of R_c over the radii and Δ from
/// half the smallest spacing to twice the range.
///
/// The fit is refused ([`SweepError::NoTransition`]) unless the data bracket λ = ½ and the
/// fluidized and absorbed realizations overlap in R (see [`NoTransition`]): otherwise the
/// least-squares optimum is a step (Δ → 0) at an arbitrary R_c, as λ = 0, 0, 0 at R = 50, 55,
/// 60 σ "fitted" by R_c = 60.04 σ, Δ = 0.002 σ once did. Points may share a radius.
///
/// # Errors
/// [`SweepError::InvalidPoint`] for a non-finite radius, no runs or more absorbed than runs;
/// [`SweepError::NoTransition`] as above; [`SweepError::Fit`] if Levenberg–Marquardt fails.
pub fn fit_tanh(points: &[TanhPoint]) -> Result<TanhFit, SweepError> {
    let what = "λ(R)";
    for (index, p) in points.iter().enumerate() {
        let reason = if !p.radius.is_finite() {
            format!("radius {} σ is not finite", p.radius)
        } else if p.runs == 0 {
            "no runs".to_string()
        } else if p.absorbed > p.runs {
            format!("{} absorbed out of {} runs", p.absorbed, p.runs)
        } else {
            continue;
        };
        return Err(SweepError::InvalidPoint {
            what,
            index,
            reason,
        });
    }
    bracket(points).map_err(SweepError::NoTransition)?;
    let r: Vec<f64> = points.iter().map(|p| p.radius).collect();
    let y: Vec<f64> = points.iter().map(TanhPoint::lambda).collect();
    let mut s: Vec<f64> = points.iter().map(TanhPoint::sigma).collect();
    let p0 = tanh_start(&r, &y, &s);
    let names = ["R_c", "Delta"];
    let mut f = fit(what, &Tanh, &names, &r, &y, &s, &p0, MAX_CHUNKS)?;
    // Iterated reweighting: the weights from the fitted λ(R_i) rather than the observed λ_i,
    // which would give a point that came out at 0 or 1 by chance too much weight.
    for _ in 0..REWEIGHTINGS {
        let p = f.values();
        if !(p[1] > 0.0) {
            break;
        }
        s = points
            .iter()
            .map(|q| binomial_sigma(q.runs as f64 * Tanh.value(q.radius, &p), q.runs))
            .collect();
        let Ok(next) = fit(what, &Tanh, &names, &r, &y, &s, &p, MAX_CHUNKS) else {
            break;
        };
        let moved = (next.params[0].value - p[0]).abs() + (next.params[1].value - p[1]).abs();
        f = next;
        if moved < 1e-9 * (p[0].abs() + p[1].abs()) {
            break;
        }
    }
    let (r_c, delta) = (f.params[0].value, f.params[1].value);
    if !(delta > 0.0) {
        return Err(SweepError::NoTransition(NoTransition::NotIncreasing));
    }
    // fit() scales the covariance by χ²/ν; keep that only where it inflates.
    let unshrink = match f.reduced_chi2 {
        Some(q) if q > 0.0 && q < 1.0 => 1.0 / q.sqrt(),
        _ => 1.0,
    };
    let param = |name: &str, value: f64, sigma: Option<f64>| Param {
        name: name.to_string(),
        value,
        sigma: sigma.map(|s| s * unshrink),
    };
    Ok(TanhFit {
        r_c: param("R_c", r_c, f.params[0].sigma),
        delta: param("Delta", delta, f.params[1].sigma),
        chi2: f.chi2,
        dof: f.dof,
        reduced_chi2: f.reduced_chi2,
        converged: f.converged,
        points: points.to_vec(),
    })
}

/// The best (R_c, Δ) of a grid: 41 R_c over the radii, 31 Δ log-spaced from half the
/// smallest spacing of the radii to twice their range.
fn tanh_start(r: &[f64], y: &[f64], s: &[f64]) -> [f64; 2] {
    let mut sorted = r.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted.dedup();
    let (lo, hi) = (sorted[0], sorted[sorted.len() - 1]);
    let spacing = sorted
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(f64::INFINITY, f64::min);
    let (d_lo, d_hi) = (0.5 * spacing, 2.0 * (hi - lo));
    let chi2 = |p: &[f64]| -> f64 {
        r.iter()
            .zip(y)
            .zip(s)
            .map(|((&ri, &yi), &si)| ((yi - Tanh.value(ri, p)) / si).powi(2))
            .sum()
    };
    let mut best = (f64::INFINITY, [0.5 * (lo + hi), (d_lo * d_hi).sqrt()]);
    for i in 0..=40 {
        let rc = lo + (hi - lo) * i as f64 / 40.0;
        for j in 0..=30 {
            let d = d_lo * (d_hi / d_lo).powf(j as f64 / 30.0);
            let c = chi2(&[rc, d]);
            if c < best.0 {
                best = (c, [rc, d]);
            }
        }
    }
    best.1
}

/// The fraction of a periodic `lx` × `ly` box within distance `radius` of a point (the
/// area a nucleus of that radius covers, its periodic images included): πR²/(L_x L_y) while
/// the disc fits, then the disc clipped by the box centred on it, 1 once R reaches the
/// half-diagonal. Lengths in any one unit.
pub fn covered_area_fraction(radius: f64, lx: f64, ly: f64) -> f64 {
    let r = radius.max(0.0);
    let (a, b) = (0.5 * lx, 0.5 * ly);
    if !(a > 0.0 && b > 0.0) {
        return f64::NAN;
    }
    if r * r >= a * a + b * b {
        return 1.0;
    }
    // The circular segment beyond a side at distance d from the centre (none if d ≥ r);
    // below the half-diagonal the segments beyond two adjacent sides do not overlap.
    let segment = |d: f64| {
        if r > d {
            r * r * (d / r).acos() - d * (r * r - d * d).sqrt()
        } else {
            0.0
        }
    };
    let area = std::f64::consts::PI * r * r - 2.0 * segment(a) - 2.0 * segment(b);
    (area / (lx * ly)).clamp(0.0, 1.0)
}
