//! The two-way coupling between the shaker and the cell.
//!
//! # The coupling step
//! The plant advances in fixed steps of `h` (an integer number of DAQ sample periods, 0.49 ms
//! by default: 29.3 steps per 70 Hz period). In step `n`:
//!
//! 1. the shaker integrator ([`super::shaker`]) finds the constant acceleration `a_n` that
//!    balances momentum over the step on the parabola from `(x_n, v_n)`, with the load force
//!    `F_n = J_{n−1}/h`;
//! 2. that parabola, converted to MD units ([`MdUnits`]), is the [`WallPiece`] the cell
//!    advances over (split, without changing it, where a camera frame falls inside the step);
//! 3. the impulse `J_n` the grains gave the plates over the piece becomes `F_{n+1}`.
//!
//! So the plates in the MD and the shaker's table move on *the same* trajectory (continuous in
//! position and velocity) and every unit of momentum the grains exchange with the plates
//! reaches the shaker, exactly, one step late. The lag (h = 0.49 ms, 12.3° of the 70 Hz drive)
//! is the price of an explicit coupling with an MD that cannot be rewound; it turns a little
//! of the grains' coherent reaction from inertia into damping, by `1 − cos(ωh) ≈ 2.3 %` of
//! itself at the default step.
//!
//! The parabolic step is second order: at `n` steps per drive period the shaker's steady
//! response is `(ωh)²/12 = π²/(3n²)` smaller than the continuous lumped model's (0.38 % at the
//! default 29.3 steps per period), the same for every load, so Γ per volt is that much lower.

use crate::cell::Counters;
use crate::wall::{PlateImpulse, WallPiece};

/// Boxed error returned by a [`CellLoad`].
pub type LoadError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// What the shaker carries: anything that moves with a plate trajectory and pushes back.
///
/// Units are the MD's (σ, grain mass m, √(σ/g)); [`MdUnits`] converts.
pub trait CellLoad {
    /// Follow the plates over `piece` and return the momentum the load gave the plates.
    fn advance(&mut self, piece: &WallPiece) -> Result<PlateImpulse, LoadError>;

    /// Number of grains (0 for loads without grains).
    fn grains(&self) -> usize {
        0
    }

    /// Horizontal kinetic energy per grain, in m·g·σ (0 without grains).
    fn horizontal_kinetic_energy(&self) -> f64 {
        0.0
    }

    /// Overwrite `out` with the grain centres `[x, y, z]`, in σ (empty without grains).
    fn positions(&self, out: &mut Vec<[f64; 3]>) {
        out.clear();
    }

    /// Where the load believes the bottom plate is now: `(z, v)` in σ and √(gσ), if it
    /// tracks it (for checking that the load and the shaker agree).
    fn plate(&self) -> Option<(f64, f64)> {
        None
    }

    /// The MD's event counts since the load was built, for an event-driven load (cost
    /// diagnostics: events per grain and period in each state).
    fn md_counters(&self) -> Option<Counters> {
        None
    }
}

impl<T: CellLoad + ?Sized> CellLoad for Box<T> {
    fn advance(&mut self, piece: &WallPiece) -> Result<PlateImpulse, LoadError> {
        T::advance(self, piece)
    }
    fn grains(&self) -> usize {
        T::grains(self)
    }
    fn horizontal_kinetic_energy(&self) -> f64 {
        T::horizontal_kinetic_energy(self)
    }
    fn positions(&self, out: &mut Vec<[f64; 3]>) {
        T::positions(self, out)
    }
    fn plate(&self) -> Option<(f64, f64)> {
        T::plate(self)
    }
    fn md_counters(&self) -> Option<Counters> {
        T::md_counters(self)
    }
}

/// An empty cell: the shaker alone.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EmptyCell;

impl CellLoad for EmptyCell {
    fn advance(&mut self, _piece: &WallPiece) -> Result<PlateImpulse, LoadError> {
        Ok(PlateImpulse::default())
    }
}

/// A mass bolted to the table: it follows the trajectory exactly and pushes back with its
/// weight and inertia, `J = −m·(a + g)·Δt` (in MD units `−mass·(a + 1)·duration`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidMass {
    /// The mass, in grain masses m.
    pub mass: f64,
}

impl CellLoad for RigidMass {
    fn advance(&mut self, piece: &WallPiece) -> Result<PlateImpulse, LoadError> {
        Ok(PlateImpulse {
            bottom: -self.mass * (piece.a + 1.0) * piece.duration,
            lid: 0.0,
        })
    }
}

/// The MD's units expressed in SI: the grain diameter σ, the grain mass m and g.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MdUnits {
    /// Grain diameter σ, in m.
    pub sigma_m: f64,
    /// Grain mass m, in kg.
    pub grain_mass_kg: f64,
    /// Gravitational acceleration g, in m/s².
    pub g_m_per_s2: f64,
}

impl MdUnits {
    /// The time unit √(σ/g), in s.
    pub fn time_s(&self) -> f64 {
        (self.sigma_m / self.g_m_per_s2).sqrt()
    }

    /// The velocity unit √(gσ), in m/s.
    pub fn velocity_m_per_s(&self) -> f64 {
        (self.sigma_m * self.g_m_per_s2).sqrt()
    }

    /// The impulse unit m·√(gσ), in N·s.
    pub fn impulse_n_s(&self) -> f64 {
        self.grain_mass_kg * self.velocity_m_per_s()
    }

    /// The energy unit m·g·σ, in J.
    pub fn energy_j(&self) -> f64 {
        self.grain_mass_kg * self.g_m_per_s2 * self.sigma_m
    }

    /// The wall piece, in MD units, of a parabola given in SI: duration `h_s` (s), start
    /// position `x0_m` (m), start velocity `v0` (m/s), acceleration `a` (m/s²).
    pub fn piece(&self, h_s: f64, x0_m: f64, v0: f64, a: f64) -> WallPiece {
        WallPiece {
            duration: h_s / self.time_s(),
            z0: x0_m / self.sigma_m,
            v0: v0 / self.velocity_m_per_s(),
            a: a / self.g_m_per_s2,
        }
    }
}
