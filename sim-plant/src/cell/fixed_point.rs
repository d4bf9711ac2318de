//! The lone grain's periodic orbits (Sec. III.A): the in-phase bouncing that the absorbing
//! state is made of, and the other attractors a grain between two plates can land in.
//!
//! One grain in a small periodic box with the cell's drive and coefficients is sampled once
//! a period, until the stroboscopic map (height above the bottom contact, v_z) repeats with
//! period q ≤ 4. [`fixed_point`] does this from one start (at rest mid-gap, the historical
//! choice); [`attractors`] from many seeded starts, high-energy ones included, and groups the
//! orbits found by their impacts, each with the fraction of starts that reached it (its
//! basin fraction).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::state::GrainState;
use super::{Boundary, Cell, CellError, DriveKind, Parameters};

/// Impacts slower than this (√(gσ)) belong to an inelastic-collapse sequence that ends in
/// sticking; they are counted, not listed.
const COLLAPSE_SPEED: f64 = 1e-3;
/// Two orbits are the same attractor if their impacts agree to this in phase (periods) …
const SAME_PHASE: f64 = 0.01;
/// … and to this, relatively, in speed.
const SAME_SPEED: f64 = 0.02;

/// The periodic in-phase bouncing of a lone grain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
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

/// One impact of a periodic orbit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OrbitImpact {
    /// `"bottom"` or `"lid"`.
    pub plate: Plate,
    /// Phase within the orbit, in drive periods, in [0, period).
    pub phase: f64,
    /// Incoming relative normal speed, √(gσ).
    pub speed: f64,
}

/// Which plate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Plate {
    /// The bottom plate.
    Bottom,
    /// The lid.
    Lid,
}

/// A periodic orbit reached from one start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Orbit {
    /// Period, drive periods.
    pub period: usize,
    /// The orbit's impacts faster than 1e-3 √(gσ), in time order, phases from the start of
    /// the last orbit.
    pub impacts: Vec<OrbitImpact>,
    /// Slower impacts (the bounces of an inelastic collapse) per orbit.
    pub collapse_impacts: usize,
    /// Times per orbit the grain came to rest on a plate (stuck).
    pub sticks: usize,
    /// Height above the bottom contact level and v_z at phase 0 of the last orbit.
    pub height: f64,
    /// See `height`.
    pub vz: f64,
    /// Periods until convergence.
    pub periods: usize,
    /// Max-norm change of (height, v_z) over the last orbit.
    pub residual: f64,
}

impl Orbit {
    /// Bottom-plate impacts per orbit (collapse bounces excluded).
    pub fn bottom_impacts(&self) -> usize {
        self.impacts
            .iter()
            .filter(|i| i.plate == Plate::Bottom)
            .count()
    }

    /// Lid impacts per orbit (collapse bounces excluded).
    pub fn lid_impacts(&self) -> usize {
        self.impacts
            .iter()
            .filter(|i| i.plate == Plate::Lid)
            .count()
    }

    /// The in-phase bouncing of the absorbing state: period 1, exactly one bottom impact,
    /// never at rest on a plate.
    pub fn is_in_phase(&self) -> bool {
        self.period == 1 && self.bottom_impacts() == 1 && self.sticks == 0
    }

    /// Impacts as (plate, phase mod 1, speed), sorted: independent of which period of a
    /// q-periodic orbit the search stopped in.
    fn signature(&self) -> Vec<(Plate, f64, f64)> {
        let mut s: Vec<_> = self
            .impacts
            .iter()
            .map(|i| (i.plate, i.phase.rem_euclid(1.0), i.speed))
            .collect();
        s.sort_by(|a, b| {
            (a.0 == Plate::Lid)
                .cmp(&(b.0 == Plate::Lid))
                .then(a.1.total_cmp(&b.1))
        });
        s
    }

    /// Whether `other` is the same attractor (same period, sticking and impacts).
    pub fn same_attractor(&self, other: &Orbit) -> bool {
        if self.period != other.period
            || self.sticks != other.sticks
            || self.impacts.len() != other.impacts.len()
        {
            return false;
        }
        self.signature()
            .iter()
            .zip(other.signature())
            .all(|(a, b)| {
                let dp = (a.1 - b.1).abs();
                a.0 == b.0
                    && dp.min(1.0 - dp) < SAME_PHASE
                    && (a.2 - b.2).abs() <= SAME_SPEED * a.2.max(b.2).max(COLLAPSE_SPEED)
            })
    }
}

/// An attractor and the starts that reached it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Attractor {
    /// The orbit of the first start that reached it.
    pub orbit: Orbit,
    /// Whether it is the in-phase bouncing ([`Orbit::is_in_phase`]).
    pub in_phase: bool,
    /// Random starts that reached it.
    pub starts: usize,
    /// `starts` over the random starts: the basin fraction (0 if there were none).
    pub basin: f64,
    /// Whether the start at rest mid-gap reached it.
    pub from_rest: bool,
    /// Whether the continuation start ([`Search::near`]) reached it.
    pub from_near: bool,
}

/// The attractors of the lone grain from many starts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AttractorMap {
    /// The drive's Γ (as [`Parameters::gamma`]).
    pub gamma: f64,
    /// Starts tried, the fixed ones (at rest, continuation) included.
    pub starts: usize,
    /// Random starts among them: the denominator of the basin fractions.
    pub random_starts: usize,
    /// Attractors, most-visited by random starts first.
    pub attractors: Vec<Attractor>,
    /// Random starts that did not converge within the budget (chaotic, or periods above 4).
    pub unconverged: usize,
    /// Whether the start at rest converged.
    pub rest_converged: bool,
    /// Whether the continuation start converged (`None`: there was none).
    pub near_converged: Option<bool>,
}

impl AttractorMap {
    /// The in-phase attractor, if one was found.
    pub fn in_phase(&self) -> Option<&Attractor> {
        self.attractors.iter().find(|a| a.in_phase)
    }
}

/// How [`attractors`] searches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Search {
    /// Number of starts; start 0 is [`fixed_point`]'s, the others are random.
    pub starts: usize,
    /// Seed of the random starts.
    pub seed: u64,
    /// Period budget per start.
    pub max_periods: usize,
    /// Convergence tolerance on the stroboscopic (height, v_z).
    pub tol: f64,
    /// A known orbit's (height, v_z) at phase 0, e.g. the in-phase orbit at a nearby Γ: if
    /// given, start 1 starts there (continuation in Γ, as the absorbing state sees when Γ
    /// is lowered slowly).
    pub near: Option<(f64, f64)>,
}

impl Default for Search {
    fn default() -> Self {
        Self {
            starts: 16,
            seed: 1,
            max_periods: 5000,
            tol: 1e-10,
            near: None,
        }
    }
}

/// The lone-grain parameters: `params`' drive and coefficients, one grain in an 8σ × 8σ
/// periodic box, perfect plates.
fn lone(params: &Parameters) -> Result<Parameters, CellError> {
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
    Ok(p)
}

/// At rest mid-gap with a little horizontal velocity and spin.
fn rest_start(p: &Parameters) -> GrainState {
    GrainState {
        r: [4.0, 4.0, 0.5 + 0.5 * (p.lz - 1.0)],
        v: [0.1, 0.05, 0.0],
        w: [0.3, -0.2, 0.0],
    }
}

/// A random start: anywhere in the gap, v_z uniform up to 3 A_p ω either way (A_p the
/// plate's peak displacement: three times the sinusoid's peak speed, 2.4 times the
/// bi-parabola's; high-energy states included), some horizontal velocity and spin.
fn random_start(p: &Parameters, rng: &mut ChaCha8Rng) -> GrainState {
    let vmax = 3.0 * p.plate_amplitude() * p.omega;
    let z = 0.5 + rng.random::<f64>() * (p.lz - 1.0);
    let vz = vmax * (2.0 * rng.random::<f64>() - 1.0);
    let mut n = || -> f64 { StandardNormal.sample(&mut *rng) };
    GrainState {
        r: [4.0, 4.0, z],
        v: [0.1 * n(), 0.1 * n(), vz],
        w: [0.3 * n(), 0.3 * n(), 0.3 * n()],
    }
}

/// Follow one start until its stroboscopic map repeats (period ≤ 4) to `tol`.
/// Returns the cell at the end, the orbit if converged, and the last residual.
fn follow(
    p: &Parameters,
    s: GrainState,
    max_periods: usize,
    tol: f64,
) -> Result<(Cell, Option<Orbit>, f64, usize), CellError> {
    let mut cell = Cell::from_states(p.clone(), &[s], 0.0, 0)?;
    cell.log_impacts(true);
    let period = p.period();
    let mut hist: Vec<(f64, f64)> = Vec::new();
    let mut sticks_at: Vec<u64> = Vec::new();
    for k in 1..=max_periods {
        cell.advance_to(k as f64 * period)?;
        let st = cell.snapshot()[0];
        hist.push((st.r[2] - cell.plate_position() - 0.5, st.v[2]));
        sticks_at.push(cell.counters().sticks);
        let m = hist.len();
        for q in 1..=4usize {
            if m <= 2 * q {
                continue;
            }
            let res = (0..q)
                .map(|d| {
                    let (a, b) = (hist[m - 1 - d], hist[m - 1 - d - q]);
                    (a.0 - b.0).abs().max((a.1 - b.1).abs())
                })
                .fold(0.0, f64::max);
            if res < tol {
                let q = minimal_period(&hist, q, tol);
                let t0 = (k - q) as f64 * period;
                let mut impacts = Vec::new();
                let mut collapse = 0;
                for i in cell.impacts().iter().filter(|i| i.t > t0) {
                    if i.speed < COLLAPSE_SPEED {
                        collapse += 1;
                    } else {
                        impacts.push(OrbitImpact {
                            plate: if i.lid { Plate::Lid } else { Plate::Bottom },
                            phase: (i.t - t0) / period,
                            speed: i.speed,
                        });
                    }
                }
                let sticks = (sticks_at[m - 1] - sticks_at[m - 1 - q]) as usize;
                let (height, vz) = hist[m - 1];
                let orbit = Orbit {
                    period: q,
                    impacts,
                    collapse_impacts: collapse,
                    sticks,
                    height,
                    vz,
                    periods: k,
                    residual: res,
                };
                return Ok((cell, Some(orbit), res, k));
            }
        }
        // Keep the log to the last few orbits.
        let keep_from = (k as f64 - 5.0) * period;
        if cell.impacts().len() > 4096 {
            cell.trim_impacts(keep_from);
        }
    }
    let m = hist.len();
    let r = if m >= 2 {
        (hist[m - 1].0 - hist[m - 2].0)
            .abs()
            .max((hist[m - 1].1 - hist[m - 2].1).abs())
    } else {
        f64::NAN
    };
    Ok((cell, None, r, max_periods))
}

/// The smallest divisor d of `q` with which the last `q` stroboscopic samples repeat to a
/// looser tolerance: a slowly converging period-1 orbit whose deviation turns by about a
/// third of a turn a period passes the period-3 test first.
fn minimal_period(hist: &[(f64, f64)], q: usize, tol: f64) -> usize {
    let m = hist.len();
    let loose = (1e3 * tol).max(1e-7);
    (1..q)
        .filter(|d| q.is_multiple_of(*d) && m > q + d)
        .find(|&d| {
            (0..q).all(|i| {
                let (a, b) = (hist[m - 1 - i], hist[m - 1 - i - d]);
                (a.0 - b.0).abs().max((a.1 - b.1).abs()) < loose
            })
        })
        .unwrap_or(q)
}

/// Find the fixed point from one start, at rest mid-gap with a little horizontal velocity
/// and spin: sampled once a period until the stroboscopic map repeats with period ≤ 4 to
/// `tol`, or `max_periods`. This start can land in another attractor than the in-phase
/// bouncing (see [`attractors`]).
pub fn fixed_point(
    params: &Parameters,
    max_periods: usize,
    tol: f64,
) -> Result<FixedPoint, CellError> {
    let p = lone(params)?;
    let (cell, orbit, residual, periods) = follow(&p, rest_start(&p), max_periods, tol)?;
    let st = cell.snapshot()[0];
    let period = p.period();
    let q = orbit.as_ref().map_or(1, |o| o.period);
    let t_end = cell.time();
    let bottoms: Vec<_> = cell
        .impacts()
        .iter()
        .filter(|i| !i.lid && i.t > t_end - q as f64 * period)
        .copied()
        .collect();
    let (ti, vi) = bottoms
        .last()
        .map_or((f64::NAN, f64::NAN), |i| (i.t, i.speed));
    Ok(FixedPoint {
        period: q,
        impact_phase: (ti / period).rem_euclid(1.0),
        impact_speed: vi,
        impacts_per_orbit: bottoms.len(),
        height: st.r[2] - cell.plate_position() - 0.5,
        vz: st.v[2],
        horizontal_speed: st.v[0].hypot(st.v[1]),
        spin: (st.w[0] * st.w[0] + st.w[1] * st.w[1] + st.w[2] * st.w[2]).sqrt(),
        periods,
        residual,
        converged: orbit.is_some(),
    })
}

/// The attractors of a lone grain under `params`' drive from `search.starts` starts (start
/// 0 at rest mid-gap, start 1 at `search.near` if given, the others seeded random; basin
/// fractions count the random starts only),
/// each followed until its stroboscopic map repeats; orbits grouped into attractors by
/// period, sticking and impacts (phase within 0.01 T, speed within 2 %).
pub fn attractors(params: &Parameters, search: &Search) -> Result<AttractorMap, CellError> {
    let p = lone(params)?;
    /// Which start an orbit came from.
    #[derive(Clone, Copy, PartialEq)]
    enum From {
        Rest,
        Near,
        Random,
    }
    let mut rng = ChaCha8Rng::seed_from_u64(search.seed);
    let starts: Vec<(From, GrainState)> = (0..search.starts)
        .map(|k| match (k, search.near) {
            (0, _) => (From::Rest, rest_start(&p)),
            (1, Some((h, vz))) => (
                From::Near,
                GrainState {
                    r: [4.0, 4.0, (0.5 + h).clamp(0.5, p.lz - 0.5)],
                    v: [0.0, 0.0, vz],
                    w: [0.0; 3],
                },
            ),
            _ => (From::Random, random_start(&p, &mut rng)),
        })
        .collect();
    let near_start = starts.iter().any(|(f, _)| *f == From::Near);
    let orbits: Vec<(From, Option<Orbit>)> = starts
        .into_par_iter()
        .map(|(f, s)| follow(&p, s, search.max_periods, search.tol).map(|(_, o, _, _)| (f, o)))
        .collect::<Result<_, _>>()?;
    let mut found: Vec<Attractor> = Vec::new();
    let (mut unconverged, mut random) = (0, 0);
    let (mut rest_converged, mut near_converged) = (false, near_start.then_some(false));
    for (from, o) in orbits {
        random += usize::from(from == From::Random);
        let Some(o) = o else {
            unconverged += usize::from(from == From::Random);
            continue;
        };
        match from {
            From::Rest => rest_converged = true,
            From::Near => near_converged = Some(true),
            From::Random => {}
        }
        let i = match found.iter().position(|a| a.orbit.same_attractor(&o)) {
            Some(i) => i,
            None => {
                found.push(Attractor {
                    in_phase: o.is_in_phase(),
                    orbit: o,
                    starts: 0,
                    basin: 0.0,
                    from_rest: false,
                    from_near: false,
                });
                found.len() - 1
            }
        };
        let a = &mut found[i];
        match from {
            From::Rest => a.from_rest = true,
            From::Near => a.from_near = true,
            From::Random => a.starts += 1,
        }
    }
    for a in &mut found {
        a.basin = if random > 0 {
            a.starts as f64 / random as f64
        } else {
            0.0
        };
    }
    // Stable: ties keep the order found (start 0's attractor first).
    found.sort_by_key(|a| std::cmp::Reverse(a.starts));
    Ok(AttractorMap {
        gamma: p.gamma(),
        starts: search.starts,
        random_starts: random,
        attractors: found,
        unconverged,
        rest_converged,
        near_converged,
    })
}
