//! The histogram of K_n and its fits (paper, Appendix B): a Gaussian F1, or F1 plus the
//! generalized Gaussian F2, and the crossing K_int of F1 and F2.
//!
//! ```text
//! F1(K) = A1 exp(−(K − μ1)² / (2 σ²))
//! F2(K) = A2 exp(−c √((K − μ2)² + b²) + d (K − μ2))
//! ```
//!
//! The histogram is a probability density (counts / (N · bin width), in 1/(unit of K)), so A1 and
//! A2 are densities and ∫(F1 + F2) ≈ 1. Each bin is compared with the model's mean over the
//! bin (Simpson's rule on the bin's ends and centre), so a narrow quasi-absorbing peak a few
//! bins wide is not biased by the binning.
//!
//! Fitting is by Levenberg–Marquardt in two passes: the first weights bin i by its own count
//! (σ_i² = max(n_i, 1), Neyman), the second by the first pass's prediction
//! (σ_i² = max(μ_i, 1), Pearson), which removes the Neyman fit's pull towards low counts.
//! The mixture is started from two guesses (an Otsu split of the histogram into a low and a
//! high class, and the histogram's mode as F1 with the rest as F2) and the better first pass
//! is kept. A mixture fit is *valid* when A1, A2 > 0, c > |d| (F2 normalisable) and F1 and F2
//! cross between their maxima.
//!
//! Choice between F1 and F1 + F2 ([`ModelChoice::Auto`]): the Akaike criterion on the Poisson
//! deviance of the counts, AIC = 2 Σ_i [μ_i − n_i + n_i ln(n_i/μ_i)] + 2k (k = 3 or 8), which
//! does not depend on the fit weights; F1 + F2 is chosen when it is valid and its AIC is lower
//! by more than [`HistogramConfig::aic_margin`]. The 5 extra parameters already cost 10 in
//! AIC, so a Gaussian sample is not split into two by chance.

use serde::{Deserialize, Serialize};

use crate::error::AnalysisError;
use crate::fit::{fit, FitResult, Model, MAX_CHUNKS};

/// Which signal is histogrammed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum HistogramSource {
    /// The signal as recorded (the paper's histograms of K_n).
    #[default]
    Raw,
    /// The Savitzky–Golay-smoothed signal.
    Smoothed,
}

/// Which model the histogram is described by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ModelChoice {
    /// Fit both and choose by AIC (see the module doc).
    #[default]
    Auto,
    /// F1 alone: no threshold from the histogram (a run that stays fluidized).
    Gaussian,
    /// F1 + F2 whenever the mixture fit is valid.
    GaussianPlusGeneralized,
}

/// The model that describes a histogram.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChosenModel {
    /// F1 alone.
    Gaussian,
    /// F1 + F2.
    GaussianPlusGeneralized,
}

/// How the histogram is built and which model describes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HistogramConfig {
    /// Number of bins; `None`: automatic, the Freedman–Diaconis width taken over the whole
    /// sample and over its low and high classes (an Otsu split), whichever is smallest, so a
    /// narrow quasi-absorbing peak next to a broad fluidized part spans several bins; at least
    /// the Rice count 2 n^⅓, and 10–200 bins.
    pub bins: Option<usize>,
    /// The histogram covers [min, q] with q this quantile of the values (e.g. 0.999), so one
    /// far outlier does not make every bin wide. Values above q still count in the density's
    /// normalisation.
    pub upper_quantile: f64,
    /// Which signal is histogrammed.
    pub source: HistogramSource,
    /// Which model is used.
    pub model: ModelChoice,
    /// AIC difference the mixture must win by under [`ModelChoice::Auto`] (dimensionless).
    pub aic_margin: f64,
}

impl Default for HistogramConfig {
    fn default() -> Self {
        Self {
            bins: None,
            upper_quantile: 0.999,
            source: HistogramSource::Raw,
            model: ModelChoice::Auto,
            aic_margin: 0.0,
        }
    }
}

/// A histogram with equal bins.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Histogram {
    /// Lower edge of the first bin, unit of K.
    pub lo: f64,
    /// Bin width, unit of K.
    pub width: f64,
    /// Counts per bin.
    pub counts: Vec<u64>,
    /// Number of values histogrammed, including any above the last bin.
    pub total: u64,
}

impl Histogram {
    /// Centre of bin `i`, unit of K.
    pub fn centre(&self, i: usize) -> f64 {
        self.lo + (i as f64 + 0.5) * self.width
    }

    /// The probability density of bin `i`, 1/(unit of K).
    pub fn density(&self, i: usize) -> f64 {
        self.counts[i] as f64 / (self.total as f64 * self.width)
    }

    /// Builds a histogram of `values` with `bins` bins over [lo, hi]; values outside are not
    /// binned but count in `total`.
    pub fn build(values: &[f64], lo: f64, hi: f64, bins: usize) -> Self {
        let width = (hi - lo) / bins as f64;
        let mut counts = vec![0u64; bins];
        for &v in values {
            if v >= lo && v <= hi {
                let i = (((v - lo) / width) as usize).min(bins - 1);
                counts[i] += 1;
            }
        }
        Self {
            lo,
            width,
            counts,
            total: values.len() as u64,
        }
    }
}

/// The histogram and its fits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistogramFit {
    /// The histogram that was fitted.
    pub histogram: Histogram,
    /// F1 alone: parameters `A1` (1/(unit of K)), `mu1` ((unit of K)), `sigma1` ((unit of K)).
    pub gaussian: Option<FitResult>,
    /// AIC on the Poisson deviance of the F1 fit.
    pub gaussian_aic: Option<f64>,
    /// F1 + F2: `A1`, `mu1`, `sigma1`, `A2` (1/(unit of K)), `mu2` ((unit of K)), `b` ((unit of K)), `c` (1/(unit of K)),
    /// `d` (1/(unit of K)).
    pub mixture: Option<FitResult>,
    /// AIC on the Poisson deviance of the F1 + F2 fit.
    pub mixture_aic: Option<f64>,
    /// Why the mixture is not valid or not chosen, if so.
    pub mixture_note: Option<String>,
    /// The model chosen.
    pub chosen: ChosenModel,
    /// Where F1 and F2 cross, between their maxima ((unit of K)); `None` unless F1 + F2 is chosen.
    pub k_int: Option<f64>,
}

/// F1(x) = A1 exp(−(x − μ1)²/(2σ²)) with `p = [A1, μ1, σ]`.
pub fn f1(x: f64, p: &[f64]) -> f64 {
    let u = (x - p[1]) / p[2];
    p[0] * (-0.5 * u * u).exp()
}

/// F2(x) = A2 exp(−c √((x − μ2)² + b²) + d (x − μ2)) with `p = [A2, μ2, b, c, d]`.
pub fn f2(x: f64, p: &[f64]) -> f64 {
    p[0] * f2_shape(x, p).0.exp()
}

/// The exponent of F2 (clamped so the model stays finite) and r = √(u² + b²).
fn f2_shape(x: f64, p: &[f64]) -> (f64, f64) {
    let u = x - p[1];
    let r = (u * u + p[2] * p[2]).sqrt();
    ((-p[3] * r + p[4] * u).min(700.0), r)
}

fn f1_grad(x: f64, p: &[f64], g: &mut [f64]) {
    let u = x - p[1];
    let s2 = p[2] * p[2];
    let e = (-0.5 * u * u / s2).exp();
    let f = p[0] * e;
    g[0] = e;
    g[1] = f * u / s2;
    g[2] = f * u * u / (s2 * p[2]);
}

fn f2_grad(x: f64, p: &[f64], g: &mut [f64]) {
    let u = x - p[1];
    let (expo, r) = f2_shape(x, p);
    let e = expo.exp();
    let f = p[0] * e;
    let r_safe = r.max(f64::MIN_POSITIVE);
    g[0] = e;
    g[1] = f * (p[3] * u / r_safe - p[4]);
    g[2] = -f * p[3] * p[2] / r_safe;
    g[3] = -f * r;
    g[4] = f * u;
}

/// Bin-averaged model: Simpson's rule over a bin of width `h` centred at x.
struct Binned {
    h: f64,
    mixture: bool,
}

impl Binned {
    fn point(&self, x: f64, p: &[f64]) -> f64 {
        if self.mixture {
            f1(x, &p[..3]) + f2(x, &p[3..])
        } else {
            f1(x, p)
        }
    }

    fn point_grad(&self, x: f64, p: &[f64], g: &mut [f64]) {
        f1_grad(x, &p[..3], &mut g[..3]);
        if self.mixture {
            f2_grad(x, &p[3..], &mut g[3..]);
        }
    }
}

impl Model for Binned {
    fn n_params(&self) -> usize {
        if self.mixture {
            8
        } else {
            3
        }
    }

    fn value(&self, x: f64, p: &[f64]) -> f64 {
        let h = 0.5 * self.h;
        (self.point(x - h, p) + 4.0 * self.point(x, p) + self.point(x + h, p)) / 6.0
    }

    fn gradient(&self, x: f64, p: &[f64], grad: &mut [f64]) {
        let h = 0.5 * self.h;
        let mut tmp = [0.0; 8];
        let k = self.n_params();
        grad.iter_mut().for_each(|g| *g = 0.0);
        for (xx, w) in [(x - h, 1.0 / 6.0), (x, 4.0 / 6.0), (x + h, 1.0 / 6.0)] {
            self.point_grad(xx, p, &mut tmp[..k]);
            for (g, t) in grad.iter_mut().zip(&tmp[..k]) {
                *g += w * t;
            }
        }
    }
}

const GAUSS_NAMES: [&str; 3] = ["A1", "mu1", "sigma1"];
const MIX_NAMES: [&str; 8] = ["A1", "mu1", "sigma1", "A2", "mu2", "b", "c", "d"];

/// Builds the histogram of `values` and fits it as the config says.
///
/// # Errors
/// [`AnalysisError::TooShort`] for fewer than 20 values; [`AnalysisError::InvalidConfig`] for
/// a bad bin count or quantile; [`AnalysisError::FitFailed`] when the values are all equal or
/// not even the Gaussian fit can be made.
pub fn fit_histogram(
    values: &[f64],
    config: &HistogramConfig,
) -> Result<HistogramFit, AnalysisError> {
    if values.len() < 20 {
        return Err(AnalysisError::TooShort {
            what: "histogram".into(),
            len: values.len(),
            needed: 20,
        });
    }
    if !(config.upper_quantile > 0.5 && config.upper_quantile <= 1.0) {
        return Err(AnalysisError::InvalidConfig {
            field: "histogram.upper_quantile",
            value: config.upper_quantile.to_string(),
            reason: "must lie in (0.5, 1]",
        });
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    let lo = sorted[0];
    let upper_index = ((config.upper_quantile * (n - 1) as f64).round() as usize).min(n - 1);
    let hi = sorted[upper_index];
    if !(hi > lo) {
        return Err(AnalysisError::FitFailed {
            what: "histogram",
            reason: format!("all values are equal ({lo}): nothing to fit"),
        });
    }
    let bins = match config.bins {
        Some(b) if (3..=100_000).contains(&b) => b,
        Some(b) => {
            return Err(AnalysisError::InvalidConfig {
                field: "histogram.bins",
                value: b.to_string(),
                reason: "the number of bins must lie in 3..=100000",
            })
        }
        None => auto_bins(&sorted[..=upper_index], lo, hi),
    };
    let histogram = Histogram::build(values, lo, hi, bins);
    let x: Vec<f64> = (0..bins).map(|i| histogram.centre(i)).collect();
    let y: Vec<f64> = (0..bins).map(|i| histogram.density(i)).collect();
    let scale = histogram.total as f64 * histogram.width;
    let neyman: Vec<f64> = histogram
        .counts
        .iter()
        .map(|&c| (c.max(1) as f64).sqrt() / scale)
        .collect();

    let gauss_model = Binned {
        h: histogram.width,
        mixture: false,
    };
    let mix_model = Binned {
        h: histogram.width,
        mixture: true,
    };

    let gauss_start =
        moments(&x, &y).map(|(w, m, s)| vec![w / (s * (2.0 * std::f64::consts::PI).sqrt()), m, s]);
    let gaussian = gauss_start
        .and_then(|p0| {
            two_pass(
                "histogram F1",
                &gauss_model,
                &GAUSS_NAMES,
                &x,
                &y,
                &neyman,
                scale,
                &p0,
            )
            .ok()
        })
        .map(|mut f| {
            f.params[2].value = f.params[2].value.abs();
            f
        });

    let mut mixture = None;
    let mut note = None;
    if config.model != ModelChoice::Gaussian {
        let starts = mixture_starts(&histogram, &x, &y);
        let best = starts
            .iter()
            .filter_map(|p0| {
                fit(
                    "histogram F1+F2",
                    &mix_model,
                    &MIX_NAMES,
                    &x,
                    &y,
                    &neyman,
                    p0,
                    // One chunk per start is enough to rank the starts; the winner is refined.
                    1,
                )
                .ok()
            })
            .filter(|f| mixture_problem(&f.values()).is_none())
            .min_by(|a, b| a.chi2.total_cmp(&b.chi2));
        match best {
            Some(first) => {
                match second_pass(
                    "histogram F1+F2",
                    &mix_model,
                    &MIX_NAMES,
                    &x,
                    &y,
                    scale,
                    &first,
                ) {
                    Ok(mut f) => {
                        f.params[2].value = f.params[2].value.abs();
                        f.params[5].value = f.params[5].value.abs();
                        match mixture_problem(&f.values()) {
                            None => mixture = Some(f),
                            Some(why) => note = Some(why),
                        }
                    }
                    Err(e) => note = Some(e.to_string()),
                }
            }
            None => note = Some("no start gave a valid F1 + F2 fit".into()),
        }
    }
    let k_int_of = |f: &FitResult| {
        let p = f.values();
        crossing(&p, lo, hi)
    };
    let mixture_k_int = mixture.as_ref().and_then(k_int_of);
    if mixture.is_some() && mixture_k_int.is_none() {
        note = Some("F1 and F2 do not cross between their maxima".into());
    }
    let gaussian_aic = gaussian
        .as_ref()
        .map(|f| poisson_aic(&gauss_model, &f.values(), &x, &histogram));
    let mixture_aic = mixture
        .as_ref()
        .map(|f| poisson_aic(&mix_model, &f.values(), &x, &histogram));
    if gaussian.is_none() && mixture.is_none() {
        return Err(AnalysisError::FitFailed {
            what: "histogram",
            reason: note.unwrap_or_else(|| "neither F1 nor F1 + F2 could be fitted".into()),
        });
    }
    let mixture_usable = mixture.is_some() && mixture_k_int.is_some();
    let chosen = match (config.model, mixture_usable) {
        (ModelChoice::Gaussian, _) | (_, false) => ChosenModel::Gaussian,
        (ModelChoice::GaussianPlusGeneralized, true) => ChosenModel::GaussianPlusGeneralized,
        (ModelChoice::Auto, true) => match (gaussian_aic, mixture_aic) {
            (Some(g), Some(m)) if m + config.aic_margin < g => ChosenModel::GaussianPlusGeneralized,
            (None, Some(_)) => ChosenModel::GaussianPlusGeneralized,
            _ => {
                note = Some("F1 + F2 does not lower the AIC enough".into());
                ChosenModel::Gaussian
            }
        },
    };
    if chosen == ChosenModel::Gaussian && gaussian.is_none() {
        return Err(AnalysisError::FitFailed {
            what: "histogram F1",
            reason: note.unwrap_or_else(|| "the Gaussian fit failed".into()),
        });
    }
    Ok(HistogramFit {
        histogram,
        gaussian,
        gaussian_aic,
        mixture,
        mixture_aic,
        mixture_note: note,
        chosen,
        k_int: (chosen == ChosenModel::GaussianPlusGeneralized)
            .then_some(mixture_k_int)
            .flatten(),
    })
}

#[allow(clippy::too_many_arguments)]
fn two_pass(
    what: &'static str,
    model: &Binned,
    names: &[&str],
    x: &[f64],
    y: &[f64],
    neyman: &[f64],
    scale: f64,
    p0: &[f64],
) -> Result<FitResult, AnalysisError> {
    let first = fit(what, model, names, x, y, neyman, p0, MAX_CHUNKS)?;
    second_pass(what, model, names, x, y, scale, &first)
}

fn second_pass(
    what: &'static str,
    model: &Binned,
    names: &[&str],
    x: &[f64],
    y: &[f64],
    scale: f64,
    first: &FitResult,
) -> Result<FitResult, AnalysisError> {
    let p = first.values();
    let pearson: Vec<f64> = x
        .iter()
        .map(|&xi| (model.value(xi, &p) * scale).max(1.0).sqrt() / scale)
        .collect();
    fit(what, model, names, x, y, &pearson, &p, MAX_CHUNKS)
}

/// AIC = Poisson deviance + 2k, with μ_i the model's expected count in bin i.
fn poisson_aic(model: &Binned, p: &[f64], x: &[f64], h: &Histogram) -> f64 {
    let scale = h.total as f64 * h.width;
    let dev: f64 = x
        .iter()
        .zip(&h.counts)
        .map(|(&xi, &c)| {
            let mu = (model.value(xi, p) * scale).max(1e-300);
            let n = c as f64;
            let log_term = if c > 0 { n * (n / mu).ln() } else { 0.0 };
            2.0 * (mu - n + log_term)
        })
        .sum();
    dev + 2.0 * model.n_params() as f64
}

/// Why a mixture parameter vector is not acceptable, or `None` if it is.
fn mixture_problem(p: &[f64]) -> Option<String> {
    if !(p[0] > 0.0) {
        return Some(format!("A1 = {} is not positive", p[0]));
    }
    if !(p[3] > 0.0) {
        return Some(format!("A2 = {} is not positive", p[3]));
    }
    if !(p[6] > p[7].abs()) {
        return Some(format!(
            "c = {} ≤ |d| = {}: F2 is not normalisable",
            p[6],
            p[7].abs()
        ));
    }
    if p[2] == 0.0 {
        return Some("σ1 = 0".into());
    }
    None
}

/// The maximum of F2: where d = c u/√(u² + b²), i.e. u = d |b| / √(c² − d²).
fn f2_mode(p2: &[f64]) -> f64 {
    let (b, c, d) = (p2[2].abs(), p2[3], p2[4]);
    p2[1] + d * b / (c * c - d * d).max(f64::MIN_POSITIVE).sqrt()
}

/// K_int: the crossing of F1 and F2 between their maxima (in ln F1 − ln F2, by bisection);
/// if there is none there, the crossing nearest to μ1 within [lo, hi].
fn crossing(p: &[f64], lo: f64, hi: f64) -> Option<f64> {
    let (p1, p2) = (&p[..3], &p[3..]);
    let g = |x: f64| {
        let u = (x - p1[1]) / p1[2];
        (p1[0].ln() - 0.5 * u * u) - (p2[0].ln() + f2_shape(x, p2).0)
    };
    let m1 = p1[1];
    let m2 = f2_mode(p2);
    let bisect = |mut a: f64, mut b: f64| {
        let mut ga = g(a);
        for _ in 0..100 {
            let mid = 0.5 * (a + b);
            let gm = g(mid);
            if (gm > 0.0) == (ga > 0.0) {
                a = mid;
                ga = gm;
            } else {
                b = mid;
            }
        }
        0.5 * (a + b)
    };
    let (a, b) = if m1 < m2 { (m1, m2) } else { (m2, m1) };
    if g(a).signum() != g(b).signum() && g(a).is_finite() && g(b).is_finite() {
        return Some(bisect(a, b));
    }
    let steps = 2000;
    let dx = (hi - lo) / steps as f64;
    (0..steps)
        .map(|i| (lo + i as f64 * dx, lo + (i + 1) as f64 * dx))
        .filter(|&(a, b)| g(a).is_finite() && g(b).is_finite() && g(a).signum() != g(b).signum())
        .map(|(a, b)| bisect(a, b))
        .min_by(|x, y| (x - m1).abs().total_cmp(&(y - m1).abs()))
}

/// Weight (∫ density), mean and standard deviation of a density sampled at `x`.
fn moments(x: &[f64], y: &[f64]) -> Option<(f64, f64, f64)> {
    let w: f64 = y.iter().sum();
    if !(w > 0.0) {
        return None;
    }
    let m = x.iter().zip(y).map(|(a, b)| a * b).sum::<f64>() / w;
    let v = x
        .iter()
        .zip(y)
        .map(|(a, b)| (a - m).powi(2) * b)
        .sum::<f64>()
        / w;
    let dx = if x.len() > 1 { x[1] - x[0] } else { 1.0 };
    let s = v.sqrt().max(dx / 2.0);
    Some((w * dx, m, s))
}

/// An F2 start that looks like a Gaussian of weight w, mean m, width s: b = s, c = 1/s, d = 0
/// (then −c√(u² + b²) ≈ −1 − u²/(2s²) near the maximum).
fn f2_like_gaussian(w: f64, m: f64, s: f64) -> [f64; 5] {
    let a = w / (s * (2.0 * std::f64::consts::PI).sqrt()) * std::f64::consts::E;
    [a, m, s, 1.0 / s, 0.0]
}

fn mixture_starts(h: &Histogram, x: &[f64], y: &[f64]) -> Vec<Vec<f64>> {
    let mut starts = Vec::new();
    let sqrt2pi = (2.0 * std::f64::consts::PI).sqrt();
    let bins = x.len();
    let split = otsu(x, y);
    if split > 0 && split < bins {
        if let (Some((wl, ml, sl)), Some((wu, mu, su))) = (
            moments(&x[..split], &y[..split]),
            moments(&x[split..], &y[split..]),
        ) {
            let mut p = vec![wl / (sl * sqrt2pi), ml, sl];
            p.extend(f2_like_gaussian(wu, mu, su));
            starts.push(p);
        }
    }
    // Mode as F1, the remainder as F2.
    let (mode, &peak) = y
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .unwrap_or((0, &0.0));
    if peak > 0.0 {
        let half = peak / 2.0;
        let left = (0..mode).rev().find(|&i| y[i] < half).map(|i| mode - i);
        let right = (mode + 1..bins).find(|&i| y[i] < half).map(|i| i - mode);
        let hw_bins = left.or(right).unwrap_or(1) as f64;
        let s1 = (hw_bins * h.width / 1.1774).max(h.width / 2.0);
        let p1 = [peak, x[mode], s1];
        let rest: Vec<f64> = x
            .iter()
            .zip(y)
            .map(|(&xi, &yi)| (yi - f1(xi, &p1)).max(0.0))
            .collect();
        if let Some((w, m, s)) = moments(x, &rest) {
            let mut p = p1.to_vec();
            p.extend(f2_like_gaussian(w, m, s));
            starts.push(p);
        }
    }
    starts
}

/// Otsu's split of a histogram (centres `x`, weights `y`): the bin index k that maximises the
/// between-class variance of bins [0, k) and [k, n); 0 if there is no split.
fn otsu(x: &[f64], y: &[f64]) -> usize {
    let total: f64 = y.iter().sum();
    let sum_all: f64 = x.iter().zip(y).map(|(a, b)| a * b).sum();
    let (mut w0, mut s0) = (0.0, 0.0);
    let mut best = (0.0, 0usize);
    for k in 0..x.len().saturating_sub(1) {
        w0 += y[k];
        s0 += x[k] * y[k];
        let w1 = total - w0;
        if w0 <= 0.0 || w1 <= 0.0 {
            continue;
        }
        let between = w0 * w1 * (s0 / w0 - (sum_all - s0) / w1).powi(2);
        if between > best.0 {
            best = (between, k + 1);
        }
    }
    best.1
}

/// The automatic bin count for the sorted values in [lo, hi]: the bin width is the smallest
/// Freedman–Diaconis width 2 IQR / n^⅓ of the whole sample and of its two Otsu classes (split on
/// a fine preliminary histogram), so a narrow quasi-absorbing peak next to a broad fluidized
/// part still spans several bins; at least the Rice count 2 n^⅓; clamped to 10–200 bins.
fn auto_bins(sorted: &[f64], lo: f64, hi: f64) -> usize {
    let fd_width = |v: &[f64]| {
        let m = v.len();
        if m < 8 {
            return f64::INFINITY;
        }
        let q = |f: f64| v[((f * (m - 1) as f64).round() as usize).min(m - 1)];
        let h = 2.0 * (q(0.75) - q(0.25)) / (m as f64).cbrt();
        if h > 0.0 {
            h
        } else {
            f64::INFINITY
        }
    };
    let fine = Histogram::build(sorted, lo, hi, 400);
    let x: Vec<f64> = (0..400).map(|i| fine.centre(i)).collect();
    let y: Vec<f64> = fine.counts.iter().map(|&c| c as f64).collect();
    let split_value = lo + otsu(&x, &y) as f64 * fine.width;
    let cut = sorted.partition_point(|&v| v < split_value);
    let h = fd_width(sorted)
        .min(fd_width(&sorted[..cut]))
        .min(fd_width(&sorted[cut..]));
    let n = sorted.len() as f64;
    let rice = (2.0 * n.cbrt()).ceil() as usize;
    let fd = if h.is_finite() {
        ((hi - lo) / h).ceil() as usize
    } else {
        0
    };
    fd.max(rice).clamp(10, 200)
}
