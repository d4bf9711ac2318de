//! The shaker alone against the analytic lumped model, and its energy balance.

use sim_plant::plant::shaker::{Shaker, ShakerParams};
use std::f64::consts::TAU;

fn params() -> ShakerParams {
    // The embedded default's shaker, so the test covers the numbers the plant uses.
    sim_plant::plant::PlantConfig::embedded_default()
        .expect("embedded default parses")
        .shaker
}

/// Drive with `volts·sin(2πft)` in steps of `period/steps_per_period` for `settle` periods,
/// then return the complex amplitude of displacement (phasor convention e^{jωt}, sin →
/// −j) measured by a lock-in over `measure` periods, per volt.
fn steady_displacement(p: ShakerParams, f: f64, steps_per_period: usize) -> nalgebra::Complex<f64> {
    let mut s = Shaker::new(p);
    let period = 1.0 / f;
    let h = period / steps_per_period as f64;
    let w = TAU * f;
    // Settle for ≥ 1.5 s (the slowest transient, at the suspension resonance, decays in
    // ≈ 17 ms) and a whole number of periods.
    let settle = ((1.5 / period).ceil() as usize).max(20) * steps_per_period;
    let measure = 10 * steps_per_period;
    let mut acc = nalgebra::Complex::new(0.0, 0.0);
    for n in 0..settle + measure {
        let t0 = n as f64 * h;
        let out = s.step(h, |tau| (w * (t0 + tau)).sin(), 0.0);
        if n >= settle {
            // x on the parabola, integrated against e^{−jωt} by the midpoint rule.
            let sub = 16;
            for k in 0..sub {
                let tau = (k as f64 + 0.5) * h / sub as f64;
                let x = out.x0_m + out.v0_m_per_s * tau + 0.5 * out.a_m_per_s2 * tau * tau;
                let t = t0 + tau;
                acc += nalgebra::Complex::new((w * t).cos(), -(w * t).sin()) * x * (h / sub as f64);
            }
        }
    }
    // x = Re(X e^{jωt}) ⇒ ∫x e^{−jωt} over n periods = X·nT/2.
    acc * (2.0 / (10.0 * period))
}

#[test]
fn steady_state_matches_the_lumped_model_at_and_around_resonance() {
    let p = params();
    let f0 = p.suspension_resonance_hz();
    for f in [f0, 70.0, 400.0] {
        let measured = steady_displacement(p, f, 64);
        // The drive is sin ωt = Re(−j e^{jωt}): the analytic phasor times −j.
        let expected = p.displacement_per_volt(f, 0.0) * nalgebra::Complex::new(0.0, -1.0);
        let rel = (measured - expected).norm() / expected.norm();
        eprintln!("f = {f:.2} Hz: rel. error {rel:.2e}");
        assert!(
            rel < 2e-3,
            "f = {f:.2} Hz: measured {measured} m/V, analytic {expected} m/V (rel. error {rel:.2e})"
        );
    }
}

#[test]
fn static_gain_is_bl_over_rk() {
    let p = params();
    let mut s = Shaker::new(p);
    let h = 1e-4;
    for _ in 0..30_000 {
        s.step(h, |_| 1.0, 0.0);
    }
    let x = s.state().x_m;
    let expected = p.static_gain_m_per_v();
    assert!(
        ((x - expected) / expected).abs() < 1e-6,
        "static displacement {x} m/V, analytic Bl/(Rk) = {expected} m/V"
    );
}

#[test]
fn energy_balances_over_a_cycle_and_over_a_transient() {
    let p = params();
    let f = 70.0;
    let steps = 29;
    let h = 1.0 / f / steps as f64;
    let w = TAU * f;
    let mut s = Shaker::new(p);
    let e_start = s.stored_energy_j();
    let (mut e_in, mut joule, mut damper, mut load) = (0.0, 0.0, 0.0, 0.0);
    // A transient from rest with a constant load force (a weight on the table).
    let n_total = 200 * steps;
    let mut cycle = (0.0, 0.0, 0.0, 0.0, 0.0);
    for n in 0..n_total {
        let t0 = n as f64 * h;
        let before = s.stored_energy_j();
        let out = s.step(h, |tau| 3.0 * (w * (t0 + tau)).sin(), -0.4);
        e_in += out.electrical_energy_j;
        joule += out.joule_energy_j;
        damper += out.damper_energy_j;
        load += out.work_on_load_j;
        if n >= n_total - steps {
            cycle.0 += out.electrical_energy_j;
            cycle.1 += out.joule_energy_j + out.damper_energy_j + out.work_on_load_j;
            cycle.2 += s.stored_energy_j() - before;
            cycle.3 += out.coil_work_j;
            cycle.4 += out.electrical_energy_j - out.joule_energy_j;
        }
    }
    let stored = s.stored_energy_j() - e_start;
    let residual = e_in - joule - damper - load - stored;
    eprintln!("transient residual {:.2e} of the input", residual / e_in);
    assert!(
        residual.abs() < 1e-4 * e_in,
        "transient: in {e_in} J, Joule {joule} J, damper {damper} J, load {load} J, stored \
         {stored} J, residual {residual} J"
    );
    let (c_in, c_out, c_stored, c_coil, c_elec_to_mech) = cycle;
    let res = c_in - c_out - c_stored;
    assert!(
        res.abs() < 2e-3 * c_in,
        "last cycle: in {c_in} J, dissipated+load {c_out} J, Δstored {c_stored} J"
    );
    // The electrical side alone balances to the integrator's accuracy: what is not burnt in
    // the coil is the coil's work on the table (plus the magnetic energy change, ≈0 over a
    // cycle).
    assert!(
        (c_coil - c_elec_to_mech).abs() < 2e-3 * c_in,
        "coil work {c_coil} J vs electrical minus Joule {c_elec_to_mech} J"
    );
}

#[test]
fn the_precomputed_sine_step_is_the_general_step_with_a_sine() {
    // Two shakers from the same states, one stepped with the voltage evaluated at every
    // RK4 node, one from the precomputed response; different states, phases and loads.
    let p = params();
    let w = TAU * 70.0;
    let h = 5.0 / 10240.0;
    let mut general = Shaker::new(p);
    let mut table = Shaker::new(p);
    for n in 0..4000 {
        let t0 = n as f64 * h;
        let amp = 4.0 + 0.5 * (0.01 * n as f64).sin();
        let phase = (w * t0).rem_euclid(TAU);
        let load = -0.4 + 0.3 * (0.37 * n as f64).cos();
        let a = general.step(h, |tau| amp * (phase + w * tau).sin(), load);
        let b = table.step_sine(h, amp, phase.sin_cos(), w, load);
        let close = |x: f64, y: f64, scale: f64| (x - y).abs() <= 1e-9 * scale;
        assert!(
            close(a.a_m_per_s2, b.a_m_per_s2, 1.0 + a.a_m_per_s2.abs()),
            "step {n}: {a:?} vs {b:?}"
        );
        for (x, y) in [
            (a.electrical_energy_j, b.electrical_energy_j),
            (a.joule_energy_j, b.joule_energy_j),
            (a.coil_work_j, b.coil_work_j),
            (a.damper_energy_j, b.damper_energy_j),
            (a.work_on_load_j, b.work_on_load_j),
        ] {
            assert!(close(x, y, 1e-6 + x.abs()), "step {n}: {a:?} vs {b:?}");
        }
        // The end-of-step state (the current comes from the table's own end-of-step rows).
        let (sa, sb) = (general.state(), table.state());
        for (x, y) in [
            (sa.x_m, sb.x_m),
            (sa.v_m_per_s, sb.v_m_per_s),
            (sa.i_a, sb.i_a),
        ] {
            assert!(close(x, y, 1e-9 + x.abs()), "step {n}: {sa:?} vs {sb:?}");
        }
        // Keep both on the same trajectory so that rounding differences cannot grow.
        table.set_state(sa);
    }
    let s = general.state();
    assert!(s.v_m_per_s.abs() > 1e-3, "the shaker moved: {s:?}");
}
