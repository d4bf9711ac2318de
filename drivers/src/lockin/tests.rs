//! The lock-in driver against scripted SR830 / SR860 instruments, and the reply parsers
//! against good, malformed and arbitrary replies.

use std::collections::{HashMap, VecDeque};
use std::io::{self, Read, Write};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use proptest::prelude::*;

use super::*;

/// What the scripted instrument does; shared with the test.
#[derive(Debug)]
struct Instrument {
    model: Model,
    idn: String,
    /// Reply terminator.
    end: &'static str,
    settings: HashMap<String, u32>,
    esr: u32,
    errs: u32,
    /// `LIAS?` answers in turn; `0` when empty.
    lias: VecDeque<String>,
    /// `SNAP?` answers in turn; a good one when empty.
    snaps: VecDeque<String>,
    /// Commands (by prefix) the instrument refuses with an execution error.
    refuse: Vec<String>,
    /// A setting the instrument silently changes: `(mnemonic, value it keeps instead)`.
    override_setting: Option<(String, u32)>,
    /// Queries (exact) that get no answer.
    silent: Vec<String>,
    /// Every line received.
    log: Vec<String>,
}

impl Instrument {
    fn new(model: Model) -> Instrument {
        let idn = match model {
            Model::Sr830 => "Stanford_Research_Systems,SR830,s/n81768,ver1.07 ",
            Model::Sr860 => "Stanford_Research_Systems,SR860,003101,v1.51",
        };
        Instrument {
            model,
            idn: idn.into(),
            end: match model {
                Model::Sr830 => "\r",
                Model::Sr860 => "\n",
            },
            settings: HashMap::new(),
            esr: 0,
            errs: 0,
            lias: VecDeque::from(["9".to_owned()]), // latched by the set-up, cleared at its end
            snaps: VecDeque::new(),
            refuse: Vec::new(),
            override_setting: None,
            silent: Vec::new(),
            log: Vec::new(),
        }
    }

    fn answer(&mut self, line: &str) -> Option<String> {
        self.log.push(line.to_owned());
        if self.silent.iter().any(|s| s == line) {
            return None;
        }
        if let Some(query) = line.strip_suffix('?') {
            return match line {
                "*IDN?" => Some(self.idn.clone()),
                "*ESR?" => Some(std::mem::take(&mut self.esr).to_string()),
                "ERRS?" => Some(self.errs.to_string()),
                "LIAS?" => Some(self.lias.pop_front().unwrap_or_else(|| "0".into())),
                _ => self.settings.get(query).map(u32::to_string),
            };
        }
        if line.starts_with("SNAP?") {
            let expected = match self.model {
                Model::Sr830 => "SNAP? 3,9",
                Model::Sr860 => "SNAP? 2,16",
            };
            if line != expected && line != "SNAP? 2,15" {
                return Some("0,0".into());
            }
            return Some(
                self.snaps
                    .pop_front()
                    .unwrap_or_else(|| "1.234560e-03,70.0012".into()),
            );
        }
        if self.refuse.iter().any(|p| line.starts_with(p.as_str())) {
            self.esr |= 0x10;
            return None;
        }
        match line.split_once(' ') {
            Some((mnemonic, value)) => match value.parse::<u32>() {
                Ok(mut v) => {
                    if let Some((m, kept)) = &self.override_setting {
                        if m == mnemonic {
                            v = *kept;
                        }
                    }
                    self.settings.insert(mnemonic.to_owned(), v);
                }
                Err(_) => self.esr |= 0x20,
            },
            None if line == "*CLS" => self.esr = 0,
            None => self.esr |= 0x20,
        }
        None
    }
}

type Shared = Arc<Mutex<Instrument>>;

/// The port: lines written go to the instrument, its answers become readable. Reads with
/// nothing to give time out, as a serial port does.
#[derive(Debug)]
struct Port {
    instrument: Shared,
    line: Vec<u8>,
    inbox: Arc<Mutex<VecDeque<u8>>>,
    closed: Arc<Mutex<bool>>,
    /// Deliver replies at most this many bytes per read.
    chunk: usize,
}

impl Read for Port {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let mut inbox = self.inbox.lock().unwrap();
        if inbox.is_empty() {
            if *self.closed.lock().unwrap() {
                return Ok(0);
            }
            return Err(io::Error::new(io::ErrorKind::TimedOut, "port timeout"));
        }
        let n = buf.len().min(inbox.len()).min(self.chunk);
        for b in buf.iter_mut().take(n) {
            *b = inbox.pop_front().unwrap();
        }
        Ok(n)
    }
}

impl Write for Port {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if *self.closed.lock().unwrap() {
            return Err(io::Error::new(io::ErrorKind::BrokenPipe, "device gone"));
        }
        for &b in buf {
            if b == b'\n' {
                let line = String::from_utf8_lossy(&self.line).into_owned();
                self.line.clear();
                let mut instrument = self.instrument.lock().unwrap();
                if let Some(reply) = instrument.answer(&line) {
                    let end = instrument.end;
                    self.inbox
                        .lock()
                        .unwrap()
                        .extend(reply.bytes().chain(end.bytes()));
                }
            } else {
                self.line.push(b);
            }
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

struct Rig {
    instrument: Shared,
    inbox: Arc<Mutex<VecDeque<u8>>>,
    closed: Arc<Mutex<bool>>,
}

fn scripted(instrument: Instrument) -> (Rig, Port) {
    let instrument = Arc::new(Mutex::new(instrument));
    let inbox: Arc<Mutex<VecDeque<u8>>> = Arc::default();
    let closed: Arc<Mutex<bool>> = Arc::default();
    let port = Port {
        instrument: Arc::clone(&instrument),
        line: Vec::new(),
        inbox: Arc::clone(&inbox),
        closed: Arc::clone(&closed),
        chunk: usize::MAX,
    };
    (
        Rig {
            instrument,
            inbox,
            closed,
        },
        port,
    )
}

impl Rig {
    fn log(&self) -> Vec<String> {
        self.instrument.lock().unwrap().log.clone()
    }

    fn clear_log(&self) {
        self.instrument.lock().unwrap().log.clear();
    }

    /// Whether any measurement setting was sent (`OUTX` only selects the interface).
    fn programmed(&self) -> bool {
        self.with(|i| i.settings.keys().any(|k| k != "OUTX"))
    }

    fn with<R>(&self, f: impl FnOnce(&mut Instrument) -> R) -> R {
        f(&mut self.instrument.lock().unwrap())
    }
}

fn config(model: Model) -> LockInConfig {
    LockInConfig {
        model,
        reply_timeout: Duration::from_millis(100),
        ..LockInConfig::default()
    }
}

fn open(model: Model) -> (Rig, LockIn<Port>) {
    let (rig, port) = scripted(Instrument::new(model));
    let lockin = LockIn::new(port, "lia", config(model)).unwrap();
    rig.clear_log();
    (rig, lockin)
}

/// The commands of a log, without the `*ESR?` checks and the read-backs.
fn commands(log: &[String]) -> Vec<&str> {
    log.iter()
        .map(String::as_str)
        .filter(|l| *l == "*IDN?" || *l == "ERRS?" || *l == "LIAS?" || !l.ends_with('?'))
        .collect()
}

// --- set-up --------------------------------------------------------------------------------

#[test]
fn sr830_set_up_selects_rs232_first_then_programs_and_verifies_every_setting() {
    let (rig, port) = scripted(Instrument::new(Model::Sr830));
    let lockin = LockIn::new(port, "lia", config(Model::Sr830)).unwrap();
    assert_eq!(lockin.identity().model, "SR830");
    assert_eq!(lockin.identity().serial, "s/n81768");
    let log = rig.log();
    assert_eq!(
        commands(&log),
        [
            "OUTX 0", "*IDN?", "ERRS?", "*CLS", "FMOD 0", "RSLP 1", "HARM 1", "SENS 26", "OFSL 3",
            "OFLT 8", "LIAS?"
        ]
    );
    // Each setting is followed by `*ESR?` and its read-back.
    let at = log.iter().position(|l| l == "OFLT 8").unwrap();
    assert_eq!(log[at + 1..at + 3], ["*ESR?", "OFLT?"]);
    let settings = rig.with(|i| i.settings.clone());
    assert_eq!(settings["FMOD"], 0);
    assert_eq!(settings["SENS"], 26);
}

#[test]
fn sr860_set_up_uses_its_own_dialect() {
    let (rig, port) = scripted(Instrument::new(Model::Sr860));
    let config = LockInConfig {
        time_constant_s: 0.1,
        sensitivity_v: 1e-3,
        filter_slope: FilterSlope::Db12,
        ..config(Model::Sr860)
    };
    LockIn::new(port, "lia", config).unwrap();
    assert_eq!(
        commands(&rig.log()),
        [
            "*IDN?", "ERRS?", "*CLS", "RSRC 1", "RTRG 1", "HARM 1", "SCAL 9", "OFSL 1", "OFLT 10",
            "LIAS?"
        ]
    );
}

#[test]
fn the_identity_must_name_the_configured_model() {
    for (configured, actual) in [(Model::Sr830, Model::Sr860), (Model::Sr860, Model::Sr830)] {
        let (rig, port) = scripted(Instrument::new(actual));
        let err = LockIn::new(port, "lia", config(configured)).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::Protocol, "{err}");
        assert!(matches!(err, LockInError::WrongModel { expected, .. } if expected == configured));
        // Nothing is programmed into the wrong instrument.
        assert!(!rig.programmed());
    }
    let mut sr810 = Instrument::new(Model::Sr830);
    sr810.idn = "Stanford_Research_Systems,SR810,s/n1,ver1.0".into();
    let (_rig, port) = scripted(sr810);
    assert!(matches!(
        LockIn::new(port, "lia", config(Model::Sr830)),
        Err(LockInError::WrongModel { .. })
    ));
    let mut garbage = Instrument::new(Model::Sr830);
    garbage.idn = "\u{1}\u{2}".into();
    let (_rig, port) = scripted(garbage);
    assert!(matches!(
        LockIn::new(port, "lia", config(Model::Sr830)),
        Err(LockInError::WrongModel { .. })
    ));
}

#[test]
fn settings_a_model_lacks_are_refused_before_anything_is_sent() {
    for (model, tc, sens) in [
        (Model::Sr830, 0.2, 1.0),  // no 200 ms time constant
        (Model::Sr830, 1e-6, 1.0), // 1 µs is an SR860 setting only
        (Model::Sr830, 0.1, 1e-9), // 1 nV likewise
        (Model::Sr860, 0.1, 3e-3), // no 3 mV
        (Model::Sr860, f64::NAN, 1.0),
        (Model::Sr860, 0.1, -1.0),
    ] {
        let (rig, port) = scripted(Instrument::new(model));
        let config = LockInConfig {
            time_constant_s: tc,
            sensitivity_v: sens,
            ..config(model)
        };
        let err = LockIn::new(port, "lia", config).unwrap_err();
        assert_eq!(
            err.kind(),
            ErrorKind::InvalidArgument,
            "{model} {tc} {sens}: {err}"
        );
        assert!(rig.log().is_empty());
    }
    let (_rig, port) = scripted(Instrument::new(Model::Sr860));
    let config = LockInConfig {
        time_constant_s: 1e-6,
        sensitivity_v: 1e-9,
        ..config(Model::Sr860)
    };
    LockIn::new(port, "lia", config).unwrap();
}

#[test]
fn table_lookups_are_exact_per_model() {
    assert_eq!(Model::Sr830.time_constant_index(10e-6), Some(0));
    assert_eq!(Model::Sr830.time_constant_index(30e3), Some(19));
    assert_eq!(Model::Sr860.time_constant_index(1e-6), Some(0));
    assert_eq!(Model::Sr860.time_constant_index(30e3), Some(21));
    assert_eq!(Model::Sr830.sensitivity_index(2e-9), Some(0));
    assert_eq!(Model::Sr830.sensitivity_index(1.0), Some(26));
    assert_eq!(Model::Sr860.sensitivity_index(1.0), Some(0));
    assert_eq!(Model::Sr860.sensitivity_index(1e-9), Some(27));
    assert_eq!(Model::Sr860.sensitivity_index(0.5), Some(1));
    assert_eq!(Model::Sr830.time_constant_index(0.0), None);
    assert_eq!(Model::Sr830.sensitivity_index(f64::INFINITY), None);
    assert_eq!(FilterSlope::Db18.db_per_octave(), 18);
}

#[test]
fn a_setting_the_instrument_refuses_is_rejected_with_its_command() {
    let mut instrument = Instrument::new(Model::Sr830);
    instrument.refuse.push("OFSL".into());
    let (_rig, port) = scripted(instrument);
    let err = LockIn::new(port, "lia", config(Model::Sr830)).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Rejected);
    match err {
        LockInError::Link(LinkError::Rejected { command, reply, .. }) => {
            assert_eq!(command, "OFSL 3");
            assert!(reply.contains("execution"), "{reply}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_setting_the_instrument_changes_by_itself_is_rejected() {
    // The SR830 raises a time constant below the minimum its slope and reserve allow.
    let mut instrument = Instrument::new(Model::Sr830);
    instrument.override_setting = Some(("OFLT".into(), 9));
    let (_rig, port) = scripted(instrument);
    let err = LockIn::new(port, "lia", config(Model::Sr830)).unwrap_err();
    match err {
        LockInError::Link(LinkError::Rejected { command, reply, .. }) => {
            assert_eq!(command, "OFLT 8");
            assert!(reply.contains("reads back 9"), "{reply}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn self_test_failures_stop_the_set_up_but_a_lost_backup_does_not() {
    let mut instrument = Instrument::new(Model::Sr830);
    instrument.errs = 0x04; // RAM error
    let (rig, port) = scripted(instrument);
    let err = LockIn::new(port, "lia", config(Model::Sr830)).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Rejected);
    assert!(err.to_string().contains("RAM"), "{err}");
    assert!(!rig.programmed());

    let mut instrument = Instrument::new(Model::Sr830);
    instrument.errs = 0x02; // battery backup: settings were lost, the instrument works
    let (_rig, port) = scripted(instrument);
    let lockin = LockIn::new(port, "lia", config(Model::Sr830)).unwrap();
    assert_eq!(lockin.error_status(), 2);
    assert_eq!(Model::Sr830.error_status_names(2), ["battery backup"]);
    assert_eq!(
        Model::Sr860.error_status_names(0x81),
        ["10 MHz clock input", "USB host"]
    );
}

#[test]
fn a_silent_instrument_times_out() {
    let mut instrument = Instrument::new(Model::Sr830);
    instrument.silent.push("*IDN?".into());
    let (_rig, port) = scripted(instrument);
    let err = LockIn::new(port, "lia", config(Model::Sr830)).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Timeout, "{err}");
}

// --- readings ------------------------------------------------------------------------------

#[test]
fn a_reading_is_r_and_the_reference_frequency_of_one_snapshot() {
    for model in [Model::Sr830, Model::Sr860] {
        let (rig, mut lockin) = open(model);
        let reading = lockin.read().unwrap();
        assert_eq!(reading.r_v_rms, 1.23456e-3);
        assert_eq!(reading.reference_hz, 70.0012);
        assert_eq!(reading.status, StatusFlags::default());
        let snap = match model {
            Model::Sr830 => "SNAP? 3,9",
            Model::Sr860 => "SNAP? 2,16",
        };
        assert_eq!(rig.log(), [snap, "LIAS?"]);
        assert_eq!(lockin.stats().readings, 1);
    }
}

#[test]
fn the_internal_reference_reads_the_internal_frequency_on_the_sr860() {
    let (rig, port) = scripted(Instrument::new(Model::Sr860));
    let config = LockInConfig {
        reference: ReferenceSource::Internal,
        ..config(Model::Sr860)
    };
    let mut lockin = LockIn::new(port, "lia", config).unwrap();
    assert_eq!(rig.with(|i| i.settings["RSRC"]), 0);
    rig.clear_log();
    lockin.read().unwrap();
    assert_eq!(rig.log()[0], "SNAP? 2,15");
}

#[test]
fn replies_may_end_with_cr_lf_or_crlf_and_arrive_in_pieces() {
    for end in ["\r", "\n", "\r\n"] {
        let mut instrument = Instrument::new(Model::Sr830);
        instrument.end = end;
        let (_rig, mut port) = scripted(instrument);
        port.chunk = 3;
        let mut lockin = LockIn::new(port, "lia", config(Model::Sr830)).unwrap();
        for _ in 0..3 {
            assert_eq!(lockin.read().unwrap().reference_hz, 70.0012, "{end:?}");
        }
        assert_eq!(lockin.stats().dropped_bytes, 0);
    }
}

#[test]
fn malformed_snapshots_are_protocol_errors_and_the_next_reading_works() {
    let (rig, mut lockin) = open(Model::Sr830);
    for bad in [
        "abc,70", "1.0", "1.0,70,3", "1.0,nan", "1.0,inf", "1.0,-70", ",", "1.0;70", "1e999,7",
    ] {
        rig.with(|i| i.snaps.push_back(bad.into()));
        let err = lockin.read().unwrap_err();
        assert_eq!(err.kind(), ErrorKind::Protocol, "{bad:?}: {err}");
        assert!(err.to_string().contains("SNAP? 3,9"), "{err}");
        let reading = lockin.read().unwrap();
        assert_eq!(reading.r_v_rms, 1.23456e-3, "after {bad:?}");
    }
}

#[test]
fn a_malformed_status_is_a_protocol_error() {
    let (rig, mut lockin) = open(Model::Sr830);
    for bad in ["256", "-1", "x", "1.5", "0x08"] {
        rig.with(|i| i.lias.push_back(bad.into()));
        let err = lockin.read().unwrap_err();
        assert_eq!(err.kind(), ErrorKind::Protocol, "{bad:?}: {err}");
        assert!(err.to_string().contains("LIAS?"), "{err}");
    }
    // 16-bit values are the SR860's, not the SR830's.
    let (rig, mut lockin) = open(Model::Sr860);
    rig.with(|i| i.lias.push_back("4096".into()));
    assert_eq!(lockin.read().unwrap().status.bits, 4096);
}

#[test]
fn overloads_are_faults_that_carry_the_reading() {
    for (model, bits, what) in [
        (Model::Sr830, 1, "input overload"),
        (Model::Sr830, 2, "filter overload"),
        (Model::Sr830, 4, "output overload"),
        (Model::Sr860, 16, "input overload"),
        (Model::Sr860, 64, "filter overload"),
        (Model::Sr860, 1, "output overload"),
        (Model::Sr860, 2, "output overload"),
    ] {
        let (rig, mut lockin) = open(model);
        rig.with(|i| i.lias.push_back(bits.to_string()));
        let err = lockin.read().unwrap_err();
        assert_eq!(err.kind(), ErrorKind::Rejected, "{model} {bits}");
        assert_eq!(err.fault(), Some(Fault::Overload), "{model} {bits}");
        assert!(err.to_string().contains(what), "{model} {bits}: {err}");
        let reading = err.reading().unwrap();
        assert_eq!(reading.r_v_rms, 1.23456e-3);
        assert_eq!(reading.status.bits, bits);
        assert_eq!(lockin.stats().faults, 1);
        // The register was cleared by reading it: the next reading is clean.
        lockin.read().unwrap();
    }
}

#[test]
fn a_reference_unlock_is_a_fault_before_an_overload() {
    for model in [Model::Sr830, Model::Sr860] {
        let (rig, mut lockin) = open(model);
        rig.with(|i| i.lias.push_back("8".into()));
        let err = lockin.read().unwrap_err();
        assert_eq!(err.fault(), Some(Fault::ReferenceUnlock), "{model}");
        assert_eq!(err.kind(), ErrorKind::Rejected);
        rig.with(|i| {
            i.lias.push_back(match model {
                Model::Sr830 => "9".into(),
                Model::Sr860 => "24".into(),
            })
        });
        let err = lockin.read().unwrap_err();
        assert_eq!(err.fault(), Some(Fault::ReferenceUnlock), "{model}");
        let text = err.to_string();
        assert!(
            text.contains("reference unlock") && text.contains("input overload"),
            "{text}"
        );
    }
}

#[test]
fn informational_status_bits_do_not_fail_a_reading() {
    let (rig, mut lockin) = open(Model::Sr830);
    rig.with(|i| i.lias.push_back("112".into())); // RANGE, TC, TRIG
    let reading = lockin.read().unwrap();
    assert!(reading.status.frequency_range_changed && reading.status.time_constant_changed);
    assert_eq!(reading.fault(), None);

    let (rig, mut lockin) = open(Model::Sr860);
    // Sync-filter frequency out of range, data-channel display overloads, scan events.
    rig.with(|i| {
        i.lias
            .push_back(((1 << 5) | (0xF << 8) | (7 << 12)).to_string())
    });
    assert_eq!(lockin.read().unwrap().fault(), None);
}

#[test]
fn the_status_clearing_at_set_up_hides_its_own_unlock() {
    // The scripted instrument latches "9" (unlock + overload) during set-up.
    let (_rig, mut lockin) = open(Model::Sr830);
    assert!(lockin.read().is_ok());
}

#[test]
fn a_late_reply_is_dropped_not_taken_for_the_next_one() {
    let (rig, mut lockin) = open(Model::Sr830);
    rig.with(|i| i.silent.push("SNAP? 3,9".into()));
    let err = lockin.read().unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Timeout, "{err}");
    // The answer turns up after the deadline, and a different one is due next.
    rig.inbox.lock().unwrap().extend(b"9.9,1.0\r");
    rig.with(|i| {
        i.silent.clear();
        i.snaps.push_back("2.5e-3,70.5".into());
    });
    let reading = lockin.read().unwrap();
    assert_eq!((reading.r_v_rms, reading.reference_hz), (2.5e-3, 70.5));
    assert_eq!(lockin.stats().dropped_bytes, 8);
}

#[test]
fn a_missing_status_reply_times_out() {
    let (rig, mut lockin) = open(Model::Sr860);
    rig.with(|i| i.silent.push("LIAS?".into()));
    assert_eq!(lockin.read().unwrap_err().kind(), ErrorKind::Timeout);
}

#[test]
fn an_unplugged_instrument_is_disconnected() {
    let (rig, mut lockin) = open(Model::Sr830);
    *rig.closed.lock().unwrap() = true;
    assert_eq!(lockin.read().unwrap_err().kind(), ErrorKind::Disconnected);
}

// --- parsers -------------------------------------------------------------------------------

#[test]
fn number_lists_parse_as_the_manual_shows_them() {
    assert_eq!(
        parse_numbers("0.951359,0.0253297,1000.00,1.234"),
        Ok(vec![0.951359, 0.0253297, 1000.0, 1.234])
    );
    assert_eq!(parse_numbers("-1.01026"), Ok(vec![-1.01026]));
    assert_eq!(
        parse_numbers(" -1.234567e-009 , +7.654321e-009\r\n"),
        Ok(vec![-1.234567e-9, 7.654321e-9])
    );
    assert_eq!(parse_numbers(".5E1"), Ok(vec![5.0]));
    assert_eq!(parse_numbers(""), Err(ReplyError::Empty));
    assert_eq!(parse_numbers(" \r"), Err(ReplyError::Empty));
    assert!(matches!(
        parse_numbers("1,,2"),
        Err(ReplyError::NotANumber { index: 1, .. })
    ));
    assert!(matches!(
        parse_numbers("1,2,"),
        Err(ReplyError::NotANumber { index: 2, .. })
    ));
    assert!(matches!(
        parse_numbers("1 2"),
        Err(ReplyError::NotANumber { index: 0, .. })
    ));
    assert!(matches!(
        parse_numbers("NaN"),
        Err(ReplyError::NotFinite { index: 0 })
    ));
    assert!(matches!(
        parse_numbers("1,-inf"),
        Err(ReplyError::NotFinite { index: 1 })
    ));
    let many = vec!["1"; MAX_VALUES + 5].join(",");
    assert!(matches!(
        parse_numbers(&many),
        Err(ReplyError::Count { .. })
    ));
    assert_eq!(parse_snapshot("1e-3,0"), Ok((1e-3, 0.0)));
    assert!(matches!(
        parse_snapshot("1e-3"),
        Err(ReplyError::Count {
            expected: 2,
            got: 1
        })
    ));
    assert!(matches!(
        parse_snapshot("1,-0.5"),
        Err(ReplyError::NegativeFrequency(_))
    ));
}

#[test]
fn integers_are_plain_decimal_within_range() {
    assert_eq!(parse_integer("0", 255), Ok(0));
    assert_eq!(parse_integer(" 255\r", 255), Ok(255));
    assert_eq!(parse_integer("+8", 255), Ok(8));
    for bad in [
        "256",
        "-1",
        "",
        "+",
        "1.0",
        "0x1",
        "1 2",
        "99999999999999999999",
        "٣",
    ] {
        assert!(parse_integer(bad, 255).is_err(), "{bad:?}");
    }
    assert_eq!(parse_integer("65535", 0xFFFF), Ok(65535));
}

#[test]
fn status_bits_decode_per_model() {
    let s = parse_status(Model::Sr830, "15").unwrap();
    assert!(s.input_overload && s.filter_overload && s.output_overload && s.reference_unlock);
    let s = parse_status(Model::Sr860, "15").unwrap();
    // SR860 bit 2 is unused; bits 0 and 1 are the output overloads, bit 3 the unlock.
    assert!(s.output_overload && s.reference_unlock && !s.input_overload && !s.filter_overload);
    assert_eq!(
        parse_status(Model::Sr860, "16").unwrap().fault(),
        Some(Fault::Overload)
    );
    assert_eq!(parse_status(Model::Sr830, "0").unwrap().fault(), None);
    assert!(parse_status(Model::Sr830, "300").is_err());
}

#[test]
fn identities_split_into_their_fields() {
    let id = parse_identity("Stanford_Research_Systems,SR830,s/n81768,ver1.07 \r").unwrap();
    assert_eq!(
        (
            id.manufacturer.as_str(),
            id.model.as_str(),
            id.serial.as_str(),
            id.firmware.as_str()
        ),
        ("Stanford_Research_Systems", "SR830", "s/n81768", "ver1.07")
    );
    let id = parse_identity("SRS,SR860").unwrap();
    assert_eq!((id.model.as_str(), id.serial.as_str()), ("SR860", ""));
    assert!(parse_identity("SR830").is_err());
    assert!(parse_identity(",SR830").is_err());
    assert!(parse_identity("").is_err());
}

#[test]
fn replies_are_framed_at_cr_or_lf() {
    let mut buf = b"1.0,2.0\r\n\r\n3\r4\n5".to_vec();
    assert_eq!(take_reply(&mut buf), Ok(Some("1.0,2.0".into())));
    assert_eq!(take_reply(&mut buf), Ok(Some("3".into())));
    assert_eq!(take_reply(&mut buf), Ok(Some("4".into())));
    assert_eq!(take_reply(&mut buf), Ok(None));
    assert_eq!(buf, b"5");
    let mut buf = vec![0xFF, 0xFE, b'\r', b'7', b'\r'];
    assert_eq!(take_reply(&mut buf), Err(ReplyError::NotText));
    assert_eq!(take_reply(&mut buf), Ok(Some("7".into())));
    let mut buf = vec![b'1'; MAX_REPLY + 1];
    assert_eq!(take_reply(&mut buf), Err(ReplyError::TooLong));
    assert!(buf.is_empty());
    let mut buf = vec![b'1'; MAX_REPLY + 1];
    buf.push(b'\n');
    assert_eq!(take_reply(&mut buf), Err(ReplyError::TooLong));
    assert!(buf.is_empty());
}

/// Numbers as the instruments and as Rust print them.
fn formatted(value: f64, style: u8) -> String {
    match style % 4 {
        0 => format!("{value}"),
        1 => format!("{value:e}"),
        2 => format!("{value:E}"),
        _ => format!("{value:+e}"),
    }
}

proptest! {
    #[test]
    fn no_bytes_panic_the_framing_or_the_parsers(
        chunks in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..200), 0..8),
    ) {
        let mut buf = Vec::new();
        for chunk in &chunks {
            buf.extend_from_slice(chunk);
            while let Ok(Some(reply)) = take_reply(&mut buf) {
                let _ = parse_numbers(&reply);
                let _ = parse_snapshot(&reply);
                let _ = parse_integer(&reply, 0xFFFF);
                let _ = parse_status(Model::Sr830, &reply);
                let _ = parse_status(Model::Sr860, &reply);
                let _ = parse_identity(&reply);
            }
            let text = String::from_utf8_lossy(chunk);
            let _ = parse_numbers(&text);
            let _ = parse_snapshot(&text);
            let _ = parse_integer(&text, u32::MAX);
            let _ = parse_identity(&text);
        }
    }

    #[test]
    fn no_text_panics_the_parsers(text in "\\PC{0,120}") {
        let _ = parse_numbers(&text);
        let _ = parse_snapshot(&text);
        let _ = parse_integer(&text, 0xFF);
        let _ = parse_identity(&text);
    }

    #[test]
    fn formatted_number_lists_round_trip(
        values in prop::collection::vec(
            prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO,
            1..=MAX_VALUES,
        ),
        style in any::<u8>(),
        pad in prop::sample::select(vec!["", " ", "  "]),
        end in prop::sample::select(vec!["", "\r", "\n", "\r\n"]),
    ) {
        let fields: Vec<String> =
            values.iter().map(|&v| format!("{pad}{}{pad}", formatted(v, style))).collect();
        let reply = format!("{}{end}", fields.join(","));
        let parsed = parse_numbers(&reply).unwrap();
        prop_assert_eq!(
            parsed.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            values.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
    }

    #[test]
    fn instrument_precision_numbers_parse_as_printed(
        r in -1e3f64..1e3,
        f in 0f64..1e6,
        digits in 0usize..10,
    ) {
        // `%.{digits}e` with a three-digit exponent, as the SR830 prints buffer values.
        let print = |v: f64| {
            let s = format!("{v:.digits$e}");
            let (mantissa, exp) = s.split_once('e').unwrap();
            let exp: i32 = exp.parse().unwrap();
            format!("{mantissa}e{}{:03}", if exp < 0 { '-' } else { '+' }, exp.abs())
        };
        let (pr, pf) = (print(r), print(f));
        let (gr, gf) = parse_snapshot(&format!("{pr},{pf}")).unwrap();
        prop_assert_eq!(gr, pr.parse::<f64>().unwrap());
        prop_assert_eq!(gf, pf.parse::<f64>().unwrap());
    }

    #[test]
    fn status_registers_round_trip_and_decode_consistently(bits in 0u32..=0xFFFF) {
        prop_assert_eq!(parse_integer(&format!("{bits}\r"), 0xFFFF), Ok(bits));
        let sr860 = parse_status(Model::Sr860, &bits.to_string()).unwrap();
        prop_assert_eq!(sr860.bits, bits);
        prop_assert_eq!(sr860.reference_unlock, bits & 8 != 0);
        prop_assert_eq!(sr860.fault().is_some(), bits & 0b101_1011 != 0);
        match parse_status(Model::Sr830, &bits.to_string()) {
            Ok(sr830) => {
                prop_assert!(bits <= 0xFF);
                prop_assert_eq!(sr830.fault().is_some(), bits & 0x0F != 0);
                prop_assert_eq!(sr830.fault() == Some(Fault::ReferenceUnlock), bits & 8 != 0);
            }
            Err(_) => prop_assert!(bits > 0xFF),
        }
    }

    #[test]
    fn snapshots_round_trip(
        r in prop::num::f64::NORMAL | prop::num::f64::ZERO,
        f in 0f64..1e7,
    ) {
        prop_assert_eq!(parse_snapshot(&format!("{r},{f}\r")), Ok((r, f)));
    }
}
