//! The operator's commands to the control thread, and its replies.

use serde::Serialize;

/// What became of an operator command once the control thread handled it: the event it
/// logged (`ok` false for a refusal).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CommandReply {
    /// Applied (`false`: refused, or the device refused it).
    pub ok: bool,
    /// The event kind logged for it (`none` when it changed nothing).
    pub event: &'static str,
    /// The event's message.
    pub message: String,
}

/// An operator command from the control API.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Step the setpoint to `gamma` and hold it (cancels the protocol's steps).
    SetSetpoint {
        /// New setpoint.
        gamma: f64,
    },
    /// Ramp the setpoint linearly to `gamma` over `duration_s`, then hold it.
    Ramp {
        /// Final setpoint.
        gamma: f64,
        /// Ramp duration, in s of device time.
        duration_s: f64,
    },
    /// Start a video of `duration_s`.
    VideoStart {
        /// Length, in s.
        duration_s: f64,
    },
    /// Stop the video in progress.
    VideoStop,
    /// Hold the drive at `volts` (PID in manual); limits and the supervisor still apply.
    ManualDrive {
        /// Drive amplitude, in V peak.
        volts: f64,
    },
    /// Back to closed loop after [`Command::ManualDrive`] (bumpless).
    Automatic,
    /// Hand the setpoint back to the config's protocol after an operator setpoint or ramp
    /// suspended it: a ramp at `control.setpoint_rate_per_s` to where the protocol was
    /// suspended, then the protocol goes on from there (its videos with it).
    Resume,
    /// Soft stop.
    Stop,
    /// Drive safe at once.
    Abort,
}
