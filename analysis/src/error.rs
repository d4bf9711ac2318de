//! [`AnalysisError`]: what went wrong, and where, when an analysis cannot proceed.

use thiserror::Error;

/// An error of the analysis: bad input, bad configuration, or a fit that could not be done.
///
/// Every variant names what failed and where (run label, sample index, parameter), so a
/// message on the command line is enough to find the fault.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum AnalysisError {
    /// A configuration value is out of its allowed range.
    #[error("invalid configuration: {field} = {value}: {reason}")]
    InvalidConfig {
        /// The configuration field, e.g. `smoothing.window`.
        field: &'static str,
        /// The offending value, formatted.
        value: String,
        /// What the value must satisfy.
        reason: &'static str,
    },
    /// A series has fewer samples than the step needs.
    #[error("{what}: {len} samples, at least {needed} needed")]
    TooShort {
        /// Which series or step.
        what: String,
        /// Samples present.
        len: usize,
        /// Samples needed.
        needed: usize,
    },
    /// A sample is NaN or infinite.
    #[error("{what}: sample {index} is not finite ({value})")]
    NonFinite {
        /// Which series.
        what: String,
        /// Zero-based sample index.
        index: usize,
        /// The value found.
        value: f64,
    },
    /// Two arrays that must have equal lengths do not.
    #[error("{what}: length {left} does not match length {right}")]
    LengthMismatch {
        /// Which arrays.
        what: String,
        /// Length of the first.
        left: usize,
        /// Length of the second.
        right: usize,
    },
    /// Sample times are not increasing or not evenly spaced.
    #[error("{what}: sample times are not uniform at index {index}: step {step} s, expected {expected} s")]
    NonUniformSampling {
        /// Which series.
        what: String,
        /// Index of the sample whose step is off.
        index: usize,
        /// The step found, in seconds.
        step: f64,
        /// The median step, in seconds.
        expected: f64,
    },
    /// A camera frame pair cannot give velocities.
    #[error("frame pair {pair}: {reason}")]
    FramePair {
        /// Zero-based index of the pair.
        pair: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// A fit could not be started or gave no usable result.
    #[error("{what} fit failed: {reason}")]
    FitFailed {
        /// Which fit.
        what: &'static str,
        /// Why.
        reason: String,
    },
}
