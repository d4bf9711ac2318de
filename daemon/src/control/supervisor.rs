//! The supervisor's moves between phases: the safe state at once (an abort, a fault, the
//! watchdog's latch), the soft stop and its ramp down, the checks every batch makes (stop
//! requested, duration reached, recorder failed, raw accelerometer peak), and how the run
//! ends (the last make-safe at exit, a caught panic, the ending for the exit status).

use super::*;

impl Controller {
    /// The control thread's last act, whatever ended the run (its end, a fault, a panic
    /// caught on the thread): one more make-safe on the drive (`OUTP OFF` on a generator),
    /// recorded as the event `drive_off`. Its result decides [`Ending::DriveUnknown`].
    pub fn drive_off_at_exit<R: Rig>(&mut self, rig: &mut R, sink: &mut RecorderSink) {
        let res = rig.drive().make_safe().map_err(|e| e.to_string());
        // No video outlives the run (after a panic nothing else stopped it).
        let camera = self.camera.stop(rig.trigger());
        self.camera_outcome(sink, camera, "disarm at exit failed");
        self.phase = Phase::Safe;
        self.drive_v = 0.0;
        self.stop_t_s.get_or_insert(self.t_now_s);
        let (severity, msg) = match &res {
            Ok(()) => (
                Severity::Info,
                "drive output off at exit (confirmed by the device)".to_string(),
            ),
            Err(e) => (
                Severity::Fault,
                format!("turning the drive output off at exit FAILED: {e}; its state is unknown"),
            ),
        };
        self.event(sink, "drive_off", severity, msg);
        self.final_off = Some(res);
        // What a busy plant still held (a paced run's source thread may have had it at the
        // last batch): into the log and the stage analysis. Not safety: a panic in it is
        // said and the exit goes on.
        let drained = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            self.collect_truth(rig, sink, true);
        }));
        if let Err(panic) = drained {
            tracing::error!(
                "the last ground-truth drain panicked: {}",
                crate::runtime::panic_message(&*panic)
            );
        }
        self.publish_status(sink);
    }

    /// A panic caught on the control thread: record it as the fault that ended the run
    /// (the caller then calls [`Controller::drive_off_at_exit`]).
    pub fn panicked(&mut self, sink: &mut RecorderSink, message: &str) {
        self.end_fault.get_or_insert("control_panic");
        self.event(
            sink,
            "control_panic",
            Severity::Fault,
            format!("the control thread panicked: {message}; making the drive safe"),
        );
    }

    /// How the run ended, and the kind of the fault if one ended it.
    pub fn ending(&self) -> (Ending, Option<&'static str>) {
        let tripped = self.shared.watchdog_tripped.load(Ordering::Acquire);
        let fault = self
            .end_fault
            .or_else(|| tripped.then_some("watchdog_tripped"));
        match (&self.final_off, fault) {
            (Some(Ok(())), None) => (Ending::Completed, None),
            (Some(Ok(())), Some(f)) => (Ending::Fault, Some(f)),
            (_, f) => (Ending::DriveUnknown, f.or(Some("drive_off"))),
        }
    }

    /// Drive safe at once (abort).
    pub fn make_safe<R: Rig>(
        &mut self,
        rig: &mut R,
        sink: &mut RecorderSink,
        kind: &'static str,
        message: String,
    ) {
        let res = rig.drive().make_safe();
        self.last_safe_ok = res.is_ok();
        self.end_fault.get_or_insert(kind);
        self.pid.set_mode(Mode::Manual);
        self.drive_v = 0.0;
        // An abort while reconnecting (Γ limit, operator) ends the outage too.
        self.end_outage();
        self.phase = Phase::Safe;
        self.stop_t_s.get_or_insert(self.t_now_s);
        let _ = self.camera.stop(rig.trigger());
        let message = match res {
            Ok(()) => message,
            Err(e) => format!("{message}; making the drive safe FAILED: {e}"),
        };
        self.event(sink, kind, Severity::Fault, message);
    }

    /// Begin a soft stop (no-op if already stopping or safe).
    pub fn soft_stop(
        &mut self,
        sink: &mut RecorderSink,
        kind: &'static str,
        severity: Severity,
        message: String,
    ) {
        if matches!(self.phase, Phase::Stopping | Phase::Safe) {
            return;
        }
        if severity == Severity::Fault {
            self.end_fault.get_or_insert(kind);
        }
        if self.phase == Phase::Reconnecting {
            let why = if self.waiting_for_drive() {
                "the generator is still unreachable (its output state unknown)"
            } else {
                "the drive is already safe (reconnecting)"
            };
            self.end_outage();
            self.phase = Phase::Safe;
            self.event(
                sink,
                kind,
                severity,
                format!("{message}; {why}: the run ends"),
            );
            return;
        }
        self.pid.set_mode(Mode::Manual);
        self.phase = Phase::Stopping;
        self.last_cmd_t_s = self.t_now_s;
        self.stop_t_s.get_or_insert(self.t_now_s);
        self.event(
            sink,
            kind,
            severity,
            format!("{message}; ramping the drive down"),
        );
    }

    /// Step a soft stop's ramp by `dt_s`; make the drive safe at 0.
    pub(super) fn ramp_down<R: Rig>(&mut self, rig: &mut R, sink: &mut RecorderSink, dt_s: f64) {
        let v = (self.drive_v - self.cfg.supervisor.soft_stop_rate_v_per_s * dt_s).max(0.0);
        if v <= 0.0 {
            let res = rig.drive().make_safe();
            self.last_safe_ok = res.is_ok();
            self.drive_v = 0.0;
            self.phase = Phase::Safe;
            let _ = self.camera.stop(rig.trigger());
            let msg = match res {
                Ok(()) => "drive at 0 V and safe".to_string(),
                Err(e) => format!("drive at 0 V; making it safe FAILED: {e}"),
            };
            self.event(sink, "safe", Severity::Info, msg);
        } else {
            let _ = self.apply(rig, sink, v, true);
        }
    }

    /// React to a recorder write failure (once): an event, on stderr too, and the run
    /// soft-stopped unless `recorder.stop_on_failure = false`.
    pub fn check_recorder(&mut self, sink: &mut RecorderSink) {
        if self.recorder_failed {
            return;
        }
        let Some(err) = sink.failure() else { return };
        self.recorder_failed = true;
        self.recorder_error = Some(err.clone());
        let msg = format!("the recorder stopped writing: {err}");
        if self.cfg.recorder.stop_on_failure {
            self.soft_stop(
                sink,
                "recorder_failed",
                Severity::Fault,
                format!("{msg}; stopping the run (recorder.stop_on_failure)"),
            );
        } else {
            self.event(
                sink,
                "recorder_failed",
                Severity::Fault,
                format!("{msg}; the run goes on unrecorded (recorder.stop_on_failure = false)"),
            );
        }
    }

    /// Drive safe at once if the runtime asked for it ([`Shared::abort_requested`]: a
    /// second SIGINT, or an error on the main thread).
    pub fn abort_if_requested<R: Rig>(&mut self, rig: &mut R, sink: &mut RecorderSink) {
        if self.shared.abort_requested.load(Ordering::Acquire) && self.phase != Phase::Safe {
            self.make_safe(
                rig,
                sink,
                "abort_requested",
                "abort requested (second SIGINT)".into(),
            );
        }
    }

    /// Soft stop on an operator's stop request (signal) or once the run's duration is
    /// reached.
    pub(super) fn stop_if_requested_or_due(&mut self, sink: &mut RecorderSink) {
        if self.shared.stop_requested.load(Ordering::Acquire) {
            self.soft_stop(
                sink,
                "stop_requested",
                Severity::Info,
                "stop requested (signal)".into(),
            );
        } else if self.duration_s > 0.0 && self.t_now_s >= self.duration_s {
            let msg = format!("run duration {} s reached", self.duration_s);
            self.soft_stop(sink, "duration_reached", Severity::Info, msg);
        }
    }

    pub(super) fn batch_checks(&mut self, sink: &mut RecorderSink) {
        let s = &self.cfg.supervisor;
        let driving = matches!(
            self.phase,
            Phase::Starting | Phase::SoftStart | Phase::Running
        );
        if driving {
            // The reference gets a grace period of three timeouts after the start.
            let since = self.t_now_s - self.last_cycle_end_s.max(0.0);
            let limit = if self.counters.cycles == 0
                || (self.phase == Phase::Starting && self.lock_cycles == 0)
            {
                3.0 * s.reference_timeout_s + 0.1
            } else {
                s.reference_timeout_s
            };
            if since > limit {
                let msg = format!("no valid reference cycle for {since:.3} s (limit {limit} s)");
                self.soft_stop(sink, "reference_lost", Severity::Fault, msg);
            }
        }
        self.stop_if_requested_or_due(sink);
        if let Some(back) = self.resume_at_s {
            if self.t_now_s >= back {
                self.schedule = None;
                self.resume_at_s = None;
            }
        }
        if self.phase == Phase::Running && self.schedule.is_none() {
            if let Some(t0) = self.protocol_t0 {
                if self.t_now_s - t0 >= self.protocol.end_s() {
                    self.soft_stop(
                        sink,
                        "protocol_complete",
                        Severity::Info,
                        "protocol complete".into(),
                    );
                }
            }
        }
    }
}
