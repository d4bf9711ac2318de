//! The trigger-box driver: patterns armed in DAQ ticks, fired reports on the DAQ clock,
//! garbage counted and skipped, refusals surfaced.

mod support;

use std::sync::Arc;
use std::time::Duration;

use drivers::trigger_box::{parse_report, Report, ReportError, TriggerBox};
use drivers::{Error, ErrorKind, TriggerOutput, TriggerPattern};
use proptest::prelude::*;
use support::ScriptedPort;

fn trigger_device() -> ScriptedPort {
    ScriptedPort::new(Box::new(|line| {
        let reply = match line.split_whitespace().collect::<Vec<_>>().as_slice() {
            ["ARM", _, _, _, pairs] if pairs.parse::<u32>().is_ok_and(|p| p > 1500) => {
                "ERR too many pairs\n".to_owned()
            }
            ["ARM", start, spacing, period, pairs] => {
                let (start, spacing, period, pairs): (u64, u64, u64, u32) = (
                    start.parse().unwrap(),
                    spacing.parse().unwrap(),
                    period.parse().unwrap(),
                    pairs.parse().unwrap(),
                );
                let mut r = "OK\nnoise line\n".to_owned();
                for k in 0..2 * pairs {
                    let tick = start + u64::from(k / 2) * period + u64::from(k % 2) * spacing + 1; // 1 tick late
                    r += &format!("FIRED {k} {tick}\n");
                }
                r
            }
            _ => "OK\n".to_owned(),
        };
        reply.into_bytes()
    }))
}

#[test]
fn a_pattern_is_armed_in_ticks_and_every_pulse_reported_on_the_daq_clock() {
    let port = trigger_device();
    let log = Arc::clone(&port.log);
    let mut tb = TriggerBox::new(port, "trig", 20_000.0, Duration::from_millis(200)).unwrap();
    let pattern = TriggerPattern {
        start_s: 1.0,
        pair_spacing_s: 0.004,
        period_s: 0.2,
        pairs: 3,
    };
    tb.arm(&pattern).unwrap();
    assert_eq!(log.lock().unwrap().last().unwrap(), "ARM 20000 80 4000 3");
    let mut fired = Vec::new();
    tb.poll_fired(&mut fired).unwrap();
    assert_eq!(fired.len(), 6);
    for f in &fired {
        let late = f.device_time_s - pattern.pulse_time(f.pulse);
        assert!(
            (late - 1.0 / 20_000.0).abs() < 1e-9,
            "pulse {} late by {late}",
            f.pulse
        );
    }
    assert_eq!(tb.stats().garbage_lines, 1);
    assert_eq!(tb.stats().fired, 6);
}

#[test]
fn refusals_and_impossible_patterns_are_errors() {
    let mut tb = TriggerBox::new(
        trigger_device(),
        "trig",
        20_000.0,
        Duration::from_millis(200),
    )
    .unwrap();
    let too_long = TriggerPattern {
        start_s: 0.0,
        pair_spacing_s: 0.004,
        period_s: 0.2,
        pairs: 2000,
    };
    assert_eq!(tb.arm(&too_long).unwrap_err().kind(), ErrorKind::Rejected);
    let inverted = TriggerPattern {
        start_s: 0.0,
        pair_spacing_s: 0.3,
        period_s: 0.2,
        pairs: 2,
    };
    assert_eq!(
        tb.arm(&inverted).unwrap_err().kind(),
        ErrorKind::InvalidArgument
    );
    let negative = TriggerPattern {
        start_s: -1.0,
        ..inverted
    };
    assert_eq!(
        tb.arm(&negative).unwrap_err().kind(),
        ErrorKind::InvalidArgument
    );
}

#[test]
fn reports_parse() {
    assert_eq!(
        parse_report("FIRED 3 123456"),
        Ok(Report::Fired {
            pulse: 3,
            tick: 123_456
        })
    );
    assert_eq!(parse_report("OK\r"), Ok(Report::Ok));
    assert_eq!(
        parse_report("ERR armed"),
        Err(ReportError::Refused("armed".into()))
    );
    assert!(matches!(
        parse_report("FIRED 3"),
        Err(ReportError::Garbage(_))
    ));
    assert!(matches!(
        parse_report("FIRED -1 5"),
        Err(ReportError::Garbage(_))
    ));
    assert!(matches!(
        parse_report("FIRED 1 2 3"),
        Err(ReportError::Garbage(_))
    ));
}

proptest! {
    #[test]
    fn any_line_never_panics_the_report_parser(line in ".{0,200}") {
        let _ = parse_report(&line);
    }

    #[test]
    fn every_fired_report_round_trips(pulse in any::<u32>(), tick in any::<u64>()) {
        prop_assert_eq!(parse_report(&format!("FIRED {pulse} {tick}")), Ok(Report::Fired { pulse, tick }));
    }
}
