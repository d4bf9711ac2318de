//! The whole analysis: [`analyze`] takes runs and an [`AnalysisConfig`] and returns a
//! serde-serializable [`Report`].
//!
//! Per run: smooth (Savitzky–Golay), histogram and fit (F1 or F1 + F2), K_c = factor × K_int,
//! fluidized stages on the smoothed series. Over all runs: the measured τ (censored stages
//! left out) with their Γ, statistics per window of Γ, σ_τ against ⟨τ⟩, and the fits of
//! ⟨τ⟩(Γ).

use serde::{Deserialize, Serialize};

use crate::error::AnalysisError;
use crate::histogram::{fit_histogram, HistogramConfig, HistogramFit, HistogramSource};
use crate::lifetime::{fit_lifetime, LifetimeFits, LifetimePoint};
use crate::savgol::SavGol;
use crate::series::{Gamma, Run};
use crate::stages::{assign_gamma, find_stages, Censoring, Stage};
use crate::stats::{poisson_slope, windows, WindowStats};

/// The Savitzky–Golay window, in samples or in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SmoothingWindow {
    /// A fixed number of samples (odd).
    Samples(usize),
    /// A duration, s: converted per run to the nearest odd number of samples, so 6.2 s is 31
    /// samples at 5 Hz and 435 at 70 Hz.
    Seconds(f64),
}

/// Savitzky–Golay settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SmoothingConfig {
    /// Window; default 31 samples (the paper's 6.2 s at 5 Hz).
    pub window: SmoothingWindow,
    /// Polynomial order; default 2 (the paper does not state it).
    pub order: usize,
}

impl Default for SmoothingConfig {
    fn default() -> Self {
        Self {
            window: SmoothingWindow::Samples(31),
            order: 2,
        }
    }
}

impl SmoothingConfig {
    /// The filter for a series sampled at `rate_hz` (Hz).
    ///
    /// # Errors
    /// [`AnalysisError::InvalidConfig`] for a bad window or order.
    pub fn filter_for(&self, rate_hz: f64) -> Result<SavGol, AnalysisError> {
        let window = match self.window {
            SmoothingWindow::Samples(n) => n,
            SmoothingWindow::Seconds(s) => {
                if !(s.is_finite() && s > 0.0) {
                    return Err(AnalysisError::InvalidConfig {
                        field: "smoothing.window",
                        value: format!("{s} s"),
                        reason: "the window duration must be finite and > 0",
                    });
                }
                let n = (s * rate_hz).round().max(1.0) as usize;
                let n = if n.is_multiple_of(2) { n + 1 } else { n };
                n.max(self.order + 1 + (self.order % 2 == 1) as usize)
            }
        };
        let f = SavGol {
            window,
            order: self.order,
        };
        f.validate()?;
        Ok(f)
    }
}

/// How the threshold K_c is set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ThresholdConfig {
    /// K_c = factor × K_int; the paper's robust choice is 2 (it also shows 1).
    pub factor: f64,
    /// A fixed K_c for every run (unit of K), bypassing the histogram; `None` by default.
    pub fixed: Option<f64>,
}

impl Default for ThresholdConfig {
    fn default() -> Self {
        Self {
            factor: 2.0,
            fixed: None,
        }
    }
}

/// The unit of τ in the statistics and the ⟨τ⟩(Γ) fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TauUnit {
    /// Drive periods T = 1/f (the paper's unit: ⟨τ⟩/T).
    #[default]
    DrivePeriods,
    /// Seconds.
    Seconds,
}

/// Everything the analysis can be told. Deserializes from a partial TOML or JSON table:
/// missing fields take their defaults, unknown ones are errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AnalysisConfig {
    /// Savitzky–Golay smoothing.
    pub smoothing: SmoothingConfig,
    /// Histogram and its model.
    pub histogram: HistogramConfig,
    /// Threshold K_c.
    pub threshold: ThresholdConfig,
    /// Number of windows of Γ, N_w (the paper's 30).
    pub gamma_windows: usize,
    /// Unit of τ in the statistics.
    pub tau_unit: TauUnit,
    /// Drive frequency f, Hz, for τ in drive periods (the paper's 70 Hz).
    pub drive_frequency_hz: f64,
}

impl Default for AnalysisConfig {
    fn default() -> Self {
        Self {
            smoothing: SmoothingConfig::default(),
            histogram: HistogramConfig::default(),
            threshold: ThresholdConfig::default(),
            gamma_windows: 30,
            tau_unit: TauUnit::DrivePeriods,
            drive_frequency_hz: 70.0,
        }
    }
}

impl AnalysisConfig {
    fn validate(&self) -> Result<(), AnalysisError> {
        if !(self.threshold.factor.is_finite() && self.threshold.factor > 0.0) {
            return Err(AnalysisError::InvalidConfig {
                field: "threshold.factor",
                value: self.threshold.factor.to_string(),
                reason: "must be finite and > 0",
            });
        }
        if let Some(k) = self.threshold.fixed {
            if !k.is_finite() {
                return Err(AnalysisError::InvalidConfig {
                    field: "threshold.fixed",
                    value: k.to_string(),
                    reason: "must be finite",
                });
            }
        }
        if self.gamma_windows == 0 {
            return Err(AnalysisError::InvalidConfig {
                field: "gamma_windows",
                value: "0".into(),
                reason: "at least one window of Γ is needed",
            });
        }
        if !(self.drive_frequency_hz.is_finite() && self.drive_frequency_hz > 0.0) {
            return Err(AnalysisError::InvalidConfig {
                field: "drive_frequency_hz",
                value: self.drive_frequency_hz.to_string(),
                reason: "must be finite and > 0",
            });
        }
        Ok(())
    }

    /// τ in s converted to the configured unit.
    pub fn tau_in_unit(&self, tau_s: f64) -> f64 {
        match self.tau_unit {
            TauUnit::DrivePeriods => tau_s * self.drive_frequency_hz,
            TauUnit::Seconds => tau_s,
        }
    }
}

/// Where a run's threshold came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ThresholdSource {
    /// factor × K_int of the F1 + F2 fit.
    Histogram,
    /// [`ThresholdConfig::fixed`].
    Fixed,
    /// None: F1 alone describes the histogram (one state throughout), or the fit failed; no
    /// stages are looked for.
    None,
}

/// The analysis of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    /// The run's label.
    pub label: String,
    /// Number of samples.
    pub samples: usize,
    /// Sampling rate, Hz.
    pub rate_hz: f64,
    /// Duration, s.
    pub duration_s: f64,
    /// Savitzky–Golay window used, samples.
    pub smoothing_window: usize,
    /// Mean Γ of the run, if known.
    pub gamma_mean: Option<f64>,
    /// The histogram and its fits (`None` if the fit failed; see `notes`).
    pub histogram: Option<HistogramFit>,
    /// K_int, unit of K.
    pub k_int: Option<f64>,
    /// The threshold K_c used, unit of K.
    pub k_c: Option<f64>,
    /// Where K_c came from.
    pub threshold_source: ThresholdSource,
    /// Measured stages (both ends seen), in time order.
    pub stages: Vec<Stage>,
    /// Censored stages (an end not seen), reported apart.
    pub censored: Vec<Stage>,
    /// Mean τ of the measured stages, s.
    pub mean_tau_s: Option<f64>,
    /// What went wrong or was decided, in words.
    pub notes: Vec<String>,
}

/// The report of an analysis: serializes to JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// The configuration used.
    pub config: AnalysisConfig,
    /// Unit of τ in `windows` and `lifetime`.
    pub tau_unit: TauUnit,
    /// Per run.
    pub runs: Vec<RunReport>,
    /// Measured stages over all runs.
    pub measured_stages: usize,
    /// Censored stages over all runs.
    pub censored_stages: usize,
    /// Measured stages without a Γ (left out of the windows).
    pub stages_without_gamma: usize,
    /// Statistics per window of Γ.
    pub windows: Vec<WindowStats>,
    /// Slope of σ_τ = k⟨τ⟩ over the windows (1 = Poisson).
    pub poisson_slope: Option<f64>,
    /// Fits of ⟨τ⟩(Γ), if there are enough windows.
    pub lifetime: Option<LifetimeFits>,
    /// What could not be done, in words.
    pub notes: Vec<String>,
}

/// The report plus the smoothed series (one per run, on the run's time grid), for plots.
#[derive(Debug, Clone, PartialEq)]
pub struct Analysis {
    /// The report.
    pub report: Report,
    /// The smoothed series, one per run.
    pub smoothed: Vec<Vec<f64>>,
}

/// Analyses `runs` with `config`.
///
/// # Errors
/// [`AnalysisError`] for an invalid configuration or a run that cannot be smoothed (too short,
/// non-finite samples, a Γ series of the wrong length). A histogram that cannot be fitted is
/// not an error: the run gets no threshold and a note.
pub fn analyze(runs: &[Run], config: &AnalysisConfig) -> Result<Report, AnalysisError> {
    analyze_with_traces(runs, config).map(|a| a.report)
}

/// As [`analyze`], also returning the smoothed series.
///
/// # Errors
/// As [`analyze`].
pub fn analyze_with_traces(
    runs: &[Run],
    config: &AnalysisConfig,
) -> Result<Analysis, AnalysisError> {
    config.validate()?;
    let mut reports = Vec::with_capacity(runs.len());
    let mut smoothed_all = Vec::with_capacity(runs.len());
    for run in runs {
        run.validate()?;
        let (report, smoothed) = analyze_run(run, config)?;
        reports.push(report);
        smoothed_all.push(smoothed);
    }
    let mut samples = Vec::new();
    let mut without_gamma = 0;
    for r in &reports {
        for s in &r.stages {
            match s.gamma {
                Some(g) => samples.push((g, config.tau_in_unit(s.tau_s))),
                None => without_gamma += 1,
            }
        }
    }
    let win = windows(&samples, config.gamma_windows);
    let mut notes = Vec::new();
    let points: Vec<LifetimePoint> = win
        .iter()
        .filter_map(|w| {
            w.std_error.map(|se| LifetimePoint {
                gamma: w.gamma_mean,
                mean_tau: w.mean_tau,
                std_error: se,
            })
        })
        .collect();
    let lifetime = match fit_lifetime(&points) {
        Ok(f) => Some(f),
        Err(e) => {
            notes.push(e.to_string());
            None
        }
    };
    if without_gamma > 0 {
        notes.push(format!(
            "{without_gamma} measured stages have no Γ and are left out of the windows"
        ));
    }
    let report = Report {
        config: *config,
        tau_unit: config.tau_unit,
        measured_stages: reports.iter().map(|r| r.stages.len()).sum(),
        censored_stages: reports.iter().map(|r| r.censored.len()).sum(),
        stages_without_gamma: without_gamma,
        poisson_slope: poisson_slope(&win),
        windows: win,
        lifetime,
        runs: reports,
        notes,
    };
    Ok(Analysis {
        report,
        smoothed: smoothed_all,
    })
}

fn analyze_run(run: &Run, config: &AnalysisConfig) -> Result<(RunReport, Vec<f64>), AnalysisError> {
    let filter = config.smoothing.filter_for(run.k.rate_hz)?;
    let smoothed = filter.smooth(&run.k.values).map_err(|e| match e {
        AnalysisError::TooShort { len, needed, .. } => AnalysisError::TooShort {
            what: format!("run '{}' (Savitzky–Golay window)", run.label),
            len,
            needed,
        },
        e => e,
    })?;
    let mut notes = Vec::new();
    let hist_input = match config.histogram.source {
        HistogramSource::Raw => &run.k.values,
        HistogramSource::Smoothed => &smoothed,
    };
    let histogram = match fit_histogram(hist_input, &config.histogram) {
        Ok(h) => Some(h),
        Err(e) => {
            notes.push(format!("histogram: {e}"));
            None
        }
    };
    if let Some(n) = histogram.as_ref().and_then(|h| h.mixture_note.clone()) {
        notes.push(format!("F1 + F2: {n}"));
    }
    let k_int = histogram.as_ref().and_then(|h| h.k_int);
    let (k_c, threshold_source) = match (config.threshold.fixed, k_int) {
        (Some(k), _) => (Some(k), ThresholdSource::Fixed),
        (None, Some(ki)) => (
            Some(config.threshold.factor * ki),
            ThresholdSource::Histogram,
        ),
        (None, None) => {
            notes.push("no K_int (F1 alone describes the histogram): no stages looked for".into());
            (None, ThresholdSource::None)
        }
    };
    let mut all = k_c.map_or_else(Vec::new, |k| find_stages(&run.k, &smoothed, k));
    match &run.gamma {
        Gamma::Unknown => {}
        Gamma::Constant(g) => all.iter_mut().for_each(|s| s.gamma = Some(*g)),
        Gamma::Series(g) => assign_gamma(&mut all, &run.k, g),
    }
    let (stages, censored): (Vec<Stage>, Vec<Stage>) = all
        .into_iter()
        .partition(|s| s.censoring == Censoring::None);
    let mean_tau_s = (!stages.is_empty())
        .then(|| stages.iter().map(|s| s.tau_s).sum::<f64>() / stages.len() as f64);
    let gamma_mean = match &run.gamma {
        Gamma::Unknown => None,
        Gamma::Constant(g) => Some(*g),
        Gamma::Series(g) => Some(g.iter().sum::<f64>() / g.len().max(1) as f64),
    };
    Ok((
        RunReport {
            label: run.label.clone(),
            samples: run.k.len(),
            rate_hz: run.k.rate_hz,
            duration_s: run.k.duration_s(),
            smoothing_window: filter.window,
            gamma_mean,
            histogram,
            k_int,
            k_c,
            threshold_source,
            stages,
            censored,
            mean_tau_s,
            notes,
        },
        smoothed,
    ))
}
