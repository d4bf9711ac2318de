//! Phase 4, observation: kinetic energies, snapshots, the absorbing-state test, invariants.

use serde::{Deserialize, Serialize};

use super::state::{GrainState, Stuck};
use super::{Boundary, Cell, CellError};

/// Event counts since a cell was built.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    /// Live events processed (all kinds).
    pub events: u64,
    /// Pair events found stale (the partner moved on first) and predicted again.
    pub stale: u64,
    /// Grain–grain collisions.
    pub pair_collisions: u64,
    /// Grain–grain collisions made elastic by the TC rule (within `tc_time` of another).
    pub tc_collisions: u64,
    /// Grain–plate collisions (bottom and lid).
    pub plate_collisions: u64,
    /// Grain–side-wall collisions.
    pub wall_collisions: u64,
    /// Cell-list crossings.
    pub crossings: u64,
    /// Re-predictions at a horizon or after a conservative step.
    pub rechecks: u64,
    /// Grains that stuck to a plate.
    pub sticks: u64,
    /// Releases from sticking.
    pub releases: u64,
}

/// One grain–plate impact, as logged by [`Cell::log_impacts`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlateImpact {
    /// MD time of the impact, √(σ/g).
    pub t: f64,
    /// Incoming relative normal speed, √(gσ).
    pub speed: f64,
    /// Whether the plate was the lid (else the bottom).
    pub lid: bool,
}

impl Counters {
    /// Grain–grain plus grain–plate plus side-wall collisions.
    pub fn collisions(&self) -> u64 {
        self.pair_collisions + self.plate_collisions + self.wall_collisions
    }
}

impl Cell {
    /// Horizontal kinetic energy per grain, K = (1/N) Σ ½ m (v_x² + v_y²), m g σ.
    pub fn horizontal_kinetic_energy(&self) -> f64 {
        let n = self.g.len();
        if n == 0 {
            return 0.0;
        }
        let s: f64 = self.g.k.iter().map(|k| k.v.x * k.v.x + k.v.y * k.v.y).sum();
        0.5 * s / n as f64
    }

    /// K_n = K / (m A² ω²), dimensionless (the paper's normalisation).
    pub fn normalised_kinetic_energy(&self) -> f64 {
        let s = self.params.k_scale();
        if s > 0.0 {
            self.horizontal_kinetic_energy() / s
        } else {
            self.horizontal_kinetic_energy()
        }
    }

    /// Horizontal kinetic energy of each grain, m g σ.
    pub fn grain_horizontal_energies(&self) -> impl Iterator<Item = f64> + '_ {
        self.g
            .k
            .iter()
            .map(|k| 0.5 * (k.v.x * k.v.x + k.v.y * k.v.y))
    }

    /// Total kinetic energy (translation and rotation, all directions), m g σ.
    pub fn total_kinetic_energy(&self) -> f64 {
        (0..self.g.len())
            .map(|i| {
                let (_, v) = self.g.at(i, self.now, &self.wall, self.params.lz);
                super::collision::kinetic_energy(&v, &self.g.w[i])
            })
            .sum()
    }

    /// Grains now within `tol_h` (σ) of height `h` above their bottom contact level and
    /// within `tol_v` (√(gσ)) of vertical velocity `vz`, with horizontal speed below `tol_v`:
    /// at phase 0 with the fixed point's (h, v_z), the grains bouncing in phase.
    pub fn in_phase_count(&self, h: f64, vz: f64, tol_h: f64, tol_v: f64) -> usize {
        let zw = self.wall.z(self.now);
        (0..self.g.len())
            .filter(|&i| {
                let (r, v) = self.g.at(i, self.now, &self.wall, self.params.lz);
                (r.z - zw - 0.5 - h).abs() < tol_h
                    && (v.z - vz).abs() < tol_v
                    && v.x.hypot(v.y) < tol_v
            })
            .count()
    }

    /// Whether K_n is below `params.absorbing_threshold` (see [`super::Parameters`]).
    pub fn is_absorbed(&self) -> bool {
        self.normalised_kinetic_energy() < self.params.absorbing_threshold
    }

    /// Every grain's state now.
    pub fn snapshot(&self) -> Vec<GrainState> {
        (0..self.g.len())
            .map(|i| {
                let (r, v) = self.g.at(i, self.now, &self.wall, self.params.lz);
                let w = self.g.w[i];
                GrainState {
                    r: [r.x, r.y, r.z],
                    v: [v.x, v.y, v.z],
                    w: [w.x, w.y, w.z],
                }
            })
            .collect()
    }

    /// Plate contact state of each grain.
    pub fn stuck_states(&self) -> impl Iterator<Item = Stuck> + '_ {
        self.g.k.iter().map(|k| k.stuck)
    }

    /// Check the invariants for grain `i` against its neighbours: finite, inside the gap
    /// and the box, no overlap beyond 1e-8 σ.
    pub(super) fn check_grain(&self, i: usize) -> Result<(), CellError> {
        const TOL: f64 = 1e-8;
        let t = self.now;
        let lz = self.params.lz;
        let (ri, vi) = self.g.at(i, t, &self.wall, lz);
        if !(ri.iter().chain(vi.iter()).all(|x| x.is_finite())) {
            return Err(CellError::NonFinite { i, t });
        }
        let zw = self.wall.z(t);
        let h = ri.z - zw - 0.5;
        let out = (-h).max(h - (lz - 1.0));
        if out > TOL {
            return Err(CellError::OutOfCell { i, by: out, t });
        }
        if self.params.boundary == Boundary::Walls {
            let out = (0.5 - ri.x)
                .max(ri.x - (self.params.lx - 0.5))
                .max(0.5 - ri.y)
                .max(ri.y - (self.params.ly - 0.5));
            if out > TOL {
                return Err(CellError::OutOfCell { i, by: out, t });
            }
        }
        let c = self.g.cell[i] as usize;
        let (nx, ny) = (self.cells.nx, self.cells.ny);
        let (cx, cy) = (c % nx, c / nx);
        let mut err = None;
        for dy in -1isize..=1 {
            for dx in -1isize..=1 {
                let (ccx, ccy) = (cx as isize + dx, cy as isize + dy);
                let inside = ccx >= 0 && ccy >= 0 && ccx < nx as isize && ccy < ny as isize;
                if !inside && !self.periodic {
                    continue;
                }
                let cc = ccy.rem_euclid(ny as isize) as usize * nx
                    + ccx.rem_euclid(nx as isize) as usize;
                self.cells.for_each_in(cc, |j| {
                    let j = j as usize;
                    if j == i || err.is_some() {
                        return;
                    }
                    let (rj, _) = self.g.at(j, t, &self.wall, lz);
                    let d = self.min_image(rj - ri).norm();
                    if d < 1.0 - TOL {
                        err = Some(CellError::Overlap {
                            i,
                            j,
                            overlap: 1.0 - d,
                            t,
                        });
                    }
                });
            }
        }
        err.map_or(Ok(()), Err)
    }

    /// Check every grain (O(N)): no overlap, inside the cell, finite, and the cell list
    /// consistent with the positions.
    pub fn check_invariants(&self) -> Result<(), CellError> {
        for i in 0..self.g.len() {
            self.check_grain(i)?;
            let (r, _) = self.g.at(i, self.now, &self.wall, self.params.lz);
            let c = self.g.cell[i] as usize;
            let (cx, cy) = (c % self.cells.nx, c / self.cells.nx);
            let tol = 1e-7;
            let okx = r.x >= cx as f64 * self.cells.wx - tol
                && r.x <= (cx + 1) as f64 * self.cells.wx + tol;
            let oky = r.y >= cy as f64 * self.cells.wy - tol
                && r.y <= (cy + 1) as f64 * self.cells.wy + tol;
            if !(okx && oky) {
                return Err(CellError::OutOfCell {
                    i,
                    by: f64::NAN,
                    t: self.now,
                });
            }
        }
        Ok(())
    }
}
