//! `shakerd`, the shaker control daemon: holds the dimensionless acceleration Γ of a
//! vibrated granular cell with a PID loop, supervises the drive, fires the camera and records
//! everything to MCAP files.
//!
//! ```text
//! shakerd run [--config FILE] [--duration S] [--out DIR] [--socket PATH] [--paced]
//!             [--open-loop VOLTS] [--name NAME] [--json]
//! shakerd check-config FILE
//! shakerd recover FILE [-o OUT]
//! shakerd ctl --socket PATH status|setpoint G|ramp G S|video-start S|video-stop|manual V|auto|resume|stop|abort
//! ```
//! Without `--config` the run uses the embedded `configs/sim.toml`: the in-process plant in
//! virtual time (deterministic for `run.seed`); `--paced` ties it to the wall clock and reads
//! it from a separate source thread through a ring, as a DAQ would be read. Logging:
//! `RUST_LOG` (default `warn`; `RUST_LOG=daemon=info` shows every supervisor event).
//!
//! One run writes `{out}/{name}_{NNN}.mcap` (see [`record::records`] for the topics, encodings and
//! schemas): metadata `config` (the TOML text) and `run`, attachment `config.toml`.
//!
//! - [`config`]: the TOML configuration, documented key by key.
//! - [`control`]: the control path: supervisor, PID, drive limiter, commands, per batch and
//!   cycle; with the per-cycle Γ estimator ([`control::gamma`]), the setpoint schedule
//!   ([`control::schedule`]) and the camera trigger scheduler ([`control::camera`]).
//! - [`rig`]: what the control thread commands: the in-process plant or the instruments of
//!   `[devices]`, each with the run around it.
//! - [`io`]: the I/O off the control thread: the sample source thread of a paced run, the
//!   drive output and trigger box on their own threads behind mailboxes, and the watchdog
//!   that makes the drive safe if the control thread stalls.
//! - [`record`]: what is recorded on which topic ([`record::records`]: encodings and
//!   schemas) and the MCAP recorder thread ([`record::recorder`]: durable, create-new files,
//!   fsync per flush).
//! - [`log`](mod@log): reading the logs: the one cut-tolerant, streaming reader, and
//!   `recover`.
//! - [`api`]: the control socket (JSON lines) and its client.
//! - [`runtime`]: `shakerd run`: wires the threads, signals and shutdown; the summary.
//! - [`replay`]: `shakerd replay`: a log's messages in order, and re-control.
//! - [`analyze`](mod@analyze): `shakerd analyze`: fluidization-time statistics of a log or CSV.
//! - [`tune`]: `shakerd tune`: relay autotuning of the Γ loop, and its verification.
#![warn(missing_docs)]

pub mod analyze;
pub mod api;
pub mod config;
pub mod control;
pub mod io;
pub mod live;
pub mod log;
pub mod record;
pub mod replay;
pub mod rig;
pub mod runtime;
pub mod serve;
pub mod tune;
