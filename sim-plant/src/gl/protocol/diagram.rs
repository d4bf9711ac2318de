//! `diagram`: the ε–D plane at fixed noise, each point classified by its realizations.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::run::{check_time, evolve, Ending, StopLevels};
use super::Progress;
use crate::gl::Solver;
use crate::gl::{Field, GlError, Numerics, Params, Scheme};

/// What to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiagramConfig {
    /// The ε values (each ≤ 1/4).
    pub eps: Vec<f64>,
    /// The D values (box side² per time unit).
    pub diff: Vec<f64>,
    /// Noise intensity Γ_n.
    pub noise: f64,
    /// Discretisation.
    pub numerics: Numerics,
    /// Scheme.
    pub scheme: Scheme,
    /// Waiting time per realization (time units).
    pub t_max: f64,
    /// Realizations per point.
    pub runs: usize,
    /// Seed; realization m of point p uses stream p · runs + m.
    pub seed: u64,
}

/// The classification of one point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// No realization reached the absorbing state within the waiting time.
    Fluid,
    /// Every realization did.
    Absorbing,
    /// Some did.
    Depends,
}

/// One point of the diagram.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiagramPoint {
    /// Bifurcation parameter ε.
    pub eps: f64,
    /// Diffusion coefficient D.
    pub diff: f64,
    /// Realizations run.
    pub runs: usize,
    /// Realizations absorbed within the waiting time.
    pub absorbed: usize,
    /// The classification.
    pub phase: Phase,
    /// Times to absorption of the absorbed realizations (time units).
    pub times: Vec<f64>,
    /// Reference scheme: clamped (site, step) pairs, summed over realizations.
    pub clamped_sites: u64,
    /// Reference scheme: K added by clamping, summed over realizations (K · box area).
    pub clamped_mass: f64,
    /// DCM scheme: round-off negatives set to 0 after diffusion, summed over realizations.
    pub roundoff_negatives: u64,
    /// DCM scheme: the largest such round-off magnitude (K).
    pub max_roundoff_negative: f64,
}

/// The diagram.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiagramReport {
    /// What was run.
    pub config: DiagramConfig,
    /// The points, ε-major.
    pub points: Vec<DiagramPoint>,
}

/// Total progress units of [`diagram`]: steps over all realizations.
pub fn diagram_work(config: &DiagramConfig) -> u64 {
    (config.t_max / config.numerics.dt).round().max(0.0) as u64
        * (config.eps.len() * config.diff.len() * config.runs) as u64
}

/// Runs every (ε, D, realization) in parallel from K ≡ K₁(ε). Progress is counted in steps.
pub fn diagram(config: &DiagramConfig, progress: Progress) -> Result<DiagramReport, GlError> {
    check_time("t-max", config.t_max)?;
    let points: Vec<(f64, f64)> = config
        .eps
        .iter()
        .flat_map(|&e| config.diff.iter().map(move |&d| (e, d)))
        .collect();
    for &(e, _) in &points {
        Params {
            eps: e,
            diff: 0.0,
            noise: 0.0,
        }
        .states()
        .fluid(e)?;
    }
    let runs = config.runs;
    let outcomes = (0..points.len() * runs)
        .into_par_iter()
        .map(|task| {
            let (eps, diff) = points[task / runs];
            let params = Params {
                eps,
                diff,
                noise: config.noise,
            };
            let states = params.states();
            let k1 = states.fluid(eps)?;
            let mut solver = Solver::new(
                params,
                config.numerics,
                config.scheme,
                Field::uniform(config.numerics.n, k1),
                config.seed,
                task as u64,
            )?;
            let e = evolve(
                &mut solver,
                config.t_max,
                StopLevels {
                    absorbing: states.absorbing_level(),
                    fluid: None,
                },
                0.0,
                &[],
                progress,
            );
            Ok((e.ending, e.t_end, e.stats))
        })
        .collect::<Result<Vec<_>, GlError>>()?;
    let points = points
        .iter()
        .enumerate()
        .map(|(p, &(eps, diff))| {
            let chunk = &outcomes[p * runs..(p + 1) * runs];
            let times: Vec<f64> = chunk
                .iter()
                .filter(|o| o.0 == Ending::Absorbing)
                .map(|o| o.1)
                .collect();
            let absorbed = times.len();
            DiagramPoint {
                eps,
                diff,
                runs,
                absorbed,
                phase: if absorbed == 0 {
                    Phase::Fluid
                } else if absorbed == runs {
                    Phase::Absorbing
                } else {
                    Phase::Depends
                },
                times,
                clamped_sites: chunk.iter().map(|o| o.2.clamped_sites).sum(),
                clamped_mass: chunk.iter().map(|o| o.2.clamped_mass).sum(),
                roundoff_negatives: chunk.iter().map(|o| o.2.roundoff_negatives).sum(),
                max_roundoff_negative: chunk
                    .iter()
                    .map(|o| o.2.max_roundoff_negative)
                    .fold(0.0, f64::max),
            }
        })
        .collect();
    Ok(DiagramReport {
        config: config.clone(),
        points,
    })
}
