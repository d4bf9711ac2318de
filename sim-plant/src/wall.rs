//! The cell's vertical trajectory, handed from the shaker model to the MD one parabolic piece
//! at a time.
//!
//! Units are the MD's: lengths in σ, times in √(σ/g), masses in m. Over one piece the bottom
//! plate is at `z0 + v0·t + ½·a·t²` for `t ∈ [0, duration]` (the lid `Lz` above it); the
//! next piece starts where this one ends in position and velocity.

use serde::{Deserialize, Serialize};

/// One parabolic piece of the plate trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WallPiece {
    /// Length of the piece, in √(σ/g). Must be positive and finite.
    pub duration: f64,
    /// Bottom-plate height at the start of the piece, in σ.
    pub z0: f64,
    /// Plate velocity at the start of the piece, in √(gσ).
    pub v0: f64,
    /// Plate acceleration over the piece, in g.
    pub a: f64,
}

impl WallPiece {
    /// A piece of zero length at height `z0` and velocity `v0`: where a plate starts before
    /// its first real piece.
    pub fn at_rest(z0: f64, v0: f64) -> Self {
        WallPiece {
            duration: 0.0,
            z0,
            v0,
            a: 0.0,
        }
    }

    /// Plate height `t` after the start of the piece, in σ.
    pub fn position(&self, t: f64) -> f64 {
        self.z0 + t * (self.v0 + 0.5 * self.a * t)
    }

    /// Plate velocity `t` after the start of the piece, in √(gσ).
    pub fn velocity(&self, t: f64) -> f64 {
        self.v0 + self.a * t
    }
}

/// Momentum the grains gave the plates over an interval (up is positive), in m·√(gσ).
///
/// Divided by the interval it is the mean force of the grains on the cell, their weight
/// included on average.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PlateImpulse {
    /// Vertical impulse on the bottom plate.
    pub bottom: f64,
    /// Vertical impulse on the lid.
    pub lid: f64,
}

impl PlateImpulse {
    /// Total vertical impulse on the cell (bottom plate plus lid).
    pub fn total(&self) -> f64 {
        self.bottom + self.lid
    }
}
