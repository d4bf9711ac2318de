//! Relay autotuning: the ultimate gain and period of a loop from the limit cycle a relay
//! keeps up in it, and PI gains from them (Åström & Hägglund, *Automatica* 20, 645 (1984);
//! *Advanced PID Control*, 2006, §2.7 and §7.3).
//!
//! In place of the controller a relay switches the output between `bias + d` and
//! `bias − d` on the sign of the error, with a hysteresis `ε` against noise. Most plants
//! with lag or dead time then settle into a limit cycle whose period `Tu` is, to the
//! describing-function approximation, the ultimate period, and whose amplitude `a` of the
//! measurement gives the ultimate gain `Ku = 4d / (π a)`: the loop gain at which a
//! proportional controller would sustain that oscillation. With hysteresis the point found
//! lies at phase `−180° + arcsin(ε/a)` instead of −180°.
//!
//! `4d/(π a)` with `a` the measurement's peak swing assumes a sinusoidal measurement. On a
//! lag-dominated plant it is closer to a triangle, whose fundamental is `8/π²` of its peak,
//! and `4d/(π a)` comes out up to 19 % low (tested below). So [`LimitCycle`] takes the
//! ratio of the fundamentals of output and measurement over each period, which is what the
//! describing function means, and also measures the phase between them: the plant's phase
//! at the frequency found, `−180° + arcsin(ε/a)` if the cycle is the relay's.
//!
//! [`Relay`] is the switching law, [`LimitCycle::from_series`] measures the cycle from what
//! was applied and measured, [`Rule`] turns `Ku`, `Tu` into PI gains.

use num_complex::Complex64 as Complex;

use crate::error::PidError;

/// A relay with hysteresis around a bias output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Relay {
    bias: f64,
    amplitude: f64,
    hysteresis: f64,
    high: bool,
}

impl Relay {
    /// A relay that outputs `bias ± amplitude` and switches when the error `r − y` passes
    /// `±hysteresis`. It starts high (the error's sign at the start decides nothing: the
    /// first switch comes as soon as the measurement rises past the band).
    pub fn new(bias: f64, amplitude: f64, hysteresis: f64) -> Result<Relay, PidError> {
        let bad = |field, value, reason| PidError::InvalidGains {
            field,
            value,
            reason,
        };
        if !bias.is_finite() {
            return Err(PidError::NonFinite {
                what: "relay bias",
                value: bias,
            });
        }
        if !(amplitude.is_finite() && amplitude > 0.0) {
            return Err(bad("relay amplitude", amplitude, "must be finite and > 0"));
        }
        if !(hysteresis.is_finite() && hysteresis >= 0.0) {
            return Err(bad(
                "relay hysteresis",
                hysteresis,
                "must be finite and >= 0",
            ));
        }
        Ok(Relay {
            bias,
            amplitude,
            hysteresis,
            high: true,
        })
    }

    /// The output for the error `r − y` (switching first if it left the band on the other
    /// side).
    pub fn output(&mut self, error: f64) -> f64 {
        if self.high && error < -self.hysteresis {
            self.high = false;
        } else if !self.high && error > self.hysteresis {
            self.high = true;
        }
        self.value()
    }

    /// Whether the output is the high one.
    pub fn is_high(&self) -> bool {
        self.high
    }

    /// The output in force.
    pub fn value(&self) -> f64 {
        if self.high {
            self.bias + self.amplitude
        } else {
            self.bias - self.amplitude
        }
    }

    /// The relay's half-swing `d`.
    pub fn amplitude(&self) -> f64 {
        self.amplitude
    }

    /// The hysteresis `ε`, in measurement units.
    pub fn hysteresis(&self) -> f64 {
        self.hysteresis
    }

    /// The bias output.
    pub fn bias(&self) -> f64 {
        self.bias
    }
}

/// One sample of a relay experiment: time (s), measurement, output applied.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelaySample {
    /// Time, in s.
    pub t_s: f64,
    /// The measurement `y`.
    pub y: f64,
    /// The output applied `u` (after any limiter between relay and plant).
    pub u: f64,
    /// Whether the relay was high: periods are timed by its switches, not by `u`, which a
    /// slew limit may spread over several samples.
    pub high: bool,
}

/// Why a relay experiment gave no usable limit cycle.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum RelayError {
    /// Fewer complete periods than asked for after the transient.
    #[error(
        "{found} complete relay periods after the first {skipped} (need {needed}): the loop \
         did not oscillate, or the experiment was too short"
    )]
    TooFewPeriods {
        /// Complete periods found after the skipped ones.
        found: usize,
        /// Periods skipped as transient.
        skipped: usize,
        /// Periods needed.
        needed: usize,
    },
    /// The periods scatter too much to be one limit cycle (noise switching the relay).
    #[error(
        "the relay periods scatter by {cv_percent:.0} % of their mean (limit \
         {limit_percent:.0} %): noise switches the relay; raise the hysteresis or the \
         relay amplitude"
    )]
    Irregular {
        /// Coefficient of variation of the periods, in %.
        cv_percent: f64,
        /// The limit, in %.
        limit_percent: f64,
    },
    /// The measurement's swing is not above the hysteresis.
    #[error(
        "the measurement swings by ±{amplitude:.3e}, not above the hysteresis {hysteresis:.3e}"
    )]
    NoSwing {
        /// Mean half swing of the measurement.
        amplitude: f64,
        /// The relay's hysteresis.
        hysteresis: f64,
    },
}

/// The limit cycle of a relay experiment and the ultimate point it gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitCycle {
    /// Complete periods measured (after the transient).
    pub periods: usize,
    /// Mean period, in s: the ultimate period `Tu`.
    pub period_s: f64,
    /// Standard deviation of the periods, in s.
    pub period_sd_s: f64,
    /// Mean half swing of the measurement, `(max − min) / 2` per period: `a`.
    pub amplitude: f64,
    /// Standard deviation of the per-period half swings.
    pub amplitude_sd: f64,
    /// Mean fraction of each period spent at the high output (0.5 for a centred bias).
    pub duty_high: f64,
    /// Mean of the measurement over the measured periods.
    pub mean_y: f64,
    /// The ultimate gain `Ku`: the output's fundamental over the measurement's, mean over
    /// the periods (the plant's `1/|G|` at `2π/Tu`).
    pub ultimate_gain: f64,
    /// The same from the peak swing, `4d / (π a)` (the classic formula; low on triangular
    /// cycles).
    pub ultimate_gain_peak: f64,
    /// The plant's phase at `2π/Tu`, measurement fundamental against output fundamental, in
    /// rad (≈ −π + [`LimitCycle::phase_offset_rad`] for a relay cycle).
    pub phase_rad: f64,
    /// `arcsin(ε / a)`: how far above −180° the identified point lies.
    pub phase_offset_rad: f64,
}

impl LimitCycle {
    /// Most relative scatter of the periods accepted as one limit cycle.
    pub const MAX_PERIOD_CV: f64 = 0.25;

    /// Measure the limit cycle in `series` (time-ordered samples of a relay of half swing
    /// `d` and hysteresis `hysteresis`), skipping the first `skip` complete periods as the
    /// transient and needing `min_periods` after them. A period runs from one switch to the
    /// high output to the next.
    pub fn from_series(
        series: &[RelaySample],
        d: f64,
        hysteresis: f64,
        skip: usize,
        min_periods: usize,
    ) -> Result<LimitCycle, RelayError> {
        let min_periods = min_periods.max(1);
        // Indices where the output steps up, and down.
        let mut ups = Vec::new();
        let mut downs = Vec::new();
        for (i, w) in series.windows(2).enumerate() {
            match (w[0].high, w[1].high) {
                (false, true) => ups.push(i + 1),
                (true, false) => downs.push(i + 1),
                _ => {}
            }
        }
        let complete = ups.len().saturating_sub(1);
        if complete < skip + min_periods {
            return Err(RelayError::TooFewPeriods {
                found: complete.saturating_sub(skip),
                skipped: skip,
                needed: min_periods,
            });
        }
        let mut periods = Vec::new();
        let mut swings = Vec::new();
        let mut duties = Vec::new();
        let mut gains = Vec::new();
        let mut phases = Vec::new();
        let (mut sum_y, mut n_y) = (0.0, 0usize);
        for w in ups[skip..].windows(2) {
            let (a, b) = (w[0], w[1]);
            let period = series[b].t_s - series[a].t_s;
            let (lo, hi) = series[a..b]
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| {
                    (lo.min(s.y), hi.max(s.y))
                });
            let down = downs.iter().copied().find(|&k| k > a && k < b).unwrap_or(b);
            periods.push(period);
            swings.push(0.5 * (hi - lo));
            duties.push((series[down].t_s - series[a].t_s) / period);
            let (u1, y1) = fundamentals(&series[a..=b]);
            gains.push(u1.norm() / y1.norm());
            phases.push((y1 / u1).arg());
            sum_y += series[a..b].iter().map(|s| s.y).sum::<f64>();
            n_y += b - a;
        }
        let (period_s, period_sd_s) = mean_sd(&periods);
        let (amplitude, amplitude_sd) = mean_sd(&swings);
        let (duty_high, _) = mean_sd(&duties);
        let (ultimate_gain, _) = mean_sd(&gains);
        // Phases near ±π: average them as unit vectors.
        let phase_rad = phases
            .iter()
            .map(|p| Complex::from_polar(1.0, *p))
            .sum::<Complex>()
            .arg();
        let cv = period_sd_s / period_s;
        if cv > Self::MAX_PERIOD_CV {
            return Err(RelayError::Irregular {
                cv_percent: 100.0 * cv,
                limit_percent: 100.0 * Self::MAX_PERIOD_CV,
            });
        }
        if amplitude.is_nan() || amplitude <= hysteresis {
            return Err(RelayError::NoSwing {
                amplitude,
                hysteresis,
            });
        }
        Ok(LimitCycle {
            periods: periods.len(),
            period_s,
            period_sd_s,
            amplitude,
            amplitude_sd,
            duty_high,
            mean_y: sum_y / n_y as f64,
            ultimate_gain,
            ultimate_gain_peak: 4.0 * d / (std::f64::consts::PI * amplitude),
            phase_rad,
            phase_offset_rad: (hysteresis / amplitude).asin(),
        })
    }
}

/// The fundamentals `(U₁, Y₁)` of output and measurement over one period (`p[0]` to the
/// last sample, which starts the next period), each sample held until the next.
fn fundamentals(p: &[RelaySample]) -> (Complex, Complex) {
    let t0 = p[0].t_s;
    let period = p[p.len() - 1].t_s - t0;
    let w = 2.0 * std::f64::consts::PI / period;
    let (mut u1, mut y1) = (Complex::new(0.0, 0.0), Complex::new(0.0, 0.0));
    for s in p.windows(2) {
        // ∫ e^{−iωt} dt over the hold interval, exactly.
        let (ta, tb) = (s[0].t_s - t0, s[1].t_s - t0);
        let k = (Complex::from_polar(1.0, -w * tb) - Complex::from_polar(1.0, -w * ta))
            / Complex::new(0.0, -w);
        u1 += k * s[0].u;
        y1 += k * s[0].y;
    }
    (u1, y1)
}

fn mean_sd(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// A tuning rule from the ultimate point to PI gains.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rule {
    /// Ziegler & Nichols (1942), frequency response: `kp = 0.45 Ku`, `ti = Tu / 1.2`. Fast,
    /// with a phase margin of only ≈ 25–30° on lag-dominated plants.
    ZieglerNichols,
    /// Tyreus & Luyben (1992): `kp = Ku / 3.2`, `ti = 2.2 Tu`. Slower integral action and a
    /// larger margin; the usual choice for a loop that must not ring.
    TyreusLuyben,
}

impl Rule {
    /// Every rule, for listings.
    pub const ALL: [Rule; 2] = [Rule::ZieglerNichols, Rule::TyreusLuyben];

    /// The rule's name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Rule::ZieglerNichols => "ziegler-nichols",
            Rule::TyreusLuyben => "tyreus-luyben",
        }
    }

    /// The rule named `name`, if any.
    pub fn from_name(name: &str) -> Option<Rule> {
        Rule::ALL.into_iter().find(|r| r.name() == name)
    }

    /// `(kp, ti)` for the ultimate gain `ku` and period `tu_s` (s).
    pub fn pi(self, ku: f64, tu_s: f64) -> (f64, f64) {
        match self {
            Rule::ZieglerNichols => (0.45 * ku, tu_s / 1.2),
            Rule::TyreusLuyben => (ku / 3.2, 2.2 * tu_s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A first-order lag with dead time, `K e^{−Ls} / (1 + Ts)`, stepped exactly (zero-order
    /// hold) at `dt`, run under the relay for `t_end`.
    fn relay_on_fopdt(k: f64, t: f64, l: f64, dt: f64, d: f64, eps: f64) -> Vec<RelaySample> {
        let mut relay = Relay::new(0.0, d, eps).unwrap();
        let delay = (l / dt).round() as usize;
        let mut pipe = std::collections::VecDeque::from(vec![relay.value(); delay]);
        let decay = (-dt / t).exp();
        let mut y = 0.0;
        let mut out = Vec::new();
        for i in 0..(60.0 * (t + l) / dt) as usize {
            let u = relay.output(-y);
            out.push(RelaySample {
                t_s: i as f64 * dt,
                y,
                u,
                high: u > 0.0,
            });
            pipe.push_back(u);
            let u_late = pipe.pop_front().unwrap();
            y = decay * y + (1.0 - decay) * k * u_late;
        }
        out
    }

    /// The true ultimate point of the FOPDT: `atan(ωT) + ωL = π`, `Ku = √(1 + (ωT)²) / K`.
    fn fopdt_ultimate(k: f64, t: f64, l: f64) -> (f64, f64) {
        let (mut lo, mut hi) = (1e-9, std::f64::consts::PI / l);
        for _ in 0..200 {
            let w = 0.5 * (lo + hi);
            if (w * t).atan() + w * l < std::f64::consts::PI {
                lo = w;
            } else {
                hi = w;
            }
        }
        let w = 0.5 * (lo + hi);
        (
            (1.0 + (w * t).powi(2)).sqrt() / k,
            2.0 * std::f64::consts::PI / w,
        )
    }

    #[test]
    fn a_lag_dominated_plant_gives_its_ultimate_point_to_the_describing_function_accuracy() {
        // Lag-dominated, as the shaker's amplitude loop: T = 5 L. The describing function is
        // exact for a sinusoidal measurement; a lag filters the relay's square wave well, so
        // Ku and Tu come within a few per cent (Åström & Hägglund 1984, Table 1).
        let (k, t, l, dt) = (0.8, 0.05, 0.01, 1e-4);
        let series = relay_on_fopdt(k, t, l, dt, 0.1, 0.0);
        let lc = LimitCycle::from_series(&series, 0.1, 0.0, 3, 5).unwrap();
        let (ku, tu) = fopdt_ultimate(k, t, l);
        assert!(
            (lc.period_s / tu - 1.0).abs() < 0.05,
            "Tu {} vs {tu}",
            lc.period_s
        );
        assert!(
            (lc.ultimate_gain / ku - 1.0).abs() < 0.03,
            "Ku {} vs {ku}",
            lc.ultimate_gain
        );
        // The peak formula is the triangle's 8/π² low, as the module docs say.
        let low = lc.ultimate_gain_peak / ku;
        assert!((0.78..0.86).contains(&low), "peak Ku / Ku = {low}");
        assert!(
            (lc.phase_rad.abs() - std::f64::consts::PI).abs() < 0.05,
            "phase {}",
            lc.phase_rad
        );
        assert!((lc.duty_high - 0.5).abs() < 0.01, "duty {}", lc.duty_high);
        assert!(lc.period_sd_s < 1e-3 * lc.period_s);
    }

    #[test]
    fn dead_time_dominated_plants_too() {
        for l_over_t in [0.5, 1.0, 2.0] {
            let (k, t, dt) = (0.8, 0.05, 1e-4);
            let l = l_over_t * t;
            let lc =
                LimitCycle::from_series(&relay_on_fopdt(k, t, l, dt, 0.1, 0.0), 0.1, 0.0, 3, 5)
                    .unwrap();
            let (ku, tu) = fopdt_ultimate(k, t, l);
            let (rk, rt) = (lc.ultimate_gain / ku, lc.period_s / tu);
            assert!((rk - 1.0).abs() < 0.05, "L/T {l_over_t}: Ku ratio {rk}");
            assert!((rt - 1.0).abs() < 0.05, "L/T {l_over_t}: Tu ratio {rt}");
        }
    }

    #[test]
    fn hysteresis_lengthens_the_period_and_is_reported_as_a_phase_offset() {
        let (k, t, l, dt) = (0.8, 0.05, 0.01, 1e-4);
        let plain = LimitCycle::from_series(&relay_on_fopdt(k, t, l, dt, 0.1, 0.0), 0.1, 0.0, 3, 5)
            .unwrap();
        let eps = 0.01;
        let hyst = LimitCycle::from_series(&relay_on_fopdt(k, t, l, dt, 0.1, eps), 0.1, eps, 3, 5)
            .unwrap();
        assert!(hyst.period_s > plain.period_s);
        assert!((hyst.phase_offset_rad - (eps / hyst.amplitude).asin()).abs() < 1e-12);
        assert!(hyst.phase_offset_rad > 0.0);
    }

    #[test]
    fn no_oscillation_and_noise_are_refused_with_the_reason() {
        // A relay that never switches back: the measurement never crosses.
        let flat: Vec<_> = (0..1000)
            .map(|i| RelaySample {
                t_s: i as f64 * 0.01,
                y: 0.0,
                u: 1.0,
                high: true,
            })
            .collect();
        assert!(matches!(
            LimitCycle::from_series(&flat, 1.0, 0.0, 2, 3),
            Err(RelayError::TooFewPeriods { found: 0, .. })
        ));
        // Switching at irregular intervals (noise): periods 1, 5, 1, 5, ... samples.
        let mut s = Vec::new();
        let mut t = 0.0;
        for k in 0..40 {
            let len = if k % 2 == 0 { 1 } else { 5 };
            for j in 0..2 * len {
                s.push(RelaySample {
                    t_s: t,
                    y: 0.1 * (j as f64),
                    u: if j < len { 1.0 } else { -1.0 },
                    high: j < len,
                });
                t += 0.01;
            }
        }
        let e = LimitCycle::from_series(&s, 1.0, 0.0, 2, 3).unwrap_err();
        assert!(matches!(e, RelayError::Irregular { .. }), "{e}");
        assert!(e.to_string().contains("hysteresis"));
    }

    #[test]
    fn rules_follow_their_published_constants() {
        assert_eq!(Rule::ZieglerNichols.pi(2.0, 0.12), (0.9, 0.1));
        let (kp, ti) = Rule::TyreusLuyben.pi(3.2, 0.1);
        assert!((kp - 1.0).abs() < 1e-15 && (ti - 0.22).abs() < 1e-15);
        for r in Rule::ALL {
            assert_eq!(Rule::from_name(r.name()), Some(r));
        }
        assert_eq!(Rule::from_name("cohen-coon"), None);
    }

    #[test]
    fn the_relay_switches_only_outside_its_band() {
        let mut r = Relay::new(2.0, 0.5, 0.1).unwrap();
        assert_eq!(r.output(0.0), 2.5);
        assert_eq!(r.output(-0.05), 2.5);
        assert_eq!(r.output(-0.15), 1.5);
        assert_eq!(r.output(0.05), 1.5);
        assert_eq!(r.output(0.15), 2.5);
        assert!(Relay::new(2.0, 0.0, 0.1).is_err());
        assert!(Relay::new(2.0, 0.5, -0.1).is_err());
        assert!(Relay::new(f64::NAN, 0.5, 0.1).is_err());
    }
}
