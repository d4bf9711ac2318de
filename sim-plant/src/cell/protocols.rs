//! The paper's MD protocols (Sec. III): the fixed point, homogeneous runs, seeded nuclei, and
//! the benchmark. Times in the results are in drive periods T unless a name says otherwise.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::state::GrainState;
use super::{Boundary, Cell, CellError, DriveKind, Parameters};

/// The periodic in-phase bouncing of a lone grain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FixedPoint {
    /// Period of the stroboscopic orbit, in drive periods (1: in phase with the box).
    pub period: usize,
    /// Phase (t/T mod 1) of the last bottom-plate impact.
    pub impact_phase: f64,
    /// Relative normal speed at that impact, √(gσ).
    pub impact_speed: f64,
    /// Bottom-plate impacts per orbit.
    pub impacts_per_orbit: usize,
    /// Height of the centre above its bottom contact level at phase 0, σ.
    pub height: f64,
    /// Vertical velocity at phase 0, √(gσ).
    pub vz: f64,
    /// Horizontal speed left at the end, √(gσ).
    pub horizontal_speed: f64,
    /// Spin left at the end, √(g/σ).
    pub spin: f64,
    /// Periods simulated until convergence (or the budget).
    pub periods: usize,
    /// Max-norm change of (height, vz) over one orbit at the end.
    pub residual: f64,
    /// Whether the residual fell below the tolerance.
    pub converged: bool,
}

/// Find the fixed point: one grain with some horizontal velocity and spin in a small
/// periodic box with `params`' drive and coefficients, sampled once a period until the
/// stroboscopic map repeats with period ≤ 4 to `tol`, or `max_periods`.
pub fn fixed_point(
    params: &Parameters,
    max_periods: usize,
    tol: f64,
) -> Result<FixedPoint, CellError> {
    if params.drive == DriveKind::External {
        return Err(CellError::WrongDrive(
            "the fixed point needs a periodic drive",
        ));
    }
    let mut p = params.clone();
    p.n = 1;
    p.lx = 8.0;
    p.ly = 8.0;
    p.boundary = Boundary::Periodic;
    p.roughness_kick = 0.0;
    p.plate_tilt = 0.0;
    let z0 = 0.5 + 0.5 * (p.lz - 1.0);
    let s = GrainState {
        r: [4.0, 4.0, z0],
        v: [0.1, 0.05, 0.0],
        w: [0.3, -0.2, 0.0],
    };
    let mut cell = Cell::from_states(p.clone(), &[s], 0.0, 0)?;
    cell.log_impacts(true);
    let period = p.period();
    let mut hist: Vec<(f64, f64)> = Vec::new();
    let mut out = None;
    for k in 1..=max_periods {
        cell.advance_to(k as f64 * period)?;
        let st = cell.snapshot()[0];
        let zw = cell.plate_position();
        hist.push((st.r[2] - zw - 0.5, st.v[2]));
        let m = hist.len();
        for q in 1..=4usize {
            if m > 2 * q {
                let res = (0..q)
                    .map(|d| {
                        let (a, b) = (hist[m - 1 - d], hist[m - 1 - d - q]);
                        (a.0 - b.0).abs().max((a.1 - b.1).abs())
                    })
                    .fold(0.0, f64::max);
                if res < tol {
                    out = Some((q, res, k));
                    break;
                }
            }
        }
        if out.is_some() {
            break;
        }
    }
    let (q, residual, periods, converged) = match out {
        Some((q, r, k)) => (q, r, k, true),
        None => {
            let m = hist.len();
            let r = if m >= 2 {
                (hist[m - 1].0 - hist[m - 2].0)
                    .abs()
                    .max((hist[m - 1].1 - hist[m - 2].1).abs())
            } else {
                f64::NAN
            };
            (1, r, max_periods, false)
        }
    };
    let st = cell.snapshot()[0];
    let zw = cell.plate_position();
    let t_end = cell.time();
    let impacts: Vec<(f64, f64)> = cell
        .impacts()
        .iter()
        .copied()
        .filter(|(t, _)| *t > t_end - q as f64 * period)
        .collect();
    let (ti, vi) = impacts.last().copied().unwrap_or((f64::NAN, f64::NAN));
    Ok(FixedPoint {
        period: q,
        impact_phase: (ti / period).rem_euclid(1.0),
        impact_speed: vi,
        impacts_per_orbit: impacts.len(),
        height: st.r[2] - zw - 0.5,
        vz: st.v[2],
        horizontal_speed: st.v[0].hypot(st.v[1]),
        spin: (st.w[0] * st.w[0] + st.w[1] * st.w[1] + st.w[2] * st.w[2]).sqrt(),
        periods,
        residual,
        converged,
    })
}

/// Result of one run that ends in the absorbing state or at its time limit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunOutcome {
    /// Seed of the run.
    pub seed: u64,
    /// Transition time τ/T, if the run reached the absorbing state.
    pub tau: Option<f64>,
    /// Simulated time at the end, T.
    pub t_end: f64,
    /// Grains in the seeded nucleus (0 for homogeneous runs).
    pub nucleus_grains: usize,
    /// Events processed.
    pub events: u64,
    /// Collisions (grain–grain, grain–plate, side walls).
    pub collisions: u64,
    /// (t/T, K_n) samples, once a period, if a trace was asked for.
    pub trace: Vec<(f64, f64)>,
}

/// Run `cell` in whole periods until K_n falls below the absorbing threshold or
/// `t_max` periods; `tick` is called once a period.
pub fn run_to_absorbing(
    mut cell: Cell,
    seed: u64,
    t_max: f64,
    keep_trace: bool,
    nucleus_grains: usize,
    tick: &(dyn Fn() + Sync),
) -> Result<RunOutcome, CellError> {
    let period = cell.params().period();
    let mut trace = Vec::new();
    let mut tau = None;
    let mut k = 0u64;
    while (k as f64) < t_max {
        k += 1;
        cell.advance_to(k as f64 * period)?;
        let kn = cell.normalised_kinetic_energy();
        if keep_trace {
            trace.push((k as f64, kn));
        }
        tick();
        if kn < cell.params().absorbing_threshold {
            tau = Some(k as f64);
            break;
        }
    }
    let c = *cell.counters();
    Ok(RunOutcome {
        seed,
        tau,
        t_end: cell.time() / period,
        nucleus_grains,
        events: c.events,
        collisions: c.collisions(),
        trace,
    })
}

/// One homogeneous run (Sec. III.B): a random homogeneous state from `seed`, run until
/// absorbed or `t_max` periods.
pub fn homogeneous_run(
    params: &Parameters,
    seed: u64,
    t_max: f64,
    keep_trace: bool,
    tick: &(dyn Fn() + Sync),
) -> Result<RunOutcome, CellError> {
    let cell = Cell::new(params.clone(), seed)?;
    run_to_absorbing(cell, seed, t_max, keep_trace, 0, tick)
}

/// One seeded-nucleus run (Sec. III.C): the grains inside a disc of radius `radius` (σ) at a
/// random centre start in the fixed point `fp`, the rest fluid; run up to `t_nucl` periods.
pub fn nucleus_run(
    params: &Parameters,
    fp: &FixedPoint,
    seed: u64,
    radius: f64,
    t_nucl: f64,
    keep_trace: bool,
    tick: &(dyn Fn() + Sync),
) -> Result<RunOutcome, CellError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (states, inside) =
        super::init::with_nucleus(params, 0.0, radius, fp.height, fp.vz, &mut rng)?;
    let cell = Cell::from_states(params.clone(), &states, 0.0, seed ^ 0x9e37_79b9_7f4a_7c15)?;
    run_to_absorbing(cell, seed, t_nucl, keep_trace, inside, tick)
}

/// Mean, standard deviation and standard error of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    /// Sample size.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Standard deviation (n − 1 in the denominator).
    pub std: f64,
    /// Standard error std/√n.
    pub stderr: f64,
}

/// Statistics of `xs` (NaN fields if empty).
pub fn stats(xs: &[f64]) -> Stats {
    let n = xs.len();
    let mean = xs.iter().sum::<f64>() / n as f64;
    let var = if n > 1 {
        xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64
    } else {
        f64::NAN
    };
    Stats {
        n,
        mean,
        std: var.sqrt(),
        stderr: var.sqrt() / (n as f64).sqrt(),
    }
}

/// The paper's fit ⟨τ⟩/T = exp[6.13 + exp(0.0394 (N − 5127))].
pub fn paper_tau(n: usize) -> f64 {
    (6.13 + (0.0394 * (n as f64 - 5127.0)).exp()).exp()
}

/// Least-squares fit of λ(R) = ½[tanh((R − R_c)/Δ) + 1] to `(R, λ)` points: `(R_c, Δ)` in σ.
/// A coarse-to-fine grid search (two parameters, a handful of points).
pub fn fit_tanh(points: &[(f64, f64)]) -> Option<(f64, f64)> {
    if points.len() < 2 {
        return None;
    }
    let rmax = points.iter().map(|p| p.0).fold(0.0, f64::max).max(1.0);
    let cost = |rc: f64, d: f64| -> f64 {
        points
            .iter()
            .map(|&(r, l)| (0.5 * (((r - rc) / d).tanh() + 1.0) - l).powi(2))
            .sum()
    };
    let (mut rc, mut ld) = (0.5 * rmax, (rmax * 0.1).ln());
    let (mut wr, mut wd) = (rmax, 4.0);
    for _ in 0..30 {
        let mut best = (f64::INFINITY, rc, ld);
        for a in 0..=20 {
            for b in 0..=20 {
                let r = rc + wr * (a as f64 / 10.0 - 1.0);
                let d = ld + wd * (b as f64 / 10.0 - 1.0);
                let c = cost(r, d.exp().max(1e-6));
                if c < best.0 {
                    best = (c, r, d);
                }
            }
        }
        rc = best.1;
        ld = best.2;
        wr *= 0.5;
        wd *= 0.5;
    }
    Some((rc, ld.exp()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tanh_fit_recovers_its_parameters() {
        let (rc, d) = (42.0, 5.0);
        let pts: Vec<(f64, f64)> = (0..12)
            .map(|k| 20.0 + 4.0 * k as f64)
            .map(|r| (r, 0.5 * (((r - rc) / d).tanh() + 1.0)))
            .collect();
        let (frc, fd) = fit_tanh(&pts).expect("fit");
        assert!(
            (frc - rc).abs() < 0.05 && (fd - d).abs() < 0.05,
            "{frc} {fd}"
        );
    }

    #[test]
    fn paper_fit_matches_the_quoted_value() {
        // At N = N0 the inner exponential is 1: ⟨τ⟩/T = e^{7.13}.
        assert!(
            (paper_tau(5127) / 7.13f64.exp() - 1.0).abs() < 1e-12,
            "{}",
            paper_tau(5127)
        );
        let s = stats(&[1.0, 2.0, 3.0]);
        assert!((s.mean - 2.0).abs() < 1e-15 && (s.std - 1.0).abs() < 1e-15);
    }
}
