//! A SCPI function generator as the drive output: the subset a sine drive needs, on the
//! instruments of the Agilent/Keysight 33120A/33250A (RS-232) and 33220A/33500B (LAN, raw
//! SCPI socket on TCP port 5025) class.
//!
//! Set-up: `*IDN?`, optionally `*RST`, `OUTP OFF`, `OUTP:LOAD INF|50`, `FUNC SIN`,
//! `VOLT:UNIT VPP`, `FREQ f`, `VOLT:OFFS 0`, then `*OPC?`. After every command `SYST:ERR?` is
//! read, so an error is reported with the command that caused it. Amplitude updates are
//! `VOLT x` (peak-to-peak) followed by `SYST:ERR?`, rate-limited; zero amplitude switches the
//! output off.
//!
//! The output-load setting: a generator whose load setting is 50 Ω assumes the load halves
//! its open-circuit voltage; on the high-impedance input of a power amplifier the real
//! amplitude is then twice the programmed one. The driver programs
//! `V_set = V_real · r(setting) / r(actual)` with `r(R) = R / (50 Ω + R)` (1 for high-Z), so
//! [`DriveOutput::set_amplitude`] always takes the real volts at the amplifier input.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use crate::drive::DriveOutput;
use crate::link::{LineLink, LinkError};

/// A load, as a generator's setting or as what its output really drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Load {
    /// High impedance (an amplifier input): `OUTP:LOAD INF`.
    HighZ,
    /// 50 Ω: `OUTP:LOAD 50`.
    Ohms50,
}

impl Load {
    /// Fraction of the open-circuit voltage that reaches this load from a 50 Ω source.
    pub fn divider(self) -> f64 {
        match self {
            Load::HighZ => 1.0,
            Load::Ohms50 => 0.5,
        }
    }

    fn scpi(self) -> &'static str {
        match self {
            Load::HighZ => "INF",
            Load::Ohms50 => "50",
        }
    }
}

/// How the generator is set up.
#[derive(Debug, Clone, PartialEq)]
pub struct GeneratorConfig {
    /// Drive frequency, in Hz.
    pub frequency_hz: f64,
    /// The instrument's output-load setting.
    pub load_setting: Load,
    /// What the output really drives (the amplifier input: [`Load::HighZ`]).
    pub actual_load: Load,
    /// Largest real amplitude accepted, in volts peak at the load; above it
    /// `set_amplitude` refuses.
    pub max_amplitude_v: f64,
    /// Smallest real amplitude the instrument can produce, in volts peak; a command below it
    /// switches the output off instead.
    pub min_amplitude_v: f64,
    /// Shortest interval between two amplitude commands; a command sooner is held and sent
    /// with the next call after the interval (the latest value wins).
    pub min_update_interval: Duration,
    /// Send `*RST` before the set-up.
    pub reset: bool,
    /// Deadline for each reply.
    pub reply_timeout: Duration,
}

impl Default for GeneratorConfig {
    fn default() -> Self {
        GeneratorConfig {
            frequency_hz: 70.0,
            load_setting: Load::HighZ,
            actual_load: Load::HighZ,
            max_amplitude_v: 5.0,
            min_amplitude_v: 0.005,
            min_update_interval: Duration::from_millis(20),
            reset: true,
            reply_timeout: Duration::from_secs(2),
        }
    }
}

/// A SCPI function generator on a byte stream.
///
/// Dropping it turns the output off (`OUTP OFF`, one attempt bounded by the reply
/// timeout) unless it is known to be off: a run that ends by a panic or an early error
/// never leaves the shaker driving.
#[derive(Debug)]
pub struct FunctionGenerator<P: Read + Write> {
    link: LineLink<P>,
    config: GeneratorConfig,
    identity: String,
    output_on: bool,
    last_update: Option<Instant>,
    pending: Option<f64>,
    amplitude: f64,
}

impl FunctionGenerator<Box<dyn serialport::SerialPort>> {
    /// Open an RS-232 instrument at `path` (8N1, `baud`) and set it up.
    pub fn open_serial(path: &str, baud: u32, config: GeneratorConfig) -> Result<Self, LinkError> {
        let port = crate::link::open_serial(path, baud, Duration::from_millis(50))?;
        FunctionGenerator::new(port, path, config)
    }
}

impl FunctionGenerator<TcpStream> {
    /// Connect to a LAN instrument's raw SCPI socket (normally port 5025) and set it up.
    pub fn open_tcp(addr: SocketAddr, config: GeneratorConfig) -> Result<Self, LinkError> {
        let device = addr.to_string();
        let io = |context: &str, source| LinkError::Io {
            device: device.clone(),
            context: context.into(),
            source,
        };
        let stream = TcpStream::connect_timeout(&addr, config.reply_timeout)
            .map_err(|e| io("connecting", e))?;
        stream
            .set_read_timeout(Some(Duration::from_millis(50)))
            .and_then(|()| stream.set_nodelay(true))
            .map_err(|e| io("configuring the socket", e))?;
        FunctionGenerator::new(stream, device.clone(), config)
    }
}

impl<P: Read + Write> FunctionGenerator<P> {
    /// Set up the instrument on `port` (whose reads must time out on their own) with the
    /// output off.
    pub fn new(
        port: P,
        device: impl Into<String>,
        config: GeneratorConfig,
    ) -> Result<Self, LinkError> {
        let device = device.into();
        if !(config.frequency_hz.is_finite() && config.frequency_hz > 0.0) {
            return Err(LinkError::InvalidArgument {
                device,
                what: format!("frequency {} Hz must be positive", config.frequency_hz),
            });
        }
        let link = LineLink::new(port, device, config.reply_timeout);
        let mut generator = FunctionGenerator {
            link,
            config,
            identity: String::new(),
            // Unknown until the set-up's `OUTP OFF`; an instrument that does not even
            // answer `*IDN?` is not asked again when dropped.
            output_on: false,
            last_update: None,
            pending: None,
            amplitude: 0.0,
        };
        generator.identity = generator.link.query("*IDN?")?;
        generator.output_on = true;
        if generator.config.reset {
            generator.command("*RST")?;
        }
        let setup = [
            "OUTP OFF".to_owned(),
            format!("OUTP:LOAD {}", generator.config.load_setting.scpi()),
            "FUNC SIN".to_owned(),
            "VOLT:UNIT VPP".to_owned(),
            format!("FREQ {}", generator.config.frequency_hz),
            "VOLT:OFFS 0".to_owned(),
        ];
        for command in &setup {
            generator.command(command)?;
        }
        generator.output_on = false;
        let done = generator.link.query("*OPC?")?;
        if done.trim() != "1" {
            return Err(generator.link.protocol("*OPC?", done));
        }
        Ok(generator)
    }

    /// The instrument's `*IDN?` answer.
    pub fn identity(&self) -> &str {
        &self.identity
    }

    /// The last real amplitude sent, in volts peak at the load (0 with the output off).
    pub fn amplitude(&self) -> f64 {
        self.amplitude
    }

    /// Whether an amplitude is being held back by the rate limit.
    pub fn has_pending(&self) -> bool {
        self.pending.is_some()
    }

    /// Send a held-back amplitude if the rate limit allows it now.
    pub fn flush_pending(&mut self) -> Result<(), LinkError> {
        match self.pending {
            Some(v) if self.may_update(Instant::now()) => self.send_amplitude(v),
            _ => Ok(()),
        }
    }

    /// The voltage to program for a real amplitude `volts_peak`, in volts peak-to-peak.
    pub fn programmed_vpp(&self, volts_peak: f64) -> f64 {
        2.0 * volts_peak * self.config.load_setting.divider() / self.config.actual_load.divider()
    }

    /// Send `command`, then read `SYST:ERR?`; an error reply is returned with the command.
    fn command(&mut self, command: &str) -> Result<(), LinkError> {
        self.link.send(command)?;
        self.link.send("SYST:ERR?")?;
        let reply = self.link.read_line(command)?;
        match parse_error_reply(&reply) {
            Some(0) => Ok(()),
            Some(_) => {
                // Drain the rest of the queue so the next command starts clean.
                self.drain_errors()?;
                Err(LinkError::Rejected {
                    device: self.link.device().to_owned(),
                    command: command.to_owned(),
                    reply,
                })
            }
            None => Err(self.link.protocol(command, reply)),
        }
    }

    /// Read `SYST:ERR?` until "No error" (at most 32 entries, the usual queue depth).
    fn drain_errors(&mut self) -> Result<(), LinkError> {
        for _ in 0..32 {
            let reply = self.link.query("SYST:ERR?")?;
            match parse_error_reply(&reply) {
                Some(0) => return Ok(()),
                Some(_) => continue,
                None => return Err(self.link.protocol("SYST:ERR?", reply)),
            }
        }
        Err(self
            .link
            .protocol("SYST:ERR?", "error queue does not empty".into()))
    }

    fn may_update(&self, now: Instant) -> bool {
        self.last_update
            .is_none_or(|t| now.duration_since(t) >= self.config.min_update_interval)
    }

    fn send_amplitude(&mut self, volts_peak: f64) -> Result<(), LinkError> {
        self.pending = None;
        self.last_update = Some(Instant::now());
        if volts_peak < self.config.min_amplitude_v {
            if self.output_on {
                self.command("OUTP OFF")?;
                self.output_on = false;
            }
            self.amplitude = 0.0;
            return Ok(());
        }
        let vpp = self.programmed_vpp(volts_peak);
        self.command(&format!("VOLT {vpp:.6}"))?;
        if !self.output_on {
            // On from the moment it is asked: a reply lost after the instrument switched on
            // must not leave `Drop` thinking it is off.
            self.output_on = true;
            self.command("OUTP ON")?;
        }
        self.amplitude = volts_peak;
        Ok(())
    }
}

impl<P: Read + Write> Drop for FunctionGenerator<P> {
    fn drop(&mut self) {
        if self.output_on {
            // Nothing to report to: the owner is gone. The instrument's own log shows it.
            let _ = self.make_safe();
        }
    }
}

/// The error number of a `SYST:ERR?` reply such as `+0,"No error"` or
/// `-222,"Data out of range"`; `None` if the reply is not of that form.
pub fn parse_error_reply(reply: &str) -> Option<i32> {
    let (code, _) = reply.trim().split_once(',')?;
    code.trim().parse().ok()
}

impl<P: Read + Write> DriveOutput for FunctionGenerator<P> {
    type Error = LinkError;

    fn set_amplitude(&mut self, volts_peak: f64) -> Result<(), LinkError> {
        if !(volts_peak.is_finite() && (0.0..=self.config.max_amplitude_v).contains(&volts_peak)) {
            return Err(LinkError::InvalidArgument {
                device: self.link.device().to_owned(),
                what: format!(
                    "amplitude {volts_peak} V must be within 0..={} V",
                    self.config.max_amplitude_v
                ),
            });
        }
        if self.may_update(Instant::now()) {
            self.send_amplitude(volts_peak)
        } else {
            self.pending = Some(volts_peak);
            Ok(())
        }
    }

    fn make_safe(&mut self) -> Result<(), LinkError> {
        self.pending = None;
        self.command("OUTP OFF")?;
        self.output_on = false;
        self.amplitude = 0.0;
        Ok(())
    }
}
