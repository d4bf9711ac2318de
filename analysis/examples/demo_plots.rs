//! Analyses synthetic runs at ten values of Γ (stage lengths from the paper's double
//! exponential) and writes the report as JSON and every figure as PNG and SVG.
//!
//! `cargo run --release -p analysis --example demo_plots -- OUT_DIR`
//! (default `target/analysis-demo`).

use analysis::lifetime::double_exponential;
use analysis::plots::{write_plots, PlotFormat};
use analysis::{analyze_with_traces, AnalysisConfig, Gamma, Run, UniformSeries};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Exp, Normal};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "target/analysis-demo".into());
    let dir = std::path::Path::new(&dir);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let rate = 5.0;
    let truth = [5.8, 12.1, 2.29];
    let mut runs = Vec::new();
    for i in 0..10 {
        let g = 2.18 + 0.03 * i as f64;
        let mean_s = double_exponential(g, &truth) / 70.0;
        let fluid = Exp::new(1.0 / mean_s)?;
        let rest = Exp::new(1.0 / 10.0)?;
        let hi = Normal::new(1.0, 0.25)?;
        let lo = Normal::new(0.05, 0.05)?;
        let mut v = Vec::new();
        let mut t = 0.0;
        while t < 3000.0 {
            let a = 20.0 + rest.sample(&mut rng);
            let f = fluid.sample(&mut rng);
            v.extend((0..(a * rate) as usize).map(|_| lo.sample(&mut rng)));
            v.extend((0..(f * rate) as usize).map(|_| hi.sample(&mut rng)));
            t += a + f;
        }
        runs.push(
            Run::new(format!("Γ = {g:.2}"), UniformSeries::new(0.0, rate, v)?)
                .with_gamma(Gamma::Constant(g)),
        );
    }
    let config = AnalysisConfig {
        gamma_windows: 10,
        ..Default::default()
    };
    let analysis = analyze_with_traces(&runs, &config)?;
    std::fs::create_dir_all(dir)?;
    std::fs::write(
        dir.join("report.json"),
        serde_json::to_string_pretty(&analysis.report)?,
    )?;
    let files = write_plots(&analysis, &runs, dir, &[PlotFormat::Png, PlotFormat::Svg])?;
    for f in &files {
        println!("{}", f.display());
    }
    if let Some(l) = &analysis.report.lifetime {
        println!("better law: {:?}", l.better);
        if let Some(d) = &l.double_exponential {
            for p in &d.params {
                println!(
                    "  {} = {:.3} ± {:.3}",
                    p.name,
                    p.value,
                    p.sigma.unwrap_or(f64::NAN)
                );
            }
        }
    }
    Ok(())
}
