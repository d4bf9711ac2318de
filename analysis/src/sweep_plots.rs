//! The figures of MD sweeps (paper, Sec. III) as PNG and SVG, one series per model variant:
//!
//! - [`plot_tau_vs_n`]: ⟨τ⟩/T against N, log scale, with standard-error bars, each variant's
//!   fit, censored lower bounds (open ▲, no transition seen) and the paper's fit as a dashed
//!   reference (`fig.tauvsN`);
//! - [`plot_lambda_vs_r`]: λ against R with binomial error bars and the fitted tanh curves
//!   (`fig.transitionprob`);
//! - [`plot_critical_radius`]: R_c against N with error bars (`fig.criticalradius`);
//! - [`plot_sigma_vs_mean`]: σ_τ against ⟨τ⟩, log–log, with the Poisson line σ_τ = ⟨τ⟩ (inset
//!   of `fig.tauvsN`).
//!
//! Inputs are plain structs (a label and points per series). Size, font (DejaVu Sans), and
//! file handling are those of [`plots`](crate::plots). Each function writes `<dir>/<stem>.png`
//! and/or `.svg` (creating `dir`) and returns the files written: none when no series has a
//! point to draw.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use crate::plots::{
    err, min_max, padded, padded_range, register_font, save, Figure, PlotError, PlotFormat, Res,
};
use crate::sweep::{CensoredTimes, TanhFit, TanhLaw, TanhPoint, TauOfNLaw, TauOfNPoint};

/// One model variant's ⟨τ⟩(N).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TauSeries {
    /// The variant's name, shown in the legend.
    pub label: String,
    /// ⟨τ⟩ ± standard error at each N (T); a zero standard error draws no bar.
    pub points: Vec<TauOfNPoint>,
    /// Lower bounds of ⟨τ⟩ where no realization transited (e.g.
    /// [`CensoredTimes::lower_bound_95`]), drawn as open ▲.
    pub lower_bounds: Vec<TauBound>,
    /// The variant's fit, drawn as a solid line.
    pub fit: Option<TauOfNLaw>,
}

/// A lower bound of ⟨τ⟩ at N.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TauBound {
    /// Number of grains N.
    pub n: f64,
    /// ⟨τ⟩ is above this, T.
    pub tau_min: f64,
}

/// One model variant's λ(R).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LambdaSeries {
    /// The variant's name (and N, typically), shown in the legend.
    pub label: String,
    /// The outcomes per radius; drawn at λ with ± [`TanhPoint::sigma`] bars.
    pub points: Vec<TanhPoint>,
    /// The fitted law, drawn as a solid line.
    pub fit: Option<TanhLaw>,
}

/// One point of R_c(N).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CriticalRadiusPoint {
    /// Number of grains N.
    pub n: f64,
    /// R_c, σ.
    pub r_c: f64,
    /// Its standard uncertainty, σ (no bar when `None`).
    pub sigma: Option<f64>,
}

impl CriticalRadiusPoint {
    /// The R_c of a λ(R) fit at N grains.
    pub fn from_fit(n: f64, fit: &TanhFit) -> Self {
        Self {
            n,
            r_c: fit.r_c.value,
            sigma: fit.r_c.sigma,
        }
    }
}

/// One model variant's R_c(N).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CriticalRadiusSeries {
    /// The variant's name, shown in the legend.
    pub label: String,
    /// R_c at each N.
    pub points: Vec<CriticalRadiusPoint>,
}

/// One point of σ_τ against ⟨τ⟩.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SigmaPoint {
    /// ⟨τ⟩, T.
    pub mean_tau: f64,
    /// σ_τ, T.
    pub sigma_tau: f64,
}

impl SigmaPoint {
    /// The naive ⟨τ⟩ and σ_τ of the absorbed realizations, if there are at least two.
    pub fn from_censored(c: &CensoredTimes) -> Option<Self> {
        Some(Self {
            mean_tau: c.mean_absorbed?,
            sigma_tau: c.std_absorbed?,
        })
    }
}

/// One model variant's σ_τ against ⟨τ⟩.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SigmaSeries {
    /// The variant's name, shown in the legend.
    pub label: String,
    /// One point per N.
    pub points: Vec<SigmaPoint>,
}

/// Colour-blind-safe colours (Okabe–Ito), one per series in turn.
const COLOURS: [RGBColor; 7] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 0, 0),
];

fn colour(i: usize) -> RGBColor {
    COLOURS[i % COLOURS.len()]
}

/// Points of the abscissa range for a curve.
fn grid(lo: f64, hi: f64) -> impl Iterator<Item = f64> {
    (0..=400).map(move |i| lo + (hi - lo) * i as f64 / 400.0)
}

fn write(
    fig: &impl Figure,
    empty: bool,
    dir: &Path,
    stem: &str,
    formats: &[PlotFormat],
) -> Result<Vec<PathBuf>, PlotError> {
    if empty {
        return Ok(Vec::new());
    }
    register_font()?;
    std::fs::create_dir_all(dir).map_err(|source| PlotError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    save(fig, dir, stem, formats)
}

/// Writes ⟨τ⟩/T against N (`fig.tauvsN`): per series its points with standard-error bars, its
/// lower bounds as open ▲ and its fit; `reference` (typically [`TauOfNLaw::PAPER`]) dashed
/// grey. Log y axis; the x axis spans the points and bounds.
///
/// # Errors
/// [`PlotError`] naming the directory or the figure that failed.
pub fn plot_tau_vs_n(
    series: &[TauSeries],
    reference: Option<TauOfNLaw>,
    dir: &Path,
    stem: &str,
    formats: &[PlotFormat],
) -> Result<Vec<PathBuf>, PlotError> {
    let empty = series
        .iter()
        .all(|s| s.points.iter().all(|p| !(p.mean_tau > 0.0)) && s.lower_bounds.is_empty());
    write(&TauFig { series, reference }, empty, dir, stem, formats)
}

struct TauFig<'a> {
    series: &'a [TauSeries],
    reference: Option<TauOfNLaw>,
}

impl Figure for TauFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res {
        root.fill(&WHITE).map_err(err)?;
        let points = || {
            self.series
                .iter()
                .flat_map(|s| &s.points)
                .filter(|p| p.mean_tau > 0.0 && p.n.is_finite())
        };
        let bounds = || {
            self.series
                .iter()
                .flat_map(|s| &s.lower_bounds)
                .filter(|b| b.tau_min > 0.0 && b.n.is_finite())
        };
        let (n_lo, n_hi) =
            padded_range(min_max(points().map(|p| p.n).chain(bounds().map(|b| b.n))));
        let (t_lo, t_hi) = min_max(
            points()
                .flat_map(|p| [p.mean_tau, p.mean_tau + p.std_error.max(0.0)])
                .chain(bounds().map(|b| b.tau_min)),
        );
        let (t_lo, t_hi) = ((t_lo / 3.0).max(f64::MIN_POSITIVE), t_hi * 3.0);
        let mut chart = ChartBuilder::on(root)
            .caption("mean transition time against N", ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(75)
            .build_cartesian_2d(n_lo..n_hi, (t_lo..t_hi).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("N")
            .y_desc("⟨τ⟩ / T")
            .x_label_formatter(&n_label)
            .y_label_formatter(&log_label)
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(err)?;
        let curve = |law: TauOfNLaw| {
            grid(n_lo, n_hi)
                .map(|n| (n, law.tau(n)))
                .filter(|&(_, t)| t.is_finite() && t > t_lo && t < t_hi)
                .collect::<Vec<_>>()
        };
        if let Some(law) = self.reference {
            let grey = RGBColor(110, 110, 110).stroke_width(2);
            chart
                .draw_series(DashedLineSeries::new(curve(law), 8, 6, grey))
                .map_err(err)?
                .label(format!(
                    "reference: a = {:.2}, c = {:.4}, N0 = {:.0}",
                    law.a, law.c, law.n0
                ))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], grey));
        }
        for (i, s) in self.series.iter().enumerate() {
            let c = colour(i);
            let pts: Vec<&TauOfNPoint> = s
                .points
                .iter()
                .filter(|p| p.mean_tau > 0.0 && p.n.is_finite())
                .collect();
            chart
                .draw_series(pts.iter().map(|p| {
                    let se = p.std_error.max(0.0);
                    ErrorBar::new_vertical(
                        p.n,
                        (p.mean_tau - se).max(p.mean_tau / 10.0),
                        p.mean_tau,
                        p.mean_tau + se,
                        c.stroke_width(2),
                        8,
                    )
                }))
                .map_err(err)?;
            chart
                .draw_series(
                    pts.iter()
                        .map(|p| Circle::new((p.n, p.mean_tau), 4, c.filled())),
                )
                .map_err(err)?
                .label(s.label.clone())
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
            if !s.lower_bounds.is_empty() {
                chart
                    .draw_series(
                        s.lower_bounds
                            .iter()
                            .filter(|b| b.tau_min > 0.0)
                            .map(|b| EmptyElement::at((b.n, b.tau_min)) + open_triangle(c)),
                    )
                    .map_err(err)?
                    .label(format!("{}: lower bound, no transition", s.label))
                    .legend(move |(x, y)| EmptyElement::at((x + 10, y)) + open_triangle(c));
            }
            if let Some(law) = s.fit {
                chart
                    .draw_series(LineSeries::new(curve(law), c.stroke_width(2)))
                    .map_err(err)?
                    .label(format!(
                        "{}: fit a = {:.2}, c = {:.4}, N0 = {:.0}",
                        s.label, law.a, law.c, law.n0
                    ))
                    .legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2))
                    });
            }
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft)
    }
}

/// An open ▲ around its anchor: a lower bound.
fn open_triangle(c: RGBColor) -> PathElement<(i32, i32)> {
    PathElement::new(vec![(0, -9), (8, 5), (-8, 5), (0, -9)], c.stroke_width(2))
}

/// Tick labels of a log axis: 1e3, 3e4, …
fn log_label(v: &f64) -> String {
    format!("{v:.0e}")
}

/// Tick labels of N: whole grains.
fn n_label(v: &f64) -> String {
    format!("{v:.0}")
}

fn legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Res {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(err)
}

/// Writes λ against R (`fig.transitionprob`): per series its points λ ± σ (the binomial
/// uncertainties the fit uses) and its fitted tanh. Radii in σ.
///
/// # Errors
/// [`PlotError`] naming the directory or the figure that failed.
pub fn plot_lambda_vs_r(
    series: &[LambdaSeries],
    dir: &Path,
    stem: &str,
    formats: &[PlotFormat],
) -> Result<Vec<PathBuf>, PlotError> {
    let empty = series.iter().all(|s| s.points.is_empty());
    write(&LambdaFig { series }, empty, dir, stem, formats)
}

struct LambdaFig<'a> {
    series: &'a [LambdaSeries],
}

impl Figure for LambdaFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res {
        root.fill(&WHITE).map_err(err)?;
        let usable = |p: &&TanhPoint| p.runs > 0 && p.radius.is_finite();
        let (r_lo, r_hi) = padded_range(min_max(
            self.series
                .iter()
                .flat_map(|s| s.points.iter().filter(usable))
                .map(|p| p.radius),
        ));
        let mut chart = ChartBuilder::on(root)
            .caption(
                "transition probability against the nucleus radius",
                ("sans-serif", 22),
            )
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(r_lo..r_hi, -0.05..1.05)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("R / σ")
            .y_desc("λ")
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(err)?;
        for (i, s) in self.series.iter().enumerate() {
            let c = colour(i);
            let pts: Vec<&TanhPoint> = s.points.iter().filter(usable).collect();
            chart
                .draw_series(pts.iter().map(|p| {
                    let (l, e) = (p.lambda(), p.sigma());
                    ErrorBar::new_vertical(
                        p.radius,
                        (l - e).max(0.0),
                        l,
                        (l + e).min(1.0),
                        c.stroke_width(1),
                        6,
                    )
                }))
                .map_err(err)?;
            chart
                .draw_series(
                    pts.iter()
                        .map(|p| Circle::new((p.radius, p.lambda()), 4, c.filled())),
                )
                .map_err(err)?
                .label(s.label.clone())
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
            if let Some(law) = s.fit {
                chart
                    .draw_series(LineSeries::new(
                        grid(r_lo, r_hi).map(|r| (r, law.lambda(r))),
                        c.stroke_width(2),
                    ))
                    .map_err(err)?
                    .label(format!(
                        "{}: R_c = {:.2} σ, Δ = {:.2} σ",
                        s.label, law.r_c, law.delta
                    ))
                    .legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2))
                    });
            }
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft)
    }
}

/// Writes R_c against N (`fig.criticalradius`) with ± σ bars, one series per variant, points
/// joined in the order given.
///
/// # Errors
/// [`PlotError`] naming the directory or the figure that failed.
pub fn plot_critical_radius(
    series: &[CriticalRadiusSeries],
    dir: &Path,
    stem: &str,
    formats: &[PlotFormat],
) -> Result<Vec<PathBuf>, PlotError> {
    let empty = series.iter().all(|s| s.points.is_empty());
    write(&RcFig { series }, empty, dir, stem, formats)
}

struct RcFig<'a> {
    series: &'a [CriticalRadiusSeries],
}

impl Figure for RcFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res {
        root.fill(&WHITE).map_err(err)?;
        let all = || {
            self.series
                .iter()
                .flat_map(|s| &s.points)
                .filter(|p| p.n.is_finite() && p.r_c.is_finite())
        };
        let (n_lo, n_hi) = padded_range(min_max(all().map(|p| p.n)));
        let (r_lo, r_hi) = min_max(all().flat_map(|p| {
            let e = p.sigma.unwrap_or(0.0);
            [p.r_c - e, p.r_c + e]
        }));
        let (r_lo, r_hi) = padded(r_lo.min(0.0), r_hi);
        let mut chart = ChartBuilder::on(root)
            .caption("critical nucleus radius against N", ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(n_lo..n_hi, r_lo..r_hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("N")
            .y_desc("R_c / σ")
            .x_label_formatter(&n_label)
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(err)?;
        for (i, s) in self.series.iter().enumerate() {
            let c = colour(i);
            let pts: Vec<&CriticalRadiusPoint> = s
                .points
                .iter()
                .filter(|p| p.n.is_finite() && p.r_c.is_finite())
                .collect();
            chart
                .draw_series(LineSeries::new(
                    pts.iter().map(|p| (p.n, p.r_c)),
                    c.mix(0.5).stroke_width(1),
                ))
                .map_err(err)?;
            chart
                .draw_series(pts.iter().filter_map(|p| {
                    p.sigma.map(|e| {
                        ErrorBar::new_vertical(
                            p.n,
                            p.r_c - e,
                            p.r_c,
                            p.r_c + e,
                            c.stroke_width(2),
                            8,
                        )
                    })
                }))
                .map_err(err)?;
            chart
                .draw_series(pts.iter().map(|p| Circle::new((p.n, p.r_c), 4, c.filled())))
                .map_err(err)?
                .label(s.label.clone())
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft)
    }
}

/// Writes σ_τ against ⟨τ⟩ (inset of `fig.tauvsN`), log–log, with the Poisson line
/// σ_τ = ⟨τ⟩, one series per variant. Times in T.
///
/// # Errors
/// [`PlotError`] naming the directory or the figure that failed.
pub fn plot_sigma_vs_mean(
    series: &[SigmaSeries],
    dir: &Path,
    stem: &str,
    formats: &[PlotFormat],
) -> Result<Vec<PathBuf>, PlotError> {
    let empty = series.iter().all(|s| {
        s.points
            .iter()
            .all(|p| !(p.mean_tau > 0.0 && p.sigma_tau > 0.0))
    });
    write(&SigmaFig { series }, empty, dir, stem, formats)
}

struct SigmaFig<'a> {
    series: &'a [SigmaSeries],
}

impl Figure for SigmaFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Res {
        root.fill(&WHITE).map_err(err)?;
        let positive = |p: &&SigmaPoint| p.mean_tau > 0.0 && p.sigma_tau > 0.0;
        let (lo, hi) = min_max(
            self.series
                .iter()
                .flat_map(|s| s.points.iter().filter(positive))
                .flat_map(|p| [p.mean_tau, p.sigma_tau]),
        );
        let (lo, hi) = (lo / 2.0, hi * 2.0);
        let mut chart = ChartBuilder::on(root)
            .caption("σ_τ against ⟨τ⟩", ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(75)
            .build_cartesian_2d((lo..hi).log_scale(), (lo..hi).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("⟨τ⟩ / T")
            .y_desc("σ_τ / T")
            .x_label_formatter(&log_label)
            .y_label_formatter(&log_label)
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new([(lo, lo), (hi, hi)], BLACK.stroke_width(2)))
            .map_err(err)?
            .label("Poisson: σ_τ = ⟨τ⟩")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        for (i, s) in self.series.iter().enumerate() {
            let c = colour(i);
            chart
                .draw_series(
                    s.points
                        .iter()
                        .filter(positive)
                        .map(|p| Circle::new((p.mean_tau, p.sigma_tau), 5, c.filled())),
                )
                .map_err(err)?
                .label(s.label.clone())
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, c.filled()));
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft)
    }
}
