//! The fluidization-time analysis of the paper (Sec. IV.C, Appendix B): from a kinetic-energy
//! series to the statistics of the fluidization times τ and their dependence on Γ.
//!
//! A crate of its own because the analysis does not depend on the daemon's runtime (no
//! tokio, no MCAP, no devices) and is used on data from other setups too: particle-tracking
//! output, CSV files, simulations. The daemon's `shakerd analyze` and `shakerd replay` are thin
//! layers that turn logs into [`Run`]s and call [`analyze()`].
//!
//! - [`series`]: the input, a uniformly sampled [`UniformSeries`] and a [`Run`] (series + Γ).
//! - [`kinetic`]: K_V from the drive voltage, K_n from camera frame pairs.
//! - [`savgol`]: the Savitzky–Golay filter.
//! - [`histogram`]: the histogram of K_n, its F1 / F1 + F2 fits and K_int.
//! - [`stages`]: fluidized stages from the crossings of K_c.
//! - [`stats`]: ⟨τ⟩, σ_τ, N_r and standard errors per window of Γ.
//! - [`lifetime`]: double- and single-exponential fits of ⟨τ⟩(Γ).
//! - [`fit`]: weighted Levenberg–Marquardt with parameter uncertainties.
//! - [`csv_input`]: a column of a CSV file as a series.
//! - [`analyze`](mod@analyze): the configuration, the whole pipeline and the [`Report`].
//! - [`plots`]: the paper's figures as PNG and SVG.
//! - [`sweep`]: statistics and fits of MD sweeps (Sec. III): censored transition times,
//!   ⟨τ⟩(N), λ(R).
//! - [`sweep_plots`]: the figures of MD sweeps, one series per model variant.
//! - [`error`]: the crate's error type, [`AnalysisError`].
//!
//! ```
//! use analysis::{analyze, AnalysisConfig, Gamma, Run, ThresholdConfig, UniformSeries};
//!
//! // 5 Hz: absorbing 20 s, fluidized 60 s, absorbing 20 s.
//! let mut k = vec![0.05; 100];
//! k.extend(vec![1.0; 300]);
//! k.extend(vec![0.05; 100]);
//! let run = Run::new("demo", UniformSeries::new(0.0, 5.0, k)?).with_gamma(Gamma::Constant(2.29));
//! let config = AnalysisConfig {
//!     threshold: ThresholdConfig { fixed: Some(0.5), ..Default::default() },
//!     ..Default::default()
//! };
//! let report = analyze(&[run], &config)?;
//! let tau = report.runs[0].stages[0].tau_s;
//! assert!((tau - 60.0).abs() < 0.2);
//! # Ok::<(), analysis::AnalysisError>(())
//! ```
#![warn(missing_docs)]
#![forbid(unsafe_code)]
// Checks like `!(x > 0.0)` are written that way on purpose: they also reject NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod analyze;
pub mod csv_input;
pub mod error;
pub mod fit;
pub mod histogram;
pub mod kinetic;
pub mod lifetime;
#[cfg(feature = "plots")]
pub mod plots;
pub mod savgol;
pub mod series;
pub mod stages;
pub mod stats;
pub mod sweep;
#[cfg(feature = "plots")]
pub mod sweep_plots;

pub use analyze::{
    analyze, analyze_with_traces, Analysis, AnalysisConfig, Report, RunReport, SmoothingConfig,
    SmoothingWindow, TauUnit, ThresholdConfig, ThresholdSource,
};
pub use csv_input::CsvError;
pub use error::AnalysisError;
pub use fit::{FitResult, Param};
pub use histogram::{ChosenModel, HistogramConfig, HistogramFit, ModelChoice};
pub use lifetime::{LifetimeFits, LifetimeLaw, LifetimePoint};
pub use savgol::SavGol;
pub use series::{Gamma, Run, UniformSeries};
pub use stages::{Censoring, Stage};
pub use stats::WindowStats;
pub use sweep::{
    censored_times, fit_tanh, fit_tau_of_n, CensoredTimes, Interval, NoTransition, SweepError,
    TanhFit, TanhLaw, TanhPoint, TauOfNFit, TauOfNLaw, TauOfNPoint,
};
