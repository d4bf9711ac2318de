//! Properties that must hold for every tuning and every input sequence.

mod support;

use pid::{Gains, Mode, Pid};
use proptest::prelude::*;
use support::Fopdt;

fn gains() -> impl Strategy<Value = Gains> {
    (
        (0.01f64..10.0, 0.01f64..10.0, 0.0f64..1.0, 0.0f64..0.5),
        (0.0f64..1.0, 0.0f64..1.0, 0.01f64..10.0),
        (-5.0f64..5.0, 0.1f64..10.0, 0.1f64..100.0),
    )
        .prop_map(|((kp, ti, td, tf), (b, c, tt), (lo, span, slew))| Gains {
            kp,
            ti,
            td,
            tf,
            b,
            c,
            tt,
            out_min: lo,
            out_max: lo + span,
            slew_rate: slew,
        })
}

/// One step of an arbitrary input sequence: setpoint, measurement, dt, optional tracked output.
fn inputs() -> impl Strategy<Value = Vec<(f64, f64, f64, Option<f64>)>> {
    prop::collection::vec(
        (
            -10.0f64..10.0,
            -10.0f64..10.0,
            1e-4f64..1.0,
            prop::option::weighted(0.2, -20.0f64..20.0),
        ),
        1..200,
    )
}

proptest! {
    #[test]
    fn output_stays_within_limits_and_slew_bound(g in gains(), seq in inputs()) {
        let mut pid = Pid::new(g).unwrap();
        let mut previous = pid.output();
        for (r, y, dt, tracked) in seq {
            let u = pid.update(r, y, dt).unwrap().value;
            prop_assert!(u.is_finite());
            prop_assert!(g.out_min <= u && u <= g.out_max, "{u} outside [{}, {}]", g.out_min, g.out_max);
            if g.out_min <= previous && previous <= g.out_max {
                prop_assert!((u - previous).abs() <= g.slew_rate * dt * (1.0 + 1e-12) + 1e-12,
                    "step {} > {}", (u - previous).abs(), g.slew_rate * dt);
            }
            previous = u;
            if let Some(actual) = tracked {
                pid.track(actual).unwrap();
                previous = actual;
            }
        }
    }

    #[test]
    fn finite_inputs_never_give_a_nan(
        g in gains(),
        seq in prop::collection::vec((-1e150f64..1e150, -1e150f64..1e150, 1e-9f64..1e3), 1..100),
    ) {
        let mut pid = Pid::new(g).unwrap();
        for (r, y, dt) in seq {
            match pid.update(r, y, dt) {
                Ok(out) => {
                    prop_assert!(out.value.is_finite());
                    prop_assert!(out.terms.p.is_finite() && out.terms.i.is_finite() && out.terms.d.is_finite());
                }
                Err(e) => prop_assert!(pid.output().is_finite(), "after {e}"),
            }
        }
    }

    #[test]
    fn output_is_continuous_at_a_mode_switch(g in gains(), seq in inputs(), r in -5.0f64..5.0, y in -5.0f64..5.0) {
        let dt = 0.05;
        let mut pid = Pid::new(g).unwrap();
        for (r, y, dt, _) in &seq {
            pid.update(*r, *y, *dt).unwrap();
        }
        // Automatic → manual, same inputs: the output does not move at all.
        pid.update(r, y, dt).unwrap();
        let before = pid.output();
        let d_before = pid.clone().update(r, y, dt).unwrap().terms.d;
        pid.set_mode(Mode::Manual);
        let manual = pid.update(r, y, dt).unwrap().value;
        prop_assert_eq!(manual, before);
        // Manual → automatic, same inputs: the only change is the decay of the filtered
        // derivative, (1 − tf/(tf + dt))·|D|, within the slew bound.
        pid.set_mode(Mode::Automatic);
        let auto = pid.update(r, y, dt).unwrap().value;
        let bound = d_before.abs() * dt / (g.tf + dt) + 1e-9 * (1.0 + before.abs());
        prop_assert!((auto - manual).abs() <= bound, "jump {} > {bound}", (auto - manual).abs());
    }

    #[test]
    fn output_is_continuous_at_a_gain_change(g in gains(), h in gains(), seq in inputs()) {
        // Retune everything but the derivative filter and the limits.
        let h = Gains { td: g.td, tf: g.tf, out_min: g.out_min, out_max: g.out_max, slew_rate: g.slew_rate, ..h };
        let mut pid = Pid::new(g).unwrap();
        for (r, y, dt, _) in &seq {
            pid.update(*r, *y, *dt).unwrap();
        }
        let (r, y, _, _) = *seq.last().unwrap();
        let mut untouched = pid.clone();
        pid.set_gains(h).unwrap();
        let retuned = pid.update(r, y, 0.05).unwrap().value;
        let reference = untouched.update(r, y, 0.05).unwrap().value;
        prop_assert!((retuned - reference).abs() <= 1e-9 * (1.0 + reference.abs()), "{retuned} vs {reference}");
    }

    #[test]
    fn overshoot_after_saturation_does_not_grow_with_its_length(
        kp in 0.05f64..0.6, ti in 0.08f64..1.0, long in 400usize..3000,
    ) {
        // A Γ loop whose drive is limited to 1 V while Γ = 2.2 needs 2 V (a long saturation),
        // then the limit is lifted to 5 V: anti-windup makes what follows independent of how
        // long the saturation lasted, and the overshoot stays bounded.
        let g = Gains::pid(kp, ti, 0.0).with_limits(0.0, 1.0);
        let run = |saturated: usize| {
            let mut plant = Fopdt::new(1.1, 0.1, 1, support::DT);
            let mut pid = Pid::new(g).unwrap();
            for _ in 0..saturated {
                let u = pid.update(2.2, plant.y(), support::DT).unwrap().value;
                plant.step(u);
            }
            pid.set_gains(g.with_limits(0.0, 5.0)).unwrap();
            let mut peak: f64 = 0.0;
            for _ in 0..400 {
                let u = pid.update(2.2, plant.y(), support::DT).unwrap().value;
                peak = peak.max(plant.step(u) - 2.2);
            }
            peak / 2.2
        };
        let short = run(300);
        let long = run(long);
        prop_assert!((long - short).abs() < 1e-6, "overshoot {short} after 300 updates, {long} after more");
        prop_assert!(short < 0.25, "overshoot {:.1} % of the setpoint", 100.0 * short);
    }
}
