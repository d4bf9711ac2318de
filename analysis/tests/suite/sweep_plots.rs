//! Figures of MD sweeps: each is written as a PNG of the figure's size and an SVG that
//! carries one legend entry per series.

use std::path::{Path, PathBuf};

use analysis::plots::{PlotFormat, FIGURE_SIZE};
use analysis::sweep::{censored_times, fit_tanh, TanhLaw, TanhPoint, TauOfNLaw, TauOfNPoint};
use analysis::sweep_plots::{
    plot_critical_radius, plot_lambda_vs_r, plot_sigma_vs_mean, plot_tau_vs_n, CriticalRadiusPoint,
    CriticalRadiusSeries, LambdaSeries, SigmaPoint, SigmaSeries, TauBound, TauSeries,
};

const BOTH: [PlotFormat; 2] = [PlotFormat::Png, PlotFormat::Svg];
const VARIANTS: [&str; 3] = ["paper-md", "experiment-md", "soft walls"];

/// A directory under the system's temporary one, removed at the end of the test unless
/// `KEEP_PLOTS` is set (to look at the figures).
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        Self(std::env::temp_dir().join(format!("analysis-{name}-{}", std::process::id())))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if std::env::var_os("KEEP_PLOTS").is_none() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// The PNG is a PNG of the figure's size (signature, IHDR width and height) and not a blank
/// stub; the SVG is one `<svg>` element whose text holds each label exactly once, as the
/// legend entry of its series.
fn check(files: &[PathBuf], dir: &Path, stem: &str, labels: &[&str]) {
    let png_path = dir.join(format!("{stem}.png"));
    let svg_path = dir.join(format!("{stem}.svg"));
    assert_eq!(files, [png_path.clone(), svg_path.clone()]);
    let png = std::fs::read(&png_path).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(&png[12..16], b"IHDR");
    let width = u32::from_be_bytes(png[16..20].try_into().unwrap());
    let height = u32::from_be_bytes(png[20..24].try_into().unwrap());
    assert_eq!((width, height), FIGURE_SIZE);
    assert!(png.len() > 10_000, "{stem}.png is {} bytes", png.len());
    assert_eq!(&png[png.len() - 8..png.len() - 4], b"IEND");
    let svg = std::fs::read_to_string(&svg_path).unwrap();
    assert!(svg.trim_start().starts_with("<svg"), "{stem}.svg");
    assert!(svg.trim_end().ends_with("</svg>"), "{stem}.svg");
    assert_eq!(svg.matches("<text").count(), svg.matches("</text>").count());
    let texts = texts(&svg);
    for label in labels {
        assert_eq!(
            texts.iter().filter(|t| t == label).count(),
            1,
            "{stem}.svg: the legend entry of {label} in {texts:?}"
        );
    }
}

/// The contents of the SVG's `<text>` elements, trimmed.
fn texts(svg: &str) -> Vec<String> {
    svg.split("<text")
        .skip(1)
        .filter_map(|t| {
            let body = &t[t.find('>')? + 1..];
            Some(body[..body.find("</text>")?].trim().to_string())
        })
        .collect()
}

fn tau_series() -> Vec<TauSeries> {
    VARIANTS
        .iter()
        .enumerate()
        .map(|(i, label)| {
            let law = TauOfNLaw {
                n0: TauOfNLaw::PAPER.n0 + 10.0 * i as f64,
                ..TauOfNLaw::PAPER
            };
            TauSeries {
                label: label.to_string(),
                points: (0..10)
                    .map(|k| {
                        let n = 5050.0 + 12.0 * k as f64;
                        TauOfNPoint::from((n, law.tau(n), 0.1 * law.tau(n)))
                    })
                    .collect(),
                lower_bounds: vec![TauBound {
                    n: 5200.0,
                    tau_min: censored_times(&[], &[1e6; 4])
                        .unwrap()
                        .lower_bound_95
                        .unwrap(),
                }],
                fit: Some(law),
            }
        })
        .collect()
}

#[test]
fn tau_against_n_is_written_with_every_variant_its_bounds_and_the_reference() {
    let dir = TempDir::new("tau-vs-n");
    let series = tau_series();
    let files = plot_tau_vs_n(&series, Some(TauOfNLaw::PAPER), &dir.0, "tau_vs_n", &BOTH).unwrap();
    check(&files, &dir.0, "tau_vs_n", &VARIANTS);
    let svg = std::fs::read_to_string(dir.0.join("tau_vs_n.svg")).unwrap();
    assert_eq!(svg.matches("lower bound, no transition").count(), 3);
    assert_eq!(svg.matches(": fit a = ").count(), 3);
    assert!(svg.contains("reference: a = 6.13, c = 0.0394, N0 = 5127"));
}

#[test]
fn lambda_against_r_is_written_with_every_variant_and_its_fit() {
    let dir = TempDir::new("lambda-vs-r");
    let radii: Vec<f64> = (0..10).map(|k| 30.0 + 4.0 * k as f64).collect();
    let series: Vec<LambdaSeries> = VARIANTS
        .iter()
        .enumerate()
        .map(|(i, label)| {
            let truth = TanhLaw {
                r_c: 40.0 + 5.0 * i as f64,
                delta: 4.0,
            };
            let points: Vec<TanhPoint> = radii
                .iter()
                .map(|&radius| TanhPoint {
                    radius,
                    absorbed: (20.0 * truth.lambda(radius)).round() as usize,
                    runs: 20,
                })
                .collect();
            let fit = fit_tanh(&points).unwrap().law();
            LambdaSeries {
                label: label.to_string(),
                points,
                fit: Some(fit),
            }
        })
        .collect();
    let files = plot_lambda_vs_r(&series, &dir.0, "lambda_vs_r", &BOTH).unwrap();
    check(&files, &dir.0, "lambda_vs_r", &VARIANTS);
    let svg = std::fs::read_to_string(dir.0.join("lambda_vs_r.svg")).unwrap();
    assert_eq!(svg.matches(": R_c = ").count(), 3);
}

#[test]
fn the_critical_radius_against_n_is_written_with_every_variant() {
    let dir = TempDir::new("rc-vs-n");
    let series: Vec<CriticalRadiusSeries> = VARIANTS
        .iter()
        .enumerate()
        .map(|(i, label)| CriticalRadiusSeries {
            label: label.to_string(),
            points: [5170.0, 5300.0, 6000.0, 8000.0]
                .iter()
                .enumerate()
                .map(|(k, &n)| CriticalRadiusPoint {
                    n,
                    r_c: 20.0 + 12.0 * k as f64 + i as f64,
                    sigma: (k != 2).then_some(1.5),
                })
                .collect(),
        })
        .collect();
    let files = plot_critical_radius(&series, &dir.0, "rc_vs_n", &BOTH).unwrap();
    check(&files, &dir.0, "rc_vs_n", &VARIANTS);
}

#[test]
fn sigma_against_mean_is_written_with_every_variant_and_the_poisson_line() {
    let dir = TempDir::new("sigma-vs-mean");
    let series: Vec<SigmaSeries> = VARIANTS
        .iter()
        .enumerate()
        .map(|(i, label)| SigmaSeries {
            label: label.to_string(),
            points: (0..6)
                .filter_map(|k| {
                    let m = 300.0 * 3f64.powi(k);
                    let c = censored_times(&[0.5 * m, m, (1.5 + 0.1 * i as f64) * m], &[]).unwrap();
                    SigmaPoint::from_censored(&c)
                })
                .collect(),
        })
        .collect();
    assert!(series.iter().all(|s| s.points.len() == 6));
    let files = plot_sigma_vs_mean(&series, &dir.0, "sigma_vs_mean", &BOTH).unwrap();
    check(&files, &dir.0, "sigma_vs_mean", &VARIANTS);
    let svg = std::fs::read_to_string(dir.0.join("sigma_vs_mean.svg")).unwrap();
    assert!(svg.contains("Poisson: σ_τ = ⟨τ⟩"));
}

#[test]
fn figures_without_points_write_nothing() {
    let dir = TempDir::new("empty");
    let empty = TauSeries {
        label: "none".into(),
        points: Vec::new(),
        lower_bounds: Vec::new(),
        fit: None,
    };
    assert!(plot_tau_vs_n(&[empty], None, &dir.0, "t", &BOTH)
        .unwrap()
        .is_empty());
    assert!(plot_sigma_vs_mean(&[], &dir.0, "s", &BOTH)
        .unwrap()
        .is_empty());
    assert!(!dir.0.exists());
}
