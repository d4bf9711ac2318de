//! `[run]`: the seed, length and output directory of a run.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// `[run]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Seed of the simulated plant's random numbers. Default 1.
    pub seed: u64,
    /// Device time at which the run begins its soft stop, in s; `0` = only when the protocol
    /// ends or a signal arrives. `--duration` overrides it. Default 60 s.
    pub duration_s: f64,
    /// Directory the MCAP files go to; `--out` overrides it. Default `"runs"`.
    pub out_dir: PathBuf,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            seed: 1,
            duration_s: 60.0,
            out_dir: PathBuf::from("runs"),
        }
    }
}
