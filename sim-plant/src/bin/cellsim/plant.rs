//! `cellsim plant`: the simulated rig at a constant drive voltage (open loop).
//!
//! Runs the plant through its sample source (so the DAQ chain is part of the cost), splits
//! the ground truth into fluid and absorbing stages and prints Γ in each, the transitions,
//! the mean Γ drop and the real-time factor. `--trace` writes one CSV row per drive period.
//!
//! The JSON report also lists the drop of every transition (`drops_percent`), the durations
//! of the completed absorbing stages (`residences_periods`, `residence`) and fluid stages
//! (`fluid_periods`, `fluid`) with their exponential estimates, and `cost_by_state`: the
//! CPU and wall time and the MD events per grain and period spent in fluid and absorbing
//! periods (each DAQ batch is booked to the state of the last period it completed).

use anyhow::{bail, Context};
use clap::Args;
use drivers::{DriveOutput, SampleBatch, SampleSource};
use sim_plant::cell::Counters;
use sim_plant::plant::stages::stages;
use sim_plant::plant::{CellState, GroundTruth, Plant, PlantConfig};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `cellsim plant`.
#[derive(Args, Debug)]
pub struct PlantArgs {
    /// TOML document with a `[plant]` table (default: the embedded configs/sim.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Hold the drive voltage constant (the only mode here; closed loop is shakerd's job).
    #[arg(long)]
    open_loop: bool,
    /// Simulated duration, in s.
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Drive amplitude V_s at the amplifier input, in volts peak (default: the config's).
    #[arg(long)]
    amplitude: Option<f64>,
    /// Seed of every random draw.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Write Γ, V_s, K(t) per drive period as CSV.
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Smoothing window of the stage detection, in drive periods.
    #[arg(long, default_value_t = 35)]
    window: usize,
    /// Periods skipped at the start of each stage before Γ is averaged.
    #[arg(long, default_value_t = 105)]
    settle: usize,
    /// Periods discarded at the start of the run (start-up transient).
    #[arg(long, default_value_t = 140)]
    warmup: usize,
}

/// Run `cellsim plant`.
pub fn plant(args: PlantArgs) -> anyhow::Result<()> {
    if !args.open_loop {
        bail!("only --open-loop is implemented in cellsim; the closed loop runs in shakerd");
    }
    let cfg = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            PlantConfig::from_toml_str(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => PlantConfig::embedded_default()?,
    };
    let opts = OpenLoopOptions {
        duration: args.duration,
        amplitude: args.amplitude,
        seed: args.seed,
        window: args.window,
        settle: args.settle,
        warmup: args.warmup,
    };
    let report = open_loop_report(&cfg, &opts, args.trace.as_deref())?;
    // Write errors (a closed pipe) are errors, not panics.
    let mut out = std::io::stdout().lock();
    if args.json {
        writeln!(out, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        let f = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
        let (gf, ga) = (&report["gamma_fluid"], &report["gamma_absorbing"]);
        let (res, flu) = (&report["residence"], &report["fluid"]);
        writeln!(
            out,
            "{:.1} s simulated in {:.1} s ({:.1}× real time), {} grains",
            f(&report["simulated_s"]),
            f(&report["wall_s"]),
            f(&report["real_time_factor"]),
            report["grains"]
        )?;
        writeln!(
            out,
            "Γ fluid {:.4} ± {:.4} ({} periods), absorbing {:.4} ± {:.4} ({} periods)",
            f(&gf["mean"]),
            f(&gf["sd"]),
            gf["n"],
            f(&ga["mean"]),
            f(&ga["sd"]),
            ga["n"]
        )?;
        writeln!(
            out,
            "{} transitions to absorbing, {} refluidizations, mean drop {:.2} %",
            report["transitions_to_absorbing"],
            report["refluidizations"],
            f(&report["mean_drop_percent"])
        )?;
        writeln!(
            out,
            "absorbing residences: median {:.0}, mean {:.0} periods ({}); fluid stages: median \
             {:.0}, mean {:.0} periods ({})",
            f(&res["median"]),
            f(&res["mean"]),
            res["n"],
            f(&flu["median"]),
            f(&flu["mean"]),
            flu["n"]
        )?;
    }
    Ok(())
}

/// How to run the open-loop plant (the flags of `cellsim plant`).
#[derive(Debug, Clone, PartialEq)]
pub struct OpenLoopOptions {
    /// Simulated duration, s.
    pub duration: f64,
    /// Drive amplitude V_s, V peak (`None`: the config's).
    pub amplitude: Option<f64>,
    /// Seed of every random draw.
    pub seed: u64,
    /// Smoothing window of the stage detection, drive periods.
    pub window: usize,
    /// Periods skipped at the start of each stage before Γ is averaged.
    pub settle: usize,
    /// Periods discarded at the start of the run.
    pub warmup: usize,
}

impl Default for OpenLoopOptions {
    /// The defaults of `cellsim plant`.
    fn default() -> Self {
        Self {
            duration: 60.0,
            amplitude: None,
            seed: 1,
            window: 35,
            settle: 105,
            warmup: 140,
        }
    }
}

/// Run the plant at constant drive and return the `cellsim plant --json` report; `trace`
/// gets one CSV row per drive period.
pub fn open_loop_report(
    cfg: &PlantConfig,
    args: &OpenLoopOptions,
    trace: Option<&Path>,
) -> anyhow::Result<serde_json::Value> {
    if !(args.duration.is_finite() && args.duration > 0.0) {
        bail!(
            "the duration must be a positive number of seconds, got {}",
            args.duration
        );
    }
    let mut plant = Plant::from_config(cfg, args.seed)?;
    if let Some(v) = args.amplitude {
        plant.set_amplitude(v)?;
    }
    let mut trace = match trace {
        Some(path) => {
            let f = std::fs::File::create(path)
                .with_context(|| format!("creating {}", path.display()))?;
            let mut w = std::io::BufWriter::new(f);
            writeln!(
                w,
                "time_s,gamma,drive_amplitude_v,k_normalised,k_j,state,electrical_power_w,\
                 power_into_grains_w,grain_added_mass_kg,grain_damping_n_s_per_m,amplifier_gain"
            )?;
            Some(w)
        }
        None => None,
    };
    let mut batch = SampleBatch::default();
    let mut records: Vec<GroundTruth> = Vec::new();
    let mut fresh = Vec::new();
    let started = Instant::now();
    let cpu_start = process_cpu_s();
    let frames_total = (args.duration * cfg.daq.sample_rate_hz).ceil() as u64;
    let mut frames = 0u64;
    // Cost per state: each batch's CPU, wall time and MD events go to the state of the
    // last period it completed (fluid or absorbing by the per-period K_n threshold).
    let mut cost = [StateCost::default(), StateCost::default()];
    let mut cpu_mark = cpu_start;
    let mut counters_mark = plant.load().md_counters();
    while frames < frames_total {
        let batch_start = Instant::now();
        if !plant.read_batch(&mut batch)? {
            break;
        }
        let batch_frames = batch.frames() as u64;
        frames += batch_frames;
        plant.drain_truth(&mut fresh);
        let slot = match plant.latest_truth().map(|t| t.state) {
            Some(CellState::Absorbing) => Some(1),
            Some(CellState::Fluid) => Some(0),
            _ => None,
        };
        let cpu_now = process_cpu_s();
        let counters_now = plant.load().md_counters();
        if let Some(k) = slot {
            let c = &mut cost[k];
            c.simulated_s += batch_frames as f64 / cfg.daq.sample_rate_hz;
            c.wall_s += batch_start.elapsed().as_secs_f64();
            c.cpu_s += cpu_now - cpu_mark;
            if let (Some(a), Some(b)) = (counters_mark, counters_now) {
                c.add(&a, &b);
            }
        }
        cpu_mark = cpu_now;
        counters_mark = counters_now;
        if let Some(w) = trace.as_mut() {
            for r in &fresh {
                writeln!(
                    w,
                    "{},{},{},{},{},{:?},{},{},{},{},{}",
                    r.end_time_s,
                    r.gamma,
                    r.drive_amplitude_v,
                    r.kinetic_energy_normalised,
                    r.kinetic_energy_j,
                    r.state,
                    r.electrical_power_w,
                    r.power_into_grains_w,
                    r.grain_added_mass_kg,
                    r.grain_damping_n_s_per_m,
                    r.amplifier_gain
                )?;
            }
        }
        records.append(&mut fresh);
    }
    let wall = started.elapsed().as_secs_f64();
    let cpu = process_cpu_s() - cpu_start;
    if let Some(mut w) = trace {
        w.flush()?;
    }
    let simulated = frames as f64 / cfg.daq.sample_rate_hz;
    let analysed = &records[args.warmup.min(records.len())..];
    let summary = stages(
        analysed,
        cfg.truth.absorbing_below_kn,
        args.window,
        args.settle,
    );
    let grains = plant.load().grains();
    let report = serde_json::json!({
        "seed": args.seed,
        "simulated_s": simulated,
        "wall_s": wall,
        "real_time_factor": simulated / wall,
        "cpu_s": cpu,
        "real_time_factor_cpu": simulated / cpu,
        "grains": grains,
        "amplifier_mode": cfg.amplifier.mode,
        "drive_amplitude_v": plant.drive_amplitude_v(),
        "daq_rate_hz": cfg.daq.sample_rate_hz,
        "coupling_step_s": cfg.step_s(),
        "warmup_cycles": args.warmup,
        "gamma_fluid": summary.gamma_fluid,
        "gamma_absorbing": summary.gamma_absorbing,
        "transitions_to_absorbing": summary.transitions_to_absorbing,
        "refluidizations": summary.refluidizations,
        "drops_percent": summary.drops_percent,
        "mean_drop_percent": summary.mean_drop_percent,
        "absorbing_fraction": summary.absorbing_fraction,
        "power_into_grains_fluid_w": summary.power_into_grains_fluid_w,
        "power_into_grains_absorbing_w": summary.power_into_grains_absorbing_w,
        "grain_added_mass_fluid_kg": summary.grain_added_mass_fluid_kg,
        "grain_added_mass_absorbing_kg": summary.grain_added_mass_absorbing_kg,
        "electrical_power_w": analysed.last().map(|r| r.electrical_power_w),
        "residences_periods": summary.residences_periods,
        "residence": summary.residence,
        "residence_mean_exp_periods": summary.residence_mean_exp_periods,
        "fluid_periods": summary.fluid_periods,
        "fluid": summary.fluid,
        "tau_mean_exp_periods": summary.tau_mean_exp_periods,
        "cost_by_state": {
            "fluid": cost[0].report(grains, cfg.generator.frequency_hz),
            "absorbing": cost[1].report(grains, cfg.generator.frequency_hz),
        },
        "stages": summary.stages.iter().map(|s| serde_json::json!({
            "absorbing": s.absorbing,
            "start_s": analysed.get(s.start).map(|r| r.end_time_s),
            "periods": s.end - s.start,
            "gamma": s.gamma.mean,
        })).collect::<Vec<_>>(),
    });
    Ok(report)
}

/// CPU, wall time and MD events spent in one state.
#[derive(Debug, Default)]
struct StateCost {
    simulated_s: f64,
    wall_s: f64,
    cpu_s: f64,
    events: u64,
    pair_collisions: u64,
    tc_collisions: u64,
    plate_collisions: u64,
    stale: u64,
    sticks: u64,
}

impl StateCost {
    fn add(&mut self, a: &Counters, b: &Counters) {
        self.events += b.events - a.events;
        self.pair_collisions += b.pair_collisions - a.pair_collisions;
        self.tc_collisions += b.tc_collisions - a.tc_collisions;
        self.plate_collisions += b.plate_collisions - a.plate_collisions;
        self.stale += b.stale - a.stale;
        self.sticks += b.sticks - a.sticks;
    }

    fn report(&self, grains: usize, frequency_hz: f64) -> serde_json::Value {
        let per = |n: u64| {
            let gp = grains as f64 * self.simulated_s * frequency_hz;
            (gp > 0.0).then(|| n as f64 / gp)
        };
        let ratio = |t: f64| (t > 0.0).then(|| self.simulated_s / t);
        serde_json::json!({
            "simulated_s": self.simulated_s,
            "wall_s": self.wall_s,
            "cpu_s": self.cpu_s,
            "real_time_factor": ratio(self.wall_s),
            "real_time_factor_cpu": ratio(self.cpu_s),
            "md_events_per_grain_period": per(self.events),
            "pair_collisions_per_grain_period": per(self.pair_collisions),
            "tc_collisions_per_grain_period": per(self.tc_collisions),
            "plate_collisions_per_grain_period": per(self.plate_collisions),
            "stale_per_grain_period": per(self.stale),
            "sticks_per_grain_period": per(self.sticks),
        })
    }
}

/// CPU time of this process (user + system), in s, from the process CPU clock (the machine
/// may be shared, so the wall-clock factor alone understates the plant's speed). It is read
/// after every batch: a syscall, where reading `/proc/self/stat` cost ~8 % of a run.
fn process_cpu_s() -> f64 {
    use nix::time::{clock_gettime, ClockId};
    // The clock exists on every Linux; NaN (not a panic) if it ever failed.
    clock_gettime(ClockId::CLOCK_PROCESS_CPUTIME_ID)
        .map_or(f64::NAN, |t| t.tv_sec() as f64 + 1e-9 * t.tv_nsec() as f64)
}
