//! End-to-end tests of `shakerd` on the in-process simulated plant, in virtual time unless a
//! test needs signals (then the plant is paced to the wall clock for a few seconds).
//!
//! - `run`: convergence, protocols, triggers, determinism.
//! - `faults`: every supervisor path by fault injection on the plant.
//! - `log`: the MCAP files (Rust reader, Python reader), SIGTERM, SIGKILL and recover.
//! - `cli`: config errors and the command line.
//! - `live`: the live view, from a Foxglove client, headless Chromium and raw HTTP.
//! - `tune`: `shakerd tune`'s relay experiment against what the plant does with its gains.

mod cli;
mod exits;
mod faults;
mod live;
mod log;
mod run;
mod serve;
mod tune;
mod util;
