//! Prints the closed-loop figures of the Γ-loop tuning on the test plant (first order,
//! τ = 0.1 s, 1.1 Γ/V, delay of 1 and 2 updates of 4/70 s): updates to settle after a step to
//! Γ = 2.2, overshoot, and recovery after a 5 % drop of the plant gain.
//!
//! `cargo run -p pid --example closed_loop`

#[path = "../tests/support/mod.rs"]
mod support;

fn main() {
    let gains = support::gamma_loop_gains();
    println!(
        "gains: kp = {} V/Γ, ti = {} s, td = {} s, tt = {} s, dt = {:.4} s",
        gains.kp,
        gains.ti,
        gains.td,
        gains.tt,
        support::DT
    );
    for delay in [1, 2] {
        let f = support::step_and_drop(gains, delay, 2.2, 400);
        println!(
            "delay {delay} update(s): settle (2 %) {} updates, overshoot {:.2} %, final |e| {:.1e}; \
             5 % gain drop: dip {:.2} %, back within 0.5 % after {} updates, final |e| {:.1e}",
            f.settle_updates,
            100.0 * f.overshoot,
            f.final_error,
            100.0 * f.drop_dip,
            f.recover_updates,
            f.recovered_error
        );
    }
}
