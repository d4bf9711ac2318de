//! Grain state in flat arrays, each grain at its own last-update time (lazy advance).

use super::math::Vec3;
use super::wall_motion::WallMotion;

/// Contact state of a grain with the plates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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

/// All grains, structure of arrays.
#[derive(Debug, Clone)]
pub(crate) struct Grains {
    /// Time of each grain's stored state, √(σ/g).
    pub t: Vec<f64>,
    pub r: Vec<Vec3>,
    pub v: Vec<Vec3>,
    pub w: Vec<Vec3>,
    pub stuck: Vec<Stuck>,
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
            t: Vec::with_capacity(n),
            r: Vec::with_capacity(n),
            v: Vec::with_capacity(n),
            w: Vec::with_capacity(n),
            stuck: Vec::with_capacity(n),
            cell: Vec::with_capacity(n),
            traj_ver: Vec::with_capacity(n),
            stuck_impulse: Vec::with_capacity(n),
        }
    }

    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Position and velocity of grain `i` at time `t` without changing the stored state.
    #[inline(always)]
    pub fn at(&self, i: usize, t: f64, wall: &WallMotion, lz: f64) -> (Vec3, Vec3) {
        let dt = t - self.t[i];
        let r = self.r[i];
        let v = self.v[i];
        match self.stuck[i] {
            Stuck::Free => (
                Vec3::new(r.x + v.x * dt, r.y + v.y * dt, r.z + dt * (v.z - 0.5 * dt)),
                Vec3::new(v.x, v.y, v.z - dt),
            ),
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
