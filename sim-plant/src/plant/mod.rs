//! Function generator, amplifier, shaker and sensors around the cell: the simulated rig.
//!
//! - [`generator`]: the sine source, its amplitude updates and output-load setting.
//! - [`amplifier`]: voltage mode and constant-RMS-power mode.
//! - [`shaker`]: the lumped voice-coil shaker and its parabola-exact step.
//! - [`coupling`]: the [`CellLoad`] trait the shaker drives, test loads, MD units.
//! - [`accelerometer`]: the sensor on the cell base.
//! - [`daq`]: anti-alias filters, sampling, quantisation.
//! - [`camera`]: frames of grain positions on trigger pulses.
//! - [`config`]: the `[plant]` TOML table.
//! - [`rig`]: the [`Plant`] that ties them and implements the `drivers` traits.
//! - [`stages`]: fluid and absorbing stages from ground truth, and the Γ drop.
//!
//! # Which coupling makes the drop
//! The Γ drop at a transition comes from the synchronized grains' inertial load: they hit
//! lid and base together every period and react on the table like an added mass (≈ 0.29 kg
//! against ≈ 0.16 kg for the fluid, on 2 kg). It is the same in voltage and
//! constant-power mode. The grains' extra dissipation (0.11 → 0.14 W of ≈ 14 W electrical)
//! moves Γ by only ≈ 0.1 % at constant power: the paper's power-coupling picture is not
//! what this plant reproduces. The budget is in `sim-plant/REPRODUCTION.md`, Sec. 5.
//!
//! # Using the plant (the daemon's side)
//! ```no_run
//! use drivers::{DriveOutput, SampleBatch, SampleSource};
//! use sim_plant::plant::{Plant, PlantConfig};
//! # fn main() -> Result<(), sim_plant::plant::PlantError> {
//! // A document with a `[plant]` table (other tables are ignored), or the embedded default.
//! let cfg = PlantConfig::embedded_default()?;
//! let shared = Plant::from_config(&cfg, 42)?.into_shared();
//! let (mut drive, mut samples, _trigger) = (shared.drive(), shared.samples(), shared.trigger());
//! let mut batch = SampleBatch::default();
//! samples.read_batch(&mut batch)?; // runs the plant in virtual time
//! drive.set_amplitude(3.6)?; // volts peak at the amplifier input
//! let truth = shared.lock().latest_truth(); // Γ, K, powers of the last drive period
//! # let _ = truth; Ok(()) }
//! ```
//! `Plant` itself implements the three traits too, for a single owner. Faults are set in
//! `[plant.faults]` or at run time through [`Plant::faults_mut`].

pub mod accelerometer;
pub mod amplifier;
pub mod camera;
pub mod config;
pub mod coupling;
pub mod daq;
pub mod generator;
mod md_load;
pub mod rig;
pub mod shaker;
pub mod stages;

pub use config::{PlantConfig, PlantFaults};
pub use coupling::{CellLoad, EmptyCell, LoadError, MdUnits, RigidMass};
pub use rig::{CellState, GroundTruth, Plant, PlantDrive, PlantSamples, PlantTrigger, SharedPlant};

use drivers::ErrorKind;

/// Everything that can go wrong in the plant.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlantError {
    /// The configuration is not valid TOML or does not match the schema.
    #[error("plant config: {0}")]
    Parse(String),
    /// A configuration value is out of range.
    #[error("plant config: `{field}` {reason}")]
    Config {
        /// The offending field, dotted from `[plant]`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A command's argument is out of range.
    #[error("plant: invalid argument: {0}")]
    InvalidArgument(String),
    /// The sensor is disconnected (fault injection).
    #[error("plant: sensor disconnected at t = {at_s} s")]
    Disconnected {
        /// Plant time of the disconnection, in s.
        at_s: f64,
    },
    /// The cell load failed.
    #[error("plant: cell load failed at t = {time_s} s: {source}")]
    Load {
        /// Plant time of the failing piece's start, in s.
        time_s: f64,
        /// The load's error.
        source: LoadError,
    },
    /// An earlier error stopped the plant.
    #[error("plant stopped by an earlier error: {0}")]
    Failed(String),
}

impl drivers::Error for PlantError {
    fn kind(&self) -> ErrorKind {
        match self {
            PlantError::InvalidArgument(_) => ErrorKind::InvalidArgument,
            PlantError::Disconnected { .. } => ErrorKind::Disconnected,
            _ => ErrorKind::Other,
        }
    }
}
