//! What the control thread shares and reports: its phase, the status snapshot for the API,
//! the flags the watchdog, signals and API set, the running statistics and counters of the
//! summary, and how the run ended.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;

use serde::Serialize;

/// Supervisor phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Waiting for the reference to lock, drive at its initial amplitude.
    Starting,
    /// Closed loop, setpoint ramping to the first setpoint.
    SoftStart,
    /// Closed loop on the schedule.
    Running,
    /// Ramping the drive down.
    Stopping,
    /// Drive safe; the run is over.
    Safe,
    /// Waiting for a lost device to be reopened: the sample source (drive safe), or the
    /// drive output (its state unknown; samples still handled).
    Reconnecting,
}

impl Phase {
    /// Lower-case name used in the log.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Starting => "starting",
            Phase::SoftStart => "soft_start",
            Phase::Running => "running",
            Phase::Stopping => "stopping",
            Phase::Safe => "safe",
            Phase::Reconnecting => "reconnecting",
        }
    }
}

/// Latest state of the controller, for the API's `status`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Status {
    /// Supervisor phase name.
    pub phase: &'static str,
    /// Device time, in s.
    pub t_s: f64,
    /// Last measured Γ.
    pub gamma: f64,
    /// Setpoint in force.
    pub setpoint: f64,
    /// Drive amplitude, in V peak.
    pub drive_v: f64,
    /// PID mode.
    pub mode: &'static str,
    /// Cycles measured.
    pub cycles: u64,
    /// Samples lost.
    pub dropped_samples: u64,
    /// Records dropped.
    pub dropped_records: u64,
    /// Whether a video runs.
    pub video_active: bool,
    /// Reason of the last stop or fault.
    pub last_event: String,
    /// Why the recorder stopped writing, if it did (nothing more reaches the log).
    pub recorder_error: Option<String>,
    /// An operator setpoint or ramp has suspended the config's protocol (`ctl resume`
    /// hands it back).
    pub protocol_suspended: bool,
    /// PID updates.
    pub pid_updates: u64,
    /// Devices lost so far.
    pub outages: u64,
    /// Devices reopened after an outage.
    pub reconnects: u64,
}

/// Upper bounds of the control-latency histogram's buckets, in s (the last is +∞).
pub const LATENCY_BOUNDS_S: [f64; 10] =
    [0.001, 0.002, 0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.2];

/// The control latency (last sample of a cycle → drive command) as a histogram the control
/// thread adds to with relaxed atomics, for the live view's `/metrics`.
#[derive(Debug, Default)]
pub struct LatencyBuckets {
    /// Per bucket of [`LATENCY_BOUNDS_S`] (not cumulative), then above the last bound.
    pub counts: [AtomicU64; LATENCY_BOUNDS_S.len() + 1],
    /// Sum of the latencies, in ns.
    pub sum_ns: AtomicU64,
}

impl LatencyBuckets {
    /// Add one latency, in s.
    pub fn observe(&self, latency_s: f64) {
        let k = LATENCY_BOUNDS_S
            .iter()
            .position(|&b| latency_s <= b)
            .unwrap_or(LATENCY_BOUNDS_S.len());
        self.counts[k].fetch_add(1, Ordering::Relaxed);
        let ns = if latency_s.is_finite() && latency_s > 0.0 {
            (latency_s * 1e9) as u64
        } else {
            0
        };
        self.sum_ns.fetch_add(ns, Ordering::Relaxed);
    }
}

/// What the control thread shares with the watchdog, the API and the signal handler.
#[derive(Debug, Default)]
pub struct Shared {
    /// Published status (updated with `try_lock`).
    pub status: Mutex<Status>,
    /// Incremented by the control thread for every batch handled.
    pub heartbeat: AtomicU64,
    /// Set by a signal or the API: soft stop.
    pub stop_requested: AtomicBool,
    /// Set by a second SIGINT: drive safe at once.
    pub abort_requested: AtomicBool,
    /// Set by the watchdog: the drive was made safe behind the control thread's back; the
    /// controller must not drive again.
    pub watchdog_tripped: AtomicBool,
    /// Set by the control thread once the drive is safe and it no longer drives: the
    /// watchdog stops watching (the thread may then wait on a slow source to close).
    pub control_done: AtomicBool,
    /// Where the live view serves, once it does (the API's `status` reports it).
    pub live: std::sync::OnceLock<crate::live::LiveInfo>,
    /// Where `api.metrics` serves `/metrics`, once it does (the socket's `status` says it).
    pub metrics_url: std::sync::OnceLock<String>,
    /// The control latency, for `/metrics`.
    pub latency: LatencyBuckets,
    /// Bytes the recorder has written to the run's files (for `/metrics`).
    pub recorder_bytes: std::sync::Arc<AtomicU64>,
}

impl Shared {
    /// A copy of the latest status (the default before the first one).
    pub fn status_snapshot(&self) -> Status {
        self.status.lock().map(|s| s.clone()).unwrap_or_default()
    }
}

/// Running mean and variance (Welford).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Stats {
    /// Samples.
    pub n: u64,
    /// Mean.
    pub mean: f64,
    m2: f64,
    /// Largest |value − reference| seen through [`Stats::push_error`].
    pub max_abs_error: f64,
}

impl Stats {
    /// Add a value.
    pub fn push(&mut self, x: f64) {
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
    }
    /// Track the largest |error|.
    pub fn push_error(&mut self, e: f64) {
        self.max_abs_error = self.max_abs_error.max(e.abs());
    }
    /// Population standard deviation.
    pub fn std(&self) -> f64 {
        if self.n > 1 {
            (self.m2 / self.n as f64).sqrt()
        } else {
            0.0
        }
    }
}

/// The counters a run's summary reports.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Counters {
    /// Drive cycles measured.
    pub cycles: u64,
    /// Cycles rejected by the estimator.
    pub rejected_cycles: u64,
    /// PID updates.
    pub pid_updates: u64,
    /// Frames lost before reaching the control thread.
    pub dropped_samples: u64,
    /// Frames received.
    pub frames: u64,
    /// Camera pulses logged.
    pub triggers: u64,
    /// Videos completed or stopped.
    pub videos: u32,
    /// Event kinds, in order.
    pub events: Vec<String>,
    /// Losses of the sample source that the run waited out (`reconnecting` phases).
    pub outages: u64,
    /// Successful reopenings of the sample source.
    pub reconnects: u64,
    /// Time spent in `reconnecting`, in s (wall clock).
    pub outage_s: f64,
}

/// How a run ended, for the exit status (see `shakerd run --help`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// Its duration, its protocol's end or an operator's stop (API or signal) ended it, and
    /// the drive output was confirmed off at exit.
    Completed,
    /// A fault ended it (or an operator's abort); the drive output was confirmed off.
    Fault,
    /// The last attempt to turn the drive output off failed (or was never made): the drive
    /// may still be on. Check the rig.
    DriveUnknown,
}
