//! The rigs the control thread can command: the in-process simulated plant (`plant`, with
//! the cargo feature `sim`) or
//! the instruments of `[devices]` ([`devices`], the lock-in as a stream in [`lockin`]), each
//! as a [`Rig`] with the run around it.

pub mod devices;
pub mod lockin;
#[cfg(feature = "sim")]
pub mod plant;
mod t7_trigger;

use drivers::{DriveOutput, TriggerOutput};

use crate::config::{Config, RigKind};

use crate::record::records::TruthRecord;

/// The device-time span of the `running` phase as far as the control thread has got.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunningSoFar {
    /// Its start on the protocol's clock (moved on by a pause), s; `None` before it started.
    pub start_s: Option<f64>,
    /// How far the control thread has got: the stop, once it came; else the end of the last
    /// batch processed (a paced plant may already have simulated past it).
    pub end_s: f64,
    /// Whether `end_s` is the stop.
    pub stopped: bool,
}

/// The devices the control thread commands.
pub trait Rig {
    /// The drive output.
    type Drive: DriveOutput;
    /// The camera trigger box.
    type Trigger: TriggerOutput;
    /// The drive output.
    fn drive(&mut self) -> &mut Self::Drive;
    /// The trigger box.
    fn trigger(&mut self) -> &mut Self::Trigger;
    /// Append the ground truth produced since the last call (simulated plants only);
    /// `running` is the `running` phase as far as the control thread has got (which the
    /// plant's stage analysis covers). With `wait` (the last call of a run), wait for a plant
    /// that is busy instead of leaving its records for the next call.
    fn drain_truth(&mut self, _out: &mut Vec<TruthRecord>, _running: RunningSoFar, _wait: bool) {}
    /// The sample stream was reopened and its device clock restarted: its time 0 is
    /// `offset_s` on the run's clock. Devices on the DAQ's clock (the trigger box) shift
    /// their times by it.
    fn restart_clock(&mut self, _offset_s: f64) {}
    /// Start reopening the drive output after it failed (`[devices.reconnect]`); `false`
    /// if this rig cannot.
    fn reconnect_drive(&mut self) -> bool {
        false
    }
    /// What became of the reopening, polled by the control loop.
    fn poll_drive_reconnect(&mut self) -> Option<crate::io::drive::ReconnectReport> {
        None
    }
    /// Whether the trigger box has answered an `arm` by the time the call returns. A box on
    /// its own thread has not: its refusal comes later, as a `trigger_error` event.
    fn trigger_answers_at_once(&self) -> bool {
        true
    }
}

/// `shakerd serve`'s check at start that the rig is there and safe: the instruments of
/// `[devices]` opened (the generator's output turned off) and closed again, or the plant of
/// `[plant]` built. What answered, for the log.
pub fn probe(cfg: &Config) -> anyhow::Result<String> {
    match cfg.rig_kind() {
        Ok(RigKind::Devices) => devices::probe(cfg),
        #[cfg(feature = "sim")]
        Ok(RigKind::Plant) => plant::probe(cfg),
        #[cfg(not(feature = "sim"))]
        Ok(RigKind::Plant) => anyhow::bail!(
            "this shakerd is built without the simulated plant (cargo feature `sim`): the \
             config needs a [devices] table"
        ),
        Err((key, reason)) => anyhow::bail!("key `{key}`: {reason}"),
    }
}
