//! The summary of a run, as `shakerd run` prints it (`--json`: as is).

use serde::Serialize;

use crate::control::excursions::ExcursionReport;
use crate::control::relay::RelayReport;
use crate::control::Ending;
use crate::record::recorder::RecorderReport;
use crate::rig::devices::DevicesReport;
#[cfg(feature = "sim")]
use crate::rig::plant::StageReport;
use crate::runtime::realtime::RealtimeReport;

/// The run's summary (`--json` prints it as is).
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// How the run ended (the exit status follows from it).
    pub ending: Ending,
    /// The event kind of the fault that ended it, if one did (`drive_off` when only the
    /// last make-safe failed).
    pub ending_fault: Option<String>,
    /// Final setpoint.
    pub setpoint: f64,
    /// Mean Γ over the cycles of the `running` phase.
    pub gamma_mean: f64,
    /// Standard deviation of Γ over the same cycles.
    pub gamma_std: f64,
    /// `gamma_std / setpoint`, in %.
    pub gamma_std_percent: f64,
    /// Largest |setpoint − Γ| over the same cycles.
    pub max_abs_error: f64,
    /// Γ's excursions beyond 2 % of the setpoint, by side, and how fast they recovered.
    pub excursions: ExcursionReport,
    /// Cycles in the `running` phase.
    pub running_cycles: u64,
    /// All measured cycles.
    pub cycles: u64,
    /// Cycles the estimator rejected.
    pub rejected_cycles: u64,
    /// PID updates.
    pub pid_updates: u64,
    /// Transitions (fluid → absorbing and back) in the `running` phase, from the plant's
    /// ground truth with the plant's stage detection (simulation only; 0 without grains).
    pub transitions: u64,
    /// Stage analysis of the `running` phase (simulation only).
    #[cfg(feature = "sim")]
    pub stages: Option<StageReport>,
    /// Frames lost before the control thread (must be 0).
    pub dropped_samples: u64,
    /// Records dropped on the way to the recorder (must be 0).
    pub dropped_records: u64,
    /// Frames received.
    pub frames: u64,
    /// Camera triggers logged.
    pub triggers: u64,
    /// Videos.
    pub videos: u32,
    /// Event kinds in order.
    pub events: Vec<String>,
    /// Latency from a cycle's last sample to its drive command, median, in s.
    pub latency_p50_s: Option<f64>,
    /// The same, 99th percentile, in s.
    pub latency_p99_s: Option<f64>,
    /// Host part of the latency (batch arrival to drive command), median, in s. The rest is
    /// the samples that follow the cycle's last one in its batch.
    pub host_latency_p50_s: Option<f64>,
    /// The same, 99th percentile, in s.
    pub host_latency_p99_s: Option<f64>,
    /// Device time covered, in s.
    pub device_s: f64,
    /// Wall time, in s.
    pub wall_s: f64,
    /// CPU time of the whole process (all threads), in s.
    pub cpu_s: f64,
    /// Whether the plant was paced to the wall clock.
    pub paced: bool,
    /// What the control thread got of `[realtime]`: `SCHED_FIFO`, locked memory, or why
    /// not.
    pub realtime: RealtimeReport,
    /// The simulated plant's drive amplitude (V peak at the amplifier input) two drive
    /// periods after the daemon let go of it: what the last make-safe did to the world
    /// (simulation only; `None` on instruments, or if the plant could not be advanced).
    pub plant_drive_after_exit_v: Option<f64>,
    /// Whether the loop was open (constant drive).
    pub open_loop: bool,
    /// The relay experiment of `shakerd tune`, if the run was one.
    pub relay: Option<RelayReport>,
    /// Sample rate, in Hz.
    pub sample_rate_hz: f64,
    /// What the recorder wrote.
    pub recorder: RecorderReport,
    /// What the drivers counted (runs on `[devices]` only).
    pub devices: Option<DevicesReport>,
    /// If the watchdog tripped: `ok`, or why its make-safe failed.
    pub watchdog_make_safe: Option<String>,
    /// Losses of the DAQ or the generator that the run waited out in `reconnecting`
    /// (`[devices.reconnect]`).
    pub outages: u64,
    /// Successful reconnections (DAQ or generator).
    pub reconnects: u64,
    /// Time spent in `reconnecting`, in s (wall clock).
    pub outage_s: f64,
}

/// CPU time (user + system) of this process so far, in s (Linux; 0 elsewhere).
pub fn process_cpu_s() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let Some(rest) = stat.rsplit_once(')').map(|r| r.1) else {
        return 0.0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // Clock ticks are 100 Hz on Linux in practice (sysconf(_SC_CLK_TCK)).
    (ticks(11) + ticks(12)) / 100.0
}
