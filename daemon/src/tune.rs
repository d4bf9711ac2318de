//! `shakerd tune`: relay autotuning of the Γ loop (Åström–Hägglund), on the simulated plant
//! or the rig the config names.
//!
//! 1. A run as `shakerd run` makes it (soft start, its own log), except that once it is
//!    `running` the relay experiment of [`crate::control::relay`] replaces the PID, and the
//!    run soft-stops after it.
//! 2. The limit cycle gives the ultimate gain `Ku` and period `Tu`; the chosen rule
//!    ([`pid::Rule`]) turns them into PI gains, printed (or written with `--write`) as a
//!    `[control]` fragment.
//! 3. `--verify S`: two closed-loop runs of `S` s of device time on the same config and seed,
//!    one with the config's gains and one with the proposed ones, compared on what a user
//!    of the loop sees: Γ's scatter, the largest error, the excursions above 2 % of the
//!    setpoint (a refluidization burst lifts Γ) and how fast they recover.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use serde::Serialize;

use crate::config::Config;
use crate::control::relay::{CycleReport, RelayReport, RelaySettings};
use crate::runtime::{self, RunOptions, Summary};

/// `shakerd tune`'s command line.
#[derive(Debug, clap::Args)]
pub struct TuneArgs {
    /// Configuration file (TOML); default: the embedded `configs/sim.toml`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output directory for the runs' logs (overrides `run.out_dir`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Pace the simulated plant to the wall clock.
    #[arg(long)]
    paced: bool,
    /// Relay half swing, in V (default: 2 % of the drive the PID settled at).
    #[arg(long, value_name = "VOLTS")]
    relay_v: Option<f64>,
    /// Relay hysteresis, in Γ (default: 2 standard deviations of Γ while the PID held it).
    #[arg(long, value_name = "GAMMA")]
    hysteresis: Option<f64>,
    /// Time the PID holds the setpoint before the relay, in s of device time.
    #[arg(long, value_name = "SECONDS", default_value_t = RelaySettings::default().settle_s)]
    settle: f64,
    /// Relay periods measured (after the first 3, left out as the transient).
    #[arg(long, default_value_t = RelaySettings::default().periods)]
    periods: usize,
    /// Longest relay stage, in s of device time.
    #[arg(long, value_name = "SECONDS", default_value_t = RelaySettings::default().max_s)]
    max_relay: f64,
    /// Tuning rule from (Ku, Tu) to PI gains. Ziegler–Nichols by default: on the embedded
    /// plant (a loop limited by its one-cycle delay) it measured best, against the hand
    /// tuning and Tyreus–Luyben (README, "Tuning the loop").
    #[arg(long, value_enum, default_value_t = RuleArg::ZieglerNichols)]
    rule: RuleArg,
    /// Write the proposed `[control]` fragment to this file (refused if it exists).
    #[arg(long, value_name = "FILE")]
    write: Option<PathBuf>,
    /// Then compare the config's gains and the proposed ones in two closed-loop runs of
    /// this many s of device time (same config, same seed).
    #[arg(long, value_name = "SECONDS")]
    verify: Option<f64>,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

/// [`pid::Rule`] on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum RuleArg {
    /// Ziegler–Nichols: kp = 0.45 Ku, ti = Tu / 1.2.
    ZieglerNichols,
    /// Tyreus–Luyben: kp = Ku / 3.2, ti = 2.2 Tu.
    TyreusLuyben,
}

impl From<RuleArg> for pid::Rule {
    fn from(r: RuleArg) -> Self {
        match r {
            RuleArg::ZieglerNichols => pid::Rule::ZieglerNichols,
            RuleArg::TyreusLuyben => pid::Rule::TyreusLuyben,
        }
    }
}

/// PI gains as `[control]` holds them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PiGains {
    /// `control.kp`, in V per unit Γ.
    pub kp: f64,
    /// `control.ti_s`.
    pub ti_s: f64,
}

/// One closed-loop run of `--verify`.
#[derive(Debug, Clone, Serialize)]
pub struct VerifyRun {
    /// The gains it ran with.
    pub gains: PiGains,
    /// Its summary.
    pub summary: Summary,
}

/// What `shakerd tune` reports.
#[derive(Debug, Clone, Serialize)]
pub struct TuneReport {
    /// The relay experiment.
    pub relay: RelayReport,
    /// The rule used.
    pub rule: &'static str,
    /// The gains in the config.
    pub current: PiGains,
    /// The gains the rule proposes.
    pub proposed: PiGains,
    /// The `[control]` fragment.
    pub fragment: String,
    /// The relay run's log files.
    pub relay_log: Vec<PathBuf>,
    /// `--verify`: the config's gains, then the proposed ones.
    pub verify: Vec<VerifyRun>,
}

/// The rule's gains for the cycle, rounded to 3 significant digits.
fn propose(rule: pid::Rule, c: &CycleReport) -> PiGains {
    let (kp, ti) = rule.pi(c.ultimate_gain_v, c.period_s);
    let round = |x: f64| {
        let scale = 10f64.powi(2 - x.abs().log10().floor() as i32);
        (x * scale).round() / scale
    };
    PiGains {
        kp: round(kp),
        ti_s: round(ti),
    }
}

fn fragment(rule: pid::Rule, r: &RelayReport, c: &CycleReport, g: PiGains, source: &str) -> String {
    format!(
        "# shakerd tune on {source}: relay {:.4} ± {:.4} V, hysteresis {:.2e} in Γ;\n\
         # limit cycle over {} periods: Tu = {:.4} ± {:.4} s, Γ ± {:.4}, Ku = {:.4} V per Γ \
         (4d/πa: {:.4}), phase {:.1}°;\n\
         # rule {}: kp, ti_s = {}. A PI: td_s = 0; tt_s = ti_s (back-calculation).\n\
         [control]\nkp = {}\nti_s = {}\ntd_s = 0.0\ntt_s = {}\n",
        r.bias_v,
        r.amplitude_v,
        r.hysteresis,
        c.periods,
        c.period_s,
        c.period_sd_s,
        c.amplitude,
        c.ultimate_gain_v,
        c.ultimate_gain_peak_v,
        c.phase_deg,
        rule.name(),
        match rule {
            pid::Rule::ZieglerNichols => "0.45 Ku, Tu / 1.2",
            pid::Rule::TyreusLuyben => "Ku / 3.2, 2.2 Tu",
        },
        g.kp,
        g.ti_s,
        g.ti_s,
    )
}

fn with_gains(cfg: &Config, g: PiGains) -> Config {
    let mut c = cfg.clone();
    c.control.kp = g.kp;
    c.control.ti_s = g.ti_s;
    c.control.td_s = 0.0;
    c.control.tt_s = g.ti_s;
    c
}

/// `shakerd tune`.
pub fn main(args: &TuneArgs) -> Result<ExitCode> {
    if let Some(w) = &args.write {
        if w.exists() {
            bail!("--write: {} exists; name a new file", w.display());
        }
    }
    let (cfg, text) = Config::load_with_text(args.config.as_deref())?;
    check_args(args, &cfg)?;
    let source = args.config.as_deref().map_or_else(
        || crate::config::EMBEDDED_NAME.to_string(),
        |p| p.display().to_string(),
    );
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let opts = |name: String| RunOptions {
        duration_s: Some(0.0),
        out_dir: args.out.clone(),
        paced: args.paced.then_some(true),
        name: Some(name),
        ..RunOptions::default()
    };
    let settings = RelaySettings {
        settle_s: args.settle,
        amplitude_v: args.relay_v,
        hysteresis: args.hysteresis,
        periods: args.periods,
        max_s: args.max_relay,
        ..RelaySettings::default()
    };
    eprintln!("shakerd tune: relay experiment on {source}");
    // The relay holds `control.setpoint`: no protocol steps or videos in its run.
    let mut relay_cfg = cfg.clone();
    relay_cfg.protocol = crate::config::ProtocolConfig::default();
    let relay_run = runtime::run(
        &relay_cfg,
        &text,
        &RunOptions {
            relay: Some(settings),
            ..opts(format!("tune-{stamp}"))
        },
    )?;
    let Some(relay) = relay_run.relay.clone() else {
        bail!(
            "the relay experiment did not run: the run ended {} before it ({:?}; events {})",
            relay_run.ending_fault.as_deref().unwrap_or("normally"),
            relay_run.ending,
            relay_run.events.join(", ")
        );
    };
    let Some(cycle) = relay.cycle else {
        bail!(
            "no limit cycle: {} (relay {:.4} ± {:.4} V, hysteresis {:.2e})",
            relay.error.as_deref().unwrap_or("unknown"),
            relay.bias_v,
            relay.amplitude_v,
            relay.hysteresis
        );
    };
    let rule = pid::Rule::from(args.rule);
    let proposed = propose(rule, &cycle);
    let frag = fragment(rule, &relay, &cycle, proposed, &source);
    let current = PiGains {
        kp: cfg.control.kp,
        ti_s: cfg.control.ti_s,
    };
    if let Some(w) = &args.write {
        write_new(w, &frag)?;
    }
    let mut verify = Vec::new();
    if let Some(secs) = args.verify {
        for (tag, g) in [("current", current), ("proposed", proposed)] {
            let c = with_gains(&cfg, g);
            let text = if tag == "current" {
                text.clone()
            } else {
                format!("{text}\n# shakerd tune --verify: [control] gains replaced by\n# {g:?}\n")
            };
            eprintln!(
                "shakerd tune: verifying the {tag} gains (kp {}, ti_s {}) over {secs} s",
                g.kp, g.ti_s
            );
            let summary = runtime::run(
                &c,
                &text,
                &RunOptions {
                    duration_s: Some(secs),
                    ..opts(format!("tune-{stamp}-{tag}"))
                },
            )?;
            verify.push(VerifyRun { gains: g, summary });
        }
    }
    let report = TuneReport {
        relay,
        rule: rule.name(),
        current,
        proposed,
        fragment: frag,
        relay_log: relay_run.recorder.files.clone(),
        verify,
    };
    if args.json {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_report(&report, args.write.as_deref());
    }
    Ok(ExitCode::SUCCESS)
}

fn check_args(args: &TuneArgs, cfg: &Config) -> Result<()> {
    let pos = |flag: &str, v: f64| {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(anyhow::anyhow!("{flag}: {v} must be a finite number > 0"))
        }
    };
    pos("--settle", args.settle)?;
    pos("--max-relay", args.max_relay)?;
    if let Some(v) = args.relay_v {
        pos("--relay-v", v)?;
        let max = cfg.limits.amplitude_max_v;
        if v >= max {
            bail!("--relay-v: {v} V must be below limits.amplitude_max_v = {max} V");
        }
    }
    if let Some(h) = args.hysteresis {
        if !(h.is_finite() && h >= 0.0) {
            bail!("--hysteresis: {h} must be a finite number >= 0");
        }
    }
    if args.periods < 2 {
        bail!("--periods: {} must be at least 2", args.periods);
    }
    if let Some(v) = args.verify {
        pos("--verify", v)?;
    }
    if cfg.control.cycles_per_update != 1 {
        // The rules' gains are continuous-time; they hold for any update rate, but the
        // relay's resolution is the update: say so rather than refuse.
        eprintln!(
            "shakerd tune: control.cycles_per_update = {}: the relay switches only at updates",
            cfg.control.cycles_per_update
        );
    }
    Ok(())
}

/// Write `text` to a file that must not exist yet.
fn write_new(path: &Path, text: &str) -> Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)
        .with_context(|| format!("--write: creating {}", path.display()))?;
    f.write_all(text.as_bytes())
        .with_context(|| format!("--write: writing {}", path.display()))
}

fn print_report(r: &TuneReport, written: Option<&Path>) {
    let mut o = std::io::stdout().lock();
    let mut line = |s: String| {
        let _ = writeln!(o, "{s}");
    };
    let x = &r.relay;
    line(format!(
        "relay                {:.4} ± {:.4} V (settled Γ sd {:.2e}, hysteresis {:.2e}), {:.2} s to {:.2} s",
        x.bias_v, x.amplitude_v, x.settled_gamma_sd, x.hysteresis, x.relay_window_s.0, x.relay_window_s.1
    ));
    if let Some(c) = &x.cycle {
        line(format!(
            "limit cycle          {} periods, Tu {:.4} ± {:.4} s, Γ {:.4} ± {:.4}, duty {:.2}",
            c.periods, c.period_s, c.period_sd_s, c.mean_gamma, c.amplitude, c.duty_high
        ));
        line(format!(
            "ultimate gain        Ku {:.4} V per Γ (4d/πa {:.4}), phase {:.1}°",
            c.ultimate_gain_v, c.ultimate_gain_peak_v, c.phase_deg
        ));
    }
    line(format!(
        "gains                current kp {} ti_s {}; proposed ({}) kp {} ti_s {}",
        r.current.kp, r.current.ti_s, r.rule, r.proposed.kp, r.proposed.ti_s
    ));
    for f in &r.relay_log {
        line(format!("relay log            {}", f.display()));
    }
    if !r.verify.is_empty() {
        line(format!(
            "{:<24} {:>10} {:>10} {:>8} {:>10} {:>10} {:>11} {:>6}",
            "verify (same seed)",
            "Γ sd %",
            "max |err|",
            "bursts",
            "largest %",
            "recov max",
            "transitions",
            "drops"
        ));
        for (tag, v) in ["current", "proposed"].iter().zip(&r.verify) {
            let s = &v.summary;
            let a = &s.excursions.above;
            line(format!(
                "{:<24} {:>10.3} {:>10.4} {:>8} {:>10.1} {:>9.3}s {:>11} {:>6}",
                format!("{tag} ({}, {})", v.gains.kp, v.gains.ti_s),
                s.gamma_std_percent,
                s.max_abs_error,
                a.count,
                a.largest_percent,
                a.recovery_max_s,
                s.transitions,
                s.excursions.below.count
            ));
        }
    }
    line(String::new());
    line(match written {
        Some(w) => format!("fragment written to {}:", w.display()),
        None => "fragment:".into(),
    });
    line(r.fragment.clone());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proposals_are_the_rule_rounded_to_three_digits() {
        let c = CycleReport {
            periods: 10,
            period_s: 0.0714,
            period_sd_s: 0.0,
            amplitude: 0.05,
            duty_high: 0.5,
            mean_gamma: 2.75,
            ultimate_gain_v: 1.9876,
            ultimate_gain_peak_v: 1.7,
            phase_deg: -175.0,
        };
        let g = propose(pid::Rule::TyreusLuyben, &c);
        assert_eq!(g.kp, 0.621);
        assert_eq!(g.ti_s, 0.157);
        let g = propose(pid::Rule::ZieglerNichols, &c);
        assert_eq!(g.kp, 0.894);
        assert_eq!(g.ti_s, 0.0595);
    }

    #[test]
    fn the_fragment_is_a_control_table_the_config_accepts() {
        let r = RelayReport {
            bias_v: 3.27,
            amplitude_v: 0.065,
            hysteresis: 0.01,
            settled_gamma_sd: 0.005,
            relay_window_s: (10.0, 12.0),
            restarts: 0,
            cycle: None,
            error: None,
        };
        let c = CycleReport {
            periods: 20,
            period_s: 0.07,
            period_sd_s: 0.01,
            amplitude: 0.04,
            duty_high: 0.5,
            mean_gamma: 2.75,
            ultimate_gain_v: 2.0,
            ultimate_gain_peak_v: 1.8,
            phase_deg: -170.0,
        };
        let g = propose(pid::Rule::TyreusLuyben, &c);
        let frag = fragment(pid::Rule::TyreusLuyben, &r, &c, g, "test");
        let cfg = Config::parse(&frag, "fragment").unwrap();
        assert_eq!(
            (cfg.control.kp, cfg.control.ti_s, cfg.control.tt_s),
            (0.625, 0.154, 0.154)
        );
        assert_eq!(cfg.control.td_s, 0.0);
    }
}
