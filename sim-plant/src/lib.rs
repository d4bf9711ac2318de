//! The simulated plant that stands in for the shaker rig.
//!
//! - [`wall`]: the cell's vertical trajectory as parabolic pieces, the currency between the
//!   shaker model and the MD.
//! - [`cell`]: event-driven molecular dynamics of the vibrated quasi-2D cell.
//! - [`gl`]: the paper's continuous (Ginzburg–Landau) model with multiplicative noise.
//! - [`plant`]: function generator, amplifier, shaker and sensors around the cell.
//! - [`instruments`]: virtual instruments that put the plant behind the rig's byte protocols.
#![warn(missing_docs)]

pub mod cell;
pub mod gl;
pub mod instruments;
pub mod plant;
pub mod wall;
