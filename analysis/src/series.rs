//! Input series: a uniformly sampled signal ([`UniformSeries`]) and a run ([`Run`]), the signal
//! together with the Γ it was recorded at.

use serde::{Deserialize, Serialize};

use crate::error::AnalysisError;

/// A uniformly sampled real signal: sample `i` is taken at `t0_s + i / rate_hz`.
///
/// The values are a kinetic energy in whatever unit the caller chose; the analysis only
/// assumes that fluidized stages have larger values than the (quasi-)absorbing state. For the
/// paper's analysis they are K_n = K/(m A² ω²) or the synthetic K_V, both dimensionless.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UniformSeries {
    /// Time of the first sample, s.
    pub t0_s: f64,
    /// Sampling rate, Hz (samples per second).
    pub rate_hz: f64,
    /// The samples.
    pub values: Vec<f64>,
}

impl UniformSeries {
    /// A series starting at `t0_s` (s) sampled at `rate_hz` (Hz).
    ///
    /// # Errors
    /// [`AnalysisError::InvalidConfig`] if the rate is not finite and positive or `t0_s` is not
    /// finite; [`AnalysisError::NonFinite`] naming the first NaN or infinite sample.
    pub fn new(t0_s: f64, rate_hz: f64, values: Vec<f64>) -> Result<Self, AnalysisError> {
        let s = Self {
            t0_s,
            rate_hz,
            values,
        };
        s.validate("series")?;
        Ok(s)
    }

    /// A series from sample times (s) and values, which must be evenly spaced: every step
    /// within `rel_tol` (e.g. 0.01) of the median step. Use this for camera pair times or a CSV
    /// time column; resample unevenly sampled data before calling.
    ///
    /// # Errors
    /// [`AnalysisError::LengthMismatch`], [`AnalysisError::TooShort`] (fewer than 2 samples),
    /// [`AnalysisError::NonFinite`], or [`AnalysisError::NonUniformSampling`] naming the first
    /// step that is off (or not increasing).
    pub fn from_times(
        times_s: &[f64],
        values: Vec<f64>,
        rel_tol: f64,
    ) -> Result<Self, AnalysisError> {
        if times_s.len() != values.len() {
            return Err(AnalysisError::LengthMismatch {
                what: "sample times and values".into(),
                left: times_s.len(),
                right: values.len(),
            });
        }
        if times_s.len() < 2 {
            return Err(AnalysisError::TooShort {
                what: "timed series".into(),
                len: times_s.len(),
                needed: 2,
            });
        }
        check_finite("sample times", times_s)?;
        let mut steps: Vec<f64> = times_s.windows(2).map(|w| w[1] - w[0]).collect();
        let raw_steps = steps.clone();
        steps.sort_by(f64::total_cmp);
        let median = steps[steps.len() / 2];
        for (i, &step) in raw_steps.iter().enumerate() {
            if !(median > 0.0) || !(step > 0.0) || ((step - median) / median).abs() > rel_tol {
                return Err(AnalysisError::NonUniformSampling {
                    what: "timed series".into(),
                    index: i + 1,
                    step,
                    expected: median,
                });
            }
        }
        // The mean step is the best estimate of the period when jitter is symmetric.
        let span = times_s[times_s.len() - 1] - times_s[0];
        let rate = (times_s.len() - 1) as f64 / span;
        Self::new(times_s[0], rate, values)
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Sample period, s.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Time of sample `i`, s.
    pub fn time_s(&self, i: usize) -> f64 {
        self.t0_s + i as f64 / self.rate_hz
    }

    /// Duration covered, from the first to the last sample, s.
    pub fn duration_s(&self) -> f64 {
        self.len().saturating_sub(1) as f64 / self.rate_hz
    }

    pub(crate) fn validate(&self, what: &str) -> Result<(), AnalysisError> {
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return Err(AnalysisError::InvalidConfig {
                field: "rate_hz",
                value: self.rate_hz.to_string(),
                reason: "the sampling rate must be finite and > 0",
            });
        }
        if !self.t0_s.is_finite() {
            return Err(AnalysisError::InvalidConfig {
                field: "t0_s",
                value: self.t0_s.to_string(),
                reason: "the start time must be finite",
            });
        }
        check_finite(what, &self.values)
    }
}

/// The dimensionless acceleration Γ = A ω²/g a run was recorded at.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Gamma {
    /// Not known: the run's stages count in the run's report but not in the statistics per
    /// window of Γ.
    #[default]
    Unknown,
    /// One value for the whole run (the controller's setpoint or the run's mean).
    Constant(f64),
    /// One value per sample of the run's series (e.g. the measured Γ per drive cycle,
    /// resampled to the series' rate); a stage's Γ is the mean over the stage.
    Series(Vec<f64>),
}

/// One recorded run: a kinetic-energy series and the Γ it was recorded at.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Run {
    /// A name for reports and plot titles (file name, channel, Γ).
    pub label: String,
    /// The kinetic-energy series (K_n or K_V, dimensionless).
    pub k: UniformSeries,
    /// The run's Γ.
    pub gamma: Gamma,
}

impl Run {
    /// A run with an unknown Γ.
    pub fn new(label: impl Into<String>, k: UniformSeries) -> Self {
        Self {
            label: label.into(),
            k,
            gamma: Gamma::Unknown,
        }
    }

    /// The same run with its Γ set.
    pub fn with_gamma(mut self, gamma: Gamma) -> Self {
        self.gamma = gamma;
        self
    }

    pub(crate) fn validate(&self) -> Result<(), AnalysisError> {
        self.k.validate(&format!("run '{}'", self.label))?;
        match &self.gamma {
            Gamma::Unknown => Ok(()),
            Gamma::Constant(g) => check_finite(&format!("run '{}' Γ", self.label), &[*g]),
            Gamma::Series(g) => {
                if g.len() != self.k.len() {
                    return Err(AnalysisError::LengthMismatch {
                        what: format!("run '{}' Γ series and K series", self.label),
                        left: g.len(),
                        right: self.k.len(),
                    });
                }
                check_finite(&format!("run '{}' Γ series", self.label), g)
            }
        }
    }
}

pub(crate) fn check_finite(what: &str, values: &[f64]) -> Result<(), AnalysisError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(AnalysisError::NonFinite {
            what: what.to_string(),
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}
