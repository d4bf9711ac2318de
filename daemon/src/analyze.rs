//! `shakerd analyze`: the fluidization-time statistics of a log (or of a CSV time series) with
//! the `analysis` crate.
//!
//! # From a log to a run
//! The per-cycle records are binned on a uniform grid (`--sample-rate`, default 5 Hz, the
//! paper's rate for the voltage series; a bin is the mean of the cycles that end in it, an
//! empty bin is interpolated linearly and counted in the notes), over the cycles of the
//! `running` phase (all phases with `--all-phases`):
//! - K (`--k-source`):
//!   - `voltage` (default, as the paper does for long runs): K_V = a_v [max(V_s) − V_s] from
//!     the recorded drive `/control.drive_v` (a_v = `--a-v`, default 5 V⁻¹);
//!   - `truth`: the simulated plant's ground truth `/truth.k_n` = K/(m A² ω²) (simulated runs
//!     only);
//!   - `frames`: K from camera frame pairs needs grain positions; shakerd logs hold the trigger
//!     times (`/triggers`), not images or positions, so this source is refused with that
//!     reason (use `--csv` on particle-tracking output instead).
//! - Γ: the per-cycle measured Γ (`/control.gamma`), binned the same way
//!   ([`analysis::Gamma::Series`]).
//!
//! # Configuration
//! `--analysis-config FILE` reads an [`AnalysisConfig`] from TOML (a partial table: missing
//! keys take their defaults); the flags `--window`, `--window-s`, `--order`,
//! `--threshold-factor`, `--threshold`, `--gamma-windows`, `--tau-unit`, `--drive-frequency`
//! override it. Without a drive frequency from either, a log's mean measured frequency is used
//! for τ in drive periods (the analysis default, 70 Hz, for a CSV).

use std::path::PathBuf;
use std::process::ExitCode;

#[cfg(feature = "plots")]
use analysis::plots::{write_plots, PlotFormat};
use analysis::{
    analyze_with_traces, AnalysisConfig, Gamma, Report, Run, SmoothingWindow, TauUnit,
    UniformSeries,
};
use anyhow::Context;
use serde::{Deserialize, Serialize};

use crate::replay::{read_log, resolve_files, Filter, LogEvent};

/// Which kinetic-energy series of a log is analysed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum KSource {
    /// K_V from the drive voltage (the paper's choice for long runs).
    Voltage,
    /// The simulated plant's ground-truth K_n (`/truth`).
    Truth,
    /// K from camera frame pairs (not in shakerd logs; see the module doc).
    Frames,
}

/// τ unit on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TauUnitArg {
    /// Drive periods (the paper's ⟨τ⟩/T).
    Periods,
    /// Seconds.
    Seconds,
}

/// `shakerd analyze` arguments.
#[derive(Debug, clap::Args)]
pub struct AnalyzeArgs {
    /// The log (as for `shakerd replay`: files of one run, a directory, or one rotated file).
    #[arg(required_unless_present = "csv", conflicts_with = "csv")]
    pub files: Vec<PathBuf>,
    /// Analyse a plain time series from this CSV file instead of a log.
    #[arg(long, value_name = "FILE", requires_all = ["column", "rate"])]
    pub csv: Option<PathBuf>,
    /// With `--csv`: the column holding K.
    #[arg(long, requires = "csv")]
    pub column: Option<String>,
    /// With `--csv`: its sampling rate, Hz.
    #[arg(long, requires = "csv")]
    pub rate: Option<f64>,
    /// With `--csv`: a column holding Γ per sample.
    #[arg(long, requires = "csv")]
    pub gamma_column: Option<String>,
    /// With `--csv`: one Γ for the whole series (instead of `--gamma-column`).
    #[arg(long, requires = "csv", conflicts_with = "gamma_column")]
    pub gamma: Option<f64>,
    /// Which K of a log to analyse.
    #[arg(long, value_enum, default_value = "voltage")]
    pub k_source: KSource,
    /// a_v of K_V = a_v [max(V_s) − V_s], V⁻¹.
    #[arg(long, default_value_t = analysis::kinetic::DEFAULT_A_V_PER_VOLT)]
    pub a_v: f64,
    /// Rate of the uniform grid the per-cycle records of a log are binned on, Hz.
    #[arg(long, default_value_t = 5.0)]
    pub sample_rate: f64,
    /// Use the cycles of every supervisor phase, not only `running`.
    #[arg(long)]
    pub all_phases: bool,
    /// Analysis configuration (TOML; a partial table).
    #[arg(long, value_name = "FILE")]
    pub analysis_config: Option<PathBuf>,
    /// Savitzky–Golay window, samples (odd).
    #[arg(long, conflicts_with = "window_s")]
    pub window: Option<usize>,
    /// Savitzky–Golay window, s.
    #[arg(long)]
    pub window_s: Option<f64>,
    /// Savitzky–Golay order.
    #[arg(long)]
    pub order: Option<usize>,
    /// K_c = factor × K_int.
    #[arg(long)]
    pub threshold_factor: Option<f64>,
    /// A fixed K_c (unit of K), bypassing the histogram.
    #[arg(long)]
    pub threshold: Option<f64>,
    /// Number of windows of Γ, N_w.
    #[arg(long)]
    pub gamma_windows: Option<usize>,
    /// Unit of τ in the statistics.
    #[arg(long, value_enum)]
    pub tau_unit: Option<TauUnitArg>,
    /// Drive frequency for τ in drive periods, Hz.
    #[arg(long)]
    pub drive_frequency: Option<f64>,
    /// Write the plots (PNG and SVG) into this directory.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Where the analysed series came from.
#[derive(Debug, Clone, Serialize)]
pub struct InputInfo {
    /// `log` or `csv`.
    pub kind: &'static str,
    /// The files read.
    pub files: Vec<PathBuf>,
    /// The K series used (logs only).
    pub k_source: Option<KSource>,
    /// Samples of the series.
    pub samples: usize,
    /// Its rate, Hz.
    pub rate_hz: f64,
    /// Cycles used (logs only).
    pub cycles: usize,
    /// Decisions and gaps, in words.
    pub notes: Vec<String>,
}

/// What `--json` prints: the input and the analysis report (its fields at the top level).
#[derive(Debug, Serialize)]
pub struct Output<'a> {
    /// The input.
    pub input: &'a InputInfo,
    /// The report.
    #[serde(flatten)]
    pub report: &'a Report,
}

/// A `/control` record as decoded (the phase borrowed from the payload).
#[derive(Debug, Deserialize)]
struct CycleIn<'a> {
    t_s: f64,
    gamma: f64,
    drive_v: f64,
    #[serde(borrow)]
    phase: std::borrow::Cow<'a, str>,
    frequency_hz: f64,
}

/// A cycle kept for the analysis (of the phases used, its time finite).
#[derive(Debug)]
struct Cycle {
    t_s: f64,
    gamma: f64,
    drive_v: f64,
    frequency_hz: f64,
}

#[derive(Debug, Deserialize)]
struct TruthIn {
    t_s: f64,
    k_n: f64,
}

/// Bin `(t, value)` pairs on `n` bins of width `1/rate` from `t0`: means, empty bins
/// interpolated linearly (held at the ends). Returns the values and the number of empty bins.
fn bin(points: &[(f64, f64)], t0: f64, rate: f64, n: usize) -> (Vec<f64>, usize) {
    let mut sum = vec![0.0; n];
    let mut cnt = vec![0u32; n];
    for &(t, v) in points {
        let k = ((t - t0) * rate).floor();
        if k >= 0.0 && (k as usize) < n && v.is_finite() {
            sum[k as usize] += v;
            cnt[k as usize] += 1;
        }
    }
    let known: Vec<usize> = (0..n).filter(|&k| cnt[k] > 0).collect();
    let mut out = vec![f64::NAN; n];
    for &k in &known {
        out[k] = sum[k] / f64::from(cnt[k]);
    }
    let empty = n - known.len();
    if known.is_empty() {
        return (out, empty);
    }
    for w in known.windows(2) {
        let (a, b) = (w[0], w[1]);
        for k in a + 1..b {
            let f = (k - a) as f64 / (b - a) as f64;
            out[k] = out[a] + f * (out[b] - out[a]);
        }
    }
    let (first, last) = (known[0], known[known.len() - 1]);
    for k in 0..first {
        out[k] = out[first];
    }
    for k in last + 1..n {
        out[k] = out[last];
    }
    (out, empty)
}

/// Build a run from a log. Returns the run, the input description and the mean measured drive
/// frequency (Hz).
///
/// # Errors
/// An unreadable log, no usable cycles, or a refused K source.
pub fn run_from_log(
    files: &[PathBuf],
    args: &AnalyzeArgs,
) -> anyhow::Result<(Run, InputInfo, Option<f64>)> {
    if args.k_source == KSource::Frames {
        anyhow::bail!(
            "--k-source frames: K from camera frame pairs needs grain positions, and shakerd logs \
             hold only the trigger times (/triggers), no images or positions; track the videos \
             and analyse the result with --csv, or use --k-source voltage (or truth for a \
             simulated run)"
        );
    }
    if !(args.sample_rate.is_finite() && args.sample_rate > 0.0) {
        anyhow::bail!(
            "--sample-rate must be finite and > 0 Hz, got {}",
            args.sample_rate
        );
    }
    if !(args.a_v.is_finite() && args.a_v > 0.0) {
        anyhow::bail!("--a-v must be finite and > 0 V⁻¹, got {}", args.a_v);
    }
    // Only the cycles used are kept, and only what of them is used; `/truth` (as many
    // messages as `/control`) is read only for its K.
    let keep_truth = args.k_source == KSource::Truth;
    let mut topics = vec!["/control".to_string()];
    if keep_truth {
        topics.push("/truth".into());
    }
    let filter = Filter {
        topics: Some(topics),
        ..Filter::default()
    };
    let mut cycles = 0usize;
    let mut used = Vec::new();
    let mut truth: Vec<(f64, f64)> = Vec::new();
    let mut bad = 0usize;
    let mut notes = Vec::new();
    read_log(files, &filter, |ev| {
        match ev {
            LogEvent::Warning(w) => {
                eprintln!("shakerd: warning: {w}");
                notes.push(w.to_string());
            }
            LogEvent::Message(ch, m) => {
                if ch.topic == "/control" {
                    match serde_json::from_slice::<CycleIn>(&m.data) {
                        Ok(c) => {
                            cycles += 1;
                            if (args.all_phases || c.phase == "running") && c.t_s.is_finite() {
                                used.push(Cycle {
                                    t_s: c.t_s,
                                    gamma: c.gamma,
                                    drive_v: c.drive_v,
                                    frequency_hz: c.frequency_hz,
                                });
                            }
                        }
                        Err(_) => bad += 1,
                    }
                } else if keep_truth {
                    match serde_json::from_slice::<TruthIn>(&m.data) {
                        Ok(t) => truth.push((t.t_s, t.k_n)),
                        Err(_) => bad += 1,
                    }
                }
            }
        }
        Ok(())
    })?;
    if bad > 0 {
        notes.push(format!("{bad} /control or /truth messages did not decode"));
    }
    let (Some(first), Some(last)) = (used.first(), used.last()) else {
        anyhow::bail!(
            "the log has no /control cycles{} to analyse ({} cycles in all)",
            if args.all_phases {
                ""
            } else {
                " in the running phase (try --all-phases)"
            },
            cycles
        );
    };
    let rate = args.sample_rate;
    let t0 = first.t_s;
    let n = (((last.t_s - t0) * rate).floor() as usize) + 1;
    let freq = used.iter().map(|c| c.frequency_hz).sum::<f64>() / used.len() as f64;
    let (gamma, g_empty) = bin(
        &used.iter().map(|c| (c.t_s, c.gamma)).collect::<Vec<_>>(),
        t0,
        rate,
        n,
    );
    let k = match args.k_source {
        KSource::Voltage => {
            let (vs, empty) = bin(
                &used.iter().map(|c| (c.t_s, c.drive_v)).collect::<Vec<_>>(),
                t0,
                rate,
                n,
            );
            if empty > 0 {
                notes.push(format!(
                    "{empty} of {n} bins had no cycle and were interpolated"
                ));
            }
            notes.push(format!(
                "K = K_V = a_v [max(V_s) − V_s], a_v = {} V⁻¹, from the recorded drive voltage of \
                 {} cycles binned at {rate} Hz",
                args.a_v,
                used.len()
            ));
            analysis::kinetic::synthetic_k_from_voltage(&vs, args.a_v)?
        }
        KSource::Truth => {
            if truth.is_empty() {
                anyhow::bail!(
                    "--k-source truth: the log has no /truth records (not a simulated run); \
                     use --k-source voltage"
                );
            }
            let (kn, empty) = bin(&truth, t0, rate, n);
            if empty > 0 {
                notes.push(format!(
                    "{empty} of {n} bins had no /truth record and were interpolated"
                ));
            }
            notes.push(format!(
                "K = the simulated plant's ground-truth K_n (/truth), binned at {rate} Hz"
            ));
            kn
        }
        KSource::Frames => unreachable!("refused above"),
    };
    if g_empty > 0 && args.k_source != KSource::Voltage {
        notes.push(format!("{g_empty} of {n} Γ bins interpolated"));
    }
    let label = files
        .first()
        .and_then(|p| p.file_name())
        .map_or_else(|| "log".to_string(), |s| s.to_string_lossy().into_owned());
    let series = UniformSeries::new(t0 + 0.5 / rate, rate, k)?;
    let run = Run::new(label, series).with_gamma(Gamma::Series(gamma));
    let info = InputInfo {
        kind: "log",
        files: files.to_vec(),
        k_source: Some(args.k_source),
        samples: n,
        rate_hz: rate,
        cycles: used.len(),
        notes,
    };
    Ok((run, info, freq.is_finite().then_some(freq)))
}

/// Build the analysis configuration: the file, then the flags.
///
/// # Errors
/// An unreadable or invalid file.
pub fn config_from(args: &AnalyzeArgs) -> anyhow::Result<(AnalysisConfig, bool)> {
    let mut freq_given = args.drive_frequency.is_some();
    let mut cfg = match &args.analysis_config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            let table: toml::Table =
                toml::from_str(&text).with_context(|| format!("{}: not TOML", p.display()))?;
            freq_given |= table.contains_key("drive_frequency_hz");
            AnalysisConfig::deserialize(toml::Value::Table(table))
                .with_context(|| format!("{}: not an analysis configuration", p.display()))?
        }
        None => AnalysisConfig::default(),
    };
    if let Some(w) = args.window {
        cfg.smoothing.window = SmoothingWindow::Samples(w);
    }
    if let Some(s) = args.window_s {
        cfg.smoothing.window = SmoothingWindow::Seconds(s);
    }
    if let Some(o) = args.order {
        cfg.smoothing.order = o;
    }
    if let Some(f) = args.threshold_factor {
        cfg.threshold.factor = f;
    }
    if let Some(k) = args.threshold {
        cfg.threshold.fixed = Some(k);
    }
    if let Some(n) = args.gamma_windows {
        cfg.gamma_windows = n;
    }
    if let Some(u) = args.tau_unit {
        cfg.tau_unit = match u {
            TauUnitArg::Periods => TauUnit::DrivePeriods,
            TauUnitArg::Seconds => TauUnit::Seconds,
        };
    }
    if let Some(f) = args.drive_frequency {
        cfg.drive_frequency_hz = f;
    }
    Ok((cfg, freq_given))
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or("—".into(), |x| format!("{x:.4}"))
}

fn print_human(info: &InputInfo, report: &Report) {
    let unit = match report.tau_unit {
        TauUnit::DrivePeriods => "T",
        TauUnit::Seconds => "s",
    };
    println!(
        "input                {} ({}), {} samples at {} Hz{}",
        info.kind,
        info.files
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
        info.samples,
        info.rate_hz,
        info.k_source
            .map_or(String::new(), |k| format!(", K source {k:?}")
                .to_lowercase()),
    );
    for n in &info.notes {
        println!("  note               {n}");
    }
    for r in &report.runs {
        println!(
            "run {:16} {:.1} s, SG window {} samples, Γ mean {}",
            r.label,
            r.duration_s,
            r.smoothing_window,
            fmt_opt(r.gamma_mean)
        );
        println!(
            "  threshold          K_int {}, K_c {} ({:?})",
            fmt_opt(r.k_int),
            fmt_opt(r.k_c),
            r.threshold_source
        );
        println!(
            "  stages             {} measured, {} censored, mean τ {} s",
            r.stages.len(),
            r.censored.len(),
            fmt_opt(r.mean_tau_s)
        );
        for n in &r.notes {
            println!("  note               {n}");
        }
    }
    println!(
        "stages               {} measured, {} censored, {} without Γ",
        report.measured_stages, report.censored_stages, report.stages_without_gamma
    );
    if !report.windows.is_empty() {
        println!("  Γ window            Γ mean    N_r   ⟨τ⟩/{unit}      σ_τ/{unit}      σ_τ/√N_r");
        for w in &report.windows {
            println!(
                "  {:.4}–{:.4}   {:.4}  {:5}   {:10.3}  {:>10}  {:>10}",
                w.gamma_lo,
                w.gamma_hi,
                w.gamma_mean,
                w.n,
                w.mean_tau,
                w.sigma_tau.map_or("—".into(), |x| format!("{x:.3}")),
                w.std_error.map_or("—".into(), |x| format!("{x:.3}")),
            );
        }
    }
    if let Some(k) = report.poisson_slope {
        println!("σ_τ = k ⟨τ⟩            k = {k:.3} (1 for Poisson)");
    }
    if let Some(l) = &report.lifetime {
        for (name, fit) in [
            ("double exponential", &l.double_exponential),
            ("single exponential", &l.single_exponential),
        ] {
            if let Some(f) = fit {
                let ps: Vec<String> = f
                    .params
                    .iter()
                    .map(|p| {
                        format!(
                            "{} = {:.4}{}",
                            p.name,
                            p.value,
                            p.sigma.map_or(String::new(), |s| format!(" ± {s:.4}"))
                        )
                    })
                    .collect();
                println!("⟨τ⟩(Γ) {name}  {}, χ² = {:.3}", ps.join(", "), f.chi2);
            }
        }
        if let Some(b) = l.better {
            println!("better fit           {b:?}");
        }
        for n in &l.notes {
            println!("  note               {n}");
        }
    }
    for n in &report.notes {
        println!("note                 {n}");
    }
}

/// `shakerd analyze`.
///
/// # Errors
/// Bad arguments or configuration, an unreadable input, an analysis or plot failure.
pub fn main(args: &AnalyzeArgs) -> anyhow::Result<ExitCode> {
    if cfg!(not(feature = "plots")) && args.plots.is_some() {
        anyhow::bail!("--plots: this shakerd is built without the figures (cargo feature `plots`)");
    }
    let (mut cfg, freq_given) = config_from(args)?;
    let (run, info) = if let Some(csv) = &args.csv {
        let (Some(column), Some(rate)) = (&args.column, args.rate) else {
            anyhow::bail!("--csv needs --column NAME and --rate HZ");
        };
        let file =
            std::fs::File::open(csv).with_context(|| format!("opening {}", csv.display()))?;
        let label = csv
            .file_name()
            .map_or_else(|| "csv".to_string(), |s| s.to_string_lossy().into_owned());
        let mut run = analysis::csv_input::read_run(
            std::io::BufReader::new(file),
            &label,
            column,
            args.gamma_column.as_deref(),
            rate,
        )
        .with_context(|| format!("reading {}", csv.display()))?;
        if let Some(g) = args.gamma {
            run = run.with_gamma(Gamma::Constant(g));
        }
        let info = InputInfo {
            kind: "csv",
            files: vec![csv.clone()],
            k_source: None,
            samples: run.k.len(),
            rate_hz: rate,
            cycles: 0,
            notes: vec![format!("K = column {column:?}")],
        };
        (run, info)
    } else {
        let files = resolve_files(&args.files)?;
        let (run, mut info, freq) = run_from_log(&files, args)?;
        if let (false, Some(f)) = (freq_given, freq) {
            cfg.drive_frequency_hz = f;
            info.notes.push(format!(
                "τ in drive periods of the mean measured frequency, {f:.4} Hz"
            ));
        }
        (run, info)
    };
    let runs = [run];
    let analysis = analyze_with_traces(&runs, &cfg)?;
    #[cfg(feature = "plots")]
    if let Some(dir) = &args.plots {
        let files = write_plots(&analysis, &runs, dir, &[PlotFormat::Png, PlotFormat::Svg])
            .with_context(|| format!("writing the plots into {}", dir.display()))?;
        for f in files {
            eprintln!("wrote {}", f.display());
        }
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&Output {
                input: &info,
                report: &analysis.report,
            })?
        );
    } else {
        print_human(&info, &analysis.report);
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::bin;

    #[test]
    fn binning_averages_and_interpolates_gaps() {
        let pts = [(0.05, 1.0), (0.15, 3.0), (0.25, 5.0), (0.65, 9.0)];
        let (v, empty) = bin(&pts, 0.0, 5.0, 4);
        // Bins of 0.2 s: [1, 3] → 2, [5] → 5, none → 7 (interpolated), [9] → 9.
        assert_eq!(empty, 1);
        assert_eq!(v, vec![2.0, 5.0, 7.0, 9.0]);
    }
}
