//! Weighted nonlinear least squares by Levenberg–Marquardt (the `levenberg-marquardt` crate),
//! with parameter uncertainties from the covariance at the optimum.
//!
//! Minimises χ² = Σ_i [(y_i − f(x_i; p)) / σ_i]². The covariance of the parameters is
//! C = (JᵀJ)⁻¹ · χ²/ν with J the Jacobian of the weighted residuals at the optimum and
//! ν = n − k the degrees of freedom: the usual estimate when the σ_i set the relative weights
//! and the residual variance sets the scale (it equals (JᵀJ)⁻¹ when the σ_i are exact and the
//! model is right, since then χ²/ν ≈ 1).

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt, TerminationReason};
use nalgebra034::{DMatrix, DVector, Dyn, Owned};
use serde::{Deserialize, Serialize};

use crate::error::AnalysisError;

/// A model y = f(x; p) with its gradient in the parameters.
pub(crate) trait Model {
    /// Number of parameters.
    fn n_params(&self) -> usize;
    /// f(x; p).
    fn value(&self, x: f64, p: &[f64]) -> f64;
    /// ∂f/∂p_k at x, written to `grad` (length `n_params`).
    fn gradient(&self, x: f64, p: &[f64], grad: &mut [f64]);
}

/// One fitted parameter with its standard uncertainty.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Param {
    /// The parameter's name as in the paper (e.g. `mu1`, `Gamma0`).
    pub name: String,
    /// Best-fit value.
    pub value: f64,
    /// Standard uncertainty √C_kk (same unit as the value); `None` when the covariance is
    /// singular (the parameter is not determined by the data).
    pub sigma: Option<f64>,
}

/// The result of one weighted least-squares fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitResult {
    /// Parameters in the model's order, with uncertainties.
    pub params: Vec<Param>,
    /// χ² at the optimum (dimensionless, weighted).
    pub chi2: f64,
    /// Degrees of freedom ν = points − parameters.
    pub dof: usize,
    /// χ²/ν (`None` when ν = 0).
    pub reduced_chi2: Option<f64>,
    /// Akaike information criterion for Gaussian errors, χ² + 2k (up to a constant common to
    /// all models fitted to the same points): lower is better.
    pub aic: f64,
    /// Whether Levenberg–Marquardt converged, or χ² stopped falling (see `termination`).
    pub converged: bool,
    /// Why it stopped, as the solver says.
    pub termination: String,
    /// Model evaluations used.
    pub evaluations: usize,
}

impl FitResult {
    /// The best-fit values, in the model's order.
    pub fn values(&self) -> Vec<f64> {
        self.params.iter().map(|p| p.value).collect()
    }

    /// The parameter called `name`, if any.
    pub fn param(&self, name: &str) -> Option<&Param> {
        self.params.iter().find(|p| p.name == name)
    }
}

struct Problem<'a, M: Model> {
    model: &'a M,
    x: &'a [f64],
    y: &'a [f64],
    sigma: &'a [f64],
    p: DVector<f64>,
}

/// Relative reduction of χ² below which the fit has converged. Far below any statistical
/// significance (a change of χ² by 10⁻⁸ of itself), and loose enough that a fit along a flat
/// valley — F2 in its Gaussian limit b, c → ∞ with c/b fixed — stops instead of walking it to
/// the evaluation limit.
const FTOL: f64 = 1e-8;

/// Levenberg–Marquardt patience per chunk: at most `CHUNK · (k + 1)` evaluations.
const CHUNK: usize = 20;

/// Chunks at most, by default.
pub(crate) const MAX_CHUNKS: usize = 6;

/// Fall of χ² over a chunk below which the fit has stalled: far less than the Δχ² = 1 that
/// moves a determined parameter by one standard uncertainty.
const STALL: f64 = 0.1;

/// Stands in for a NaN or infinite residual during a trial step: a huge but finite value
/// makes the solver reject the step and shrink its trust region instead of aborting.
const BAD_RESIDUAL: f64 = 1e100;

impl<M: Model> LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_, M> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, p: &DVector<f64>) {
        self.p.copy_from(p);
    }

    fn params(&self) -> DVector<f64> {
        self.p.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let p = self.p.as_slice();
        Some(DVector::from_iterator(
            self.x.len(),
            self.x
                .iter()
                .zip(self.y)
                .zip(self.sigma)
                .map(|((&x, &y), &s)| {
                    let r = (y - self.model.value(x, p)) / s;
                    if r.is_finite() {
                        r
                    } else {
                        BAD_RESIDUAL
                    }
                }),
        ))
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let p = self.p.as_slice();
        let k = self.model.n_params();
        let mut j = DMatrix::zeros(self.x.len(), k);
        let mut g = vec![0.0; k];
        for (i, (&x, &s)) in self.x.iter().zip(self.sigma).enumerate() {
            self.model.gradient(x, p, &mut g);
            for (c, gc) in g.iter().enumerate() {
                j[(i, c)] = -gc / s;
            }
        }
        j.iter().all(|v| v.is_finite()).then_some(j)
    }
}

/// Fits `model` to the points (x_i, y_i ± σ_i) from the start `p0`, with at most
/// `max_chunks` chunks of Levenberg–Marquardt (see the comment in the body).
///
/// # Errors
/// [`AnalysisError::FitFailed`] when there are fewer points than parameters, a σ_i is not
/// positive, or the optimum is not finite.
#[allow(clippy::too_many_arguments)] // the points, their weights and the solver's budget
pub(crate) fn fit<M: Model>(
    what: &'static str,
    model: &M,
    names: &[&str],
    x: &[f64],
    y: &[f64],
    sigma: &[f64],
    p0: &[f64],
    max_chunks: usize,
) -> Result<FitResult, AnalysisError> {
    let k = model.n_params();
    debug_assert_eq!(names.len(), k);
    debug_assert_eq!(p0.len(), k);
    if x.len() < k {
        return Err(AnalysisError::FitFailed {
            what,
            reason: format!("{} points for {} parameters", x.len(), k),
        });
    }
    if let Some(i) = sigma.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(AnalysisError::FitFailed {
            what,
            reason: format!("uncertainty of point {i} is {} (must be > 0)", sigma[i]),
        });
    }
    // Levenberg–Marquardt in chunks of at most CHUNK·(k + 1) evaluations: a fit whose χ² no
    // longer falls by more than STALL over a whole chunk is walking a flat valley
    // (F2 in its Gaussian limit) and is stopped there; the valley shows as large uncertainties.
    let mut problem = Problem {
        model,
        x,
        y,
        sigma,
        p: DVector::from_column_slice(p0),
    };
    let mut evaluations = 0;
    let mut previous = f64::INFINITY;
    let mut converged = false;
    let mut termination = String::new();
    for _ in 0..max_chunks.max(1) {
        let (solved, report) = LevenbergMarquardt::new()
            .with_ftol(FTOL)
            .with_xtol(1e-10)
            .with_patience(CHUNK)
            .minimize(problem);
        problem = solved;
        evaluations += report.number_of_evaluations;
        let chi2 = 2.0 * report.objective_function;
        termination = format!("{:?}", report.termination);
        if report.termination.was_successful() {
            converged = true;
            break;
        }
        if report.termination != TerminationReason::LostPatience {
            break;
        }
        if previous - chi2 <= STALL {
            converged = true;
            termination = format!(
                "Stalled (χ² fell by less than {STALL} in {} evaluations)",
                CHUNK * (k + 1)
            );
            break;
        }
        previous = chi2;
    }
    let p = problem.params();
    if p.iter().any(|v| !v.is_finite()) {
        return Err(AnalysisError::FitFailed {
            what,
            reason: format!("non-finite parameters ({termination})"),
        });
    }
    let r = problem
        .residuals()
        .unwrap_or_else(|| DVector::zeros(x.len()));
    let chi2 = r.norm_squared();
    if !(chi2.is_finite() && chi2 < BAD_RESIDUAL) {
        return Err(AnalysisError::FitFailed {
            what,
            reason: format!("the model is not finite at the optimum ({termination})"),
        });
    }
    let dof = x.len() - k;
    let scale = if dof > 0 { chi2 / dof as f64 } else { 1.0 };
    let cov = problem
        .jacobian()
        .and_then(|j| (j.transpose() * &j).try_inverse())
        .map(|c| c * scale);
    let params = names
        .iter()
        .enumerate()
        .map(|(i, name)| Param {
            name: (*name).to_string(),
            value: p[i],
            sigma: cov
                .as_ref()
                .map(|c| c[(i, i)])
                .filter(|v| v.is_finite() && *v >= 0.0)
                .map(f64::sqrt),
        })
        .collect();
    Ok(FitResult {
        params,
        chi2,
        dof,
        reduced_chi2: (dof > 0).then(|| chi2 / dof as f64),
        aic: chi2 + 2.0 * k as f64,
        converged,
        termination,
        evaluations,
    })
}
