//! `shakerd`, the shaker control daemon: holds the dimensionless acceleration Γ of a
//! vibrated granular cell with a PID loop, supervises the drive, fires the camera and records
//! everything to MCAP files.
//!
//! - [`config`]: the TOML configuration, documented key by key.
//! - [`gamma`]: per-cycle Γ by synchronous demodulation against the phase reference.
//! - [`control`]: the control path: supervisor, PID, drive, camera, per batch and cycle.
//! - [`protocol`]: the setpoint schedule built from the config's protocol.
//! - [`camera`]: the camera trigger scheduler.
//! - [`records`]: what is recorded on which topic, and the encodings and schemas.
//! - [`recorder`]: the MCAP recorder thread and `recover`.
#![warn(missing_docs)]

pub mod camera;
pub mod config;
pub mod control;
pub mod gamma;
pub mod protocol;
pub mod recorder;
pub mod records;
