//! The control thread's work: per batch of the stream, per Γ measurement (a drive cycle of
//! raw samples, or a lock-in reading), the supervisor, the PID and the drive; the camera;
//! the records for the recorder. The Γ source ([`source`]) is the DAQ's samples through the
//! per-cycle demodulation or the lock-in amplifier's R, whichever the stream is.
//!
//! [`Controller::on_batch`] is the whole control path. It calls only the devices (through
//! [`Rig`]) and lock-free rings; it never waits on disk, network or a lock held by a slow
//! task (the status snapshot is published with `try_lock`, skipped when contended).
//!
//! # Supervisor phases
//! 1. `starting`: the drive at `supervisor.initial_amplitude_v`, PID in manual, until the
//!    reference gives three valid cycles.
//! 2. `soft_start`: PID in automatic; the setpoint ramps from the measured Γ to the
//!    schedule's first setpoint at `supervisor.soft_start_rate_per_s`, until Γ is within 1 %
//!    of it.
//! 3. `running`: the schedule (protocol or operator) sets the setpoint; videos run.
//! 4. `stopping`: PID in manual; the drive ramps down at `supervisor.soft_stop_rate_v_per_s`.
//! 5. `safe`: the drive in its safe state; the run ends.
//! 6. `reconnecting` (only with `[devices.reconnect] enabled`): the sample source was lost
//!    and the drive made safe ([`Controller::begin_outage`]), or the drive output failed
//!    and could not be switched off (samples go on being handled and recorded, without
//!    driving); the run waits for the device to be reopened, then starts again from
//!    `starting` ([`Controller::reconnected`], [`Controller::drive_reconnected`]) or ends
//!    ([`Controller::reconnect_gave_up`]).
//!
//! Faults: Γ above `limits.gamma_abort`, an implausible Γ or a lock-in overload go to `safe`
//! at once (abort); a flat acceleration, a lost reference (a lock-in unlock once locked),
//! lost samples, an open loop or an operator stop go to `stopping`. Every transition is an
//! [`Event`] with its reason.
//!
//! # Files
//! This file holds the [`Controller`] and its per-batch and per-cycle path; `supervisor.rs`
//! the moves between phases and the per-batch checks; `outage.rs` losing a device and
//! getting it back; `operator.rs` the operator's commands; `status.rs` what is shared and
//! reported; `command.rs` the command vocabulary, its bounds and queue; `limiter.rs` the one
//! drive limiter; [`source`] the Γ sources, [`gamma`], [`schedule`] and [`camera`] the
//! estimator, the setpoint schedule and the trigger scheduler.

pub mod camera;
mod command;
pub mod excursions;
pub mod gamma;
mod latency;
mod limiter;
mod operator;
mod outage;
pub mod relay;
pub mod schedule;
pub mod source;
mod status;
mod supervisor;

use outage::Outage;

pub use command::{Command, CommandQueue, CommandReply, Queued};
pub use latency::LatencyHistogram;
pub use limiter::DriveLimiter;
pub use status::{
    Counters, Ending, LatencyBuckets, Phase, Shared, Stats, Status, LATENCY_BOUNDS_S,
};

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;

use drivers::{DriveOutput, SampleBatch, StreamInfo};
use pid::{Gains, Mode, Pid};

use crate::config::Config;
use crate::control::camera::{CameraScheduler, VideoOutcome};
use crate::control::gamma::CycleMeasurement;
use crate::control::relay::{RelayReport, RelaySettings, RelayStep, RelayTest};
use crate::control::schedule::Schedule;
use crate::control::source::{GammaSource, Measured, SourceFault};
use crate::record::recorder::RecorderSink;
use crate::record::records::{CycleState, Event, Record, Severity, TriggerRecord, TruthRecord};
use crate::rig::{Rig, RunningSoFar};

/// Valid cycles needed before the loop closes.
const LOCK_CYCLES: u32 = 3;

/// The soft start ends when Γ is within this fraction of the first setpoint.
const SETTLED_FRACTION: f64 = 0.01;

/// Where a protocol or operator schedule started.
#[derive(Debug, Clone)]
struct ActiveSchedule {
    schedule: Schedule,
    t0_s: f64,
}

/// The control path's state.
pub struct Controller {
    cfg: Config,
    dt: f64,
    /// Where Γ comes from: the DAQ's samples or the lock-in's readings.
    source: Box<dyn GammaSource>,
    /// What the source made of the batch in hand (reused).
    measured: Vec<Measured>,
    pid: Pid,
    gains: Gains,
    phase: Phase,
    drive_v: f64,
    last_cmd_t_s: f64,
    setpoint: f64,
    soft_start_from: (f64, f64),
    protocol: Schedule,
    schedule: Option<ActiveSchedule>,
    protocol_t0: Option<f64>,
    batch_end_s: f64,
    next_index: Option<u64>,
    stop_t_s: Option<f64>,
    lock_cycles: u32,
    acc_n: u32,
    acc_gamma: f64,
    acc_dt: f64,
    flat_cycles: u32,
    open_loop_since: Option<f64>,
    last_cycle_end_s: f64,
    t_now_s: f64,
    last_gamma: f64,
    last_output: pid::Output,
    camera: CameraScheduler,
    truth_buf: Vec<TruthRecord>,
    manual_hold: Option<f64>,
    open_loop_drive: Option<f64>,
    /// `shakerd tune`'s relay experiment, if this run is one.
    relay: Option<RelayTest>,
    duration_s: f64,
    soft_start_target: f64,
    resume_from_s: Option<f64>,
    outage: Option<Outage>,
    drive_failed: bool,
    last_safe_ok: bool,
    /// Device time the soft start began (for `supervisor.soft_start_timeout_s`).
    soft_start_began_s: f64,
    /// The kind of the first fault that ended (or began ending) the run since the last
    /// (re)start; `None` while nothing but a normal stop ended it.
    end_fault: Option<&'static str>,
    /// The result of the last make-safe at exit ([`Controller::drive_off_at_exit`]).
    final_off: Option<Result<(), String>>,
    /// The recorder reported a write failure: events go to stderr directly.
    recorder_failed: bool,
    /// Its message, for the status.
    recorder_error: Option<String>,
    /// The last event logged (kind, severity, message), for command replies.
    last_event: Option<(&'static str, Severity, String)>,
    /// Device time at which an operator setpoint suspended the protocol.
    suspended_at_s: Option<f64>,
    /// Device time at which the ramp back to a resumed protocol ends (the protocol takes
    /// over then).
    resume_at_s: Option<f64>,
    /// Γ statistics in the `running` phase.
    pub running_stats: Stats,
    /// Γ's excursions from the setpoint in the `running` phase (not while the relay drives).
    pub excursions: excursions::Excursions,
    /// Latency from the last sample of a cycle to its drive command.
    pub latency: LatencyHistogram,
    /// The host part of it: from the batch's arrival to the drive command.
    pub host_latency: LatencyHistogram,
    /// Counters for the summary.
    pub counters: Counters,
    /// The shared state.
    pub shared: Arc<Shared>,
    /// Fault injection ([`Controller::inject_stall`]): at this device time, stall this
    /// long, once.
    stall: Option<(f64, std::time::Duration)>,
}

/// Errors that end the control thread (device failures are faults handled inside).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ControlError {
    /// The stream has no acceleration or no phase-reference channel (or is a lock-in's
    /// without its configuration).
    #[error("the sample stream has no {0} channel")]
    MissingChannel(&'static str),
    /// The PID refused its gains.
    #[error("PID: {0}")]
    Pid(#[from] pid::PidError),
}

fn limited_name(l: pid::Limit) -> &'static str {
    match l {
        pid::Limit::None => "none",
        pid::Limit::Low => "min",
        pid::Limit::High => "max",
        pid::Limit::Slew => "slew",
    }
}

fn mode_name(m: Mode) -> &'static str {
    match m {
        Mode::Manual => "manual",
        Mode::Automatic => "automatic",
    }
}

impl Controller {
    /// A controller for `stream`. `duration_s` (0 = none) ends the run on the device clock;
    /// `open_loop_drive`, if set, replaces the closed loop by that constant drive (in V)
    /// once the soft start is done, for comparisons.
    pub fn new(
        cfg: &Config,
        stream: &StreamInfo,
        duration_s: f64,
        open_loop_drive: Option<f64>,
        shared: Arc<Shared>,
    ) -> Result<Controller, ControlError> {
        let source = source::for_stream(cfg, stream).map_err(ControlError::MissingChannel)?;
        let gains = cfg.gains();
        let mut pid = Pid::new(gains)?;
        pid.set_mode(Mode::Manual);
        pid.reset(cfg.supervisor.initial_amplitude_v)?;
        let protocol = Schedule::from_config(&cfg.protocol, cfg.control.setpoint);
        let initial_setpoint = protocol.initial();
        Ok(Controller {
            dt: 1.0 / stream.sample_rate_hz,
            source,
            measured: Vec::with_capacity(64),
            pid,
            gains,
            phase: Phase::Starting,
            drive_v: 0.0,
            last_cmd_t_s: 0.0,
            setpoint: protocol.initial(),
            soft_start_from: (0.0, 0.0),
            protocol,
            schedule: None,
            protocol_t0: None,
            batch_end_s: 0.0,
            next_index: None,
            stop_t_s: None,
            lock_cycles: 0,
            acc_n: 0,
            acc_gamma: 0.0,
            acc_dt: 0.0,
            flat_cycles: 0,
            open_loop_since: None,
            last_cycle_end_s: 0.0,
            t_now_s: 0.0,
            last_gamma: 0.0,
            last_output: pid::Output {
                value: 0.0,
                terms: pid::Terms {
                    p: 0.0,
                    i: 0.0,
                    d: 0.0,
                },
                limit: pid::Limit::None,
                unlimited: 0.0,
            },
            camera: CameraScheduler::new(&cfg.camera, &cfg.protocol.video),
            truth_buf: Vec::with_capacity(1024),
            manual_hold: None,
            open_loop_drive,
            relay: None,
            duration_s,
            soft_start_target: initial_setpoint,
            resume_from_s: None,
            outage: None,
            drive_failed: false,
            last_safe_ok: true,
            soft_start_began_s: 0.0,
            end_fault: None,
            final_off: None,
            recorder_failed: false,
            recorder_error: None,
            last_event: None,
            suspended_at_s: None,
            resume_at_s: None,
            running_stats: Stats::default(),
            excursions: excursions::Excursions::default(),
            latency: LatencyHistogram::default(),
            host_latency: LatencyHistogram::default(),
            counters: Counters::default(),
            shared,
            stall: None,
            cfg: cfg.clone(),
        })
    }

    /// Fault injection for the system tests: stall the control thread once, at device time
    /// `at_s`, for `dur` of wall time, as a wedged call would (no heartbeat meanwhile).
    pub fn inject_stall(&mut self, at_s: f64, dur: std::time::Duration) {
        self.stall = Some((at_s, dur));
    }

    /// Make this run `shakerd tune`'s relay experiment ([`relay`]): it starts with the
    /// running phase and soft-stops the run when it is over.
    pub fn set_relay(&mut self, settings: RelaySettings) {
        self.relay = Some(RelayTest::new(settings));
    }

    /// The relay experiment's result, once it is over.
    pub fn relay_report(&self) -> Option<&RelayReport> {
        self.relay.as_ref().and_then(RelayTest::report)
    }

    /// What the Γ source is: `"daq"` or `"lockin"`.
    pub fn gamma_source(&self) -> &'static str {
        self.source.kind()
    }

    /// The supervisor phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The drive amplitude last applied, in V peak.
    pub fn drive_v(&self) -> f64 {
        self.drive_v
    }

    /// Device time reached, in s.
    pub fn time_s(&self) -> f64 {
        self.t_now_s
    }

    /// The setpoint in force.
    pub fn setpoint(&self) -> f64 {
        self.setpoint
    }

    /// Device-time span of the `running` phase so far: from its start to the stop (or now).
    pub fn running_so_far(&self) -> RunningSoFar {
        RunningSoFar {
            start_s: self.protocol_t0,
            end_s: self.stop_t_s.unwrap_or(self.t_now_s),
            stopped: self.stop_t_s.is_some(),
        }
    }

    /// Whether the run is over (drive safe).
    pub fn finished(&self) -> bool {
        self.phase == Phase::Safe
    }

    /// Put the drive at its initial amplitude; call once before the first batch.
    pub fn start<R: Rig>(&mut self, rig: &mut R, sink: &mut RecorderSink) {
        let v = self.cfg.supervisor.initial_amplitude_v;
        self.event(
            sink,
            "start",
            Severity::Info,
            format!("drive to {v} V, waiting for the reference"),
        );
        if self.apply(rig, sink, v, true).is_ok() {
            self.last_cmd_t_s = 0.0;
        }
    }

    /// Log an event about the host the run found (what became of `[realtime]`), as the
    /// control path logs its own: in the log, the summary's events and, through the
    /// recorder, on stderr.
    pub fn host_event(
        &mut self,
        sink: &mut RecorderSink,
        kind: &'static str,
        severity: Severity,
        message: String,
    ) {
        self.event(sink, kind, severity, message);
    }

    fn event(
        &mut self,
        sink: &mut RecorderSink,
        kind: &'static str,
        severity: Severity,
        message: String,
    ) {
        // Logged to tracing by the recorder thread: stderr may block, the control path may
        // not. Once the recorder has failed, nothing else would say it: log it here.
        if self.recorder_failed {
            match severity {
                Severity::Info => tracing::info!(t_s = self.t_now_s, kind, "{message}"),
                Severity::Warning => tracing::warn!(t_s = self.t_now_s, kind, "{message}"),
                Severity::Fault => tracing::error!(t_s = self.t_now_s, kind, "{message}"),
            }
        }
        self.counters.events.push(kind.to_string());
        self.last_event = Some((kind, severity, message.clone()));
        if let Ok(mut s) = self.shared.status.try_lock() {
            s.last_event = format!("{kind}: {message}");
        }
        sink.push(Record::Event(Event {
            t_s: self.t_now_s,
            kind,
            severity,
            message,
            gamma: self.last_gamma,
            drive_v: self.drive_v,
        }));
    }

    /// Command `volts` (clamped to the amplitude limit; slew-limited unless `unlimited`).
    /// A device error is a fault: the drive is made safe.
    fn apply<R: Rig>(
        &mut self,
        rig: &mut R,
        sink: &mut RecorderSink,
        volts: f64,
        unlimited: bool,
    ) -> Result<f64, ()> {
        if self.shared.watchdog_tripped.load(Ordering::Acquire) {
            if self.phase != Phase::Safe {
                self.phase = Phase::Safe;
                self.drive_v = 0.0;
                self.end_fault.get_or_insert("watchdog_tripped");
                self.event(
                    sink,
                    "watchdog_tripped",
                    Severity::Fault,
                    "the watchdog made the drive safe; the control thread stops driving".into(),
                );
            }
            return Err(());
        }
        let limiter = DriveLimiter::new(&self.cfg.limits);
        let v = if unlimited {
            limiter.ceiling(volts)
        } else {
            limiter.limit(volts, self.drive_v, self.t_now_s - self.last_cmd_t_s)
        };
        match rig.drive().set_amplitude(v) {
            Ok(()) => {
                self.drive_v = v;
                self.last_cmd_t_s = self.t_now_s;
                Ok(v)
            }
            Err(e) => {
                let msg = format!(
                    "drive output failed ({}): {e}; making it safe",
                    drivers::Error::kind(&e)
                );
                self.drive_failed = true;
                self.make_safe(rig, sink, "drive_error", msg);
                if !self.last_safe_ok {
                    self.begin_drive_outage(rig, sink);
                }
                Err(())
            }
        }
    }

    /// Handle one batch of frames. `received` is when it reached the host.
    pub fn on_batch<R: Rig>(
        &mut self,
        batch: &SampleBatch,
        received: Instant,
        rig: &mut R,
        sink: &mut RecorderSink,
    ) {
        if let Some((_, dur)) = self.stall.take_if(|(at_s, _)| self.t_now_s >= *at_s) {
            tracing::warn!(
                "{}: the control thread stalls for {:.1} s",
                crate::runtime::INJECT_STALL_ENV,
                dur.as_secs_f64()
            );
            std::thread::sleep(dur);
        }
        self.shared.heartbeat.fetch_add(1, Ordering::Relaxed);
        self.check_recorder(sink);
        let frames = batch.frames();
        let end_index = batch.first_index + frames as u64;
        let gap = self
            .next_index
            .map_or(0, |n| batch.first_index.saturating_sub(n));
        let lost = gap.max(batch.lost_before);
        self.next_index = Some(end_index);
        if lost > 0 {
            self.counters.dropped_samples += lost;
            self.source.reset();
            let msg = format!("{lost} frames lost before index {}", batch.first_index);
            self.event(sink, "samples_lost", Severity::Warning, msg);
        }
        self.counters.frames += frames as u64;

        let mut measured = std::mem::take(&mut self.measured);
        measured.clear();
        // Independent of the estimator (which may reject the cycles of a bad signal).
        if let Some(peak_v) = self.source.measure(batch, &mut measured) {
            let peak_g = f64::from(peak_v) / self.cfg.sensor.accel_sensitivity_v_per_g;
            if (peak_g > self.cfg.limits.accel_peak_max_g || !peak_g.is_finite())
                && self.phase != Phase::Safe
            {
                let msg = format!(
                    "raw acceleration peak {peak_g:.3} g above limits.accel_peak_max_g = {} g",
                    self.cfg.limits.accel_peak_max_g
                );
                self.make_safe(rig, sink, "abort_accel_peak", msg);
            }
        }
        for m in measured.drain(..) {
            match m {
                Measured::Cycle(m) => {
                    self.t_now_s = m.end_s;
                    self.on_cycle(&m, end_index, received, rig, sink);
                }
                Measured::Fault(f) => {
                    self.t_now_s = f.t_s;
                    self.on_source_fault(f, rig, sink);
                }
            }
        }
        self.measured = measured;
        self.source.record(batch, self.dt, sink);
        let prev_end = self.batch_end_s;
        self.batch_end_s = end_index as f64 * self.dt;
        self.t_now_s = self.batch_end_s;
        // The soft stop steps once per cycle; a batch without cycles (reference lost) steps
        // it here.
        if self.phase == Phase::Stopping && self.last_cmd_t_s <= prev_end {
            let dt = (self.t_now_s - self.last_cmd_t_s).max(0.0);
            self.ramp_down(rig, sink, dt);
        }
        self.batch_checks(sink);
        self.collect_truth(rig, sink, false);
        self.poll_camera(rig, sink);
        self.publish_status(sink);
    }

    /// Record the plant's ground truth produced so far (with `wait`, the last of the run:
    /// also what a busy plant still holds).
    pub(crate) fn collect_truth<R: Rig>(
        &mut self,
        rig: &mut R,
        sink: &mut RecorderSink,
        wait: bool,
    ) {
        self.truth_buf.clear();
        let running = self.running_so_far();
        rig.drain_truth(&mut self.truth_buf, running, wait);
        for &t in &self.truth_buf {
            sink.push(Record::Truth(t));
        }
    }

    fn poll_camera<R: Rig>(&mut self, rig: &mut R, sink: &mut RecorderSink) {
        if self.phase == Phase::Running && self.schedule.is_none() {
            if let Some(t0) = self.protocol_t0 {
                if let Some(d) = self.camera.due_window(self.t_now_s - t0) {
                    self.start_video(rig, sink, d);
                }
            }
        }
        let mut logged = 0u64;
        let res = self
            .camera
            .poll(self.t_now_s, rig.trigger(), |r: TriggerRecord| {
                sink.push(Record::Trigger(r));
                logged += 1;
            });
        self.counters.triggers += logged;
        self.camera_outcome(sink, res, "polling the trigger box failed");
    }

    fn publish_status(&mut self, sink: &RecorderSink) {
        if let Ok(mut s) = self.shared.status.try_lock() {
            s.phase = self.phase.name();
            s.t_s = self.t_now_s;
            s.gamma = self.last_gamma;
            s.setpoint = self.setpoint;
            s.drive_v = self.drive_v;
            s.mode = mode_name(self.pid.mode());
            s.cycles = self.counters.cycles;
            s.dropped_samples = self.counters.dropped_samples;
            s.dropped_records = sink.dropped();
            s.video_active = self.camera.active().is_some();
            s.protocol_suspended = self.suspended_at_s.is_some();
            s.recorder_error.clone_from(&self.recorder_error);
            s.pid_updates = self.counters.pid_updates;
            s.outages = self.counters.outages;
            s.reconnects = self.counters.reconnects;
        }
    }

    fn current_setpoint(&self, t: f64) -> f64 {
        match self.phase {
            Phase::SoftStart => {
                let (from, t0) = self.soft_start_from;
                let target = self.soft_start_target;
                let rate = self.cfg.supervisor.soft_start_rate_per_s;
                let dir = (target - from).signum();
                let v = from + dir * rate * (t - t0);
                if dir >= 0.0 {
                    v.min(target)
                } else {
                    v.max(target)
                }
            }
            Phase::Running => {
                if let Some(s) = &self.schedule {
                    s.schedule.at(t - s.t0_s).unwrap_or(self.setpoint)
                } else if let Some(t0) = self.protocol_t0 {
                    self.protocol.at(t - t0).unwrap_or(self.setpoint)
                } else {
                    self.setpoint
                }
            }
            _ => self.setpoint,
        }
    }

    fn on_cycle<R: Rig>(
        &mut self,
        m: &CycleMeasurement,
        end_index: u64,
        received: Instant,
        rig: &mut R,
        sink: &mut RecorderSink,
    ) {
        self.counters.cycles += 1;
        self.counters.rejected_cycles = self.source.rejected();
        self.last_gamma = m.gamma;
        self.last_cycle_end_s = m.end_s;
        let s = self.cfg.supervisor.clone();
        let mut pid_update = false;
        let mut latency = 0.0;

        // Faults that abort whatever the phase.
        if self.phase != Phase::Safe {
            if !m.gamma.is_finite() || m.gamma > s.gamma_implausible {
                let msg = format!(
                    "implausible Γ = {:.3} (limit {}); sensor or wiring fault",
                    m.gamma, s.gamma_implausible
                );
                self.make_safe(rig, sink, "sensor_implausible", msg);
            } else if m.gamma > self.cfg.limits.gamma_abort {
                let msg = format!(
                    "Γ = {:.3} above the abort limit {}",
                    m.gamma, self.cfg.limits.gamma_abort
                );
                self.make_safe(rig, sink, "abort_gamma", msg);
            }
        }
        let driving = matches!(
            self.phase,
            Phase::Starting | Phase::SoftStart | Phase::Running
        );
        if driving && self.drive_v > s.min_drive_for_checks_v && m.accel_pp_v < s.flat_accel_v {
            self.flat_cycles += 1;
            if self.flat_cycles >= s.flat_cycles {
                let msg = format!(
                    "acceleration flat ({:.2e} V peak-to-peak) for {} cycles at {:.3} V drive",
                    m.accel_pp_v, self.flat_cycles, self.drive_v
                );
                self.soft_stop(sink, "sensor_flat", Severity::Fault, msg);
            }
        } else {
            self.flat_cycles = 0;
        }

        match self.phase {
            Phase::Starting => {
                self.lock_cycles += 1;
                if self.lock_cycles >= LOCK_CYCLES {
                    self.phase = Phase::SoftStart;
                    self.soft_start_began_s = m.end_s;
                    self.soft_start_from = (m.gamma, m.end_s);
                    let _ = self.pid.reset(self.drive_v);
                    self.pid.set_mode(Mode::Automatic);
                    let msg = format!(
                        "reference locked at Γ = {:.3}; ramping to {}",
                        m.gamma, self.soft_start_target
                    );
                    self.event(sink, "soft_start", Severity::Info, msg);
                }
            }
            Phase::SoftStart if m.end_s - self.soft_start_began_s > s.soft_start_timeout_s => {
                let msg = format!(
                    "soft start not settled after {:.1} s (supervisor.soft_start_timeout_s = \
                     {}): Γ = {:.4} against {} (±{} %)",
                    m.end_s - self.soft_start_began_s,
                    s.soft_start_timeout_s,
                    m.gamma,
                    self.soft_start_target,
                    100.0 * SETTLED_FRACTION
                );
                self.soft_stop(sink, "soft_start_timeout", Severity::Fault, msg);
            }
            Phase::SoftStart | Phase::Running => {
                self.setpoint = self.current_setpoint(m.end_s);
                let target = self.soft_start_target;
                if self.phase == Phase::SoftStart
                    && (self.setpoint - target).abs() < 1e-12
                    && (m.gamma - target).abs() <= SETTLED_FRACTION * target
                {
                    self.phase = Phase::Running;
                    let msg = match (self.resume_from_s.take(), self.protocol_t0) {
                        (Some(lost_s), Some(t0)) => {
                            // The schedule's clock stood still from the loss to now.
                            let pause = (m.end_s - lost_s).max(0.0);
                            self.protocol_t0 = Some(t0 + pause);
                            if let Some(s) = &mut self.schedule {
                                s.t0_s += pause;
                            }
                            for t in [&mut self.suspended_at_s, &mut self.resume_at_s]
                                .into_iter()
                                .flatten()
                            {
                                *t += pause;
                            }
                            format!(
                                "setpoint {} reached by the ramp; the schedule resumes \
                                 (paused {pause:.3} s by the outage)",
                                self.setpoint
                            )
                        }
                        _ => {
                            self.protocol_t0 = Some(m.end_s);
                            format!(
                                "setpoint {} reached by the ramp; protocol starts",
                                self.setpoint
                            )
                        }
                    };
                    self.event(sink, "running", Severity::Info, msg);
                }
                self.acc_n += 1;
                self.acc_gamma += m.gamma;
                self.acc_dt += m.end_s - m.start_s;
                if self.acc_n >= self.cfg.control.cycles_per_update {
                    let g = self.acc_gamma / f64::from(self.acc_n);
                    let dt = self.acc_dt;
                    self.acc_n = 0;
                    self.acc_gamma = 0.0;
                    self.acc_dt = 0.0;
                    let target = if let Some(v) = self.manual_hold {
                        Some(v)
                    } else if let (Some(v), Phase::Running) = (self.open_loop_drive, self.phase) {
                        Some(v)
                    } else {
                        self.relay_step(m.end_s, g, sink)
                    };
                    let cmd = match target {
                        Some(v) => Some(v),
                        None => match self.pid.update(self.setpoint, g, dt) {
                            Ok(o) => {
                                self.last_output = o;
                                Some(o.value)
                            }
                            Err(e) => {
                                self.soft_stop(
                                    sink,
                                    "pid_error",
                                    Severity::Fault,
                                    format!("PID refused its input: {e}"),
                                );
                                None
                            }
                        },
                    };
                    if let Some(v) = cmd {
                        if let Ok(applied) = self.apply(rig, sink, v, false) {
                            if let Some(r) = &mut self.relay {
                                r.applied(applied);
                            }
                            if self.pid.mode() == Mode::Automatic {
                                let _ = self.pid.track(applied);
                            } else {
                                let _ = self.pid.set_manual_output(applied);
                            }
                            pid_update = true;
                            self.counters.pid_updates += 1;
                            let host = received.elapsed().as_secs_f64();
                            latency =
                                end_index.saturating_sub(m.closing_index) as f64 * self.dt + host;
                            self.latency.push(latency);
                            self.host_latency.push(host);
                            self.shared.latency.observe(latency);
                        }
                    }
                }
                // Open loop: drive at its limit, Γ far below the setpoint.
                let at_limit = self.drive_v >= self.cfg.limits.amplitude_max_v * (1.0 - 1e-9);
                if at_limit
                    && m.gamma < s.open_loop_fraction * self.setpoint
                    && self.phase != Phase::Safe
                {
                    let since = *self.open_loop_since.get_or_insert(m.end_s);
                    if m.end_s - since >= s.open_loop_time_s {
                        let msg = format!(
                            "drive at its limit {} V for {:.2} s while Γ = {:.3} < {} × setpoint {}",
                            self.cfg.limits.amplitude_max_v, m.end_s - since, m.gamma, s.open_loop_fraction, self.setpoint
                        );
                        self.soft_stop(sink, "open_loop", Severity::Fault, msg);
                    }
                } else {
                    self.open_loop_since = None;
                }
                if self.phase == Phase::Running && self.manual_hold.is_none() {
                    self.running_stats.push(m.gamma);
                    self.running_stats.push_error(self.setpoint - m.gamma);
                    if !self.relay.as_ref().is_some_and(RelayTest::relaying) {
                        self.excursions.push(m.end_s, m.gamma, self.setpoint);
                    }
                }
            }
            Phase::Stopping => {
                let dt = (m.end_s - self.last_cmd_t_s).max(0.0);
                self.ramp_down(rig, sink, dt);
            }
            Phase::Safe | Phase::Reconnecting => {}
        }

        let o = self.last_output;
        sink.push(Record::Cycle(CycleState {
            t_s: m.end_s,
            cycle: m.index,
            gamma: m.gamma,
            setpoint: self.setpoint,
            error: self.setpoint - m.gamma,
            drive_v: self.drive_v,
            pid_output_v: o.value,
            p: o.terms.p,
            i: o.terms.i,
            d: o.terms.d,
            pid_update,
            mode: if self.open_loop_drive.is_some() && self.phase == Phase::Running {
                "open_loop"
            } else if self.relay.as_ref().is_some_and(RelayTest::relaying) {
                "relay"
            } else {
                mode_name(self.pid.mode())
            },
            limited: limited_name(o.limit),
            phase: self.phase.name(),
            frequency_hz: m.frequency_hz,
            phase_rad: m.phase_rad,
            amplitude_v: m.amplitude_v,
            accel_pp_v: m.accel_pp_v,
            latency_s: latency,
        }));
    }

    /// The relay experiment's drive at an update of the running phase (`None`: the PID
    /// drives), with its events: the relay's start puts the PID in manual (it follows the
    /// relay's drive, so its return is bumpless), its end hands back and soft-stops the run.
    fn relay_step(&mut self, t_s: f64, gamma: f64, sink: &mut RecorderSink) -> Option<f64> {
        if self.phase != Phase::Running {
            return None;
        }
        let step = self
            .relay
            .as_mut()?
            .step(t_s, gamma, self.setpoint, self.drive_v);
        match step {
            RelayStep::Pid => None,
            RelayStep::Drive(v) => Some(v),
            RelayStep::Started {
                drive_v,
                bias_v,
                amplitude_v,
                hysteresis,
            } => {
                self.pid.set_mode(Mode::Manual);
                let msg = format!(
                    "relay experiment: drive {bias_v:.4} ± {amplitude_v:.4} V on the sign of \
                     the error, hysteresis {hysteresis:.2e} in Γ"
                );
                self.event(sink, "relay_start", Severity::Info, msg);
                Some(drive_v)
            }
            RelayStep::Restarted(why) => {
                let _ = self.pid.set_manual_output(self.drive_v);
                self.pid.set_mode(Mode::Automatic);
                self.event(sink, "relay_restart", Severity::Warning, why);
                None
            }
            RelayStep::Finished => {
                let _ = self.pid.set_manual_output(self.drive_v);
                self.pid.set_mode(Mode::Automatic);
                let (severity, msg) = match self.relay_report() {
                    Some(RelayReport { cycle: Some(c), .. }) => (
                        Severity::Info,
                        format!(
                            "limit cycle over {} periods: Tu = {:.4} s, Γ ± {:.4}, Ku = {:.3} V",
                            c.periods, c.period_s, c.amplitude, c.ultimate_gain_v
                        ),
                    ),
                    Some(RelayReport { error: Some(e), .. }) => {
                        (Severity::Warning, format!("no limit cycle: {e}"))
                    }
                    _ => (Severity::Warning, "no limit cycle".to_string()),
                };
                self.soft_stop(sink, "relay_end", severity, msg);
                None
            }
        }
    }

    /// A reading the Γ source's instrument flagged (the lock-in): an overload makes the
    /// drive safe at once (Γ may be far above what R says); an unlock before the loop has
    /// locked is the wait for the reference (the reading is no valid Γ; the reference
    /// timeout bounds the wait), and once locked a fault that soft-stops the run, as a lost
    /// reference does. Both are in the log's `/lockin` either way.
    fn on_source_fault<R: Rig>(&mut self, f: SourceFault, rig: &mut R, sink: &mut RecorderSink) {
        self.counters.rejected_cycles = self.source.rejected();
        match (f.fault, self.phase) {
            (_, Phase::Safe | Phase::Reconnecting) => {}
            (drivers::lockin::Fault::Overload, _) => {
                self.make_safe(rig, sink, "lockin_overload", f.message);
            }
            (drivers::lockin::Fault::ReferenceUnlock, Phase::SoftStart | Phase::Running) => {
                self.soft_stop(sink, "lockin_unlocked", Severity::Fault, f.message);
            }
            (drivers::lockin::Fault::ReferenceUnlock, Phase::Starting | Phase::Stopping) => {}
        }
    }

    /// The gains in force.
    pub fn gains(&self) -> &Gains {
        &self.gains
    }
}
