//! A Stanford Research Systems SR830 or SR860 lock-in amplifier on RS-232, reading the
//! accelerometer's amplitude at the drive frequency, referenced to the function generator's
//! sync output.
//!
//! The subset of each instrument's command set used, and where each fact comes from, is in
//! `drivers/PROTOCOLS.md` §4. In short:
//!
//! - Set-up: SR830 `OUTX 0` first (it answers only on the interface `OUTX` selects), then
//!   `*IDN?` (the model field must be the configured model), `ERRS?`, `*CLS`, then the
//!   reference source (SR830 `FMOD`, SR860 `RSRC`), the external reference trigger (`RSLP`
//!   / `RTRG`), `HARM 1`, the sensitivity (`SENS` / `SCAL`), the filter slope (`OFSL`) and
//!   the time constant (`OFLT`), each followed by `*ESR?` (execution or command error → the
//!   command is refused) and read back (the SR830 silently raises a time constant below
//!   its minimum). Last `LIAS?`, to clear what the set-up latched.
//! - Reading: `SNAP?` of R and the reference frequency at one instant (SR830 `SNAP? 3,9`,
//!   SR860 `SNAP? 2,16`), then `LIAS?`, the latched lock-in status. An overload or a
//!   reference unlock is a [`LockInError::Fault`] carrying the reading.
//!
//! Replies end with CR or LF ([`take_reply`]); commands are sent with LF. The parsers
//! ([`parse_numbers`], [`parse_snapshot`], [`parse_integer`], [`parse_status`],
//! [`parse_identity`]) are pure and never panic.

mod link;
mod model;
mod reply;
#[cfg(test)]
mod tests;

use std::io::{Read, Write};
use std::time::Duration;

use crate::error::{Error, ErrorKind};
use crate::link::LinkError;

pub use model::{
    Fault, FilterSlope, Model, ReferenceSource, ReferenceTrigger, Setting, Setup, StatusFlags,
    ESR_COMMAND_ERRORS,
};
pub use reply::{
    parse_identity, parse_integer, parse_numbers, parse_snapshot, parse_status, take_reply,
    Identity, ReplyError, MAX_REPLY, MAX_VALUES,
};

use link::ReplyLink;

/// How the lock-in is set up.
#[derive(Debug, Clone, PartialEq)]
pub struct LockInConfig {
    /// The instrument (its `*IDN?` must name it).
    pub model: Model,
    /// Reference source: [`ReferenceSource::External`], the generator's sync output.
    pub reference: ReferenceSource,
    /// Edge of the external reference locked to: [`ReferenceTrigger::TtlRising`] for a
    /// sync output.
    pub reference_trigger: ReferenceTrigger,
    /// Output filter time constant, in seconds; one of [`Model::time_constants_s`].
    pub time_constant_s: f64,
    /// Full-scale sensitivity, in volts rms; one of [`Model::sensitivities_v`]. R above it is
    /// an output overload.
    pub sensitivity_v: f64,
    /// Output filter roll-off.
    pub filter_slope: FilterSlope,
    /// Deadline for each reply.
    pub reply_timeout: Duration,
}

impl Default for LockInConfig {
    fn default() -> Self {
        LockInConfig {
            model: Model::Sr830,
            reference: ReferenceSource::External,
            reference_trigger: ReferenceTrigger::TtlRising,
            time_constant_s: 0.1,
            sensitivity_v: 1.0,
            filter_slope: FilterSlope::Db24,
            reply_timeout: Duration::from_secs(1),
        }
    }
}

impl LockInConfig {
    /// The set-up as the model's table indices; an error names the setting the model lacks.
    pub fn setup(&self) -> Result<Setup, String> {
        let model = self.model;
        let time_constant_index =
            model
                .time_constant_index(self.time_constant_s)
                .ok_or_else(|| {
                    format!(
                        "time constant {} s is not one of the {model}'s: {:?}",
                        self.time_constant_s,
                        model.time_constants_s()
                    )
                })?;
        let sensitivity_index = model.sensitivity_index(self.sensitivity_v).ok_or_else(|| {
            format!(
                "sensitivity {} V is not one of the {model}'s: {:?}",
                self.sensitivity_v,
                model.sensitivities_v()
            )
        })?;
        if self.reply_timeout.is_zero() {
            return Err("the reply timeout must be above zero".into());
        }
        Ok(Setup {
            reference: self.reference,
            reference_trigger: self.reference_trigger,
            sensitivity_index,
            filter_slope: self.filter_slope,
            time_constant_index,
        })
    }
}

/// One reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// R, the amplitude at the reference frequency, in volts rms.
    pub r_v_rms: f64,
    /// The reference frequency measured at the same instant, in Hz.
    pub reference_hz: f64,
    /// The lock-in status latched since the previous reading.
    pub status: StatusFlags,
}

impl Reading {
    /// The fault that makes this reading unusable, if any.
    pub fn fault(&self) -> Option<Fault> {
        self.status.fault()
    }
}

/// Errors of the lock-in driver.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LockInError {
    /// The link failed, timed out, got a malformed reply, or the instrument refused a
    /// setting.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// `*IDN?` names another instrument than the configured model.
    #[error("{device}: `*IDN?` answered {identity:?}, not an {expected}")]
    WrongModel {
        /// Device name.
        device: String,
        /// The configured model.
        expected: Model,
        /// What the instrument answered.
        identity: String,
    },
    /// The reading came with an overload or a reference unlock.
    #[error(
        "{device}: {fault} ({}); R = {} V rms at {} Hz, status {:#x}",
        reading.status.fault_names().join(", "),
        reading.r_v_rms,
        reading.reference_hz,
        reading.status.bits
    )]
    Fault {
        /// Device name.
        device: String,
        /// The fault (unlock before overload).
        fault: Fault,
        /// The reading, for the log.
        reading: Reading,
    },
}

impl LockInError {
    /// The instrument fault, if this is one.
    pub fn fault(&self) -> Option<Fault> {
        match self {
            LockInError::Fault { fault, .. } => Some(*fault),
            _ => None,
        }
    }

    /// The reading a fault came with.
    pub fn reading(&self) -> Option<&Reading> {
        match self {
            LockInError::Fault { reading, .. } => Some(reading),
            _ => None,
        }
    }
}

impl Error for LockInError {
    fn kind(&self) -> ErrorKind {
        match self {
            LockInError::Link(e) => e.kind(),
            LockInError::WrongModel { .. } => ErrorKind::Protocol,
            // The instrument reports a condition of its own that makes the measurement
            // unusable: the daemon's fault path, not a reconnect.
            LockInError::Fault { .. } => ErrorKind::Rejected,
        }
    }
}

/// Counters for the log.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LockInStats {
    /// Readings taken (with or without a fault).
    pub readings: u64,
    /// Readings that came with a fault.
    pub faults: u64,
    /// Stale reply bytes dropped to get back in step after a timeout or a bad reply.
    pub dropped_bytes: u64,
}

/// An SR830 or SR860 on a byte stream.
#[derive(Debug)]
pub struct LockIn<P> {
    link: ReplyLink<P>,
    config: LockInConfig,
    identity: Identity,
    error_status: u32,
    stats: LockInStats,
}

impl LockIn<Box<dyn serialport::SerialPort>> {
    /// Open the instrument on the RS-232 device `path` (8N1, `baud`, as set on its front
    /// panel) and set it up.
    pub fn open_serial(path: &str, baud: u32, config: LockInConfig) -> Result<Self, LockInError> {
        let port = crate::link::open_serial(path, baud, Duration::from_millis(50))?;
        LockIn::new(port, path, config)
    }
}

impl<P: Read + Write> LockIn<P> {
    /// Set up the instrument on `port` (whose reads must time out on their own).
    pub fn new(
        port: P,
        device: impl Into<String>,
        config: LockInConfig,
    ) -> Result<Self, LockInError> {
        let device = device.into();
        let setup = config.setup().map_err(|what| LinkError::InvalidArgument {
            device: device.clone(),
            what,
        })?;
        let model = config.model;
        let mut link = ReplyLink::new(port, device, config.reply_timeout);
        if let Some(select) = model.select_rs232() {
            link.send(select)?;
        }
        let idn = link.query("*IDN?")?;
        let identity = match parse_identity(&idn) {
            Ok(id) if id.model == model.name() => id,
            _ => {
                return Err(LockInError::WrongModel {
                    device: link.device().to_owned(),
                    expected: model,
                    identity: idn,
                })
            }
        };
        let mut lockin = LockIn {
            link,
            config,
            identity,
            error_status: 0,
            stats: LockInStats::default(),
        };
        lockin.error_status = lockin.query_integer("ERRS?", 0xFF)?;
        let fatal = lockin.error_status & model.fatal_error_bits();
        if fatal != 0 {
            return Err(lockin.rejected(
                "ERRS?",
                format!(
                    "error status {:#04x}: {}",
                    lockin.error_status,
                    model.error_status_names(fatal).join(", ")
                ),
            ));
        }
        lockin.link.send("*CLS")?;
        for setting in model.settings(&setup) {
            lockin.apply(&setting)?;
        }
        // Switching the reference and the filters latches unlocks and overloads; the first
        // reading starts from a clean register.
        lockin.query_integer("LIAS?", model.status_max())?;
        Ok(lockin)
    }

    /// The instrument's `*IDN?` answer.
    pub fn identity(&self) -> &Identity {
        &self.identity
    }

    /// The set-up it was given.
    pub fn config(&self) -> &LockInConfig {
        &self.config
    }

    /// The error status byte (`ERRS?`) found at set-up, before it was cleared; its
    /// non-fatal bits are for the log ([`Model::error_status_names`]).
    pub fn error_status(&self) -> u32 {
        self.error_status
    }

    /// Counters of readings, faults and dropped bytes.
    pub fn stats(&self) -> LockInStats {
        LockInStats {
            dropped_bytes: self.link.dropped_bytes,
            ..self.stats
        }
    }

    /// Give the port back.
    pub fn into_port(self) -> P {
        self.link.into_port()
    }

    /// R and the reference frequency at one instant, with the lock-in status latched since
    /// the previous reading. An overload or an unlock is [`LockInError::Fault`] (kind
    /// [`ErrorKind::Rejected`]), with the reading in it.
    pub fn read(&mut self) -> Result<Reading, LockInError> {
        let model = self.config.model;
        let query = model.snapshot_query(self.config.reference);
        let reply = self.link.query(query)?;
        let (r_v_rms, reference_hz) =
            parse_snapshot(&reply).map_err(|e| self.bad(query, &reply, e))?;
        let reply = self.link.query("LIAS?")?;
        let status = parse_status(model, &reply).map_err(|e| self.bad("LIAS?", &reply, e))?;
        let reading = Reading {
            r_v_rms,
            reference_hz,
            status,
        };
        self.stats.readings += 1;
        match reading.fault() {
            None => Ok(reading),
            Some(fault) => {
                self.stats.faults += 1;
                Err(LockInError::Fault {
                    device: self.link.device().to_owned(),
                    fault,
                    reading,
                })
            }
        }
    }

    /// Send a setting, check `*ESR?` for a command or execution error, read it back.
    fn apply(&mut self, setting: &Setting) -> Result<(), LockInError> {
        let command = setting.command();
        self.link.send(&command)?;
        let esr = self.query_integer("*ESR?", 0xFF)?;
        if esr & ESR_COMMAND_ERRORS != 0 {
            return Err(self.rejected(
                &command,
                format!("standard event status {esr:#04x} (execution or command error)"),
            ));
        }
        let query = setting.query();
        let value = self.query_integer(&query, u32::from(u16::MAX))?;
        if value != setting.value {
            return Err(self.rejected(
                &command,
                format!("`{query}` reads back {value}, not {}", setting.value),
            ));
        }
        Ok(())
    }

    fn query_integer(&mut self, query: &str, max: u32) -> Result<u32, LockInError> {
        let reply = self.link.query(query)?;
        parse_integer(&reply, max).map_err(|e| self.bad(query, &reply, e))
    }

    /// A malformed reply: a protocol error, and the link is out of step.
    fn bad(&mut self, query: &str, reply: &str, e: ReplyError) -> LockInError {
        self.link.mark_out_of_step();
        let reply: String = reply.chars().take(80).collect();
        self.link.protocol(query, format!("{reply:?} ({e})")).into()
    }

    fn rejected(&self, command: &str, reply: String) -> LockInError {
        LinkError::Rejected {
            device: self.link.device().to_owned(),
            command: command.to_owned(),
            reply,
        }
        .into()
    }
}
