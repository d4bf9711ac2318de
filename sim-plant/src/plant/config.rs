//! The plant's configuration: a `[plant]` table of a TOML document.
//!
//! The daemon embeds the same table in its own config, so [`PlantConfig::from_toml_str`]
//! reads the `plant` table of a document and ignores the document's other tables, while
//! every table inside `[plant]` rejects unknown fields. The embedded default is
//! `configs/sim.toml` ([`PlantConfig::embedded_default`]); its comments give the source of
//! every number and the calibration.

use super::accelerometer::AccelerometerParams;
use super::amplifier::{AmplifierMode, AmplifierParams};
use super::camera::CameraParams;
use super::daq::DaqParams;
use super::generator::GeneratorParams;
use super::shaker::ShakerParams;
use super::PlantError;
use serde::{Deserialize, Serialize};

/// The embedded default configuration document (`configs/sim.toml`).
pub const EMBEDDED_DEFAULT: &str = include_str!("../../../configs/sim.toml");

/// Where `configs/sim.toml`'s quick-start run (its `[run]` length and camera video) begins.
pub const QUICK_START_MARK: &str = "# ---- The quick start's run";

/// The embedded default without its quick-start run: the plant and the daemon's defaults,
/// for runs that bring their own length and protocol (campaigns, tests).
pub fn embedded_without_quick_start() -> &'static str {
    match EMBEDDED_DEFAULT.find(QUICK_START_MARK) {
        Some(cut) => &EMBEDDED_DEFAULT[..cut],
        None => EMBEDDED_DEFAULT,
    }
}

/// How the plant's clock relates to the wall clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Pacing {
    /// As fast as the host allows; deterministic for a seed.
    Virtual,
    /// A batch is not delivered before its last frame's time has passed on the wall clock
    /// (counted from the first read).
    WallClock,
}

/// What the shaker carries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum LoadConfig {
    /// Nothing: the shaker alone.
    Empty,
    /// A rigid mass bolted to the table.
    RigidMass {
        /// The added mass, in kg.
        mass_kg: f64,
    },
    /// The MD cell ([`crate::cell`]): its parameters in MD units. The drive fields are
    /// overridden: the plates follow the shaker (`drive = "external"`), and `omega` is set
    /// from the generator frequency (it only scales the MD's own K_n).
    Md {
        /// The cell's parameters (a partial table keeps the paper-md defaults).
        md: crate::cell::Parameters,
    },
}

/// The cell: the grain scale (MD units) and what moves with the plates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellConfig {
    /// Grain diameter σ, in m.
    pub sigma_m: f64,
    /// Grain mass m, in kg.
    pub grain_mass_kg: f64,
    /// Gravitational acceleration, in m/s².
    pub g_m_per_s2: f64,
    /// The load on the table.
    pub load: LoadConfig,
}

/// How ground truth is classified.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthParams {
    /// A cycle whose normalised horizontal kinetic energy `K/(m(Aω)²)` is below this is
    /// labelled absorbing (the paper's `K_c = 2·K_int ≈ 0.15` at Γ ≈ 2.2–2.3).
    pub absorbing_below_kn: f64,
    /// Per-cycle records kept until drained; older ones are dropped (and counted).
    pub max_buffered_cycles: usize,
}

/// Faults to inject, each at a plant time in s (`None`: never).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantFaults {
    /// From this time on the sample source fails with a `Disconnected` error (frames
    /// before it are still delivered).
    pub sensor_disconnect_at_s: Option<f64>,
    /// From this time on the accelerometer channel repeats its last value (a flat signal
    /// while driving).
    pub sensor_flat_at_s: Option<f64>,
    /// From this time on the amplifier is dead: commands are accepted, the cell stops.
    pub drive_ignored_at_s: Option<f64>,
    /// The sample reader panics when asked for a batch starting at or after this time (a
    /// bug in a driver): what the daemon does on a panic on its control path.
    pub reader_panic_at_s: Option<f64>,
}

/// The whole plant configuration (the `[plant]` table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// DAQ sample periods per coupling step (the step is `samples_per_step / sample_rate`).
    pub samples_per_step: u32,
    /// Virtual time or wall-clock pacing.
    pub pacing: Pacing,
    /// Drive amplitude at start, in volts peak at the amplifier input.
    pub initial_amplitude_v: f64,
    /// Function generator.
    pub generator: GeneratorParams,
    /// Power amplifier.
    pub amplifier: AmplifierParams,
    /// Shaker (moving mass includes the empty cell).
    pub shaker: ShakerParams,
    /// Accelerometer.
    pub accelerometer: AccelerometerParams,
    /// DAQ.
    pub daq: DaqParams,
    /// Camera.
    pub camera: CameraParams,
    /// Cell and load.
    pub cell: CellConfig,
    /// Ground-truth classification.
    pub truth: TruthParams,
    /// Fault injection (all off by default).
    #[serde(default)]
    pub faults: PlantFaults,
}

#[derive(Deserialize)]
struct Document {
    plant: Option<toml::Value>,
}

impl PlantConfig {
    /// Read the `[plant]` table of a TOML document (other tables are ignored) and validate it.
    pub fn from_toml_str(text: &str) -> Result<Self, PlantError> {
        let doc: Document =
            toml::from_str(text).map_err(|e| PlantError::Parse(e.message().to_string()))?;
        let table = doc.plant.ok_or(PlantError::Config {
            field: "plant".into(),
            reason: "no [plant] table in the document".into(),
        })?;
        let cfg: PlantConfig = table
            .try_into()
            .map_err(|e: toml::de::Error| PlantError::Parse(format!("[plant]: {}", e.message())))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The embedded default (`configs/sim.toml`).
    pub fn embedded_default() -> Result<Self, PlantError> {
        Self::from_toml_str(EMBEDDED_DEFAULT)
    }

    /// The coupling step, in s.
    pub fn step_s(&self) -> f64 {
        f64::from(self.samples_per_step) / self.daq.sample_rate_hz
    }

    /// Check every value; the error names the first bad field.
    pub fn validate(&self) -> Result<(), PlantError> {
        fn bad(field: &str, reason: &str) -> PlantError {
            PlantError::Config {
                field: field.to_string(),
                reason: reason.to_string(),
            }
        }
        fn pos(v: f64, field: &str) -> Result<(), PlantError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(field, "must be positive and finite"))
            }
        }
        fn nonneg(v: f64, field: &str) -> Result<(), PlantError> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(bad(field, "must be non-negative and finite"))
            }
        }
        if self.samples_per_step == 0 {
            return Err(bad("samples_per_step", "must be at least 1"));
        }
        nonneg(self.initial_amplitude_v, "initial_amplitude_v")?;
        let g = &self.generator;
        pos(g.frequency_hz, "generator.frequency_hz")?;
        nonneg(g.output_impedance_ohm, "generator.output_impedance_ohm")?;
        pos(g.max_programmed_v, "generator.max_programmed_v")?;
        nonneg(g.sync_high_v, "generator.sync_high_v")?;
        let a = &self.amplifier;
        nonneg(a.voltage_gain, "amplifier.voltage_gain")?;
        nonneg(a.power_gain_w_per_v2, "amplifier.power_gain_w_per_v2")?;
        pos(a.detector_time_s, "amplifier.detector_time_s")?;
        pos(a.regulation_time_s, "amplifier.regulation_time_s")?;
        pos(a.max_gain, "amplifier.max_gain")?;
        pos(a.max_output_v, "amplifier.max_output_v")?;
        pos(a.input_impedance_ohm, "amplifier.input_impedance_ohm")?;
        nonneg(a.monitor_v_per_v, "amplifier.monitor_v_per_v")?;
        if a.mode == AmplifierMode::ConstantPower && a.power_gain_w_per_v2 <= 0.0 {
            return Err(bad(
                "amplifier.power_gain_w_per_v2",
                "must be positive in constant-power mode",
            ));
        }
        self.shaker
            .check()
            .map_err(|f| bad(&format!("shaker.{f}"), "must be positive and finite"))?;
        pos(
            self.accelerometer.sensitivity_v_per_g,
            "accelerometer.sensitivity_v_per_g",
        )?;
        nonneg(self.accelerometer.noise_g_rms, "accelerometer.noise_g_rms")?;
        let d = &self.daq;
        pos(d.sample_rate_hz, "daq.sample_rate_hz")?;
        pos(d.range_v, "daq.range_v")?;
        if !(1..=24).contains(&d.bits) {
            return Err(bad("daq.bits", "must be in 1..=24"));
        }
        pos(d.antialias_cutoff_hz, "daq.antialias_cutoff_hz")?;
        if d.batch_frames == 0 {
            return Err(bad("daq.batch_frames", "must be at least 1"));
        }
        let period = 1.0 / g.frequency_hz;
        if self.step_s() > period / 8.0 {
            return Err(bad(
                "samples_per_step",
                "the coupling step must be at most an eighth of the drive period",
            ));
        }
        nonneg(self.camera.position_noise_m, "camera.position_noise_m")?;
        let c = &self.cell;
        pos(c.sigma_m, "cell.sigma_m")?;
        pos(c.grain_mass_kg, "cell.grain_mass_kg")?;
        pos(c.g_m_per_s2, "cell.g_m_per_s2")?;
        if let LoadConfig::RigidMass { mass_kg } = c.load {
            nonneg(mass_kg, "cell.load.mass_kg")?;
        }
        nonneg(self.truth.absorbing_below_kn, "truth.absorbing_below_kn")?;
        for (v, f) in [
            (
                self.faults.sensor_disconnect_at_s,
                "faults.sensor_disconnect_at_s",
            ),
            (self.faults.sensor_flat_at_s, "faults.sensor_flat_at_s"),
            (self.faults.drive_ignored_at_s, "faults.drive_ignored_at_s"),
            (self.faults.reader_panic_at_s, "faults.reader_panic_at_s"),
        ] {
            if let Some(t) = v {
                nonneg(t, f)?;
            }
        }
        Ok(())
    }
}
