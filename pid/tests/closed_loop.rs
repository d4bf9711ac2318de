//! The Γ-loop tuning on a shaker-like plant (first order, τ = 0.1 s, 1.1 Γ/V, one or two
//! updates of delay): zero steady-state error after a step, and a 5 % drop of the plant gain
//! (a transition of the grains) recovered to within 0.5 % of the setpoint.
//! `cargo run -p pid --example closed_loop` prints the same figures.

mod support;

use pid::Pid;
use support::{gamma_loop_gains, step_and_drop, Fopdt, DT};

#[test]
fn step_settles_with_zero_steady_state_error() {
    for delay in [1, 2] {
        let f = step_and_drop(gamma_loop_gains(), delay, 2.2, 400);
        assert!(
            f.final_error < 1e-9,
            "delay {delay}: steady-state error {}",
            f.final_error
        );
        assert!(
            f.settle_updates <= 30,
            "delay {delay}: settled after {} updates",
            f.settle_updates
        );
        assert!(
            f.overshoot < 0.10,
            "delay {delay}: overshoot {:.1} %",
            100.0 * f.overshoot
        );
    }
}

#[test]
fn five_percent_gain_drop_is_recovered_within_half_a_percent() {
    for delay in [1, 2] {
        let f = step_and_drop(gamma_loop_gains(), delay, 2.2, 400);
        assert!(
            f.drop_dip > 0.01,
            "delay {delay}: the drop must be seen ({})",
            f.drop_dip
        );
        assert!(
            f.drop_dip < 0.05,
            "delay {delay}: dip {:.2} % not below the open-loop 5 %",
            100.0 * f.drop_dip
        );
        assert!(
            f.recover_updates <= 25,
            "delay {delay}: back within 0.5 % after {} updates",
            f.recover_updates
        );
        assert!(
            f.recovered_error < 1e-9,
            "delay {delay}: residual error {}",
            f.recovered_error
        );
    }
}

#[test]
fn slew_and_amplitude_limits_do_not_leave_an_offset() {
    // Soft-start-like: the output may rise only 2 V/s and never above 2.5 V.
    let gains = gamma_loop_gains().with_limits(0.0, 2.5).with_slew_rate(2.0);
    let mut plant = Fopdt::new(1.1, 0.1, 2, DT);
    let mut pid = Pid::new(gains).unwrap();
    let mut peak: f64 = 0.0;
    for _ in 0..600 {
        let u = pid.update(2.2, plant.y(), DT).unwrap().value;
        peak = peak.max(plant.step(u));
    }
    assert!((plant.y() - 2.2).abs() < 1e-9, "final Γ {}", plant.y());
    assert!(
        peak < 2.2 * 1.05,
        "overshoot after the slew-limited rise: peak {peak}"
    );
}

#[test]
fn an_outer_drive_limit_reported_by_track_causes_no_windup() {
    // The daemon's drive stage refuses more than 1.5 V for 300 updates, then lets go.
    let mut plant = Fopdt::new(1.1, 0.1, 1, DT);
    let mut pid = Pid::new(gamma_loop_gains()).unwrap();
    for _ in 0..300 {
        let u = pid.update(2.2, plant.y(), DT).unwrap().value.min(1.5);
        pid.track(u).unwrap();
        plant.step(u);
    }
    let mut peak: f64 = 0.0;
    for _ in 0..300 {
        let u = pid.update(2.2, plant.y(), DT).unwrap().value;
        peak = peak.max(plant.step(u));
    }
    assert!(
        peak < 2.2 * 1.05,
        "peak {peak} after the outer limit was released"
    );
    assert!((plant.y() - 2.2).abs() < 1e-9);
}
