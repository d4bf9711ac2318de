//! `cellsim gl ...`: the paper's continuous model (Sec. V).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use sim_plant::gl::plot;
use sim_plant::gl::protocol::diagram::{diagram, diagram_work, DiagramConfig};
use sim_plant::gl::protocol::nucleus::{
    critical_radii, probe, probes_per_bisection, NucleusConfig,
};
use sim_plant::gl::protocol::run::{run, run_work, RunConfig, RunReport};
use sim_plant::gl::protocol::Range;
use sim_plant::gl::{Laplacian, Numerics, Params, Scheme};

/// The continuous Ginzburg–Landau model with multiplicative noise.
#[derive(Debug, Args)]
pub struct GlArgs {
    #[command(subcommand)]
    command: GlCommand,
}

#[derive(Debug, Subcommand)]
enum GlCommand {
    /// From the fluid state K1 with noise: mean K(t) and the time to the absorbing state.
    Run(RunArgs),
    /// Critical radius R_c(eps) of an absorbing nucleus by bisection (noise 0 by default).
    Nucleus(NucleusArgs),
    /// The eps–D plane classified as fluid / absorbing / depends on the realization.
    Diagram(DiagramArgs),
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum SchemeArg {
    /// The paper's scheme (Crank–Nicolson + Euler–Maruyama + clamping at 0).
    Reference,
    /// The positivity-preserving split step of Dornic, Chaté & Muñoz.
    Dcm,
    /// Both, on the same seeds, side by side.
    Both,
}

impl SchemeArg {
    fn schemes(self) -> Vec<Scheme> {
        match self {
            SchemeArg::Reference => vec![Scheme::Reference],
            SchemeArg::Dcm => vec![Scheme::Dcm],
            SchemeArg::Both => vec![Scheme::Reference, Scheme::Dcm],
        }
    }
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum LaplacianArg {
    Spectral,
    Lattice,
}

#[derive(Debug, Args)]
struct CommonArgs {
    /// Grid points per side.
    #[arg(long, default_value_t = 100)]
    n: usize,
    /// Time step.
    #[arg(long, default_value_t = 0.01)]
    dt: f64,
    /// Scheme.
    #[arg(long, value_enum, default_value = "reference")]
    scheme: SchemeArg,
    /// Laplacian symbol (default: spectral for reference, lattice for dcm).
    #[arg(long, value_enum)]
    laplacian: Option<LaplacianArg>,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print the full report as JSON on stdout.
    #[arg(long)]
    json: bool,
}

impl CommonArgs {
    fn numerics(&self) -> Numerics {
        Numerics {
            n: self.n,
            dt: self.dt,
            laplacian: self.laplacian.map(|l| match l {
                LaplacianArg::Spectral => Laplacian::Spectral,
                LaplacianArg::Lattice => Laplacian::Lattice,
            }),
        }
    }
}

#[derive(Debug, Args)]
struct RunArgs {
    /// Bifurcation parameter eps (<= 1/4).
    #[arg(long)]
    eps: f64,
    /// Diffusion coefficient D.
    #[arg(long = "diff")]
    diff: f64,
    /// Noise intensity Gamma_n.
    #[arg(long, default_value_t = 2.4e-4)]
    noise: f64,
    /// Longest time per realization.
    #[arg(long)]
    t_max: f64,
    /// Independent realizations (run in parallel).
    #[arg(long, default_value_t = 1)]
    runs: usize,
    /// Time between samples of the spatial statistics.
    #[arg(long, default_value_t = 1.0)]
    sample_every: f64,
    /// CSV of the samples: scheme,realization,t,mean,min,max,variance,zero_fraction.
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Comma-separated times at which to keep the whole field.
    #[arg(long, value_delimiter = ',')]
    snapshots: Vec<f64>,
    /// JSON file for the snapshots of realization 0.
    #[arg(long)]
    snapshots_out: Option<PathBuf>,
    /// PNG/SVG of the snapshots of realization 0.
    #[arg(long)]
    snapshot_plot: Option<PathBuf>,
    /// PNG/SVG of mean K(t).
    #[arg(long)]
    plot: Option<PathBuf>,
    #[command(flatten)]
    common: CommonArgs,
}

#[derive(Debug, Args)]
struct NucleusArgs {
    /// Bifurcation parameter: a value or start:end:count.
    #[arg(long)]
    eps: Range,
    /// Diffusion coefficient D.
    #[arg(long = "diff", default_value_t = 0.05)]
    diff: f64,
    /// Noise intensity Gamma_n (the paper: 0).
    #[arg(long, default_value_t = 0.0)]
    noise: f64,
    /// Longest time per probe; an undecided probe ends the bisection.
    #[arg(long, default_value_t = 3000.0)]
    t_max: f64,
    /// Bisection tolerance on R.
    #[arg(long, default_value_t = 0.005)]
    tol: f64,
    /// Run a single nucleus of this radius instead of the bisection.
    #[arg(long)]
    radius: Option<f64>,
    /// With --radius: comma-separated snapshot times.
    #[arg(long, value_delimiter = ',')]
    snapshots: Vec<f64>,
    /// With --radius: PNG/SVG of the snapshot sequence.
    #[arg(long)]
    snapshot_plot: Option<PathBuf>,
    /// PNG/SVG of R_c(eps) and the area fraction.
    #[arg(long)]
    plot: Option<PathBuf>,
    #[command(flatten)]
    common: CommonArgs,
}

#[derive(Debug, Args)]
struct DiagramArgs {
    /// eps values: start:end:count.
    #[arg(long)]
    eps: Range,
    /// D values: start:end:count or start:end:count:log.
    #[arg(long = "diff")]
    diff: Range,
    /// Noise intensity Gamma_n.
    #[arg(long, default_value_t = 2.4e-4)]
    noise: f64,
    /// Waiting time per realization.
    #[arg(long)]
    t_max: f64,
    /// Realizations per point.
    #[arg(long, default_value_t = 4)]
    runs: usize,
    /// PNG/SVG of the diagram (one file per scheme with --scheme both: NAME-SCHEME.EXT).
    #[arg(long)]
    plot: Option<PathBuf>,
    #[command(flatten)]
    common: CommonArgs,
}

/// Runs a `cellsim gl` command.
pub fn main(args: GlArgs) -> Result<()> {
    match args.command {
        GlCommand::Run(a) => cmd_run(a),
        GlCommand::Nucleus(a) => cmd_nucleus(a),
        GlCommand::Diagram(a) => cmd_diagram(a),
    }
}

fn bar(len: u64, prefix: String) -> ProgressBar {
    let pb = ProgressBar::new(len);
    if let Ok(style) =
        ProgressStyle::with_template("{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} ({eta})")
    {
        pb.set_style(style);
    }
    pb.set_prefix(prefix);
    pb
}

/// `foo.png` + `dcm` → `foo-dcm.png` when several schemes share one output name.
fn per_scheme(path: &std::path::Path, scheme: Scheme, several: bool) -> PathBuf {
    if !several {
        return path.to_path_buf();
    }
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let name = match path.extension() {
        Some(ext) => format!("{stem}-{}.{}", scheme.name(), ext.to_string_lossy()),
        None => format!("{stem}-{}", scheme.name()),
    };
    path.with_file_name(name)
}

fn write_json(path: &std::path::Path, value: &impl serde::Serialize) -> Result<()> {
    let f = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    serde_json::to_writer(BufWriter::new(f), value)
        .with_context(|| format!("writing {}", path.display()))
}

fn cmd_run(a: RunArgs) -> Result<()> {
    let schemes = a.common.scheme.schemes();
    let mut reports: Vec<RunReport> = Vec::new();
    for &scheme in &schemes {
        let config = RunConfig {
            params: Params {
                eps: a.eps,
                diff: a.diff,
                noise: a.noise,
            },
            numerics: a.common.numerics(),
            scheme,
            t_max: a.t_max,
            realizations: a.runs,
            seed: a.common.seed,
            sample_every: a.sample_every,
            snapshot_times: a.snapshots.clone(),
        };
        let pb = bar(run_work(&config), format!("run {}", scheme.name()));
        let report = run(&config, &|n| pb.inc(n))
            .with_context(|| format!("gl run with the {} scheme", scheme.name()))?;
        pb.finish_and_clear();
        reports.push(report);
    }
    if let Some(path) = &a.trace {
        let f = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut w = BufWriter::new(f);
        writeln!(
            w,
            "scheme,realization,t,mean,min,max,variance,zero_fraction"
        )?;
        for r in &reports {
            for (i, e) in r.realizations.iter().enumerate() {
                for s in &e.samples {
                    writeln!(
                        w,
                        "{},{i},{},{},{},{},{},{}",
                        r.config.scheme.name(),
                        s.t,
                        s.mean,
                        s.min,
                        s.max,
                        s.variance,
                        s.zero_fraction
                    )?;
                }
            }
        }
        w.flush()
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let several = reports.len() > 1;
    for r in &reports {
        let Some(first) = r.realizations.first() else {
            continue;
        };
        if let Some(path) = &a.snapshots_out {
            write_json(
                &per_scheme(path, r.config.scheme, several),
                &first.snapshots,
            )?;
        }
        if let Some(path) = &a.snapshot_plot {
            plot::plot_snapshots(
                &per_scheme(path, r.config.scheme, several),
                &first.snapshots,
                r.k1,
                &format!(
                    "{} scheme, ε = {}, D = {}, Γn = {}",
                    r.config.scheme.name(),
                    a.eps,
                    a.diff,
                    a.noise
                ),
            )?;
        }
    }
    if let Some(path) = &a.plot {
        let traces: Vec<(String, Vec<_>)> = reports
            .iter()
            .flat_map(|r| {
                r.realizations.iter().enumerate().map(move |(i, e)| {
                    (
                        format!("{} #{i}", r.config.scheme.name()),
                        e.samples.clone(),
                    )
                })
            })
            .collect();
        plot::plot_trace(path, &traces)?;
    }
    if a.common.json {
        let mut out = serde_json::Map::new();
        for r in &reports {
            out.insert(r.config.scheme.name().into(), serde_json::to_value(r)?);
        }
        println!("{}", serde_json::Value::Object(out));
    } else {
        for r in &reports {
            let clamped: u64 = r.realizations.iter().map(|e| e.stats.clamped_sites).sum();
            let mass: f64 = r.realizations.iter().map(|e| e.stats.clamped_mass).sum();
            let round: u64 = r
                .realizations
                .iter()
                .map(|e| e.stats.roundoff_negatives)
                .sum();
            let worst = r
                .realizations
                .iter()
                .map(|e| e.stats.max_roundoff_negative)
                .fold(0.0, f64::max);
            let mean_end: f64 = r
                .realizations
                .iter()
                .map(|e| e.samples.last().map_or(0.0, |s| s.mean))
                .sum::<f64>()
                / r.realizations.len().max(1) as f64;
            println!(
                "{}: eps {} D {} noise {} K1 {:.6}: {}/{} absorbed within t = {} (mean time {}), final <K> {:.6}, clamped sites {clamped} (mass {mass:.3e}), round-off negatives {round} (largest {worst:.1e}), {:.0} steps/s",
                r.config.scheme.name(),
                a.eps,
                a.diff,
                a.noise,
                r.k1,
                r.absorbed,
                r.realizations.len(),
                a.t_max,
                r.mean_time_absorbed
                    .map_or("-".to_string(), |t| format!("{t:.2}")),
                mean_end,
                r.steps_per_second
            );
        }
    }
    Ok(())
}

fn cmd_nucleus(a: NucleusArgs) -> Result<()> {
    let schemes = a.common.scheme.schemes();
    let several = schemes.len() > 1;
    let eps = a.eps.values();
    let mut out = serde_json::Map::new();
    for &scheme in &schemes {
        let config = NucleusConfig {
            diff: a.diff,
            noise: a.noise,
            numerics: a.common.numerics(),
            scheme,
            t_max: a.t_max,
            tol: a.tol,
            seed: a.common.seed,
        };
        if let Some(radius) = a.radius {
            let e0 = eps[0];
            let steps = (a.t_max / config.numerics.dt).round() as u64;
            let pb = bar(steps, format!("nucleus {} R = {radius}", scheme.name()));
            let evo = probe(&config, e0, radius, &a.snapshots, 1.0, &|n| pb.inc(n))
                .with_context(|| format!("gl nucleus with the {} scheme", scheme.name()))?;
            pb.finish_and_clear();
            if let Some(path) = &a.snapshot_plot {
                let k1 = Params {
                    eps: e0,
                    diff: a.diff,
                    noise: a.noise,
                }
                .states()
                .k1
                .unwrap_or(1.0);
                plot::plot_snapshots(
                    &per_scheme(path, scheme, several),
                    &evo.snapshots,
                    k1,
                    &format!(
                        "Nucleus R = {radius}, ε = {e0}, D = {} ({} scheme)",
                        a.diff,
                        scheme.name()
                    ),
                )?;
            }
            if !a.common.json {
                println!(
                    "{}: eps {e0} D {} R {radius}: {:?} at t = {:.2}, clamped sites {} (mass {:.3e}), {:.0} steps/s",
                    scheme.name(),
                    a.diff,
                    evo.ending,
                    evo.t_end,
                    evo.stats.clamped_sites,
                    evo.stats.clamped_mass,
                    evo.steps_per_second
                );
            }
            let mut v = serde_json::to_value(&evo)?;
            if let Some(obj) = v.as_object_mut() {
                obj.remove("snapshots");
                obj.insert("config".into(), serde_json::to_value(config)?);
            }
            out.insert(scheme.name().into(), v);
            continue;
        }
        let pb = bar(
            probes_per_bisection(a.tol) * eps.len() as u64,
            format!("nucleus {} probes", scheme.name()),
        );
        let results = critical_radii(&config, &eps, &|n| pb.inc(n))
            .with_context(|| format!("gl nucleus with the {} scheme", scheme.name()))?;
        pb.finish_and_clear();
        if let Some(path) = &a.plot {
            plot::plot_critical_radius(&per_scheme(path, scheme, several), &results)?;
        }
        if !a.common.json {
            for r in &results {
                let clamped: u64 = r.probes.iter().map(|p| p.clamped_sites).sum();
                match r.r_c {
                    Some(rc) => println!(
                        "{}: eps {:.4} D {} K1 {:.4}: R_c = {rc:.4} (bracket {:.4}..{:.4}), pi R_c^2 = {:.3}, covered {:.3}, {} probes, clamped sites {clamped}",
                        scheme.name(),
                        r.eps,
                        a.diff,
                        r.k1,
                        r.r_fluid,
                        r.r_absorbing,
                        r.area_disc.unwrap_or(f64::NAN),
                        r.area_covered.unwrap_or(f64::NAN),
                        r.probes.len()
                    ),
                    None => println!(
                        "{}: eps {:.4} D {}: undecided within t = {} at R = {:.4}; bracket {:.4}..{:.4}",
                        scheme.name(),
                        r.eps,
                        a.diff,
                        a.t_max,
                        r.probes.last().map_or(f64::NAN, |p| p.radius),
                        r.r_fluid,
                        r.r_absorbing
                    ),
                }
            }
        }
        out.insert(
            scheme.name().into(),
            json!({ "config": config, "results": results }),
        );
    }
    if a.common.json {
        println!("{}", serde_json::Value::Object(out));
    }
    Ok(())
}

fn cmd_diagram(a: DiagramArgs) -> Result<()> {
    let schemes = a.common.scheme.schemes();
    let several = schemes.len() > 1;
    let mut out = serde_json::Map::new();
    for &scheme in &schemes {
        let config = DiagramConfig {
            eps: a.eps.values(),
            diff: a.diff.values(),
            noise: a.noise,
            numerics: a.common.numerics(),
            scheme,
            t_max: a.t_max,
            runs: a.runs,
            seed: a.common.seed,
        };
        let pb = bar(diagram_work(&config), format!("diagram {}", scheme.name()));
        let report = diagram(&config, &|n| pb.inc(n))
            .with_context(|| format!("gl diagram with the {} scheme", scheme.name()))?;
        pb.finish_and_clear();
        if let Some(path) = &a.plot {
            plot::plot_diagram(
                &per_scheme(path, scheme, several),
                &report.points,
                &format!(
                    "Γn = {}, T = {}, {} scheme",
                    a.noise,
                    a.t_max,
                    scheme.name()
                ),
            )?;
        }
        if !a.common.json {
            for p in &report.points {
                println!(
                    "{}: eps {:.4} D {:.4e}: {:?} ({}/{} absorbed; times {:?}), clamped sites {} (mass {:.3e}), round-off negatives {} (largest {:.1e})",
                    scheme.name(),
                    p.eps,
                    p.diff,
                    p.phase,
                    p.absorbed,
                    p.runs,
                    p.times,
                    p.clamped_sites,
                    p.clamped_mass,
                    p.roundoff_negatives,
                    p.max_roundoff_negative
                );
            }
        }
        out.insert(scheme.name().into(), serde_json::to_value(&report)?);
    }
    if a.common.json {
        println!("{}", serde_json::Value::Object(out));
    }
    Ok(())
}
