//! Grain state in flat arrays, each grain at its own last-update time (lazy advance).

use serde::{Deserialize, Serialize};

use super::math::Vec3;
use super::wall_motion::WallMotion;

/// Contact state of a grain with the plates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Stuck {
    /// Free flight on a parabola.
    Free,
    /// Stuck to the bottom plate (moves with it).
    Bottom,
    /// Stuck to the lid (moves with it).
    Lid,
}

/// One grain's position, velocity and spin (MD units), used to set up and read out a cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrainState {
    /// Centre position, σ (x, y in the box, z absolute; the bottom plate is at z_w(t)).
    pub r: [f64; 3],
    /// Velocity, √(gσ).
    pub v: [f64; 3],
    /// Angular velocity, √(g/σ).
    pub w: [f64; 3],
}

/// What a prediction reads of a grain, packed in one cache line: position and velocity at
/// the grain's own last-update time, that time, and its contact state with the plates.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[repr(align(64))]
pub(crate) struct Kinematics {
    pub r: Vec3,
    pub v: Vec3,
    /// Time of the stored state, √(σ/g).
    pub t: f64,
    pub stuck: Stuck,
}

impl Kinematics {
    /// Position and velocity at time `t` of a free grain (on its parabola).
    #[inline(always)]
    pub fn free_at(&self, t: f64) -> (Vec3, Vec3) {
        let Kinematics { r, v, t: ti, .. } = *self;
        let dt = t - ti;
        (
            Vec3::new(r.x + v.x * dt, r.y + v.y * dt, r.z + dt * (v.z - 0.5 * dt)),
            Vec3::new(v.x, v.y, v.z - dt),
        )
    }
}

/// All grains: the kinematics each prediction scans, then arrays of the rest.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct Grains {
    pub k: Vec<Kinematics>,
    pub w: Vec<Vec3>,
    /// Flat cell index.
    pub cell: Vec<u32>,
    /// Bumped whenever the grain's trajectory changes.
    pub traj_ver: Vec<u32>,
    /// Pressing impulse the plate gave a stuck grain since it stuck, m√(gσ) (signed, up +).
    pub stuck_impulse: Vec<f64>,
}

impl Grains {
    pub fn with_capacity(n: usize) -> Self {
        Self {
            k: Vec::with_capacity(n),
            w: Vec::with_capacity(n),
            cell: Vec::with_capacity(n),
            traj_ver: Vec::with_capacity(n),
            stuck_impulse: Vec::with_capacity(n),
        }
    }

    pub fn len(&self) -> usize {
        self.k.len()
    }

    /// Position and velocity of grain `i` at time `t` without changing the stored state.
    #[inline(always)]
    pub fn at(&self, i: usize, t: f64, wall: &WallMotion, lz: f64) -> (Vec3, Vec3) {
        let Kinematics { r, v, t: ti, stuck } = self.k[i];
        let dt = t - ti;
        match stuck {
            Stuck::Free => self.k[i].free_at(t),
            Stuck::Bottom => (
                Vec3::new(r.x + v.x * dt, r.y + v.y * dt, wall.z(t) + 0.5),
                Vec3::new(v.x, v.y, wall.u(t)),
            ),
            Stuck::Lid => (
                Vec3::new(r.x + v.x * dt, r.y + v.y * dt, wall.z(t) + lz - 0.5),
                Vec3::new(v.x, v.y, wall.u(t)),
            ),
        }
    }
}
