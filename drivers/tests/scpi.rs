//! The SCPI function-generator driver against a scripted instrument.

mod support;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use drivers::scpi::{parse_error_reply, FunctionGenerator, GeneratorConfig, Load};
use drivers::{DriveOutput, Error, ErrorKind, LinkError};
use support::ScriptedPort;

/// A 33220A-like instrument: answers queries, keeps an error queue, refuses VOLT above 10 Vpp.
fn instrument() -> ScriptedPort {
    let errors: Arc<Mutex<Vec<String>>> = Arc::default();
    ScriptedPort::new(Box::new(move |line| {
        let mut errors = errors.lock().unwrap();
        let reply = match line {
            "*IDN?" => "Agilent Technologies,33220A,MY0000,2.02\n".to_owned(),
            "*OPC?" => "1\n".to_owned(),
            "SYST:ERR?" => {
                if errors.is_empty() {
                    "+0,\"No error\"\n".to_owned()
                } else {
                    format!("{}\n", errors.remove(0))
                }
            }
            l if l.starts_with("VOLT ") => {
                let v: f64 = l[5..].parse().unwrap_or(f64::NAN);
                if v.is_nan() || v > 10.0 {
                    errors.push("-222,\"Data out of range\"".into());
                }
                String::new()
            }
            _ => String::new(),
        };
        reply.into_bytes()
    }))
}

fn config(load_setting: Load) -> GeneratorConfig {
    GeneratorConfig {
        load_setting,
        max_amplitude_v: 8.0,
        min_update_interval: Duration::ZERO,
        reply_timeout: Duration::from_millis(200),
        ..GeneratorConfig::default()
    }
}

fn commands(log: &support::Log) -> Vec<String> {
    log.lock()
        .unwrap()
        .iter()
        .filter(|l| *l != "SYST:ERR?")
        .cloned()
        .collect()
}

#[test]
fn set_up_programs_a_sine_with_the_output_off() {
    let port = instrument();
    let log = Arc::clone(&port.log);
    let generator = FunctionGenerator::new(port, "fg", config(Load::HighZ)).unwrap();
    assert!(generator.identity().contains("33220A"));
    assert_eq!(
        commands(&log),
        [
            "*IDN?",
            "*RST",
            "OUTP OFF",
            "OUTP:LOAD INF",
            "FUNC SIN",
            "VOLT:UNIT VPP",
            "FREQ 70",
            "VOLT:OFFS 0",
            "*OPC?"
        ]
    );
}

#[test]
fn amplitude_is_the_real_one_whatever_the_load_setting() {
    for (setting, vpp) in [
        (Load::HighZ, "VOLT 3.000000"),
        (Load::Ohms50, "VOLT 1.500000"),
    ] {
        let port = instrument();
        let log = Arc::clone(&port.log);
        let mut generator = FunctionGenerator::new(port, "fg", config(setting)).unwrap();
        log.lock().unwrap().clear();
        generator.set_amplitude(1.5).unwrap();
        // 1.5 V peak at the amplifier's high-Z input is 3 Vpp; a generator set for 50 Ω
        // doubles into high-Z, so it is told half of that.
        assert_eq!(commands(&log), [vpp, "OUTP ON"], "{setting:?}");
        assert_eq!(generator.amplitude(), 1.5);
    }
}

#[test]
fn an_instrument_error_names_the_command_that_caused_it() {
    let mut generator = FunctionGenerator::new(instrument(), "fg", config(Load::HighZ)).unwrap();
    let err = generator.set_amplitude(6.0).unwrap_err(); // 12 Vpp: refused by the instrument
    assert_eq!(err.kind(), ErrorKind::Rejected);
    match &err {
        LinkError::Rejected { command, reply, .. } => {
            assert_eq!(command, "VOLT 12.000000");
            assert!(reply.contains("Data out of range"));
        }
        other => panic!("{other:?}"),
    }
    // The queue was drained: the next command works.
    generator.set_amplitude(1.0).unwrap();
}

#[test]
fn out_of_range_amplitudes_are_refused_before_reaching_the_instrument() {
    let port = instrument();
    let log = Arc::clone(&port.log);
    let mut generator = FunctionGenerator::new(port, "fg", config(Load::HighZ)).unwrap();
    log.lock().unwrap().clear();
    for bad in [-0.1, 8.5, f64::NAN, f64::INFINITY] {
        assert_eq!(
            generator.set_amplitude(bad).unwrap_err().kind(),
            ErrorKind::InvalidArgument
        );
    }
    assert!(log.lock().unwrap().is_empty());
}

#[test]
fn zero_amplitude_and_make_safe_switch_the_output_off() {
    let port = instrument();
    let log = Arc::clone(&port.log);
    let mut generator = FunctionGenerator::new(port, "fg", config(Load::HighZ)).unwrap();
    generator.set_amplitude(1.0).unwrap();
    log.lock().unwrap().clear();
    generator.set_amplitude(0.0).unwrap();
    assert_eq!(commands(&log), ["OUTP OFF"]);
    generator.set_amplitude(1.0).unwrap();
    log.lock().unwrap().clear();
    generator.make_safe().unwrap();
    assert_eq!(commands(&log), ["OUTP OFF"]);
}

#[test]
fn updates_faster_than_the_rate_limit_are_held_and_the_latest_sent() {
    let port = instrument();
    let log = Arc::clone(&port.log);
    let cfg = GeneratorConfig {
        min_update_interval: Duration::from_millis(50),
        ..config(Load::HighZ)
    };
    let mut generator = FunctionGenerator::new(port, "fg", cfg).unwrap();
    generator.set_amplitude(1.0).unwrap();
    generator.set_amplitude(1.1).unwrap();
    generator.set_amplitude(1.2).unwrap();
    assert!(generator.has_pending());
    std::thread::sleep(Duration::from_millis(60));
    generator.flush_pending().unwrap();
    assert!(!generator.has_pending());
    let volts: Vec<String> = commands(&log)
        .into_iter()
        .filter(|c| c.starts_with("VOLT "))
        .collect();
    assert_eq!(volts[volts.len() - 2..], ["VOLT 2.000000", "VOLT 2.400000"]);
}

#[test]
fn a_silent_instrument_times_out_and_an_unplugged_one_is_disconnected() {
    let silent = ScriptedPort::new(Box::new(|_| Vec::new()));
    let err = FunctionGenerator::new(silent, "fg", config(Load::HighZ)).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Timeout, "{err}");
    assert!(err.to_string().contains("*IDN?"), "{err}");

    let port = instrument();
    let closed = Arc::clone(&port.closed);
    let mut generator = FunctionGenerator::new(port, "fg", config(Load::HighZ)).unwrap();
    *closed.lock().unwrap() = true;
    assert_eq!(
        generator.set_amplitude(1.0).unwrap_err().kind(),
        ErrorKind::Disconnected
    );
}

#[test]
fn error_replies_parse() {
    assert_eq!(parse_error_reply("+0,\"No error\""), Some(0));
    assert_eq!(parse_error_reply("-222,\"Data out of range\""), Some(-222));
    assert_eq!(parse_error_reply("garbage"), None);
}

/// A generator dropped while driving (its owner panicked or returned early) turns the
/// output off as its last command; one already off is left alone.
#[test]
fn dropping_a_driving_generator_turns_the_output_off() {
    let port = instrument();
    let log = Arc::clone(&port.log);
    let mut generator = FunctionGenerator::new(port, "fg", config(Load::HighZ)).unwrap();
    generator.set_amplitude(1.0).unwrap();
    assert_eq!(commands(&log).last().map(String::as_str), Some("OUTP ON"));
    drop(generator);
    assert_eq!(commands(&log).last().map(String::as_str), Some("OUTP OFF"));

    let port = instrument();
    let log = Arc::clone(&port.log);
    let mut generator = FunctionGenerator::new(port, "fg", config(Load::HighZ)).unwrap();
    generator.set_amplitude(1.0).unwrap();
    generator.make_safe().unwrap();
    let before = commands(&log).len();
    drop(generator);
    assert_eq!(commands(&log).len(), before, "{:?}", commands(&log));
}
