//! Event-driven molecular dynamics of the vibrated quasi-2D cell (physics.md §1–5, the
//! paper's Sec. III).
//!
//! N solid spheres (σ = m = 1, I = 1/10) with spin fly on parabolas under gravity between a
//! bottom plate at z_w(t) and a lid at z_w(t) + Lz; collisions are instantaneous and follow
//! the frictional inelastic rule of [`collision`]. Units throughout: σ, m, √(σ/g).
//!
//! The event loop ([`Cell::advance_to`], [`Cell::advance_piece`]) runs in phases, each in its
//! own file:
//! 1. **predict** (`predict.rs`): a grain's earliest event from now — pair contact with the
//!    grains of the 3 × 3 neighbouring cells (`cell_list.rs`), plate contact (`wall_motion.rs`:
//!    closed-form quadratics on parabolic pieces, a safeguarded root solve on the sinusoid),
//!    side wall, cell crossing, release from sticking, or a re-check at the horizon; the
//!    pair scan (`pair_search.rs`) serves both partners of a pair event in one pass;
//! 2. **queue** (`queue.rs`): one event per grain in a tournament tree, stale pair events
//!    recognised by the partner's trajectory counter;
//! 3. **process** (`events.rs`): advance the grains involved to the event time, apply the
//!    rule, stick or release (`sticking.rs`), count impulses on the plates, predict again;
//! 4. **observe** ([`observables`]): K(t), snapshots, the absorbing-state test.
//!
//! **Driving the cell from the plant.** Build it with [`Cell::new_external`] (parameters,
//! seed, initial plate height and velocity), then call [`Cell::advance_piece`] once per plant
//! step with the parabolic piece the shaker model integrates; it returns the
//! [`PlateImpulse`] the grains gave the base (side walls included) and the lid during the
//! piece. Read [`Cell::horizontal_kinetic_energy`], [`Cell::positions`] or
//! [`Cell::snapshot`] between pieces. Imperfect plates (physics.md §6) are the
//! [`Parameters::plate_tilt`] and [`Parameters::roughness_kick`] fields, both zero in
//! paper-md.
//!
//! **Robustness.** Contacts are found exactly (quadratics) or conservatively (safeguarded
//! roots that cannot step over a contact); inelastic collapse ends by sticking to the
//! plates and, in clusters, by the TC rule ([`Parameters::tc_time`]); a run that still
//! produces events too fast for its simulated time stops with [`CellError::Stalled`]
//! instead of hanging. Debug builds check the invariants (no overlap, inside the cell)
//! after every event; [`Cell::check_invariants`] does it on demand.
//!
//! **Checkpoints.** [`Cell::to_bytes`] saves the whole state (event queue and caches
//! included) and [`Cell::from_bytes`] restores it after checking it (`checkpoint.rs`): the
//! restored cell continues bit for bit. [`protocols::AbsorbingRun`] does the same for a
//! whole protocol run.
//!
//! [`protocols`] holds the paper's protocols (fixed point, homogeneous runs, seeded nucleus)
//! and the benchmark; [`init`] the initial states.
#![forbid(unsafe_code)]

mod cell_list;
mod checkpoint;
pub mod collision;
mod events;
pub mod fixed_point;
pub mod init;
pub mod math;
pub mod observables;
mod pair_search;
pub mod params;
mod plate_band;
mod predict;
pub mod protocols;
mod queue;
mod state;
mod sticking;
mod wall_motion;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::wall::{PlateImpulse, WallPiece};
use cell_list::CellList;
use math::Vec3;
use plate_band::PlateBand;
use queue::EventQueue;
use state::{Grains, Kinematics};
use wall_motion::WallMotion;

pub use observables::{Counters, PlateImpact};
pub use params::{AmplitudeConvention, Boundary, Contact, DriveKind, Parameters};
pub use state::{GrainState, Stuck};

/// What went wrong in a cell, and where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CellError {
    /// A parameter set is invalid or could not be read.
    #[error("cell parameters: {0}")]
    Config(String),
    /// The initial state is unusable (overlap, grain outside the box, too many grains).
    #[error("initial state: {0}")]
    InitialState(String),
    /// Two grains overlap (a broken invariant).
    #[error("grains {i} and {j} overlap by {overlap:e} σ at t = {t}")]
    Overlap {
        /// First grain.
        i: usize,
        /// Second grain.
        j: usize,
        /// Overlap depth, σ.
        overlap: f64,
        /// MD time.
        t: f64,
    },
    /// A grain left the space between the plates or the box.
    #[error("grain {i} outside the cell by {by:e} σ at t = {t}")]
    OutOfCell {
        /// Grain.
        i: usize,
        /// Distance outside, σ.
        by: f64,
        /// MD time.
        t: f64,
    },
    /// A grain's state became NaN or infinite.
    #[error("grain {i} has a non-finite state at t = {t}")]
    NonFinite {
        /// Grain.
        i: usize,
        /// MD time.
        t: f64,
    },
    /// Too many events per unit of simulated time (an unresolved collapse).
    #[error("stalled: {events} events in {dt:e} √(σ/g) from t = {t}")]
    Stalled {
        /// Events processed in the window.
        events: u64,
        /// Simulated time covered, √(σ/g).
        dt: f64,
        /// Window start.
        t: f64,
    },
    /// A wall piece is invalid or does not continue the previous one.
    #[error("wall piece: {0}")]
    WallPiece(String),
    /// The call does not fit the cell's drive (e.g. `advance_piece` on a bi-parabolic cell).
    #[error("wrong drive: {0}")]
    WrongDrive(&'static str),
    /// A checkpoint could not be restored (truncated, corrupted, from another format, or
    /// decoding to an inconsistent state).
    #[error("checkpoint: {0}")]
    Checkpoint(String),
}

/// A cached plate prediction (`t = ∞` for none).
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct PlateCache {
    traj: u32,
    t: f64,
    kind: u32,
    /// With an external drive: the earliest time the trajectory can touch a plate inside
    /// the plate band of epoch `band` ([`PlateBand::reach`]).
    reach: f64,
    band: u32,
}

impl PlateCache {
    const INVALID: PlateCache = PlateCache {
        traj: u32::MAX,
        t: f64::NAN,
        kind: 0,
        reach: f64::NEG_INFINITY,
        band: 0,
    };
}

/// A grain's best predicted event other than plate contacts and crossings.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct PairCand {
    t: f64,
    kind: u32,
    partner_ver: u32,
    own_traj: u32,
}

impl PairCand {
    const INVALID: PairCand = PairCand {
        t: f64::NAN,
        kind: 0,
        partner_ver: 0,
        own_traj: u32::MAX,
    };
}

/// The simulated cell.
///
/// It serializes whole with serde, and [`Cell::to_bytes`] frames it as a checkpoint: a
/// restored cell continues bit for bit. Deserializing checks the state (see
/// [`Cell::from_bytes`]), so a cell from bytes is as safe to run as a built one. A serde
/// format other than postcard must keep every f64 bit, NaN and ∞ included (not JSON).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(try_from = "checkpoint::CellRepr")]
pub struct Cell {
    params: Parameters,
    wall: WallMotion,
    g: Grains,
    cells: CellList,
    queue: EventQueue,
    /// Each free grain's plate prediction, reused while its trajectory and the wall piece
    /// are unchanged (cell crossings and stale partners do not change either).
    plate_cache: Vec<PlateCache>,
    /// Heights the bottom plate keeps to (external drive), so that a new piece only
    /// re-solves the plate contacts of grains that can reach it.
    band: PlateBand,
    /// Each grain's best event other than plate contacts and crossings, from its last
    /// prediction.
    pair_cand: Vec<PairCand>,
    /// Time of each grain's last grain–grain collision (TC model).
    last_pair: Vec<f64>,
    now: f64,
    impulse: PlateImpulse,
    rng: ChaCha8Rng,
    counters: Counters,
    stall_mark: (u64, f64),
    periodic: bool,
    /// Log of plate impacts (bottom and lid), when enabled.
    impact_log: Option<Vec<PlateImpact>>,
    /// Grains stuck to a plate now (so that the per-piece passes over stuck grains can be
    /// skipped when there are none); not saved, counted again on restore.
    #[serde(skip_serializing)]
    stuck_count: usize,
}

impl Cell {
    /// A cell in a homogeneous random state (see [`init::homogeneous`]) at t = 0, driven by
    /// `params.drive` (bi-parabolic or sinusoid; use [`Cell::new_external`] for pieces).
    pub fn new(params: Parameters, seed: u64) -> Result<Self, CellError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let states = init::homogeneous(&params, 0.0, &mut rng)?;
        Self::build(params, &states, 0.0, None, rng)
    }

    /// A cell whose plates follow pieces supplied through [`Cell::advance_piece`], starting
    /// at t = 0 with the bottom plate at `z0` (σ) moving at `v0` (√(gσ)), grains in a
    /// homogeneous random state.
    pub fn new_external(
        params: Parameters,
        seed: u64,
        z0: f64,
        v0: f64,
    ) -> Result<Self, CellError> {
        if !(z0.is_finite() && v0.is_finite()) {
            return Err(CellError::WallPiece(
                "initial plate state must be finite".into(),
            ));
        }
        let mut params = params;
        params.drive = DriveKind::External;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let states = init::homogeneous(&params, z0, &mut rng)?;
        Self::build(params, &states, 0.0, Some(WallPiece::at_rest(z0, v0)), rng)
    }

    /// A cell from given grain states at time `t0`. With an external drive the plate starts
    /// at rest at z = 0. `seed` feeds the roughness kicks.
    pub fn from_states(
        params: Parameters,
        states: &[GrainState],
        t0: f64,
        seed: u64,
    ) -> Result<Self, CellError> {
        let rng = ChaCha8Rng::seed_from_u64(seed);
        Self::build(params, states, t0, None, rng)
    }

    fn build(
        params: Parameters,
        states: &[GrainState],
        t0: f64,
        piece: Option<WallPiece>,
        rng: ChaCha8Rng,
    ) -> Result<Self, CellError> {
        params.validate()?;
        if !t0.is_finite() {
            return Err(CellError::InitialState("t0 must be finite".into()));
        }
        let n = states.len();
        if n >= queue::kind::FIRST_SPECIAL as usize {
            return Err(CellError::InitialState("too many grains".into()));
        }
        let wall = match (params.drive, piece) {
            (DriveKind::Biparabolic, _) => WallMotion::Biparabolic {
                amplitude: params.plate_amplitude(),
                period: params.period(),
            },
            (DriveKind::Sinusoid, _) => WallMotion::Sinusoid {
                amplitude: params.amplitude,
                omega: params.omega,
            },
            (DriveKind::External, p) => WallMotion::External {
                start: t0,
                piece: p.unwrap_or(WallPiece::at_rest(0.0, 0.0)),
            },
        };
        let mut g = Grains::with_capacity(n);
        let mut cells = CellList::new(params.lx, params.ly, n);
        let zw = wall.z(t0);
        for (i, s) in states.iter().enumerate() {
            let r = Vec3::from(s.r);
            let v = Vec3::from(s.v);
            let w = Vec3::from(s.w);
            if !(r
                .iter()
                .chain(v.iter())
                .chain(w.iter())
                .all(|x| x.is_finite()))
            {
                return Err(CellError::InitialState(format!("grain {i} is not finite")));
            }
            let (lo_x, hi_x, lo_y, hi_y) = match params.boundary {
                Boundary::Periodic => (0.0, params.lx, 0.0, params.ly),
                Boundary::Walls => (0.5, params.lx - 0.5, 0.5, params.ly - 0.5),
            };
            let inside_h = r.x >= lo_x && r.x <= hi_x && r.y >= lo_y && r.y <= hi_y;
            let inside_periodic =
                params.boundary == Boundary::Walls || (r.x < params.lx && r.y < params.ly);
            if !(inside_h && inside_periodic) {
                return Err(CellError::InitialState(format!(
                    "grain {i} lies outside the box"
                )));
            }
            let h = r.z - zw - 0.5;
            if !(h >= -1e-12 && h <= params.lz - 1.0 + 1e-12) {
                return Err(CellError::InitialState(format!(
                    "grain {i} lies outside the plate gap"
                )));
            }
            let (cx, cy) = cells.coords_of(r.x, r.y);
            let c = cy * cells.nx + cx;
            g.k.push(Kinematics {
                r,
                v,
                t: t0,
                stuck: Stuck::Free,
            });
            g.w.push(w);
            g.cell.push(c as u32);
            g.traj_ver.push(0);
            g.stuck_impulse.push(0.0);
            cells.insert(i as u32, c);
        }
        let mut cell = Cell {
            periodic: params.boundary == Boundary::Periodic,
            params,
            wall,
            g,
            cells,
            queue: EventQueue::new(n),
            plate_cache: vec![PlateCache::INVALID; n],
            band: PlateBand::new(),
            last_pair: vec![f64::NEG_INFINITY; n],
            pair_cand: vec![PairCand::INVALID; n],
            now: t0,
            impulse: PlateImpulse::default(),
            rng,
            counters: Counters::default(),
            stall_mark: (0, t0),
            impact_log: None,
            stuck_count: 0,
        };
        cell.check_invariants()
            .map_err(|e| CellError::InitialState(e.to_string()))?;
        for i in 0..n {
            cell.schedule(i);
        }
        Ok(cell)
    }

    /// MD time, √(σ/g).
    pub fn time(&self) -> f64 {
        self.now
    }

    /// The parameters the cell runs with.
    pub fn params(&self) -> &Parameters {
        &self.params
    }

    /// Number of grains.
    pub fn len(&self) -> usize {
        self.g.len()
    }

    /// Whether the cell has no grains.
    pub fn is_empty(&self) -> bool {
        self.g.len() == 0
    }

    /// Bottom-plate height now, σ.
    pub fn plate_position(&self) -> f64 {
        self.wall.z(self.now)
    }

    /// Bottom-plate velocity now, √(gσ).
    pub fn plate_velocity(&self) -> f64 {
        self.wall.u(self.now)
    }

    /// Grains with a scheduled event.
    pub fn queue_len(&self) -> usize {
        self.queue.len()
    }

    /// Event counts since construction.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The impulse the grains gave the plates since the last call (or construction), and
    /// reset it. Side-wall impulses are counted with the bottom plate: the side walls and
    /// the base are one rigid body.
    pub fn take_impulse(&mut self) -> PlateImpulse {
        self.flush_stuck();
        std::mem::take(&mut self.impulse)
    }

    /// Process every event up to `t` (√(σ/g)) and set the clock to `t`. With an external
    /// drive `t` must not pass the end of the current piece.
    pub fn advance_to(&mut self, t: f64) -> Result<(), CellError> {
        if !t.is_finite() {
            return Err(CellError::WallPiece("target time must be finite".into()));
        }
        if let WallMotion::External { start, piece } = self.wall {
            if t > start + piece.duration + 1e-12 {
                return Err(CellError::WrongDrive(
                    "advance_to past the end of the external piece",
                ));
            }
        }
        self.run_until(t)
    }

    /// Advance the MD by one parabolic piece of the plate trajectory (MD units), exactly.
    /// Returns the vertical impulse the grains gave the bottom plate (side walls included)
    /// and the lid over it, m√(gσ), up positive.
    ///
    /// The piece must continue the plate's current position and velocity (to 1e-9).
    pub fn advance_piece(&mut self, piece: &WallPiece) -> Result<PlateImpulse, CellError> {
        let WallMotion::External { .. } = self.wall else {
            return Err(CellError::WrongDrive(
                "advance_piece needs a cell built with new_external",
            ));
        };
        if !(piece.duration > 0.0
            && piece.duration.is_finite()
            && piece.z0.is_finite()
            && piece.v0.is_finite()
            && piece.a.is_finite())
        {
            return Err(CellError::WallPiece(format!("invalid piece {piece:?}")));
        }
        let (z, u) = (self.wall.z(self.now), self.wall.u(self.now));
        if (piece.z0 - z).abs() > 1e-9 * (1.0 + z.abs())
            || (piece.v0 - u).abs() > 1e-9 * (1.0 + u.abs())
        {
            return Err(CellError::WallPiece(format!(
                "piece starts at z = {}, v = {} but the plate is at z = {z}, v = {u} (t = {})",
                piece.z0, piece.v0, self.now
            )));
        }
        self.flush_stuck();
        self.wall = WallMotion::External {
            start: self.now,
            piece: *piece,
        };
        self.new_piece_sweep(piece);
        let end = self.now + piece.duration;
        self.run_until(end)?;
        self.flush_stuck();
        Ok(std::mem::take(&mut self.impulse))
    }

    /// Grain centre positions now, σ.
    pub fn positions(&self) -> impl Iterator<Item = [f64; 3]> + '_ {
        (0..self.g.len()).map(move |i| {
            let (r, _) = self.g.at(i, self.now, &self.wall, self.params.lz);
            [r.x, r.y, r.z]
        })
    }

    /// Turn the plate impact log (bottom and lid) on (clears it) or off.
    pub fn log_impacts(&mut self, on: bool) {
        self.impact_log = on.then(Vec::new);
    }

    /// Forget logged impacts before MD time `t` (a long search keeps only its last orbits).
    pub fn trim_impacts(&mut self, t: f64) {
        if let Some(log) = self.impact_log.as_mut() {
            log.retain(|i| i.t >= t);
        }
    }

    /// Logged plate impacts, in time order.
    pub fn impacts(&self) -> &[PlateImpact] {
        self.impact_log.as_deref().unwrap_or(&[])
    }
}
