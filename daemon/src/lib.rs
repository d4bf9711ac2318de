//! `shakerd`, the shaker control daemon: holds the dimensionless acceleration Γ of a
//! vibrated granular cell with a PID loop, supervises the drive, fires the camera and records
//! everything to MCAP files.
//!
//! - [`config`]: the TOML configuration, documented key by key.
//! - [`gamma`]: per-cycle Γ by synchronous demodulation against the phase reference.
#![warn(missing_docs)]

pub mod config;
pub mod gamma;
