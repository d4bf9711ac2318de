//! The paper's MD protocols (Sec. III): the fixed point (from `fixed_point`, re-exported),
//! homogeneous runs, seeded nuclei, and the benchmark. Times in the results are in drive
//! periods T unless a name says otherwise.
//!
//! Homogeneous and nucleus runs are [`AbsorbingRun`]s: stepped a period at a time, saved
//! and resumed bit for bit (long runs on a batch cluster); [`homogeneous_run`],
//! [`nucleus_run`] and [`run_to_absorbing`] run one straight through.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::checkpoint::{self, CellRepr};
pub use super::fixed_point::{
    attractors, fixed_point, Attractor, AttractorMap, FixedPoint, Orbit, OrbitImpact, Plate, Search,
};
use super::{Cell, CellError, Parameters};

/// Tolerance on the height above contact (σ) within which a grain at phase 0 counts as in
/// phase with the fixed point; a fluid grain falls in it by chance ≈ 5 % of the time, and in
/// the velocity window as well ≈ 0.3 %.
pub const IN_PHASE_TOL_H: f64 = 0.02;
/// Tolerance on v_z and on the horizontal speed (√(gσ)) for the same test.
pub const IN_PHASE_TOL_V: f64 = 0.05;
/// A nucleus run still holding this fraction of its seeded grains in phase at its time
/// limit is undecided rather than failed.
pub const UNDECIDED_FRACTION: f64 = 0.1;

/// Result of one run that ends in the absorbing state or at its time limit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunOutcome {
    /// Seed of the run.
    pub seed: u64,
    /// Transition time τ/T, if the run reached the absorbing state.
    pub tau: Option<f64>,
    /// Simulated time at the end, T.
    pub t_end: f64,
    /// Grains in the seeded nucleus (0 for homogeneous runs).
    pub nucleus_grains: usize,
    /// Nucleus runs: grains bouncing in phase at the end ([`IN_PHASE_TOL_H`], at the fixed
    /// point's height and v_z at phase 0).
    pub in_phase_grains: Option<usize>,
    /// Nucleus runs: not absorbed by the time limit, yet at least [`UNDECIDED_FRACTION`] of
    /// the seeded grains still in phase — the nucleus neither won nor dissolved. Never for
    /// a run seeded with no grain.
    pub undecided: Option<bool>,
    /// Events processed.
    pub events: u64,
    /// Collisions (grain–grain, grain–plate, side walls).
    pub collisions: u64,
    /// (t/T, K_n) samples, once a period, if a trace was asked for.
    pub trace: Vec<(f64, f64)>,
}

/// A run to the absorbing state (or a time limit) in whole periods, that can stop after any
/// period and go on later: [`AbsorbingRun::to_bytes`] saves all of it (the cell with its
/// event queue, caches and random stream, the period count, the trace) and
/// [`AbsorbingRun::from_bytes`] restores it, so that a run saved and resumed any number of
/// times ends in the same state, bit for bit, as one never stopped.
///
/// ```no_run
/// # use sim_plant::cell::{protocols::AbsorbingRun, Parameters};
/// # fn main() -> Result<(), sim_plant::cell::CellError> {
/// let mut run = AbsorbingRun::homogeneous(&Parameters::paper_md(), 7, 3000.0, false)?;
/// while !run.is_finished() {
///     run.step()?;
///     if run.periods_done() % 100 == 0 {
///         std::fs::write("run.ckpt", run.to_bytes()).expect("write");
///     }
/// }
/// println!("{:?}", run.outcome().tau);
/// # Ok(()) }
/// ```
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(try_from = "AbsorbingRunRepr")]
pub struct AbsorbingRun {
    cell: Cell,
    seed: u64,
    t_max: f64,
    keep_trace: bool,
    nucleus_grains: usize,
    /// Nucleus runs: the fixed point's (height, v_z) at phase 0, for the in-phase count.
    in_phase_state: Option<(f64, f64)>,
    /// Periods done.
    k: u64,
    trace: Vec<(f64, f64)>,
    tau: Option<f64>,
}

/// An [`AbsorbingRun`] as decoded, before any check (same fields, same order).
#[derive(Deserialize)]
struct AbsorbingRunRepr {
    cell: CellRepr,
    seed: u64,
    t_max: f64,
    keep_trace: bool,
    nucleus_grains: usize,
    in_phase_state: Option<(f64, f64)>,
    k: u64,
    trace: Vec<(f64, f64)>,
    tau: Option<f64>,
}

impl TryFrom<AbsorbingRunRepr> for AbsorbingRun {
    type Error = CellError;

    fn try_from(r: AbsorbingRunRepr) -> Result<Self, CellError> {
        let run = AbsorbingRun {
            cell: Cell::try_from(r.cell)?,
            seed: r.seed,
            t_max: r.t_max,
            keep_trace: r.keep_trace,
            nucleus_grains: r.nucleus_grains,
            in_phase_state: r.in_phase_state,
            k: r.k,
            trace: r.trace,
            tau: r.tau,
        };
        run.check().map_err(CellError::Checkpoint)?;
        Ok(run)
    }
}

impl AbsorbingRun {
    /// A run of `cell` from its current state, up to `t_max` periods (of `cell`'s drive);
    /// `seed` and `nucleus_grains` are reported in the outcome, `keep_trace` keeps K_n once
    /// a period.
    pub fn new(cell: Cell, seed: u64, t_max: f64, keep_trace: bool, nucleus_grains: usize) -> Self {
        AbsorbingRun {
            cell,
            seed,
            t_max,
            keep_trace,
            nucleus_grains,
            in_phase_state: None,
            k: 0,
            trace: Vec::new(),
            tau: None,
        }
    }

    /// A homogeneous run (Sec. III.B), as [`homogeneous_run`] starts it: a random
    /// homogeneous state from `seed`, up to `t_max` periods.
    pub fn homogeneous(
        params: &Parameters,
        seed: u64,
        t_max: f64,
        keep_trace: bool,
    ) -> Result<Self, CellError> {
        let cell = Cell::new(params.clone(), seed)?;
        Ok(Self::new(cell, seed, t_max, keep_trace, 0))
    }

    /// A seeded-nucleus run (Sec. III.C), as [`nucleus_run`] starts it: the grains inside a
    /// disc of radius `radius` (σ) at a random centre in the fixed point `fp`, the rest
    /// fluid; up to `t_nucl` periods.
    pub fn nucleus(
        params: &Parameters,
        fp: &FixedPoint,
        seed: u64,
        radius: f64,
        t_nucl: f64,
        keep_trace: bool,
    ) -> Result<Self, CellError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (states, inside) =
            super::init::with_nucleus(params, 0.0, radius, fp.height, fp.vz, &mut rng)?;
        let cell = Cell::from_states(params.clone(), &states, 0.0, seed ^ 0x9e37_79b9_7f4a_7c15)?;
        let mut run = Self::new(cell, seed, t_nucl, keep_trace, inside);
        run.in_phase_state = Some((fp.height, fp.vz));
        Ok(run)
    }

    /// Run one more period (nothing if the run is finished): advance the cell to the end
    /// of period k + 1, record K_n, and stop at the absorbing state. After an error the
    /// cell is left inside the period and the run should be given up.
    pub fn step(&mut self) -> Result<(), CellError> {
        if self.is_finished() {
            return Ok(());
        }
        let k = self.k + 1;
        self.cell
            .advance_to(k as f64 * self.cell.params().period())?;
        self.k = k;
        let kn = self.cell.normalised_kinetic_energy();
        if self.keep_trace {
            self.trace.push((k as f64, kn));
        }
        if kn < self.cell.params().absorbing_threshold {
            self.tau = Some(k as f64);
        }
        Ok(())
    }

    /// Whether the run reached the absorbing state or its time limit.
    pub fn is_finished(&self) -> bool {
        self.tau.is_some() || !below_limit(self.k, self.t_max)
    }

    /// The seed the run was started from.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Periods run so far.
    pub fn periods_done(&self) -> u64 {
        self.k
    }

    /// The cell, at the end of the last period run.
    pub fn cell(&self) -> &Cell {
        &self.cell
    }

    /// The outcome so far (final once [`AbsorbingRun::is_finished`]).
    pub fn outcome(&self) -> RunOutcome {
        self.outcome_with(self.trace.clone())
    }

    /// The outcome, keeping the trace without a copy.
    pub fn into_outcome(mut self) -> RunOutcome {
        let trace = std::mem::take(&mut self.trace);
        self.outcome_with(trace)
    }

    fn outcome_with(&self, trace: Vec<(f64, f64)>) -> RunOutcome {
        let c = self.cell.counters();
        let in_phase = self.in_phase_state.map(|(h, vz)| {
            self.cell
                .in_phase_count(h, vz, IN_PHASE_TOL_H, IN_PHASE_TOL_V)
        });
        let undecided = in_phase.map(|g| {
            self.tau.is_none()
                && self.nucleus_grains > 0
                && g as f64 >= UNDECIDED_FRACTION * self.nucleus_grains as f64
        });
        RunOutcome {
            seed: self.seed,
            tau: self.tau,
            t_end: self.cell.time() / self.cell.params().period(),
            nucleus_grains: self.nucleus_grains,
            in_phase_grains: in_phase,
            undecided,
            events: c.events,
            collisions: c.collisions(),
            trace,
        }
    }

    /// The whole run as a checkpoint (the framing of [`Cell::to_bytes`], magic
    /// `shkmdrun`), to resume with [`AbsorbingRun::from_bytes`].
    pub fn to_bytes(&self) -> Vec<u8> {
        checkpoint::encode(&checkpoint::RUN_MAGIC, self)
    }

    /// A run from a checkpoint of [`AbsorbingRun::to_bytes`]. Truncated, corrupted or
    /// inconsistent bytes give [`CellError::Checkpoint`] with the reason, never a panic.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, CellError> {
        let repr: AbsorbingRunRepr = checkpoint::decode(&checkpoint::RUN_MAGIC, "run", bytes)?;
        AbsorbingRun::try_from(repr)
    }

    /// The bookkeeping must be what [`AbsorbingRun::step`] leaves: a trace entry per period
    /// if kept, none beyond the time limit, and τ set exactly when the last K_n was below
    /// the threshold.
    fn check(&self) -> Result<(), String> {
        let k = self.k;
        if k > 0 && !below_limit(k - 1, self.t_max) {
            return Err(format!(
                "{k} periods done, past the limit of {}",
                self.t_max
            ));
        }
        let want = if self.keep_trace { k } else { 0 };
        if self.trace.len() as u64 != want {
            return Err(format!(
                "trace of {} entries after {k} periods",
                self.trace.len()
            ));
        }
        if let Some(j) = (0..self.trace.len()).find(|&j| self.trace[j].0 != (j + 1) as f64) {
            return Err(format!("trace entry {j} is not at period {}", j + 1));
        }
        if k == 0 {
            return match self.tau {
                None => Ok(()),
                Some(_) => Err("τ set before any period".into()),
            };
        }
        let kn = self.cell.normalised_kinetic_energy();
        if let Some(&(_, last)) = self.trace.last() {
            if last.to_bits() != kn.to_bits() {
                return Err("last trace entry differs from the cell's K_n".into());
            }
        }
        let absorbed = kn < self.cell.params().absorbing_threshold;
        match self.tau {
            Some(t) if !absorbed || t != k as f64 => Err(format!(
                "τ = {t} but the cell is not absorbed at period {k}"
            )),
            None if absorbed => Err(format!("the cell is absorbed at period {k} but τ is unset")),
            _ => Ok(()),
        }
    }
}

/// Whether a run that has done `k` periods may run another one under the limit `t_max`
/// (never for a NaN limit): the protocol's loop condition.
fn below_limit(k: u64, t_max: f64) -> bool {
    (k as f64) < t_max
}

/// Run `cell` in whole periods until K_n falls below the absorbing threshold or
/// `t_max` periods; `tick` is called once a period.
pub fn run_to_absorbing(
    cell: Cell,
    seed: u64,
    t_max: f64,
    keep_trace: bool,
    nucleus_grains: usize,
    tick: &(dyn Fn() + Sync),
) -> Result<RunOutcome, CellError> {
    finish(
        AbsorbingRun::new(cell, seed, t_max, keep_trace, nucleus_grains),
        tick,
    )
}

/// Step `run` to its end, calling `tick` once a period.
fn finish(mut run: AbsorbingRun, tick: &(dyn Fn() + Sync)) -> Result<RunOutcome, CellError> {
    while !run.is_finished() {
        run.step()?;
        tick();
    }
    Ok(run.into_outcome())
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
    finish(
        AbsorbingRun::homogeneous(params, seed, t_max, keep_trace)?,
        tick,
    )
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
    finish(
        AbsorbingRun::nucleus(params, fp, seed, radius, t_nucl, keep_trace)?,
        tick,
    )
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

#[cfg(test)]
mod tests {
    use super::*;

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
