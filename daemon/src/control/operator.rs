//! The operator's commands as the control thread applies them: checked against the
//! config's bounds, setpoint moves rate-limited (suspending the protocol until `resume`),
//! videos, manual drive, stop and abort; each answered with the event it logged.

use super::*;

impl Controller {
    /// Apply an operator command.
    pub fn command<R: Rig>(
        &mut self,
        cmd: Command,
        rig: &mut R,
        sink: &mut RecorderSink,
    ) -> CommandReply {
        self.last_event = None;
        self.apply_command(cmd, rig, sink);
        match self.last_event.take() {
            Some((event, _, message)) => CommandReply {
                ok: !matches!(event, "command_refused" | "trigger_error"),
                event,
                message,
            },
            None => CommandReply {
                ok: true,
                event: "none",
                message: "nothing to change".into(),
            },
        }
    }

    pub(super) fn apply_command<R: Rig>(
        &mut self,
        cmd: Command,
        rig: &mut R,
        sink: &mut RecorderSink,
    ) {
        if let Err(why) = cmd.check(&self.cfg) {
            self.event(sink, "command_refused", Severity::Warning, why);
            return;
        }
        match cmd {
            Command::SetSetpoint { gamma } => {
                let (_, note) = self.operator_ramp(gamma, 0.0);
                self.event(
                    sink,
                    "setpoint",
                    Severity::Info,
                    format!("operator setpoint {gamma}{note}"),
                );
            }
            Command::Ramp { gamma, duration_s } => {
                let (d, note) = self.operator_ramp(gamma, duration_s);
                self.event(
                    sink,
                    "ramp",
                    Severity::Info,
                    format!("operator ramp to {gamma} over {d} s{note}"),
                );
            }
            Command::VideoStart { duration_s } => self.start_video(rig, sink, duration_s),
            Command::VideoStop {} => {
                let res = self.camera.stop(rig.trigger());
                self.camera_outcome(sink, res, "disarm failed");
            }
            Command::ManualDrive { volts } => {
                if !matches!(self.phase, Phase::SoftStart | Phase::Running) {
                    self.event(
                        sink,
                        "command_refused",
                        Severity::Warning,
                        format!("manual drive refused in phase {}", self.phase.name()),
                    );
                    return;
                }
                self.pid.set_mode(Mode::Manual);
                self.manual_hold = Some(volts);
                self.event(
                    sink,
                    "manual",
                    Severity::Info,
                    format!("operator manual drive {volts} V"),
                );
            }
            Command::Automatic {} => {
                if self.manual_hold.take().is_some() {
                    self.pid.set_mode(Mode::Automatic);
                    self.event(
                        sink,
                        "automatic",
                        Severity::Info,
                        "back to closed loop".into(),
                    );
                }
            }
            Command::Resume {} => self.resume_protocol(sink),
            Command::Stop {} => self.soft_stop(
                sink,
                "operator_stop",
                Severity::Info,
                "operator stop".into(),
            ),
            Command::Abort {} if self.phase == Phase::Safe => self.event(
                sink,
                "command_refused",
                Severity::Warning,
                "abort: the drive is already safe".into(),
            ),
            Command::Abort {} => {
                self.make_safe(rig, sink, "operator_abort", "operator abort".into())
            }
        }
    }

    /// An operator's move of the setpoint to `gamma` over at least `duration_s`: the
    /// schedule takes over from the protocol. Returns the duration (lengthened to the
    /// setpoint rate) and the notes for the event.
    pub(super) fn operator_ramp(&mut self, gamma: f64, duration_s: f64) -> (f64, String) {
        let (d, limited) = self.rate_limited(gamma, duration_s);
        self.schedule = Some(ActiveSchedule {
            schedule: Schedule::ramp_then_hold(self.setpoint, gamma, d),
            t0_s: self.t_now_s,
        });
        let suspended = self.suspend_protocol();
        (d, format!("{limited}{suspended}"))
    }

    /// The duration of a move of the setpoint to `gamma` in at least `duration_s`, at most
    /// at `control.setpoint_rate_per_s`; and a note for the event when the rate lengthened it.
    pub(super) fn rate_limited(&self, gamma: f64, duration_s: f64) -> (f64, String) {
        let rate = self.cfg.control.setpoint_rate_per_s;
        let need = (gamma - self.setpoint).abs() / rate;
        if need > duration_s {
            (
                need,
                format!(
                    " (a ramp of {need:.3} s from {:.4}: control.setpoint_rate_per_s = {rate})",
                    self.setpoint
                ),
            )
        } else {
            (duration_s, String::new())
        }
    }

    /// An operator setpoint takes over from the config's protocol: record when (its clock
    /// stands still from then), and the note for the event.
    pub(super) fn suspend_protocol(&mut self) -> &'static str {
        // Suspended again during a ramp back: the protocol's clock has not moved yet.
        let ramping_back = self.resume_at_s.take().filter(|&b| b > self.t_now_s);
        if self.protocol_t0.is_some() && self.suspended_at_s.is_none() {
            self.suspended_at_s = Some(ramping_back.unwrap_or(self.t_now_s));
            "; the protocol (its schedule, completion and remaining videos) is suspended \
             until `ctl resume`"
        } else {
            ""
        }
    }

    /// `ctl resume`: ramp back to where the protocol was suspended, then let it go on.
    pub(super) fn resume_protocol(&mut self, sink: &mut RecorderSink) {
        let (Some(at), Some(t0)) = (self.suspended_at_s, self.protocol_t0) else {
            self.event(
                sink,
                "command_refused",
                Severity::Warning,
                "resume refused: no protocol is suspended".into(),
            );
            return;
        };
        let target = self.protocol.at(at - t0).unwrap_or(self.setpoint);
        let (d, _) = self.rate_limited(target, 0.0);
        self.schedule = Some(ActiveSchedule {
            schedule: Schedule::ramp_then_hold(self.setpoint, target, d),
            t0_s: self.t_now_s,
        });
        let back_at = self.t_now_s + d;
        // The protocol's clock stood still from the suspension to the end of the ramp back.
        self.protocol_t0 = Some(t0 + (back_at - at));
        self.suspended_at_s = None;
        self.resume_at_s = Some(back_at);
        let msg = format!(
            "the protocol resumes at its t = {:.3} s: a ramp of {d:.3} s to its setpoint {target}",
            at - t0
        );
        self.event(sink, "resume", Severity::Info, msg);
    }

    pub(super) fn start_video<R: Rig>(
        &mut self,
        rig: &mut R,
        sink: &mut RecorderSink,
        duration_s: f64,
    ) {
        if matches!(
            self.phase,
            Phase::Stopping | Phase::Safe | Phase::Reconnecting
        ) {
            self.event(
                sink,
                "command_refused",
                Severity::Warning,
                "video refused: stopping".into(),
            );
            return;
        }
        match self.camera.start(self.t_now_s, duration_s, rig.trigger()) {
            Ok((p, previous)) => {
                if let Some(o) = previous {
                    self.video_event(sink, o);
                }
                let mut msg = format!(
                    "video: {} pairs {} s apart, {} s between frames, from t = {:.4} s",
                    p.pairs, p.period_s, p.pair_spacing_s, p.start_s
                );
                if !rig.trigger_answers_at_once() {
                    msg += "; sent to the trigger box, whose refusal would follow as a \
                            trigger_error event";
                }
                self.event(sink, "video_start", Severity::Info, msg);
            }
            Err(e) => self.event(
                sink,
                "trigger_error",
                Severity::Warning,
                format!("arming failed: {e}"),
            ),
        }
    }

    /// Record what a camera call returned: a finished video, nothing, or a trigger-box error
    /// (`failed` says what was being done).
    pub(super) fn camera_outcome<E: std::fmt::Display>(
        &mut self,
        sink: &mut RecorderSink,
        res: Result<Option<VideoOutcome>, E>,
        failed: &str,
    ) {
        match res {
            Ok(Some(o)) => self.video_event(sink, o),
            Ok(None) => {}
            Err(e) => self.event(
                sink,
                "trigger_error",
                Severity::Warning,
                format!("{failed}: {e}"),
            ),
        }
    }

    pub(super) fn video_event(&mut self, sink: &mut RecorderSink, o: VideoOutcome) {
        self.counters.videos += 1;
        let sev = if o.acknowledged == o.commanded || o.stopped {
            Severity::Info
        } else {
            Severity::Warning
        };
        let msg = format!(
            "video {}: {} of {} pulses acknowledged{}",
            o.video,
            o.acknowledged,
            o.commanded,
            if o.stopped { " (stopped)" } else { "" }
        );
        self.event(sink, "video_end", sev, msg);
    }
}
