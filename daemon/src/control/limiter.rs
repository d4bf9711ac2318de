//! The one limiter of the drive: every amplitude the control path commands, and every one
//! `replay --recontrol` recomputes, goes through [`DriveLimiter`].

use crate::config::LimitsConfig;

/// The amplitude ceiling (`limits.amplitude_max_v`), then the slew limit
/// (`limits.slew_rate_v_per_s`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveLimiter {
    /// Largest amplitude, V peak.
    pub max_v: f64,
    /// Largest rate of change, V/s.
    pub slew_v_per_s: f64,
}

impl DriveLimiter {
    /// The limits of `[limits]`.
    pub fn new(limits: &LimitsConfig) -> DriveLimiter {
        DriveLimiter {
            max_v: limits.amplitude_max_v,
            slew_v_per_s: limits.slew_rate_v_per_s,
        }
    }

    /// `want` within `[0, max_v]` (a NaN becomes 0).
    pub fn ceiling(&self, want: f64) -> f64 {
        if want.is_nan() {
            0.0
        } else {
            want.clamp(0.0, self.max_v)
        }
    }

    /// `want` within `[0, max_v]` and within `slew_v_per_s × dt_s` of `from` (the drive
    /// `dt_s` ago).
    pub fn limit(&self, want: f64, from: f64, dt_s: f64) -> f64 {
        let dv = self.slew_v_per_s * dt_s.max(0.0);
        self.ceiling(want).clamp(from - dv, from + dv)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Whatever is asked, the result is within the ceiling and the slew of the last drive.
        #[test]
        fn the_drive_never_leaves_its_limits(
            want in prop::num::f64::ANY,
            from in 0.0f64..5.0,
            dt in 0.0f64..1.0,
        ) {
            let l = DriveLimiter { max_v: 5.0, slew_v_per_s: 2.0 };
            let v = l.limit(want, from, dt);
            prop_assert!((0.0..=5.0).contains(&v), "{v}");
            prop_assert!((v - from).abs() <= 2.0 * dt + 1e-12, "{v} from {from} in {dt} s");
        }
    }
}
