//! `run`: realizations from the fluid state with noise.

use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::Progress;
use crate::gl::{Field, GlError, Numerics, Params, Scheme, SchemeStats, Solver};

/// Steps between two progress reports.
const PROGRESS_CHUNK: u64 = 1000;

/// What to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// Model parameters; ε ≤ 1/4 so that the fluid state K₁ exists.
    pub params: Params,
    /// Discretisation.
    pub numerics: Numerics,
    /// Scheme.
    pub scheme: Scheme,
    /// Longest time to run each realization (time units).
    pub t_max: f64,
    /// Number of independent realizations.
    pub realizations: usize,
    /// Seed; realization `i` uses random stream `i`.
    pub seed: u64,
    /// Time between two samples of the spatial statistics (time units); 0 keeps only the
    /// first and last.
    pub sample_every: f64,
    /// Times at which to keep the whole field (time units).
    pub snapshot_times: Vec<f64>,
}

/// The spatial statistics of K at one time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Time (time units).
    pub t: f64,
    /// Spatial mean of K.
    pub mean: f64,
    /// Smallest K.
    pub min: f64,
    /// Largest K.
    pub max: f64,
    /// Spatial variance of K.
    pub variance: f64,
    /// Fraction of sites at exactly K = 0.
    pub zero_fraction: f64,
}

impl Sample {
    fn of(t: f64, f: &Field) -> Self {
        let (min, max) = f.min_max();
        Self {
            t,
            mean: f.mean(),
            min,
            max,
            variance: f.variance(),
            zero_fraction: f.zero_fraction(),
        }
    }
}

/// The whole field at one time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// Time (time units).
    pub t: f64,
    /// The field.
    pub field: Field,
}

/// How a realization ended, and when.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Ending {
    /// The whole field fell below the absorbing level.
    Absorbing,
    /// The whole field rose above the fluid level (used by the noiseless nucleus protocol).
    Fluid,
    /// Neither by `t_max`.
    Undecided,
}

/// One evolved realization.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evolution {
    /// How it ended.
    pub ending: Ending,
    /// When it ended (time units; `t_max` if undecided).
    pub t_end: f64,
    /// Spatial statistics at the sampling times, the first and the last time.
    pub samples: Vec<Sample>,
    /// The requested snapshots that fell before the end.
    pub snapshots: Vec<Snapshot>,
    /// What the scheme corrected.
    pub stats: SchemeStats,
    /// Wall-clock speed of this realization (steps per second, one core).
    pub steps_per_second: f64,
}

/// Stopping rule of [`evolve`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopLevels {
    /// Stop as absorbed once max K ≤ this (K).
    pub absorbing: f64,
    /// Stop as fluid once min K ≥ this (K); `None` never.
    pub fluid: Option<f64>,
}

/// Evolves `solver` until a stop level is crossed or `t_max`, sampling every `sample_every`.
pub fn evolve(
    solver: &mut Solver,
    t_max: f64,
    stop: StopLevels,
    sample_every: f64,
    snapshot_times: &[f64],
    progress: Progress,
) -> Evolution {
    let dt = solver.numerics().dt;
    let total = (t_max / dt).round().max(0.0) as u64;
    let every = if sample_every > 0.0 {
        ((sample_every / dt).round() as u64).max(1)
    } else {
        u64::MAX
    };
    let mut snaps: Vec<(u64, f64)> = snapshot_times
        .iter()
        .filter(|t| t.is_finite() && **t >= 0.0)
        .map(|&t| ((t / dt).round() as u64, t))
        .collect();
    snaps.sort_by_key(|s| s.0);
    let mut next_snap = 0;
    let mut samples = vec![Sample::of(0.0, solver.field())];
    let mut snapshots = Vec::new();
    let start = Instant::now();
    let mut ending = Ending::Undecided;
    let mut step = 0u64;
    let mut reported = 0u64;
    loop {
        while next_snap < snaps.len() && snaps[next_snap].0 == step {
            snapshots.push(Snapshot {
                t: step as f64 * dt,
                field: solver.field().clone(),
            });
            next_snap += 1;
        }
        let (min, max) = solver.field().min_max();
        if max <= stop.absorbing {
            ending = Ending::Absorbing;
        } else if stop.fluid.is_some_and(|f| min >= f) {
            ending = Ending::Fluid;
        }
        if ending != Ending::Undecided || step >= total {
            break;
        }
        solver.step();
        step += 1;
        if step.is_multiple_of(every) {
            samples.push(Sample::of(solver.time(), solver.field()));
        }
        if step - reported >= PROGRESS_CHUNK {
            progress(step - reported);
            reported = step;
        }
    }
    progress(total.saturating_sub(reported));
    let elapsed = start.elapsed().as_secs_f64();
    let t_end = solver.time();
    if samples.last().map(|s| s.t) != Some(t_end) {
        samples.push(Sample::of(t_end, solver.field()));
    }
    Evolution {
        ending,
        t_end,
        samples,
        snapshots,
        stats: *solver.stats(),
        steps_per_second: if elapsed > 0.0 {
            step as f64 / elapsed
        } else {
            0.0
        },
    }
}

/// The result of [`run`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    /// What was run.
    pub config: RunConfig,
    /// The fluid state the realizations start from.
    pub k1: f64,
    /// The level of max K below which a realization counts as absorbed.
    pub absorbing_level: f64,
    /// Realizations that reached the absorbing state.
    pub absorbed: usize,
    /// Mean time to the absorbing state over those that reached it (time units).
    pub mean_time_absorbed: Option<f64>,
    /// Mean speed over realizations (steps per second, one core each).
    pub steps_per_second: f64,
    /// The realizations, by stream index.
    pub realizations: Vec<Evolution>,
}

/// Total progress units of [`run`]: steps over all realizations.
pub fn run_work(config: &RunConfig) -> u64 {
    (config.t_max / config.numerics.dt).round().max(0.0) as u64 * config.realizations as u64
}

/// Runs `config.realizations` realizations from K ≡ K₁(ε) in parallel, each until absorbed
/// or `t_max`. Progress is counted in steps.
pub fn run(config: &RunConfig, progress: Progress) -> Result<RunReport, GlError> {
    config.params.validate()?;
    config.numerics.validate()?;
    check_time("t-max", config.t_max)?;
    let states = config.params.states();
    let k1 = states.fluid(config.params.eps)?;
    let level = states.absorbing_level();
    let evolutions = (0..config.realizations)
        .into_par_iter()
        .map(|i| {
            let mut solver = Solver::new(
                config.params,
                config.numerics,
                config.scheme,
                Field::uniform(config.numerics.n, k1),
                config.seed,
                i as u64,
            )?;
            Ok(evolve(
                &mut solver,
                config.t_max,
                StopLevels {
                    absorbing: level,
                    fluid: None,
                },
                config.sample_every,
                &config.snapshot_times,
                progress,
            ))
        })
        .collect::<Result<Vec<_>, GlError>>()?;
    let times: Vec<f64> = evolutions
        .iter()
        .filter(|e| e.ending == Ending::Absorbing)
        .map(|e| e.t_end)
        .collect();
    let n = evolutions.len().max(1) as f64;
    Ok(RunReport {
        config: config.clone(),
        k1,
        absorbing_level: level,
        absorbed: times.len(),
        mean_time_absorbed: (!times.is_empty())
            .then(|| times.iter().sum::<f64>() / times.len() as f64),
        steps_per_second: evolutions.iter().map(|e| e.steps_per_second).sum::<f64>() / n,
        realizations: evolutions,
    })
}

pub(crate) fn check_time(name: &'static str, t: f64) -> Result<(), GlError> {
    if t.is_finite() && t >= 0.0 {
        Ok(())
    } else {
        Err(GlError::InvalidParameter {
            name,
            value: t,
            reason: "must be finite and >= 0",
        })
    }
}
