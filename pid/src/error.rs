//! The controller's errors: every input it cannot use is refused with the reason, so that no
//! NaN or infinite output ever reaches a drive.

/// Why the controller refused a call. The controller's state is unchanged after an error.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PidError {
    /// An input (setpoint, measurement, time step, tracked or manual output) is NaN or infinite.
    #[error("{what} is not finite ({value})")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// The value received.
        value: f64,
    },
    /// The time step is zero or negative.
    #[error("time step dt = {0} s must be positive")]
    NonPositiveDt(f64),
    /// A gain or limit is out of its range.
    #[error("invalid gains: {field} = {value}: {reason}")]
    InvalidGains {
        /// The offending field of [`Gains`](crate::Gains).
        field: &'static str,
        /// Its value.
        value: f64,
        /// What the field must satisfy.
        reason: &'static str,
    },
}

/// `Ok(x)` if `x` is finite, else the [`PidError::NonFinite`] error naming `what`.
pub(crate) fn finite(what: &'static str, value: f64) -> Result<f64, PidError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(PidError::NonFinite { what, value })
    }
}
