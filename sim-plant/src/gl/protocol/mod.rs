//! The paper's protocols on the continuous model.
//!
//! - [`run`]: realizations from the fluid state K₁ with noise; mean K(t) and the time to the
//!   absorbing state.
//! - [`nucleus`]: a circular absorbing nucleus in the fluid background without noise;
//!   bisection on its radius for the critical radius R_c(ε).
//! - [`diagram`]: the ε–D plane classified as fluid, absorbing or realization-dependent.
//!
//! Realizations run in parallel on rayon's pool; each reports progress through a
//! [`Progress`] callback (the CLI draws a bar on stderr).

pub mod diagram;
pub mod nucleus;
pub mod run;

use serde::{Deserialize, Serialize};

use super::GlError;

/// A progress sink: called with a number of completed work units (steps or runs, as each
/// protocol documents). Must be callable from several threads.
pub type Progress<'a> = &'a (dyn Fn(u64) + Sync);

/// A no-op progress sink.
pub fn no_progress(_: u64) {}

/// `n` values from `a` to `b` inclusive, evenly spaced (`a:b:n`) or geometrically spaced
/// (`a:b:n:log`, a and b > 0), or a single value `a`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Range {
    /// First value.
    pub start: f64,
    /// Last value.
    pub end: f64,
    /// Number of values (≥ 1).
    pub count: usize,
    /// Geometric instead of even spacing.
    #[serde(default)]
    pub log: bool,
}

impl Range {
    /// The values of the range.
    pub fn values(&self) -> Vec<f64> {
        if self.count <= 1 {
            return vec![self.start];
        }
        let last = (self.count - 1) as f64;
        (0..self.count)
            .map(|i| {
                let f = i as f64 / last;
                if i + 1 == self.count {
                    self.end
                } else if self.log {
                    self.start * (self.end / self.start).powf(f)
                } else {
                    self.start + (self.end - self.start) * f
                }
            })
            .collect()
    }
}

impl std::str::FromStr for Range {
    type Err = GlError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = |reason| GlError::Range {
            text: s.to_string(),
            reason,
        };
        let parts: Vec<&str> = s.split(':').collect();
        let num = |t: &str| {
            t.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| err("bounds must be finite numbers"))
        };
        match parts.as_slice() {
            [a] => {
                let a = num(a)?;
                Ok(Self {
                    start: a,
                    end: a,
                    count: 1,
                    log: false,
                })
            }
            [a, b, n] | [a, b, n, _] => {
                let log = match parts.get(3) {
                    None => false,
                    Some(&"log") => true,
                    Some(_) => return Err(err("the fourth field can only be \"log\"")),
                };
                let count = n
                    .trim()
                    .parse::<usize>()
                    .ok()
                    .filter(|&c| c >= 1)
                    .ok_or_else(|| err("the count must be an integer >= 1"))?;
                let (start, end) = (num(a)?, num(b)?);
                if log && !(start > 0.0 && end > 0.0) {
                    return Err(err("a log range needs bounds > 0"));
                }
                Ok(Self {
                    start,
                    end,
                    count,
                    log,
                })
            }
            _ => Err(err(
                "expected a value, start:end:count or start:end:count:log",
            )),
        }
    }
}
