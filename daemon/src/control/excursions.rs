//! Excursions of Γ from the setpoint in the running phase: how large the loop lets a
//! disturbance (a refluidization burst, a synchronization) push Γ, and how fast it brings
//! it back. Streaming: a few numbers of state, whatever the run's length.
//!
//! An excursion starts at the first cycle with `|Γ − setpoint| > START` of the setpoint and
//! is over at the first of `CALM_CYCLES` cycles in a row within `RECOVERED` of it; its
//! recovery time runs from its first cycle to that one. Its side is the side of its peak:
//! `above` (Γ over the setpoint, as when the grains refluidize and unload the table) or
//! `below`.

use serde::Serialize;

/// Relative error that starts an excursion.
pub const START: f64 = 0.02;
/// Relative error within which Γ counts as recovered.
pub const RECOVERED: f64 = 0.01;
/// Cycles in a row within [`RECOVERED`] that end an excursion.
pub const CALM_CYCLES: u32 = 5;

/// The excursions on one side of the setpoint.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SideStats {
    /// Excursions that recovered.
    pub count: u64,
    /// Largest |Γ − setpoint| / setpoint among them, in %.
    pub largest_percent: f64,
    /// Mean recovery time, in s.
    pub recovery_mean_s: f64,
    /// Longest recovery time, in s.
    pub recovery_max_s: f64,
}

/// What the summary reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ExcursionReport {
    /// [`START`], in %.
    pub start_percent: f64,
    /// [`RECOVERED`], in %.
    pub recovered_percent: f64,
    /// Γ above the setpoint.
    pub above: SideStats,
    /// Γ below the setpoint.
    pub below: SideStats,
    /// An excursion still going on when the run stopped (not in the counts).
    pub unfinished: bool,
}

#[derive(Debug, Clone, Copy)]
struct Open {
    start_s: f64,
    /// Signed relative error of the peak.
    peak: f64,
    calm: u32,
    calm_since_s: f64,
}

/// The tracker.
#[derive(Debug, Clone, Default)]
pub struct Excursions {
    open: Option<Open>,
    report: ExcursionReport,
}

impl Excursions {
    /// One cycle of the running phase at device time `t_s`.
    pub fn push(&mut self, t_s: f64, gamma: f64, setpoint: f64) {
        if !(setpoint > 0.0 && gamma.is_finite()) {
            return;
        }
        let rel = (gamma - setpoint) / setpoint;
        match &mut self.open {
            None if rel.abs() > START => {
                self.open = Some(Open {
                    start_s: t_s,
                    peak: rel,
                    calm: 0,
                    calm_since_s: t_s,
                });
            }
            None => {}
            Some(o) => {
                if rel.abs() > o.peak.abs() {
                    o.peak = rel;
                }
                if rel.abs() < RECOVERED {
                    if o.calm == 0 {
                        o.calm_since_s = t_s;
                    }
                    o.calm += 1;
                } else {
                    o.calm = 0;
                }
                if o.calm >= CALM_CYCLES {
                    let o = *o;
                    self.open = None;
                    let side = if o.peak > 0.0 {
                        &mut self.report.above
                    } else {
                        &mut self.report.below
                    };
                    let rec = o.calm_since_s - o.start_s;
                    side.count += 1;
                    side.largest_percent = side.largest_percent.max(100.0 * o.peak.abs());
                    side.recovery_mean_s += (rec - side.recovery_mean_s) / side.count as f64;
                    side.recovery_max_s = side.recovery_max_s.max(rec);
                }
            }
        }
    }

    /// The report so far.
    pub fn report(&self) -> ExcursionReport {
        ExcursionReport {
            start_percent: 100.0 * START,
            recovered_percent: 100.0 * RECOVERED,
            unfinished: self.open.is_some(),
            ..self.report
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_and_a_drop_are_counted_on_their_sides_with_their_recovery() {
        let mut x = Excursions::default();
        let dt = 1.0 / 70.0;
        // Γ = 2.75 ± noise, a burst to +13 % decaying over 6 cycles, then a slow drop.
        let mut g = vec![2.75; 20];
        g.extend([3.1075, 2.95, 2.85, 2.80, 2.79, 2.77]); // +13 %, then within 1 % at 2.77
        g.extend(vec![2.76; 10]);
        g.extend([2.68, 2.66, 2.65, 2.70, 2.74]);
        g.extend(vec![2.75; 10]);
        for (i, v) in g.iter().enumerate() {
            x.push(i as f64 * dt, *v, 2.75);
        }
        let r = x.report();
        assert_eq!(r.above.count, 1);
        assert!((r.above.largest_percent - 13.0).abs() < 1e-9);
        // From the +13 % cycle (index 20) to 2.77 (index 25), the first of the calm run.
        assert!((r.above.recovery_max_s - 5.0 * dt).abs() < 1e-12);
        assert_eq!(r.below.count, 1);
        assert!((r.below.largest_percent - 100.0 * 0.10 / 2.75).abs() < 1e-9);
        assert!(!r.unfinished);
    }

    #[test]
    fn noise_inside_the_band_is_no_excursion_and_an_open_one_is_flagged() {
        let mut x = Excursions::default();
        for i in 0..1000 {
            let v = 2.75 * (1.0 + 0.019 * ((i as f64) * 0.7).sin());
            x.push(i as f64 * 0.01, v, 2.75);
        }
        assert_eq!(x.report().above.count + x.report().below.count, 0);
        x.push(10.0, 2.75 * 1.05, 2.75);
        assert!(x.report().unfinished);
    }
}
