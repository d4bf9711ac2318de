//! Generators of synthetic data with known parameters.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Exp, Normal};

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A sample of the density ∝ exp(−c √(u² + b²) + d u) around μ2, by rejection from the
/// asymmetric Laplace density ∝ exp(−c |u| + d u), which bounds it from above.
pub fn sample_f2(rng: &mut ChaCha8Rng, mu2: f64, b: f64, c: f64, d: f64) -> f64 {
    let right_rate = c - d;
    let left_rate = c + d;
    let p_right = (1.0 / right_rate) / (1.0 / right_rate + 1.0 / left_rate);
    loop {
        let u = if rng.random::<f64>() < p_right {
            Exp::new(right_rate).unwrap().sample(rng)
        } else {
            -Exp::new(left_rate).unwrap().sample(rng)
        };
        let accept = (-c * ((u * u + b * b).sqrt() - u.abs())).exp();
        if rng.random::<f64>() < accept {
            return mu2 + u;
        }
    }
}

/// ∫ exp(−c √(u² + b²) + d u) du, by Simpson's rule.
pub fn f2_integral(b: f64, c: f64, d: f64) -> f64 {
    let half_width = 60.0 / (c - d.abs());
    let n = 200_000;
    let h = 2.0 * half_width / n as f64;
    let f = |u: f64| (-c * (u * u + b * b).sqrt() + d * u).exp();
    let mut s = f(-half_width) + f(half_width);
    for i in 1..n {
        let u = -half_width + i as f64 * h;
        s += if i % 2 == 1 { 4.0 } else { 2.0 } * f(u);
    }
    s * h / 3.0
}

/// A telegraph signal sampled at `rate_hz`: fluidized stages of exponentially distributed
/// length (mean `mean_fluid_s`) at level ~1, separated by quasi-absorbing stages of length
/// `absorbing_min_s` + Exp(`absorbing_extra_s`) at level ~0.05, plus white noise of standard
/// deviation `noise` on the fluid level and `noise / 5` on the absorbing one. Starts and ends
/// in the absorbing state. Returns the samples and the true (start, end) of each fluid stage.
pub struct Telegraph {
    pub values: Vec<f64>,
    pub stages: Vec<(f64, f64)>,
}

pub fn telegraph(
    rng: &mut ChaCha8Rng,
    rate_hz: f64,
    n_stages: usize,
    mean_fluid_s: f64,
    absorbing_min_s: f64,
    absorbing_extra_s: f64,
    noise: f64,
) -> Telegraph {
    let fluid = Exp::new(1.0 / mean_fluid_s).unwrap();
    let extra = Exp::new(1.0 / absorbing_extra_s).unwrap();
    let mut bounds = Vec::new();
    let mut t = absorbing_min_s + extra.sample(rng);
    for _ in 0..n_stages {
        let tau = fluid.sample(rng);
        bounds.push((t, t + tau));
        t += tau + absorbing_min_s + extra.sample(rng);
    }
    let n = (t * rate_hz).ceil() as usize;
    let fluid_noise = Normal::new(1.0, noise).unwrap();
    let abs_noise = Normal::new(0.05, noise / 5.0).unwrap();
    let mut values = Vec::with_capacity(n);
    let mut k = 0;
    for i in 0..n {
        let ti = i as f64 / rate_hz;
        while k < bounds.len() && bounds[k].1 < ti {
            k += 1;
        }
        let in_fluid = k < bounds.len() && bounds[k].0 <= ti && ti < bounds[k].1;
        values.push(if in_fluid {
            fluid_noise.sample(rng)
        } else {
            abs_noise.sample(rng)
        });
    }
    Telegraph {
        values,
        stages: bounds,
    }
}

/// Mean and standard error of the mean.
pub fn mean_se(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    let v = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, (v / n).sqrt())
}
