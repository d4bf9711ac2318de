//! PNG/SVG figures of the protocols' results, like the paper's Figs. `nucleusEDP`,
//! `spontaneoustransitionEDP` and a nucleation sequence.
//!
//! The format follows the file extension (`.svg` → SVG, anything else → PNG). Text is drawn
//! with DejaVu Sans (from the `dejavu` crate) through plotters' `ab_glyph` backend, so no
//! system font library is needed.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use super::protocol::diagram::{DiagramPoint, Phase};
use super::protocol::nucleus::{NucleusResult, R_MAX};
use super::protocol::run::{Sample, Snapshot};
use super::GlError;

static FONTS: Once = Once::new();

/// Registers DejaVu Sans as plotters' "sans-serif" (idempotent).
pub fn register_fonts() {
    FONTS.call_once(|| {
        // Both are valid TrueType files shipped by the `dejavu` crate; a failure here would
        // only leave the text out of the figures.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
        let _ = plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold());
    });
}

fn s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

macro_rules! render {
    ($path:expr, $size:expr, $draw:ident, $($arg:expr),*) => {{
        register_fonts();
        let path: &Path = $path;
        let svg = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("svg"));
        let res = if svg {
            let root = SVGBackend::new(path, $size).into_drawing_area();
            $draw(&root, $($arg),*).and_then(|_| root.present().map_err(s))
        } else {
            let root = BitMapBackend::new(path, $size).into_drawing_area();
            $draw(&root, $($arg),*).and_then(|_| root.present().map_err(s))
        };
        res.map_err(|reason| GlError::Plot {
            path: path.to_path_buf(),
            reason,
        })
    }};
}

/// R_c(ε) (filled circles, left axis) and the relative area π R_c² (open squares, right
/// axis) with the covered fraction of the periodic box (crosses, right axis).
pub fn plot_critical_radius(path: &Path, results: &[NucleusResult]) -> Result<(), GlError> {
    render!(path, (900, 600), draw_critical_radius, results)
}

fn draw_critical_radius<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    results: &[NucleusResult],
) -> Result<(), String> {
    root.fill(&WHITE).map_err(s)?;
    let (lo, hi) = results
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, r| {
            (a.0.min(r.eps), a.1.max(r.eps))
        });
    let (lo, hi) = if lo.is_finite() && hi > lo {
        let pad = 0.05 * (hi - lo);
        (lo - pad, hi + pad)
    } else {
        (0.0, 0.25)
    };
    let area_top = results
        .iter()
        .filter_map(|r| r.area_disc)
        .fold(1.0, f64::max)
        * 1.05;
    let mut chart = ChartBuilder::on(root)
        .caption("Critical nucleus (Γn = 0)", ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .right_y_label_area_size(60)
        .build_cartesian_2d(lo..hi, 0.0..0.75)
        .map_err(s)?
        .set_secondary_coord(lo..hi, 0.0..area_top);
    chart
        .configure_mesh()
        .x_desc("ε")
        .y_desc("R_c (box sides)")
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(s)?;
    chart
        .configure_secondary_axes()
        .y_desc("relative area")
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(s)?;
    chart
        .draw_series(LineSeries::new(
            [(lo, R_MAX), (hi, R_MAX)],
            BLACK.mix(0.4).stroke_width(1),
        ))
        .map_err(s)?
        .label("R_max = √2/2")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.mix(0.4)));
    let rc: Vec<(f64, f64)> = results
        .iter()
        .filter_map(|r| r.r_c.map(|v| (r.eps, v)))
        .collect();
    chart
        .draw_series(rc.iter().map(|&p| Circle::new(p, 5, BLUE.filled())))
        .map_err(s)?
        .label("R_c")
        .legend(|(x, y)| Circle::new((x + 10, y), 5, BLUE.filled()));
    chart
        .draw_series(LineSeries::new(rc.iter().copied(), BLUE))
        .map_err(s)?;
    let area: Vec<(f64, f64)> = results
        .iter()
        .filter_map(|r| r.area_disc.map(|v| (r.eps, v)))
        .collect();
    chart
        .draw_secondary_series(area.iter().map(|&(x, y)| {
            EmptyElement::at((x, y)) + Rectangle::new([(-5, -5), (5, 5)], RED.stroke_width(2))
        }))
        .map_err(s)?
        .label("π R_c²")
        .legend(|(x, y)| Rectangle::new([(x + 5, y - 5), (x + 15, y + 5)], RED.stroke_width(2)));
    let covered: Vec<(f64, f64)> = results
        .iter()
        .filter_map(|r| r.area_covered.map(|v| (r.eps, v)))
        .collect();
    chart
        .draw_secondary_series(
            covered
                .iter()
                .map(|&p| Cross::new(p, 5, GREEN.stroke_width(2))),
        )
        .map_err(s)?
        .label("covered fraction")
        .legend(|(x, y)| Cross::new((x + 10, y), 5, GREEN.stroke_width(2)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .position(SeriesLabelPosition::LowerLeft)
        .draw()
        .map_err(s)?;
    Ok(())
}

/// The ε–D plane: fluid (filled circles), absorbing (filled squares), realization-dependent
/// (triangles). D is on a log axis when it spans a decade or more.
pub fn plot_diagram(path: &Path, points: &[DiagramPoint], title: &str) -> Result<(), GlError> {
    render!(path, (900, 650), draw_diagram, points, title)
}

fn draw_diagram<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    points: &[DiagramPoint],
    title: &str,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(s)?;
    let fold = |f: fn(&DiagramPoint) -> f64| {
        points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
                (a.0.min(f(p)), a.1.max(f(p)))
            })
    };
    let (e0, e1) = fold(|p| p.eps);
    let (d0, d1) = fold(|p| p.diff);
    if !(e0.is_finite() && d0.is_finite()) {
        return Err("no points to draw".into());
    }
    let pad = |a: f64, b: f64| {
        let h = if b > a {
            0.08 * (b - a)
        } else {
            0.05 * a.abs().max(0.01)
        };
        (a - h, b + h)
    };
    let (e0, e1) = pad(e0, e1);
    let caption = format!("Final state, {title}");
    macro_rules! body {
        ($chart:ident) => {{
            $chart
                .configure_mesh()
                .x_desc("ε")
                .y_desc("D")
                .label_style(("sans-serif", 16))
                .draw()
                .map_err(s)?;
            let sel = |phase: Phase| -> Vec<(f64, f64)> {
                points
                    .iter()
                    .filter(|p| p.phase == phase)
                    .map(|p| (p.eps, p.diff))
                    .collect()
            };
            let fluid = sel(Phase::Fluid);
            if !fluid.is_empty() {
                $chart
                    .draw_series(fluid.iter().map(|&c| Circle::new(c, 6, BLUE.filled())))
                    .map_err(s)?
                    .label("fluid")
                    .legend(|(x, y)| Circle::new((x + 10, y), 5, BLUE.filled()));
            }
            let absorbing = sel(Phase::Absorbing);
            if !absorbing.is_empty() {
                $chart
                    .draw_series(absorbing.iter().map(|&c| {
                        EmptyElement::at(c) + Rectangle::new([(-6, -6), (6, 6)], RED.filled())
                    }))
                    .map_err(s)?
                    .label("absorbing")
                    .legend(|(x, y)| {
                        Rectangle::new([(x + 5, y - 5), (x + 15, y + 5)], RED.filled())
                    });
            }
            let depends = sel(Phase::Depends);
            if !depends.is_empty() {
                $chart
                    .draw_series(
                        depends
                            .iter()
                            .map(|&c| TriangleMarker::new(c, 8, BLACK.filled())),
                    )
                    .map_err(s)?
                    .label("depends on the realization")
                    .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, BLACK.filled()));
            }
            $chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 16))
                .draw()
                .map_err(s)?;
        }};
    }
    let builder = |root| {
        let mut b = ChartBuilder::on(root);
        b.caption(caption.as_str(), ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70);
        b
    };
    if d0 > 0.0 && d1 / d0 >= 10.0 - 1e-9 {
        let mut chart = builder(root)
            .build_cartesian_2d(e0..e1, (d0 / 1.5..d1 * 1.5).log_scale())
            .map_err(s)?;
        body!(chart);
    } else {
        let (d0, d1) = pad(d0, d1);
        let mut chart = builder(root)
            .build_cartesian_2d(e0..e1, d0..d1)
            .map_err(s)?;
        body!(chart);
    }
    Ok(())
}

/// A colour for K/K_top on a dark-blue → yellow ramp (clamped to [0, 1]).
fn colormap(v: f64) -> RGBColor {
    const STOPS: [(f64, f64, f64); 5] = [
        (13.0, 8.0, 135.0),
        (126.0, 3.0, 168.0),
        (204.0, 71.0, 120.0),
        (248.0, 149.0, 64.0),
        (240.0, 249.0, 33.0),
    ];
    let v = if v.is_finite() {
        v.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = v * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let m = |p: f64, q: f64| (p + f * (q - p)).round() as u8;
    RGBColor(m(a.0, b.0), m(a.1, b.1), m(a.2, b.2))
}

/// A sequence of field snapshots as heat maps (K from 0 to `k_top`), in a grid of panels.
pub fn plot_snapshots(
    path: &Path,
    snapshots: &[Snapshot],
    k_top: f64,
    title: &str,
) -> Result<(), GlError> {
    let cols = snapshots.len().clamp(1, 4);
    let rows = snapshots.len().div_ceil(cols).max(1);
    let size = (300 * cols as u32, 300 * rows as u32 + 50);
    render!(
        path,
        size,
        draw_snapshots,
        snapshots,
        k_top,
        title,
        (rows, cols)
    )
}

fn draw_snapshots<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    snapshots: &[Snapshot],
    k_top: f64,
    title: &str,
    grid: (usize, usize),
) -> Result<(), String> {
    root.fill(&WHITE).map_err(s)?;
    let root = root.titled(title, ("sans-serif", 22)).map_err(s)?;
    let panels = root.split_evenly(grid);
    for (panel, snap) in panels.iter().zip(snapshots) {
        let n = snap.field.n();
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("t = {:.2}", snap.t), ("sans-serif", 16))
            .margin(8)
            .build_cartesian_2d(0.0..1.0, 0.0..1.0)
            .map_err(s)?;
        let h = 1.0 / n as f64;
        let v = snap.field.values();
        chart
            .draw_series((0..n * n).map(|idx| {
                let (i, j) = (idx % n, idx / n);
                let (x, y) = (i as f64 * h, j as f64 * h);
                Rectangle::new([(x, y), (x + h, y + h)], colormap(v[idx] / k_top).filled())
            }))
            .map_err(s)?;
    }
    Ok(())
}

/// Mean K(t) of each realization (one line each).
pub fn plot_trace(path: &Path, traces: &[(String, Vec<Sample>)]) -> Result<(), GlError> {
    render!(path, (900, 500), draw_trace, traces)
}

fn draw_trace<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    traces: &[(String, Vec<Sample>)],
) -> Result<(), String> {
    root.fill(&WHITE).map_err(s)?;
    let t1 = traces
        .iter()
        .flat_map(|t| t.1.iter().map(|s| s.t))
        .fold(0.0, f64::max)
        .max(1e-9);
    let k1 = traces
        .iter()
        .flat_map(|t| t.1.iter().map(|s| s.mean))
        .fold(0.0, f64::max)
        .max(1e-9);
    let mut chart = ChartBuilder::on(root)
        .caption("Mean K(t)", ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t1, 0.0..k1 * 1.1)
        .map_err(s)?;
    chart
        .configure_mesh()
        .x_desc("t")
        .y_desc("⟨K⟩")
        .label_style(("sans-serif", 16))
        .draw()
        .map_err(s)?;
    for (i, (name, samples)) in traces.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(
                samples.iter().map(|s| (s.t, s.mean)),
                color,
            ))
            .map_err(s)?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color));
    }
    if traces.len() <= 10 {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(s)?;
    }
    Ok(())
}
