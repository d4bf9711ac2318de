//! The camera trigger box as the trigger output.
//!
//! A text-line protocol (byte by byte in `drivers/PROTOCOLS.md`). The box counts ticks of the
//! DAQ's sample clock, so the times it is armed with and reports are on the DAQ's time base.
//!
//! - host → box: `ARM <start_tick> <spacing_ticks> <period_ticks> <pairs>`, `DISARM`, `*IDN?`;
//!   the box answers `OK`, `ERR <reason>` or `IDN <identity>`.
//! - box → host, unsolicited: `FIRED <pulse> <tick>` for every pulse it fired.

use std::io::{Read, Write};
use std::time::Duration;

use crate::link::{LineLink, LinkError};
use crate::trigger::{FiredTrigger, TriggerOutput, TriggerPattern};

/// A line from the box.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Report {
    /// `OK`.
    Ok,
    /// `FIRED <pulse> <tick>`.
    Fired {
        /// Pulse number within the armed pattern.
        pulse: u32,
        /// DAQ clock tick it fired at.
        tick: u64,
    },
}

/// Why a line from the box is not a report.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ReportError {
    /// `ERR <reason>`: the box refused the last command.
    #[error("box reported an error: {0}")]
    Refused(String),
    /// Not a line of the protocol.
    #[error("not a trigger-box report: {0:?}")]
    Garbage(String),
}

/// Parse one line from the box (without its line end). Never panics.
pub fn parse_report(line: &str) -> Result<Report, ReportError> {
    let line = line.trim();
    if line == "OK" {
        return Ok(Report::Ok);
    }
    if let Some(reason) = line.strip_prefix("ERR") {
        return Err(ReportError::Refused(reason.trim().to_owned()));
    }
    let garbage = || ReportError::Garbage(line.chars().take(80).collect());
    let mut words = line.split_ascii_whitespace();
    if words.next() != Some("FIRED") {
        return Err(garbage());
    }
    let pulse = words
        .next()
        .and_then(|w| w.parse().ok())
        .ok_or_else(garbage)?;
    let tick = words
        .next()
        .and_then(|w| w.parse().ok())
        .ok_or_else(garbage)?;
    if words.next().is_some() {
        return Err(garbage());
    }
    Ok(Report::Fired { pulse, tick })
}

/// Counters for the log.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TriggerStats {
    /// Pulses reported fired.
    pub fired: u64,
    /// Lines that were not part of the protocol, skipped.
    pub garbage_lines: u64,
}

/// The trigger box on a byte stream.
#[derive(Debug)]
pub struct TriggerBox<P> {
    link: LineLink<P>,
    tick_rate_hz: f64,
    stats: TriggerStats,
    fired: Vec<FiredTrigger>,
}

impl TriggerBox<Box<dyn serialport::SerialPort>> {
    /// Open the box on the serial device `path` at `baud`.
    pub fn open_serial(
        path: &str,
        baud: u32,
        tick_rate_hz: f64,
        reply_timeout: Duration,
    ) -> Result<Self, LinkError> {
        let port = crate::link::open_serial(path, baud, Duration::from_millis(5))?;
        TriggerBox::new(port, path, tick_rate_hz, reply_timeout)
    }
}

impl<P: Read + Write> TriggerBox<P> {
    /// The box on `port` (whose reads must time out on their own, shortly: `poll_fired`
    /// waits at most one port timeout), counting ticks at `tick_rate_hz` (the DAQ's rate).
    pub fn new(
        port: P,
        device: impl Into<String>,
        tick_rate_hz: f64,
        reply_timeout: Duration,
    ) -> Result<Self, LinkError> {
        let link = LineLink::new(port, device, reply_timeout);
        if !(tick_rate_hz.is_finite() && tick_rate_hz > 0.0) {
            return Err(LinkError::InvalidArgument {
                device: link.device().to_owned(),
                what: format!("tick rate {tick_rate_hz} Hz must be positive"),
            });
        }
        let mut dev = TriggerBox {
            link,
            tick_rate_hz,
            stats: TriggerStats::default(),
            fired: Vec::new(),
        };
        dev.command("DISARM")?;
        Ok(dev)
    }

    /// Counters of fired pulses and skipped lines.
    pub fn stats(&self) -> TriggerStats {
        self.stats
    }

    fn ticks(&self, seconds: f64, what: &str) -> Result<u64, LinkError> {
        let t = (seconds * self.tick_rate_hz).round();
        if t.is_finite() && t >= 0.0 && t < 2f64.powi(63) {
            Ok(t as u64)
        } else {
            Err(LinkError::InvalidArgument {
                device: self.link.device().to_owned(),
                what: format!("{what} = {seconds} s is not a valid time"),
            })
        }
    }

    /// Handle one line: a fired report is queued; returns the report.
    fn handle(&mut self, command: &str, line: &str) -> Result<Option<Report>, LinkError> {
        match parse_report(line) {
            Ok(Report::Fired { pulse, tick }) => {
                self.stats.fired += 1;
                self.fired.push(FiredTrigger {
                    pulse,
                    device_time_s: tick as f64 / self.tick_rate_hz,
                });
                Ok(Some(Report::Fired { pulse, tick }))
            }
            Ok(Report::Ok) => Ok(Some(Report::Ok)),
            Err(ReportError::Refused(reason)) => Err(LinkError::Rejected {
                device: self.link.device().to_owned(),
                command: command.to_owned(),
                reply: reason,
            }),
            Err(ReportError::Garbage(_)) => {
                self.stats.garbage_lines += 1;
                Ok(None)
            }
        }
    }

    /// Send `command` and wait for `OK`, queueing fired reports that arrive meanwhile.
    fn command(&mut self, command: &str) -> Result<(), LinkError> {
        self.link.send(command)?;
        loop {
            let line = self.link.read_line(command)?;
            if self.handle(command, &line)? == Some(Report::Ok) {
                return Ok(());
            }
        }
    }
}

impl<P: Read + Write> TriggerOutput for TriggerBox<P> {
    type Error = LinkError;

    fn arm(&mut self, pattern: &TriggerPattern) -> Result<(), LinkError> {
        let start = self.ticks(pattern.start_s, "start")?;
        let spacing = self.ticks(pattern.pair_spacing_s, "pair spacing")?;
        let period = self.ticks(pattern.period_s, "period")?;
        if spacing == 0 || period <= spacing {
            return Err(LinkError::InvalidArgument {
                device: self.link.device().to_owned(),
                what: format!("pattern needs 0 < δt < Δt in ticks (got {spacing}, {period})"),
            });
        }
        self.command(&format!("ARM {start} {spacing} {period} {}", pattern.pairs))
    }

    fn disarm(&mut self) -> Result<(), LinkError> {
        self.command("DISARM")
    }

    fn poll_fired(&mut self, out: &mut Vec<FiredTrigger>) -> Result<(), LinkError> {
        self.link.fill("poll")?;
        while let Some(line) = self.link.take_line("poll")? {
            self.handle("poll", &line)?;
        }
        out.append(&mut self.fired);
        Ok(())
    }
}
