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
//! One run writes `{out}/{name}_{NNN}.mcap` (see [`records`] for the topics, encodings and
//! schemas): metadata `config` (the TOML text) and `run`, attachment `config.toml`.
//!
//! - [`config`]: the TOML configuration, documented key by key.
//! - [`gamma`]: per-cycle Γ by synchronous demodulation against the phase reference.
//! - [`control`]: the control path: supervisor, PID, drive, camera, per batch and cycle.
//! - [`drive`]: the instruments' drive output on its own thread, behind a mailbox.
//! - [`protocol`]: the setpoint schedule built from the config's protocol.
//! - [`camera`]: the camera trigger scheduler.
//! - [`records`]: what is recorded on which topic, and the encodings and schemas.
//! - [`recorder`]: the MCAP recorder thread (durable: create-new files, fsync per flush).
//! - [`log`](mod@log): reading the logs: the one cut-tolerant, streaming reader, and
//!   `recover`.
//! - [`trigger_thread`]: the trigger box's I/O on its own thread, behind a mailbox.
//! - [`watchdog`]: makes the drive safe if the control thread stalls.
//! - [`api`]: the control socket (JSON lines) and its client.
//! - [`runtime`]: `shakerd run`: threads, plant, signals, summary.
//! - [`replay`]: `shakerd replay`: a log's messages in order, and re-control.
//! - [`analyze`](mod@analyze): `shakerd analyze`: fluidization-time statistics of a log or CSV.
#![warn(missing_docs)]

pub mod analyze;
pub mod api;
pub mod camera;
pub mod config;
pub mod control;
pub mod drive;
pub mod gamma;
pub mod log;
pub mod protocol;
pub mod recorder;
pub mod records;
pub mod replay;
pub mod runtime;
pub mod trigger_thread;
pub mod watchdog;
