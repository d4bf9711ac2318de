//! One test per feature of the controller, on hand-computed values.

use pid::{Gains, Limit, Mode, Pid, PidError};

const DT: f64 = 0.05;

fn p_only(kp: f64) -> Gains {
    Gains::pid(kp, f64::INFINITY, 0.0)
}

#[test]
fn refuses_non_finite_inputs_and_bad_dt_without_changing_state() {
    let mut pid = Pid::new(Gains::pid(1.0, 1.0, 0.1)).unwrap();
    pid.update(1.0, 0.5, DT).unwrap();
    let before = pid.clone().update(1.0, 0.5, DT).unwrap();
    for (r, y, dt) in [
        (f64::NAN, 0.5, DT),
        (1.0, f64::INFINITY, DT),
        (1.0, 0.5, f64::NAN),
        (1.0, 0.5, 0.0),
        (1.0, 0.5, -DT),
    ] {
        let err = pid.update(r, y, dt).unwrap_err();
        assert!(matches!(
            err,
            PidError::NonFinite { .. } | PidError::NonPositiveDt(_)
        ));
    }
    assert!(pid.track(f64::NAN).is_err());
    assert!(pid.set_manual_output(f64::NEG_INFINITY).is_err());
    assert_eq!(
        pid.update(1.0, 0.5, DT).unwrap(),
        before,
        "errors must not touch the state"
    );
}

#[test]
fn refuses_invalid_gains_naming_the_field() {
    let ok = Gains::pid(1.0, 1.0, 0.1).with_limits(0.0, 5.0);
    let cases: [(&str, Gains); 8] = [
        ("kp", Gains { kp: f64::NAN, ..ok }),
        ("ti", Gains { ti: 0.0, ..ok }),
        ("td", Gains { td: -1.0, ..ok }),
        (
            "tf",
            Gains {
                tf: f64::INFINITY,
                ..ok
            },
        ),
        ("tt", Gains { tt: 0.0, ..ok }),
        ("out_min", Gains { out_min: 6.0, ..ok }),
        (
            "out_max",
            Gains {
                out_max: f64::NAN,
                ..ok
            },
        ),
        (
            "slew_rate",
            Gains {
                slew_rate: 0.0,
                ..ok
            },
        ),
    ];
    for (field, gains) in cases {
        match Pid::new(gains) {
            Err(PidError::InvalidGains { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: expected InvalidGains, got {other:?}"),
        }
    }
    let mut pid = Pid::new(ok).unwrap();
    assert!(pid.set_gains(Gains { tt: -1.0, ..ok }).is_err());
    assert_eq!(*pid.gains(), ok);
}

#[test]
fn proportional_term_with_setpoint_weight() {
    let mut pid = Pid::new(Gains {
        b: 0.5,
        ..p_only(2.0)
    })
    .unwrap();
    let out = pid.update(3.0, 1.0, DT).unwrap();
    assert_eq!(out.terms.p, 2.0 * (0.5 * 3.0 - 1.0));
    assert_eq!(out.value, 1.0);
    assert_eq!(out.limit, Limit::None);
}

#[test]
fn integral_accumulates_error_at_kp_over_ti() {
    let mut pid = Pid::new(Gains::pid(2.0, 0.5, 0.0)).unwrap();
    let mut last = 0.0;
    for k in 0..10 {
        let out = pid.update(1.0, 0.0, DT).unwrap();
        let expected_i = 2.0 / 0.5 * DT * f64::from(k);
        assert!(
            (out.terms.i - expected_i).abs() < 1e-12,
            "update {k}: {}",
            out.terms.i
        );
        assert!(out.value > last || k == 0);
        last = out.value;
    }
}

#[test]
fn derivative_on_measurement_gives_no_setpoint_kick() {
    let gains = Gains {
        tf: 0.01,
        ..Gains::pid(1.0, f64::INFINITY, 0.2)
    };
    let mut pid = Pid::new(gains).unwrap();
    pid.update(1.0, 1.0, DT).unwrap();
    let out = pid.update(2.0, 1.0, DT).unwrap();
    assert_eq!(
        out.terms.d, 0.0,
        "c = 0: a setpoint step must not reach the derivative"
    );

    let mut kicked = Pid::new(Gains { c: 1.0, ..gains }).unwrap();
    kicked.update(1.0, 1.0, DT).unwrap();
    let out = kicked.update(2.0, 1.0, DT).unwrap();
    assert!(
        out.terms.d > 0.0,
        "c = 1: the setpoint step does reach the derivative"
    );
}

#[test]
fn derivative_is_first_order_filtered() {
    let (kp, td, tf) = (1.5, 0.2, 0.1);
    let gains = Gains {
        tf,
        ..Gains::pid(kp, f64::INFINITY, td)
    };
    let mut pid = Pid::new(gains).unwrap();
    pid.update(0.0, 0.0, DT).unwrap();
    // A unit step down of the measurement: D jumps to kp·td/(tf + dt) and decays by tf/(tf + dt).
    let mut d = pid.update(0.0, -1.0, DT).unwrap().terms.d;
    assert!((d - kp * td / (tf + DT)).abs() < 1e-12);
    for _ in 0..5 {
        let next = pid.update(0.0, -1.0, DT).unwrap().terms.d;
        assert!((next - d * tf / (tf + DT)).abs() < 1e-12);
        d = next;
    }
}

#[test]
fn output_limits_clamp_and_are_reported() {
    let mut pid = Pid::new(p_only(10.0).with_limits(-1.0, 2.0)).unwrap();
    let high = pid.update(1.0, 0.0, DT).unwrap();
    assert_eq!(
        (high.value, high.limit, high.unlimited),
        (2.0, Limit::High, 10.0)
    );
    let low = pid.update(-1.0, 0.0, DT).unwrap();
    assert_eq!((low.value, low.limit), (-1.0, Limit::Low));
}

#[test]
fn slew_limit_ramps_the_output() {
    let mut pid = Pid::new(p_only(10.0).with_slew_rate(2.0)).unwrap();
    for k in 1..=5 {
        let out = pid.update(1.0, 0.0, DT).unwrap();
        assert!((out.value - 2.0 * DT * f64::from(k)).abs() < 1e-12);
        assert_eq!(out.limit, Limit::Slew);
    }
}

/// Where back-calculation holds the law above the applied output in a long saturation with
/// proportional error `kp·e`: kp·e·dt/ti = (1 − exp(−dt/tt))·(v − u), close to kp·e·tt/ti.
fn tracking_offset(kp_e: f64, ti: f64, tt: f64) -> f64 {
    kp_e * DT / ti / -(-DT / tt).exp_m1()
}

/// Saturate for `n` updates against an unreachable setpoint, return the integral term.
fn integral_after_saturation(gains: Gains, n: usize) -> f64 {
    let mut pid = Pid::new(gains).unwrap();
    let mut i = 0.0;
    for _ in 0..n {
        i = pid.update(10.0, 0.0, DT).unwrap().terms.i;
    }
    i
}

#[test]
fn back_calculation_stops_windup_at_the_output_limit() {
    let gains = Gains::pid(1.0, 0.5, 0.0).with_limits(0.0, 2.0);
    let i = integral_after_saturation(gains, 2000);
    // Tracking settles where kp/ti·e·dt = (1 − e^(−dt/tt))·(v − u), so i = u − P + (v − u).
    let expected = 2.0 - 10.0 + tracking_offset(1.0 * 10.0, 0.5, 0.5);
    assert!(
        (i - expected).abs() < 1e-6,
        "integral {i}, expected {expected}"
    );
    assert!(
        (integral_after_saturation(gains, 4000) - i).abs() < 1e-9,
        "no growth with time"
    );
}

#[test]
fn back_calculation_stops_windup_at_the_slew_limit() {
    let gains = Gains::pid(1.0, 0.5, 0.0).with_slew_rate(0.01);
    let short = integral_after_saturation(gains, 1000);
    let long = integral_after_saturation(gains, 2000);
    // The output itself keeps ramping (0.01 V/s), so the integral follows it, no faster.
    assert!(
        (long - short - 0.01 * 1000.0 * DT).abs() < 1e-3,
        "{short} → {long}"
    );
}

#[test]
fn tracking_an_external_saturation_stops_windup() {
    let gains = Gains::pid(1.0, 0.5, 0.0).with_limits(0.0, 5.0);
    let mut pid = Pid::new(gains).unwrap();
    let mut out = pid.update(10.0, 0.0, DT).unwrap();
    for _ in 0..2000 {
        pid.track(1.0).unwrap(); // the drive stage can only deliver 1 V
        out = pid.update(10.0, 0.0, DT).unwrap();
    }
    // The integrator settles where the law exceeds the applied 1 V by the tracking offset.
    let expected = 1.0 + tracking_offset(1.0 * 10.0, 0.5, 0.5);
    assert!(
        (out.unlimited - expected).abs() < 1e-6,
        "law asks {}",
        out.unlimited
    );
    // Starting from the tracked 1 V, one update's slew-free law is v; the output is clamped.
    assert_eq!(out.value, 5.0);
}

#[test]
fn tracked_output_is_the_slew_reference() {
    let mut pid = Pid::new(p_only(10.0).with_slew_rate(1.0)).unwrap();
    pid.update(0.0, 0.0, DT).unwrap();
    pid.track(3.0).unwrap();
    assert_eq!(pid.output(), 3.0);
    let out = pid.update(1.0, 0.0, DT).unwrap();
    assert!((out.value - (3.0 + DT)).abs() < 1e-12);
}

#[test]
fn manual_mode_follows_the_operator_and_returns_bumplessly() {
    let gains = Gains::pid(0.5, 0.3, 0.0)
        .with_limits(0.0, 5.0)
        .with_slew_rate(10.0);
    let mut pid = Pid::new(gains).unwrap();
    for _ in 0..50 {
        pid.update(2.0, 1.0, DT).unwrap();
    }
    let auto = pid.output();
    pid.set_mode(Mode::Manual);
    assert_eq!(
        pid.update(2.0, 1.0, DT).unwrap().value,
        auto,
        "auto → manual is bumpless"
    );
    pid.set_manual_output(1.0).unwrap();
    let mut u = auto;
    for _ in 0..100 {
        u = pid.update(2.0, 1.7, DT).unwrap().value;
    }
    assert_eq!(u, 1.0, "manual output reached at the slew rate");
    pid.set_mode(Mode::Automatic);
    let back = pid.update(2.0, 1.7, DT).unwrap().value;
    assert!(
        (back - 1.0).abs() < 1e-12,
        "manual → auto is bumpless: {back}"
    );
}

#[test]
fn gain_change_does_not_bump_the_output() {
    let gains = Gains::pid(0.5, 0.3, 0.0).with_limits(0.0, 5.0);
    let mut pid = Pid::new(gains).unwrap();
    for _ in 0..20 {
        pid.update(2.0, 1.5, DT).unwrap();
    }
    let mut unchanged = pid.clone();
    pid.set_gains(Gains {
        kp: 2.0,
        b: 0.7,
        ..gains
    })
    .unwrap();
    let retuned = pid.update(2.0, 1.5, DT).unwrap().value;
    let reference = unchanged.update(2.0, 1.5, DT).unwrap().value;
    assert!(
        (retuned - reference).abs() < 1e-12,
        "{retuned} vs {reference}"
    );
}

#[test]
fn reset_forgets_history_and_restarts_from_the_given_output() {
    let mut pid = Pid::new(Gains::pid(1.0, 0.2, 0.1).with_limits(0.0, 5.0)).unwrap();
    for _ in 0..50 {
        pid.update(3.0, 0.0, DT).unwrap();
    }
    pid.reset(1.5).unwrap();
    assert_eq!(pid.output(), 1.5);
    let out = pid.update(2.0, 2.0, DT).unwrap();
    assert_eq!(out.terms.d, 0.0, "no derivative from before the reset");
    assert_eq!(
        out.value, 1.5,
        "zero error: the output stays where reset put it"
    );
    pid.reset(9.0).unwrap();
    assert_eq!(pid.output(), 5.0, "reset output clamped to the limits");
}

#[test]
fn overflowing_inputs_are_refused_not_propagated() {
    let mut pid = Pid::new(Gains::pid(1e300, 1e-300, 0.0)).unwrap();
    let result = pid.update(1e300, -1e300, 1.0);
    assert!(result.is_err(), "{result:?}");
    assert!(pid.output().is_finite());
}
