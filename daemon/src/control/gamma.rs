//! The Γ estimator: synchronous demodulation of the acceleration over whole drive cycles.
//!
//! Rising crossings of the phase-reference channel through its midpoint (the mean of its
//! extremes over the previous cycle, so a sine monitor and a unipolar TTL sync both work;
//! with hysteresis, linearly interpolated between samples) delimit the drive cycles. Over one cycle the reference
//! phase runs linearly, φ = 2π (t − t₀)/(t₁ − t₀), and the acceleration samples are fitted
//! by least squares with an offset and the first three harmonics of φ:
//! a(t) ≈ c₀ + Σₕ (Iₕ cos hφ + Qₕ sin hφ), h = 1, 2, 3.
//! The fundamental amplitude is √(I₁² + Q₁²) (in volts); Γ = amplitude / sensitivity (in
//! V/g). Fitting the harmonics and the offset together with the fundamental makes the
//! result exact for such signals even though a cycle holds a non-integer number of samples;
//! white noise averages out as 1/√(samples per cycle).
//!
//! Nothing here allocates after [`GammaEstimator::new`].

use crate::config::SensorConfig;

/// Number of fitted basis functions: offset and three harmonics (cos, sin).
const NB: usize = 7;

/// The result of one drive cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CycleMeasurement {
    /// Cycle number: the drive period the cycle starts in, counted from 0 at the stream's
    /// index 0 at the nominal drive frequency (so the simulated plant's `/truth` period of
    /// the same number is this cycle). Anchored to the device clock at the first crossing
    /// and after every reset (a gap); consecutive cycles, accepted or rejected, count on
    /// by one, so a drift of the real frequency never makes a number repeat.
    pub index: u64,
    /// Device time of the rising reference crossing that opened the cycle, in s.
    pub start_s: f64,
    /// Device time of the crossing that closed it, in s.
    pub end_s: f64,
    /// 1 / (end − start), in Hz.
    pub frequency_hz: f64,
    /// Fundamental amplitude of the acceleration, in V.
    pub amplitude_v: f64,
    /// Γ: the fundamental acceleration amplitude in units of g.
    pub gamma: f64,
    /// Phase of the acceleration's fundamental relative to the reference's sine, in rad
    /// (−π..π): a(t) ∝ sin(φ + phase).
    pub phase_rad: f64,
    /// Mean of the acceleration over the cycle, in V.
    pub offset_v: f64,
    /// Peak-to-peak of the acceleration samples in the cycle, in V.
    pub accel_pp_v: f64,
    /// Half the reference's peak-to-peak over the cycle, in V.
    pub ref_peak_v: f64,
    /// Samples in the cycle.
    pub samples: u32,
    /// Device sample index of the frame whose reference crossing closed the cycle.
    pub closing_index: u64,
}

/// Streaming, allocation-free, per-cycle Γ estimator.
#[derive(Debug, Clone)]
pub struct GammaEstimator {
    dt: f64,
    sensitivity: f64,
    f_min: f64,
    f_max: f64,
    hyst_fraction: f64,
    hyst_min: f64,
    /// Most samples a cycle may hold (the longest accepted cycle, and a margin).
    max_samples: usize,
    /// Times (relative to `cycle_start`) and values of the current cycle's samples.
    t: Vec<f64>,
    a: Vec<f32>,
    armed: bool,
    prev: Option<(u64, f32)>,
    cycle_start: Option<f64>,
    ref_lo: f32,
    ref_hi: f32,
    /// Midpoint and half range of the reference over the previous cycle.
    last_span: Option<(f64, f64)>,
    /// Frames since the last rising crossing (or the start, or a reset).
    since_crossing: usize,
    /// Nominal drive frequency, Hz (numbers the cycles on the device clock).
    nominal_hz: f64,
    cycles: u64,
    rejected: u64,
}

impl GammaEstimator {
    /// An estimator for a stream at `sample_rate_hz` (frames per second).
    pub fn new(cfg: &SensorConfig, sample_rate_hz: f64) -> GammaEstimator {
        let f_min = cfg.drive_frequency_hz * (1.0 - cfg.frequency_tolerance);
        let f_max = cfg.drive_frequency_hz * (1.0 + cfg.frequency_tolerance);
        let cap = (sample_rate_hz / f_min).ceil() as usize + 4;
        GammaEstimator {
            dt: 1.0 / sample_rate_hz,
            sensitivity: cfg.accel_sensitivity_v_per_g,
            f_min,
            f_max,
            hyst_fraction: cfg.ref_hysteresis_fraction,
            hyst_min: cfg.ref_min_hysteresis_v,
            max_samples: cap,
            t: Vec::with_capacity(cap),
            a: Vec::with_capacity(cap),
            armed: false,
            prev: None,
            cycle_start: None,
            ref_lo: f32::INFINITY,
            ref_hi: f32::NEG_INFINITY,
            last_span: None,
            since_crossing: 0,
            nominal_hz: cfg.drive_frequency_hz,
            cycles: 0,
            rejected: 0,
        }
    }

    /// Cycles rejected so far (frequency out of tolerance or too few samples).
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Forget the cycle in progress (after a gap in the stream).
    pub fn reset(&mut self) {
        self.t.clear();
        self.a.clear();
        self.armed = false;
        self.prev = None;
        self.cycle_start = None;
        self.forget_levels();
        self.since_crossing = 0;
    }

    /// Forget the reference levels learnt so far (they are learnt again from the next frame).
    fn forget_levels(&mut self) {
        self.ref_lo = f32::INFINITY;
        self.ref_hi = f32::NEG_INFINITY;
        self.last_span = None;
    }

    /// Midpoint and half range of the reference levels seen since they were last reset.
    fn levels_span(&self) -> (f64, f64) {
        let (hi, lo) = (f64::from(self.ref_hi), f64::from(self.ref_lo));
        ((hi + lo) / 2.0, (hi - lo) / 2.0)
    }

    /// Feed one frame (device sample `index`, acceleration and reference in V). Returns the
    /// measurement of the cycle this frame closes, if any.
    pub fn push(&mut self, index: u64, accel: f32, reference: f32) -> Option<CycleMeasurement> {
        let (level, half) = self.last_span.unwrap_or_else(|| {
            if self.ref_hi >= self.ref_lo {
                self.levels_span()
            } else {
                (0.0, 0.0)
            }
        });
        let hyst = (self.hyst_fraction * half).max(self.hyst_min);
        let x = f64::from(reference) - level;
        let mut result = None;
        if let Some((pi, pr)) = self.prev {
            let px = f64::from(pr) - level;
            if x < -hyst {
                self.armed = true;
            }
            if self.armed && px < 0.0 && x >= 0.0 && pi + 1 == index {
                self.armed = false;
                let frac = -px / (x - px);
                let tc = (pi as f64 + frac) * self.dt;
                match self.cycle_start {
                    Some(t0) => result = self.close_cycle(t0, tc, index),
                    // The first crossing (or the first after a reset): the next cycle is
                    // the drive period this crossing falls in, never a number already used.
                    None => {
                        let period = (tc * self.nominal_hz).round();
                        if period.is_finite() && period >= 0.0 {
                            self.cycles = self.cycles.max(period as u64);
                        }
                    }
                }
                self.last_span = Some(self.levels_span());
                self.ref_lo = f32::INFINITY;
                self.ref_hi = f32::NEG_INFINITY;
                self.t.clear();
                self.a.clear();
                self.cycle_start = Some(tc);
                self.since_crossing = 0;
            }
        }
        self.since_crossing += 1;
        if self.since_crossing > 2 * self.max_samples {
            // No crossing for two of the longest cycles: the levels learnt from an earlier
            // amplitude (e.g. before the drive dropped) may hold the hysteresis out of the
            // reference's reach. Learn them again from here.
            self.forget_levels();
            self.armed = false;
            self.since_crossing = 0;
        }
        self.prev = Some((index, reference));
        self.ref_lo = self.ref_lo.min(reference);
        self.ref_hi = self.ref_hi.max(reference);
        if let Some(t0) = self.cycle_start {
            if self.t.len() >= self.max_samples {
                // Far longer than any accepted cycle: drop it and wait for a crossing.
                self.rejected += 1;
                self.cycles += 1;
                self.t.clear();
                self.a.clear();
                self.cycle_start = None;
            } else {
                self.t.push(index as f64 * self.dt - t0);
                self.a.push(accel);
            }
        }
        result
    }

    // Index loops over the small normal matrix read like the algebra.
    #[allow(clippy::needless_range_loop)]
    fn close_cycle(&mut self, t0: f64, t1: f64, closing_index: u64) -> Option<CycleMeasurement> {
        let period = t1 - t0;
        let freq = 1.0 / period;
        let index = self.cycles;
        self.cycles += 1;
        if !(freq >= self.f_min && freq <= self.f_max) || self.t.len() < 2 * NB {
            self.rejected += 1;
            return None;
        }
        let w = std::f64::consts::TAU / period;
        let mut m = [[0.0f64; NB]; NB];
        let mut rhs = [0.0f64; NB];
        let mut lo = f32::INFINITY;
        let mut hi = f32::NEG_INFINITY;
        for (&t, &a) in self.t.iter().zip(&self.a) {
            let (s1, c1) = (w * t).sin_cos();
            let c2 = 2.0 * c1 * c1 - 1.0;
            let s2 = 2.0 * s1 * c1;
            let c3 = c2 * c1 - s2 * s1;
            let s3 = s2 * c1 + c2 * s1;
            let basis = [1.0, c1, s1, c2, s2, c3, s3];
            let y = f64::from(a);
            for i in 0..NB {
                rhs[i] += basis[i] * y;
                for j in i..NB {
                    m[i][j] += basis[i] * basis[j];
                }
            }
            lo = lo.min(a);
            hi = hi.max(a);
        }
        for i in 0..NB {
            for j in 0..i {
                m[i][j] = m[j][i];
            }
        }
        let x = solve(m, rhs)?;
        let (i1, q1) = (x[1], x[2]);
        let amplitude = i1.hypot(q1);
        Some(CycleMeasurement {
            index,
            start_s: t0,
            end_s: t1,
            frequency_hz: freq,
            amplitude_v: amplitude,
            gamma: amplitude / self.sensitivity,
            // I cos φ + Q sin φ = A sin(φ + θ) with A sin θ = I, A cos θ = Q.
            phase_rad: i1.atan2(q1),
            offset_v: x[0],
            accel_pp_v: f64::from(hi - lo),
            ref_peak_v: (f64::from(self.ref_hi) - f64::from(self.ref_lo)) / 2.0,
            samples: self.t.len() as u32,
            closing_index,
        })
    }
}

/// Gaussian elimination with partial pivoting; `None` if singular.
#[allow(clippy::needless_range_loop)]
fn solve(mut m: [[f64; NB]; NB], mut b: [f64; NB]) -> Option<[f64; NB]> {
    for col in 0..NB {
        let piv = (col..NB).max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs()))?;
        if m[piv][col].abs() < 1e-12 {
            return None;
        }
        m.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..NB {
            let f = m[r][col] / m[col][col];
            for k in col..NB {
                m[r][k] -= f * m[col][k];
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = [0.0; NB];
    for r in (0..NB).rev() {
        let s: f64 = (r + 1..NB).map(|k| m[r][k] * x[k]).sum();
        x[r] = (b[r] - s) / m[r][r];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    /// A small deterministic Gaussian noise source (xorshift + Box–Muller).
    struct Noise(u64);
    impl Noise {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        fn gauss(&mut self) -> f64 {
            let (u, v) = (self.uniform(), self.uniform());
            (-2.0 * u.ln()).sqrt() * (TAU * v).cos()
        }
    }

    struct Signal {
        rate: f64,
        freq: f64,
        gamma: f64,
        phase: f64,
        harmonics: [f64; 2],
        offset: f64,
        accel_noise: f64,
        ref_noise: f64,
    }

    fn run(sig: &Signal, seconds: f64) -> (Vec<CycleMeasurement>, u64) {
        let cfg = SensorConfig::default();
        let mut est = GammaEstimator::new(&cfg, sig.rate);
        let mut noise = Noise(0x9E37_79B9_7F4A_7C15);
        let mut out = Vec::new();
        let n = (seconds * sig.rate) as u64;
        for k in 0..n {
            let t = k as f64 / sig.rate;
            let ph = TAU * sig.freq * t;
            let amp = sig.gamma * cfg.accel_sensitivity_v_per_g;
            let a = amp * (ph + sig.phase).sin()
                + sig.harmonics[0] * amp * (2.0 * ph + 0.3).sin()
                + sig.harmonics[1] * amp * (3.0 * ph + 1.1).sin()
                + sig.offset
                + sig.accel_noise * noise.gauss();
            let r = 1.0 * ph.sin() + sig.ref_noise * noise.gauss();
            if let Some(m) = est.push(k, a as f32, r as f32) {
                out.push(m);
            }
        }
        (out, est.rejected())
    }

    fn base() -> Signal {
        Signal {
            rate: 20_000.0,
            freq: 70.0,
            gamma: 2.3,
            phase: 0.0,
            harmonics: [0.0, 0.0],
            offset: 0.0,
            accel_noise: 0.0,
            ref_noise: 0.0,
        }
    }

    #[test]
    fn cycles_resume_after_the_reference_drops_a_hundredfold() {
        // 0.5 s at 1 V, then at 0.02 V (still above the minimal hysteresis): the levels learnt
        // at 1 V must not keep the crossings out of reach.
        let cfg = SensorConfig::default();
        let rate = 20_000.0;
        let mut est = GammaEstimator::new(&cfg, rate);
        let mut after = 0;
        for k in 0..(rate as u64) {
            let t = k as f64 / rate;
            let amp = if t < 0.5 { 1.0 } else { 0.02 };
            let s = (TAU * 70.0 * t).sin();
            if est
                .push(k, (0.1 * amp * s) as f32, (amp * s) as f32)
                .is_some()
                && t > 0.5
            {
                after += 1;
            }
        }
        // 35 periods in the second half; a few go to the step and the re-learning.
        assert!(after >= 28, "{after} cycles after the drop");
    }

    #[test]
    fn clean_sine_gives_exact_gamma_every_cycle() {
        let (ms, rejected) = run(&base(), 1.0);
        // The reference starts at 0 V without having been below the hysteresis, so the first
        // armed crossing is at 1/70 s; crossings at k/70 s, k = 1..=69, close 68 cycles.
        assert_eq!(ms.len(), 68);
        assert_eq!(rejected, 0);
        for m in &ms {
            assert!((m.gamma - 2.3).abs() < 1e-4, "{m:?}");
            assert!((m.frequency_hz - 70.0).abs() < 1e-3, "{m:?}");
        }
    }

    #[test]
    fn harmonics_offset_and_phase_do_not_bias_gamma() {
        let sig = Signal {
            harmonics: [0.2, 0.1],
            offset: 0.05,
            phase: 1.0,
            freq: 71.3,
            ..base()
        };
        let (ms, _) = run(&sig, 1.0);
        assert!(ms.len() >= 70);
        for m in &ms {
            assert!((m.gamma - 2.3).abs() < 1e-4 * 2.3, "{m:?}");
            assert!((m.phase_rad - 1.0).abs() < 1e-3, "{m:?}");
            assert!((m.offset_v - 0.05).abs() < 1e-4, "{m:?}");
        }
    }

    #[test]
    fn noise_averages_out_per_cycle() {
        // 10 mV rms noise on a 230 mV amplitude; ~286 samples per cycle: the per-cycle
        // error is about 0.01 * sqrt(2/286) / 0.23 ≈ 0.36 % (1σ).
        let sig = Signal {
            accel_noise: 0.01,
            ref_noise: 0.002,
            ..base()
        };
        let (ms, rejected) = run(&sig, 2.0);
        assert_eq!(rejected, 0);
        assert!(ms.len() >= 138);
        let mean = ms.iter().map(|m| m.gamma).sum::<f64>() / ms.len() as f64;
        let var = ms.iter().map(|m| (m.gamma - mean).powi(2)).sum::<f64>() / ms.len() as f64;
        let rel_std = var.sqrt() / 2.3;
        assert!((mean - 2.3).abs() < 0.002 * 2.3, "mean {mean}");
        assert!(rel_std < 0.008, "relative std {rel_std}");
        assert!(rel_std > 0.001, "noise did not show: {rel_std}");
    }

    #[test]
    fn no_reference_gives_no_cycles() {
        let cfg = SensorConfig::default();
        let mut est = GammaEstimator::new(&cfg, 20_000.0);
        for k in 0..20_000u64 {
            let a = (k as f32 * 0.02).sin();
            assert!(est.push(k, a, 0.001 * ((k % 2) as f32 - 0.5)).is_none());
        }
    }

    #[test]
    fn unipolar_square_sync_works_as_reference() {
        let cfg = SensorConfig::default();
        let mut est = GammaEstimator::new(&cfg, 20_000.0);
        let mut n = 0;
        for k in 0..20_000u64 {
            let ph = TAU * 70.0 * k as f64 / 20_000.0;
            let a = 0.23 * (ph + 0.4).sin();
            let sync = if ph.sin() >= 0.0 { 3.3 } else { 0.0 };
            if let Some(m) = est.push(k, a as f32, sync) {
                // An unfiltered edge times a cycle only to one sample (1/286 of a period),
                // which costs up to a few 0.1 % of amplitude.
                assert!((m.gamma - 2.3).abs() < 0.005 * 2.3, "{m:?}");
                n += 1;
            }
        }
        assert!(n >= 67, "{n}");
    }

    #[test]
    fn wrong_frequency_is_rejected() {
        let sig = Signal {
            freq: 40.0,
            ..base()
        };
        let (ms, rejected) = run(&sig, 1.0);
        assert!(ms.is_empty());
        assert!(rejected >= 30, "{rejected}");
    }
}
