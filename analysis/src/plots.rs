//! The paper's figures as PNG and SVG, with `plotters`:
//!
//! - `run<i>_signal`: the signal (thin blue), its smoothing (thick red), K_c (solid) and K_int
//!   (dashed), the fluidized stages as grey bands with ▲ at their starts and ▼ at their ends
//!   (`fig.ejemploKc`);
//! - `run<i>_histogram`: the histogram of K with F1, F2 and F1 + F2, and K_int (`fig.estadisticaK`);
//! - `tau_vs_gamma`: every measured τ against Γ, the window means with their standard errors,
//!   and the double- and single-exponential fits, log scale (`fig.trtimes.expa`, `.expbc`);
//! - `sigma_vs_mean`: σ_τ against ⟨τ⟩ with the Poisson line σ_τ = ⟨τ⟩ (inset of `fig.trtimes.expbc`).
//!
//! Text uses DejaVu Sans (from the `dejavu` crate; its licence allows embedding), registered
//! once with plotters' ab_glyph backend. Long series are thinned for drawing to a min/max
//! envelope of about 4000 points, which looks the same at the figure's resolution.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::analyze::{Analysis, Report, RunReport, TauUnit};
use crate::histogram::{f1, f2, ChosenModel, HistogramFit};
use crate::lifetime::{double_exponential, single_exponential};
use crate::series::Run;
use crate::stages::Censoring;

/// Why a plot could not be written.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum PlotError {
    /// The output directory cannot be created.
    #[error("{path}: {source}")]
    Io {
        /// The directory.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Drawing or encoding failed.
    #[error("{figure}: {message}")]
    Draw {
        /// The figure's file name.
        figure: String,
        /// What plotters says.
        message: String,
    },
    /// The embedded font could not be registered.
    #[error("the embedded DejaVu Sans font could not be registered")]
    Font,
    /// The runs given do not match the analysis.
    #[error("{runs} runs given for an analysis of {analysed}")]
    RunMismatch {
        /// Runs passed.
        runs: usize,
        /// Runs in the analysis.
        analysed: usize,
    },
}

/// An image format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlotFormat {
    /// PNG bitmap.
    Png,
    /// SVG vector graphics.
    Svg,
}

impl PlotFormat {
    fn extension(self) -> &'static str {
        match self {
            PlotFormat::Png => "png",
            PlotFormat::Svg => "svg",
        }
    }
}

/// Figure size, pixels.
pub const FIGURE_SIZE: (u32, u32) = (1000, 600);

pub(crate) type Res = Result<(), String>;

pub(crate) trait Figure {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res;
}

pub(crate) fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

pub(crate) fn register_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
            .is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(PlotError::Font)
    }
}

pub(crate) fn save(
    fig: &impl Figure,
    dir: &Path,
    stem: &str,
    formats: &[PlotFormat],
) -> Result<Vec<PathBuf>, PlotError> {
    let mut out = Vec::new();
    for &fmt in formats {
        let path = dir.join(format!("{stem}.{}", fmt.extension()));
        let drawn = match fmt {
            PlotFormat::Png => {
                let root = BitMapBackend::new(&path, FIGURE_SIZE).into_drawing_area();
                fig.draw(&root).and_then(|_| root.present().map_err(err))
            }
            PlotFormat::Svg => {
                let root = SVGBackend::new(&path, FIGURE_SIZE).into_drawing_area();
                fig.draw(&root).and_then(|_| root.present().map_err(err))
            }
        };
        drawn.map_err(|message| PlotError::Draw {
            figure: path.display().to_string(),
            message,
        })?;
        out.push(path);
    }
    Ok(out)
}

/// Writes every figure of `analysis` (made from `runs`) into `dir` (created if needed), in
/// each of `formats`. Returns the files written. Figures without data (no stages, fewer than
/// two windows) are skipped.
///
/// # Errors
/// [`PlotError`] naming the directory or the figure that failed.
pub fn write_plots(
    analysis: &Analysis,
    runs: &[Run],
    dir: &Path,
    formats: &[PlotFormat],
) -> Result<Vec<PathBuf>, PlotError> {
    if runs.len() != analysis.report.runs.len() || analysis.smoothed.len() != runs.len() {
        return Err(PlotError::RunMismatch {
            runs: runs.len(),
            analysed: analysis.report.runs.len(),
        });
    }
    register_font()?;
    std::fs::create_dir_all(dir).map_err(|source| PlotError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    let mut files = Vec::new();
    for (i, ((run, rr), smoothed)) in runs
        .iter()
        .zip(&analysis.report.runs)
        .zip(&analysis.smoothed)
        .enumerate()
    {
        files.extend(save(
            &SignalFig { run, rr, smoothed },
            dir,
            &format!("run{i:02}_signal"),
            formats,
        )?);
        if let Some(h) = &rr.histogram {
            files.extend(save(
                &HistFig { rr, h },
                dir,
                &format!("run{i:02}_histogram"),
                formats,
            )?);
        }
    }
    let report = &analysis.report;
    if report.measured_stages > 0
        && report
            .runs
            .iter()
            .any(|r| r.stages.iter().any(|s| s.gamma.is_some()))
    {
        files.extend(save(&TauFig { report }, dir, "tau_vs_gamma", formats)?);
    }
    if report
        .windows
        .iter()
        .filter(|w| w.sigma_tau.is_some_and(|s| s > 0.0))
        .count()
        >= 1
    {
        files.extend(save(&SigmaFig { report }, dir, "sigma_vs_mean", formats)?);
    }
    Ok(files)
}

/// A min/max envelope of (t_i, y_i) with about `target` points.
fn thin(t0: f64, dt: f64, y: &[f64], target: usize) -> Vec<(f64, f64)> {
    let bucket = (y.len() / (target / 2).max(1)).max(1);
    if bucket <= 2 {
        return y
            .iter()
            .enumerate()
            .map(|(i, &v)| (t0 + i as f64 * dt, v))
            .collect();
    }
    let mut out = Vec::with_capacity(2 * y.len() / bucket + 2);
    for (k, chunk) in y.chunks(bucket).enumerate() {
        let base = k * bucket;
        let (imin, vmin) =
            chunk.iter().enumerate().fold(
                (0, f64::INFINITY),
                |a, (i, &v)| if v < a.1 { (i, v) } else { a },
            );
        let (imax, vmax) =
            chunk.iter().enumerate().fold(
                (0, f64::NEG_INFINITY),
                |a, (i, &v)| if v > a.1 { (i, v) } else { a },
            );
        let (first, second) = if imin < imax {
            ((imin, vmin), (imax, vmax))
        } else {
            ((imax, vmax), (imin, vmin))
        };
        out.push((t0 + (base + first.0) as f64 * dt, first.1));
        out.push((t0 + (base + second.0) as f64 * dt, second.1));
    }
    out
}

pub(crate) fn min_max(v: impl Iterator<Item = f64>) -> (f64, f64) {
    v.filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        })
}

pub(crate) fn padded(lo: f64, hi: f64) -> (f64, f64) {
    if !(hi > lo) {
        return (lo - 1.0, hi + 1.0);
    }
    let p = 0.05 * (hi - lo);
    (lo - p, hi + p)
}

fn tau_label(unit: TauUnit) -> &'static str {
    match unit {
        TauUnit::DrivePeriods => "τ / T",
        TauUnit::Seconds => "τ (s)",
    }
}

struct SignalFig<'a> {
    run: &'a Run,
    rr: &'a RunReport,
    smoothed: &'a [f64],
}

impl Figure for SignalFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res {
        root.fill(&WHITE).map_err(err)?;
        let k = &self.run.k;
        let raw = thin(k.t0_s, k.dt_s(), &k.values, 4000);
        let smooth = thin(k.t0_s, k.dt_s(), self.smoothed, 4000);
        let (t_lo, t_hi) = (
            k.t0_s,
            k.time_s(k.len().saturating_sub(1)).max(k.t0_s + k.dt_s()),
        );
        let (y_lo, y_hi) = padded_y(&raw, self.rr);
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!("{}: K and its smoothing", self.rr.label),
                ("sans-serif", 22),
            )
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(t_lo..t_hi, y_lo..y_hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .y_desc("K")
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(err)?;
        let grey = RGBColor(200, 200, 200).mix(0.6).filled();
        chart
            .draw_series(
                self.rr
                    .stages
                    .iter()
                    .chain(&self.rr.censored)
                    .map(|s| Rectangle::new([(s.start_s, y_lo), (s.end_s, y_hi)], grey)),
            )
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(raw, BLUE.mix(0.6).stroke_width(1)))
            .map_err(err)?
            .label("signal")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE));
        chart
            .draw_series(LineSeries::new(smooth, RED.stroke_width(3)))
            .map_err(err)?
            .label("Savitzky–Golay")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.stroke_width(3)));
        if let Some(kc) = self.rr.k_c {
            chart
                .draw_series(LineSeries::new(
                    [(t_lo, kc), (t_hi, kc)],
                    BLACK.stroke_width(2),
                ))
                .map_err(err)?
                .label(format!("K_c = {kc:.3}"))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(2)));
            let all = || self.rr.stages.iter().chain(&self.rr.censored);
            chart
                .draw_series(
                    all()
                        .filter(|s| matches!(s.censoring, Censoring::None | Censoring::End))
                        .map(|s| TriangleMarker::new((s.start_s, kc), 7, GREEN.filled())),
                )
                .map_err(err)?;
            chart
                .draw_series(
                    all()
                        .filter(|s| matches!(s.censoring, Censoring::None | Censoring::Start))
                        .map(|s| {
                            EmptyElement::at((s.end_s, kc))
                                + Polygon::new(vec![(-7, -5), (7, -5), (0, 7)], MAGENTA.filled())
                        }),
                )
                .map_err(err)?;
        }
        if let Some(ki) = self.rr.k_int {
            chart
                .draw_series(DashedLineSeries::new(
                    [(t_lo, ki), (t_hi, ki)],
                    8,
                    6,
                    BLACK.stroke_width(1),
                ))
                .map_err(err)?
                .label(format!("K_int = {ki:.3}"))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(err)
    }
}

fn padded_y(raw: &[(f64, f64)], rr: &RunReport) -> (f64, f64) {
    let (lo, hi) = min_max(raw.iter().map(|p| p.1).chain(rr.k_c).chain(rr.k_int));
    padded(lo, hi)
}

struct HistFig<'a> {
    rr: &'a RunReport,
    h: &'a HistogramFit,
}

impl Figure for HistFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res {
        root.fill(&WHITE).map_err(err)?;
        let hist = &self.h.histogram;
        let n = hist.counts.len();
        let x_lo = hist.lo;
        let x_hi = hist.lo + n as f64 * hist.width;
        let dens: Vec<(f64, f64)> = (0..n).map(|i| (hist.centre(i), hist.density(i))).collect();
        let (_, y_max) = min_max(dens.iter().map(|p| p.1));
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!("{}: histogram of K", self.rr.label),
                ("sans-serif", 22),
            )
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(x_lo..x_hi, 0.0..(1.1 * y_max).max(f64::MIN_POSITIVE))
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("K")
            .y_desc("probability density")
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(dens.iter().map(|&(x, y)| {
                Rectangle::new(
                    [(x - 0.5 * hist.width, 0.0), (x + 0.5 * hist.width, y)],
                    RGBColor(150, 150, 220).filled(),
                )
            }))
            .map_err(err)?
            .label("histogram")
            .legend(|(x, y)| {
                Rectangle::new(
                    [(x, y - 5), (x + 15, y + 5)],
                    RGBColor(150, 150, 220).filled(),
                )
            });
        let grid: Vec<f64> = (0..=600)
            .map(|i| x_lo + (x_hi - x_lo) * i as f64 / 600.0)
            .collect();
        let mixture = (self.h.chosen == ChosenModel::GaussianPlusGeneralized)
            .then_some(self.h.mixture.as_ref())
            .flatten();
        if let Some(m) = mixture {
            let p = m.values();
            let curve =
                |f: &dyn Fn(f64) -> f64| grid.iter().map(|&x| (x, f(x))).collect::<Vec<_>>();
            chart
                .draw_series(DashedLineSeries::new(
                    curve(&|x| f1(x, &p[..3])),
                    8,
                    5,
                    BLUE.stroke_width(2),
                ))
                .map_err(err)?
                .label("F1")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE.stroke_width(2)));
            chart
                .draw_series(DashedLineSeries::new(
                    curve(&|x| f2(x, &p[3..])),
                    3,
                    4,
                    GREEN.stroke_width(2),
                ))
                .map_err(err)?
                .label("F2")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], GREEN.stroke_width(2)));
            chart
                .draw_series(LineSeries::new(
                    curve(&|x| f1(x, &p[..3]) + f2(x, &p[3..])),
                    RED.stroke_width(2),
                ))
                .map_err(err)?
                .label("F1 + F2")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.stroke_width(2)));
            if let Some(ki) = self.h.k_int {
                chart
                    .draw_series([Circle::new((ki, f1(ki, &p[..3])), 6, BLACK.filled())])
                    .map_err(err)?
                    .label(format!("K_int = {ki:.3}"))
                    .legend(|(x, y)| Circle::new((x + 10, y), 5, BLACK.filled()));
            }
        } else if let Some(g) = &self.h.gaussian {
            let p = g.values();
            chart
                .draw_series(LineSeries::new(
                    grid.iter().map(|&x| (x, f1(x, &p))),
                    RED.stroke_width(2),
                ))
                .map_err(err)?
                .label("F1")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(err)
    }
}

struct TauFig<'a> {
    report: &'a Report,
}

impl Figure for TauFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res {
        root.fill(&WHITE).map_err(err)?;
        let cfg = &self.report.config;
        let taus: Vec<(f64, f64)> = self
            .report
            .runs
            .iter()
            .flat_map(|r| r.stages.iter())
            .filter_map(|s| s.gamma.map(|g| (g, cfg.tau_in_unit(s.tau_s))))
            .filter(|p| p.1 > 0.0)
            .collect();
        let (g_lo, g_hi) = padded_range(min_max(taus.iter().map(|p| p.0)));
        let (t_lo, t_hi) = min_max(taus.iter().map(|p| p.1));
        let mut chart = ChartBuilder::on(root)
            .caption("fluidization times against Γ", ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(75)
            .build_cartesian_2d(
                g_lo..g_hi,
                ((t_lo / 2.0).max(f64::MIN_POSITIVE)..(t_hi * 2.0)).log_scale(),
            )
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("Γ")
            .y_desc(tau_label(self.report.tau_unit))
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(
                taus.iter()
                    .map(|&p| Circle::new(p, 2, RGBColor(120, 120, 120).filled())),
            )
            .map_err(err)?
            .label("τ")
            .legend(|(x, y)| Circle::new((x + 10, y), 2, RGBColor(120, 120, 120).filled()));
        let windows: Vec<_> = self
            .report
            .windows
            .iter()
            .filter(|w| w.mean_tau > 0.0)
            .collect();
        chart
            .draw_series(windows.iter().map(|w| {
                let se = w.std_error.unwrap_or(0.0);
                ErrorBar::new_vertical(
                    w.gamma_mean,
                    (w.mean_tau - se).max(w.mean_tau / 10.0),
                    w.mean_tau,
                    w.mean_tau + se,
                    BLACK.stroke_width(2),
                    8,
                )
            }))
            .map_err(err)?
            .label("⟨τ⟩ ± σ_τ/√N_r")
            .legend(|(x, y)| Circle::new((x + 10, y), 4, BLACK.stroke_width(2)));
        chart
            .draw_series(
                windows
                    .iter()
                    .map(|w| Circle::new((w.gamma_mean, w.mean_tau), 4, BLACK.stroke_width(2))),
            )
            .map_err(err)?;
        if let Some(l) = &self.report.lifetime {
            let grid: Vec<f64> = (0..=300)
                .map(|i| g_lo + (g_hi - g_lo) * i as f64 / 300.0)
                .collect();
            let in_range = |(g, t): (f64, f64)| {
                t.is_finite() && t > t_lo / 2.0 && t < t_hi * 2.0 && g.is_finite()
            };
            if let Some(d) = &l.double_exponential {
                let p = d.values();
                chart
                    .draw_series(LineSeries::new(
                        grid.iter()
                            .map(|&g| (g, double_exponential(g, &p)))
                            .filter(|&q| in_range(q)),
                        RED.stroke_width(2),
                    ))
                    .map_err(err)?
                    .label(format!(
                        "exp[a + exp(c(Γ0 − Γ))], a = {:.2}, c = {:.1}, Γ0 = {:.3}",
                        p[0], p[1], p[2]
                    ))
                    .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.stroke_width(2)));
            }
            if let Some(s) = &l.single_exponential {
                let p = s.values();
                chart
                    .draw_series(DashedLineSeries::new(
                        grid.iter()
                            .map(|&g| (g, single_exponential(g, &p)))
                            .filter(|&q| in_range(q)),
                        8,
                        5,
                        BLUE.stroke_width(2),
                    ))
                    .map_err(err)?
                    .label(format!(
                        "a + exp[c(Γ0 − Γ)], a = {:.3}, c = {:.1}, Γ0 = {:.3}",
                        p[0], p[1], p[2]
                    ))
                    .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE.stroke_width(2)));
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(err)
    }
}

pub(crate) fn padded_range((lo, hi): (f64, f64)) -> (f64, f64) {
    if hi > lo {
        padded(lo, hi)
    } else {
        (lo - 0.05, hi + 0.05)
    }
}

struct SigmaFig<'a> {
    report: &'a Report,
}

impl Figure for SigmaFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res {
        root.fill(&WHITE).map_err(err)?;
        let pts: Vec<(f64, f64)> = self
            .report
            .windows
            .iter()
            .filter_map(|w| w.sigma_tau.map(|s| (w.mean_tau, s)))
            .filter(|p| p.0 > 0.0 && p.1 > 0.0)
            .collect();
        let (lo, hi) = min_max(pts.iter().flat_map(|p| [p.0, p.1]));
        let (lo, hi) = (lo / 2.0, hi * 2.0);
        let mut chart = ChartBuilder::on(root)
            .caption("σ_τ against ⟨τ⟩", ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(75)
            .build_cartesian_2d((lo..hi).log_scale(), (lo..hi).log_scale())
            .map_err(err)?;
        let unit = tau_label(self.report.tau_unit);
        chart
            .configure_mesh()
            .x_desc(format!("⟨{unit}⟩"))
            .y_desc(format!("σ of {unit}"))
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new([(lo, lo), (hi, hi)], BLACK.stroke_width(2)))
            .map_err(err)?
            .label("Poisson: σ_τ = ⟨τ⟩")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 5, RED.filled())))
            .map_err(err)?
            .label("windows of Γ")
            .legend(|(x, y)| Circle::new((x + 10, y), 5, RED.filled()));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(err)
    }
}
