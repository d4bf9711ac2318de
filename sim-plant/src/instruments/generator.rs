//! A virtual SCPI function generator: the subset in `drivers/PROTOCOLS.md` §3, with an error
//! queue, the output-load setting (a generator set for 50 Ω driving the amplifier's high-Z
//! input puts out twice its set voltage) and a frequency fixed by the plant.

use std::collections::VecDeque;

use drivers::DriveOutput;

/// State of the virtual generator, apart from the backend it drives.
#[derive(Debug, Clone)]
pub struct VirtualGenerator {
    identity: String,
    /// The plant's drive frequency, Hz: `FREQ` must match it.
    frequency_hz: f64,
    /// The programmed amplitude, V peak-to-peak as the instrument displays it.
    vpp: f64,
    /// `OUTP:LOAD 50` (true) or `INF` (false).
    load_50: bool,
    output_on: bool,
    errors: VecDeque<(i32, &'static str)>,
    /// Commands received, for tests and the log.
    pub commands: u64,
}

/// The largest amplitude the virtual instrument accepts, V peak-to-peak (into high-Z).
pub const MAX_VPP: f64 = 20.0;

impl VirtualGenerator {
    /// A generator whose only possible frequency is the plant's `frequency_hz`.
    pub fn new(frequency_hz: f64) -> VirtualGenerator {
        VirtualGenerator {
            identity: "shakerd,virtual-33220A,0,1.0".into(),
            frequency_hz,
            vpp: 0.1,
            load_50: true,
            output_on: false,
            errors: VecDeque::new(),
            commands: 0,
        }
    }

    /// Whether the output is on (`OUTP ON`).
    pub fn output_on(&self) -> bool {
        self.output_on
    }

    /// The real amplitude at the amplifier's high-impedance input, V peak.
    pub fn real_amplitude(&self) -> f64 {
        if !self.output_on {
            return 0.0;
        }
        let open_circuit_factor = if self.load_50 { 2.0 } else { 1.0 };
        0.5 * self.vpp * open_circuit_factor
    }

    fn push_error(&mut self, code: i32, message: &'static str) {
        if self.errors.len() < 20 {
            self.errors.push_back((code, message));
        }
    }

    /// Handle one command line; returns the reply line (with `\n`) if the command has one.
    /// A change of the real amplitude is applied to `drive`; a backend failure is queued as
    /// an instrument error.
    pub fn handle<D: DriveOutput>(&mut self, line: &str, drive: &mut D) -> Option<String> {
        self.commands += 1;
        let before = self.real_amplitude();
        let reply = self.interpret(line.trim());
        let after = self.real_amplitude();
        if after != before && drive.set_amplitude(after).is_err() {
            self.push_error(-314, "Hardware error");
        }
        reply
    }

    fn interpret(&mut self, line: &str) -> Option<String> {
        let (head, arg) = match line.split_once(' ') {
            Some((h, a)) => (h, Some(a.trim())),
            None => (line, None),
        };
        let number = arg
            .and_then(|a| a.parse::<f64>().ok())
            .filter(|v| v.is_finite());
        match (head.to_ascii_uppercase().as_str(), arg) {
            ("*IDN?", None) => return Some(format!("{}\n", self.identity)),
            ("*OPC?", None) => return Some("1\n".into()),
            ("SYST:ERR?", None) => {
                let (code, msg) = self.errors.pop_front().unwrap_or((0, "No error"));
                return Some(format!("{code:+},\"{msg}\"\n"));
            }
            ("*RST", None) => {
                let commands = self.commands;
                *self = VirtualGenerator::new(self.frequency_hz);
                self.commands = commands;
            }
            ("FUNC", Some(f)) if f.eq_ignore_ascii_case("SIN") => {}
            ("VOLT:UNIT", Some(u)) if u.eq_ignore_ascii_case("VPP") => {}
            ("VOLT:OFFS", Some(_)) => match number {
                Some(0.0) => {}
                Some(_) => self.push_error(-221, "Settings conflict"),
                None => self.push_error(-104, "Data type error"),
            },
            ("FREQ", Some(_)) => match number {
                Some(f) if (f - self.frequency_hz).abs() <= 1e-6 * self.frequency_hz => {}
                Some(_) => self.push_error(-221, "Settings conflict"),
                None => self.push_error(-104, "Data type error"),
            },
            ("VOLT", Some(_)) => match number {
                Some(v) if (0.0..=MAX_VPP).contains(&v) => self.vpp = v,
                Some(_) => self.push_error(-222, "Data out of range"),
                None => self.push_error(-104, "Data type error"),
            },
            ("OUTP", Some(s)) if s.eq_ignore_ascii_case("ON") => self.output_on = true,
            ("OUTP", Some(s)) if s.eq_ignore_ascii_case("OFF") => self.output_on = false,
            ("OUTP:LOAD", Some(s)) if s.eq_ignore_ascii_case("INF") => self.load_50 = false,
            ("OUTP:LOAD", Some("50")) => self.load_50 = true,
            _ => self.push_error(-113, "Undefined header"),
        }
        None
    }
}
