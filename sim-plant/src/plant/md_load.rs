//! The MD cell as the shaker's load.
//!
//! [`Cell`] built with [`Cell::new_external`] follows the shaker's wall pieces exactly
//! (`advance_piece`) and returns the grains' impulse on the plates (side walls counted with
//! the bottom plate: base and walls are one rigid body).

use super::coupling::{CellLoad, LoadError};
use crate::cell::{Cell, Counters};
use crate::wall::{PlateImpulse, WallPiece};

impl CellLoad for Cell {
    fn advance(&mut self, piece: &WallPiece) -> Result<PlateImpulse, LoadError> {
        self.advance_piece(piece)
            .map_err(|e| Box::new(e) as LoadError)
    }

    fn grains(&self) -> usize {
        self.len()
    }

    fn horizontal_kinetic_energy(&self) -> f64 {
        Cell::horizontal_kinetic_energy(self)
    }

    fn positions(&self, out: &mut Vec<[f64; 3]>) {
        out.clear();
        out.extend(Cell::positions(self));
    }

    fn plate(&self) -> Option<(f64, f64)> {
        Some((self.plate_position(), self.plate_velocity()))
    }

    fn md_counters(&self) -> Option<Counters> {
        Some(*self.counters())
    }
}
