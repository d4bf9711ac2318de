//! Errors of the continuous model.

use std::path::PathBuf;

/// What went wrong in the continuous model, and where.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GlError {
    /// A model or numerical parameter is out of its domain.
    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParameter {
        /// The parameter's name as the CLI spells it.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// Why it was rejected.
        reason: &'static str,
    },
    /// A field does not have the N × N values the solver expects.
    #[error("field has {got} values, the {n} × {n} grid needs {}", n * n)]
    FieldSize {
        /// Grid points per side.
        n: usize,
        /// Number of values supplied.
        got: usize,
    },
    /// A range such as `0.14:0.25:12` could not be parsed.
    #[error("cannot parse range {text:?}: {reason}")]
    Range {
        /// The text given.
        text: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// Drawing a figure failed.
    #[error("cannot draw {path}: {reason}")]
    Plot {
        /// The output file.
        path: PathBuf,
        /// The backend's message.
        reason: String,
    },
}
