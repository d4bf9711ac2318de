//! Savitzky–Golay smoothing: a moving least-squares polynomial fit, evaluated at the window's
//! centre (Savitzky & Golay, Anal. Chem. 36, 1627 (1964)).
//!
//! Edges: the first and last `window/2` samples have no centred window. There the filter
//! evaluates, at the sample's own position, the polynomial fitted to the first (or last) full
//! window — scipy's `savgol_filter(mode="interp")`. The output therefore has the input's
//! length, no padding values are invented, and a polynomial of degree ≤ `order` is reproduced
//! exactly everywhere, edges included. The edge values are noisier than the centre ones (an
//! off-centre evaluation has a larger variance).

use nalgebra034::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::error::AnalysisError;

/// Window length and polynomial order of the Savitzky–Golay filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SavGol {
    /// Window length in samples: odd, > `order`. The paper uses 31 samples at 5 Hz (6.2 s).
    pub window: usize,
    /// Degree of the fitted polynomial.
    pub order: usize,
}

impl Default for SavGol {
    /// 31 samples (the paper's 6.2 s at 5 Hz), quadratic: the paper does not state the order;
    /// 2 is the usual choice, keeping peaks while smoothing noise.
    fn default() -> Self {
        Self {
            window: 31,
            order: 2,
        }
    }
}

impl SavGol {
    /// Checks the window and order.
    ///
    /// # Errors
    /// [`AnalysisError::InvalidConfig`] for an even or zero window, or an order ≥ window.
    pub fn validate(&self) -> Result<(), AnalysisError> {
        if self.window.is_multiple_of(2) {
            return Err(AnalysisError::InvalidConfig {
                field: "smoothing.window",
                value: self.window.to_string(),
                reason: "the Savitzky–Golay window must be odd",
            });
        }
        if self.order >= self.window {
            return Err(AnalysisError::InvalidConfig {
                field: "smoothing.order",
                value: self.order.to_string(),
                reason: "the polynomial order must be smaller than the window",
            });
        }
        if self.order > 10 {
            return Err(AnalysisError::InvalidConfig {
                field: "smoothing.order",
                value: self.order.to_string(),
                reason: "orders above 10 are ill-conditioned and not supported",
            });
        }
        Ok(())
    }

    /// The weights that give the fitted polynomial's value at window position `pos`
    /// (0 ≤ pos < window; `window/2` is the centre): y = Σ_j w_j x_j.
    ///
    /// For the centre these are the classic tables, e.g. window 5, order 2:
    /// [−3, 12, 17, 12, −3]/35.
    ///
    /// # Errors
    /// As [`SavGol::validate`], plus [`AnalysisError::InvalidConfig`] for `pos` ≥ window.
    pub fn weights(&self, pos: usize) -> Result<Vec<f64>, AnalysisError> {
        self.validate()?;
        if pos >= self.window {
            return Err(AnalysisError::InvalidConfig {
                field: "pos",
                value: pos.to_string(),
                reason: "the evaluation position must lie inside the window",
            });
        }
        let w = self.window;
        let m = (w / 2).max(1) as f64;
        let p = self.order + 1;
        // Positions scaled to [−1, 1] keep XᵀX well conditioned for long windows.
        let z = |j: usize| (j as f64 - (w / 2) as f64) / m;
        let x = DMatrix::from_fn(w, p, |j, i| z(j).powi(i as i32));
        let xtx = x.transpose() * &x;
        let chol = xtx.cholesky().ok_or(AnalysisError::FitFailed {
            what: "Savitzky–Golay",
            reason: "normal matrix not positive definite".into(),
        })?;
        let e = DVector::from_fn(p, |i, _| z(pos).powi(i as i32));
        let a = chol.solve(&e);
        Ok((x * a).iter().copied().collect())
    }

    /// Smooths `values` (see the module doc for the edges). The output has the input's length.
    ///
    /// # Errors
    /// As [`SavGol::validate`]; [`AnalysisError::TooShort`] when there are fewer samples than
    /// the window.
    pub fn smooth(&self, values: &[f64]) -> Result<Vec<f64>, AnalysisError> {
        self.validate()?;
        let w = self.window;
        let n = values.len();
        if n < w {
            return Err(AnalysisError::TooShort {
                what: "series to smooth".into(),
                len: n,
                needed: w,
            });
        }
        let half = w / 2;
        let centre = self.weights(half)?;
        let mut out = vec![0.0; n];
        for (i, o) in out.iter_mut().enumerate().take(n - half).skip(half) {
            *o = dot(&centre, &values[i - half..i + half + 1]);
        }
        for pos in 0..half {
            let wts = self.weights(pos)?;
            out[pos] = dot(&wts, &values[..w]);
            let wts_end = self.weights(w - 1 - pos)?;
            out[n - 1 - pos] = dot(&wts_end, &values[n - w..]);
        }
        Ok(out)
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
