//! Times the whole analysis of a 3000 s series (the paper's longest voltage series) sampled at
//! 5 Hz and at the 70 Hz drive rate, and prints the figures.
//!
//! `cargo run --release -p analysis --example bench_3000s`
//!
//! The series is a synthetic telegraph signal (exponential fluidized stages of mean 60 s,
//! quasi-absorbing stages of 20 s + Exp(20 s), Gaussian noise), so the histogram has two
//! states and the full pipeline runs: smoothing, both histogram fits, K_int, stages, windows.

use std::time::Instant;

use analysis::{
    analyze, AnalysisConfig, Gamma, Run, SmoothingConfig, SmoothingWindow, UniformSeries,
};

/// A small deterministic generator (SplitMix64) so the example needs no extra dependency.
struct SplitMix(u64);

impl SplitMix {
    fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn exp(&mut self, mean: f64) -> f64 {
        -mean * (1.0 - self.next_f64()).ln()
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (1.0 - self.next_f64(), self.next_f64());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

fn series(rate_hz: f64, duration_s: f64, seed: u64) -> Vec<f64> {
    let mut rng = SplitMix(seed);
    let n = (duration_s * rate_hz) as usize;
    let mut out = Vec::with_capacity(n);
    let mut fluid = false;
    let mut until = 0.0;
    for i in 0..n {
        let t = i as f64 / rate_hz;
        while t >= until {
            fluid = !fluid;
            until += if fluid {
                rng.exp(60.0)
            } else {
                20.0 + rng.exp(20.0)
            };
        }
        out.push(if fluid {
            1.0 + 0.25 * rng.normal()
        } else {
            0.05 + 0.05 * rng.normal()
        });
    }
    out
}

/// CPU time of this process (user + system), s, from /proc/self/stat (Linux; clock ticks of
/// 10 ms); `None` elsewhere. On a loaded machine wall time overstates the cost, CPU time not.
fn cpu_time_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let after = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = after.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

fn time(label: &str, run: &Run, config: &AnalysisConfig) {
    let mut times = Vec::new();
    let mut report = None;
    let cpu0 = cpu_time_s();
    for _ in 0..7 {
        let t0 = Instant::now();
        report = Some(analyze(std::slice::from_ref(run), config).expect("analysis"));
        times.push(t0.elapsed().as_secs_f64());
    }
    let cpu = cpu0.zip(cpu_time_s()).map(|(a, b)| (b - a) / 7.0);
    times.sort_by(f64::total_cmp);
    let r = report.expect("at least one run");
    let rr = &r.runs[0];
    println!(
        "{label}: {} samples, SG window {} → wall median {:.1} ms (min {:.1}, max {:.1}) over 7 runs, CPU {} per run; K_int = {:.3}, K_c = {:.3}, {} stages, ⟨τ⟩ = {:.1} s",
        rr.samples,
        rr.smoothing_window,
        1e3 * times[3],
        1e3 * times[0],
        1e3 * times[6],
        cpu.map_or("n/a".to_string(), |c| format!("{:.0} ms", 1e3 * c)),
        rr.k_int.unwrap_or(f64::NAN),
        rr.k_c.unwrap_or(f64::NAN),
        rr.stages.len(),
        rr.mean_tau_s.unwrap_or(f64::NAN),
    );
}

fn main() {
    let duration = 3000.0;
    let slow = Run::new(
        "5 Hz",
        UniformSeries::new(0.0, 5.0, series(5.0, duration, 1)).expect("series"),
    )
    .with_gamma(Gamma::Constant(2.29));
    time(
        "3000 s at 5 Hz, default config",
        &slow,
        &AnalysisConfig::default(),
    );

    let fast = Run::new(
        "70 Hz",
        UniformSeries::new(0.0, 70.0, series(70.0, duration, 2)).expect("series"),
    )
    .with_gamma(Gamma::Constant(2.29));
    let paper_window = AnalysisConfig {
        smoothing: SmoothingConfig {
            window: SmoothingWindow::Seconds(6.2),
            order: 2,
        },
        ..Default::default()
    };
    time("3000 s at 70 Hz, 6.2 s window", &fast, &paper_window);
    time(
        "3000 s at 70 Hz, 31-sample window",
        &fast,
        &AnalysisConfig::default(),
    );
}
