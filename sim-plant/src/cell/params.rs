//! The cell's parameters, in MD units (σ, m, √(σ/g)), with the two named sets.
//!
//! Every field has a unit and a reason for its default. A TOML file may give any subset of
//! the fields; the rest keep the paper-md values (`Parameters::default()`).

use serde::{Deserialize, Serialize};

use super::CellError;

/// The paper-md set (Sec. III of the paper), embedded from `configs/paper-md.toml`.
pub const PAPER_MD_TOML: &str = include_str!("../../../configs/paper-md.toml");
/// The experimental cell (Sec. IV), embedded from `configs/experiment-md.toml`.
pub const EXPERIMENT_TOML: &str = include_str!("../../../configs/experiment-md.toml");

/// Lateral boundary conditions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Boundary {
    /// Periodic in x and y (the paper's simulations).
    Periodic,
    /// Hard side walls at x = 0, Lx and y = 0, Ly that move vertically with the cell (the
    /// experimental cell).
    Walls,
}

/// How the plates move.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DriveKind {
    /// Bi-parabolic waveform (physics.md §2): two parabolas a period, exact contact times.
    Biparabolic,
    /// z_w = A sin ωt: contact times by a safeguarded root solve.
    Sinusoid,
    /// Parabolic pieces supplied by the caller through [`super::Cell::advance_piece`].
    External,
}

/// What [`Parameters::amplitude`] means for the bi-parabolic drive. The paper gives
/// A = 0.064σ and ω but not which property of a sine the bi-parabola shares; the readings
/// differ by up to 57 % in the plate's displacement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AmplitudeConvention {
    /// A is the bi-parabola's peak displacement (physics.md §2). Γ = 32A/T².
    #[default]
    Displacement,
    /// A is the amplitude of the sine with the same peak acceleration Aω²: the bi-parabola's
    /// displacement is Aω²T²/32 = (π²/8) A.
    PeakAcceleration,
    /// A is the amplitude of the sine with the same peak velocity Aω: the bi-parabola's
    /// displacement is AωT/8 = (π/4) A.
    PeakVelocity,
}

/// Coefficients of the frictional inelastic collision rule (physics.md §3). Dimensionless.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contact {
    /// Normal restitution α_n ∈ [0, 1]. Default 0.87 (paper, after Clerc et al.).
    pub alpha_n: f64,
    /// Tangential restitution α_t ∈ [−1, 1] (−1: smooth, +1: perfectly rough). Default 0.87.
    pub alpha_t: f64,
    /// Static friction μ_s ≥ 0: the sticking impulse is used while |J_t| ≤ μ_s |J_n|. Default 0.16.
    pub mu_s: f64,
    /// Dynamic (sliding) friction, 0 ≤ μ_d ≤ μ_s. Default 0.13.
    pub mu_d: f64,
}

impl Default for Contact {
    fn default() -> Self {
        Self {
            alpha_n: 0.87,
            alpha_t: 0.87,
            mu_s: 0.16,
            mu_d: 0.13,
        }
    }
}

/// All parameters of one cell. Units: lengths σ, times √(σ/g), velocities √(gσ), masses m.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Parameters {
    /// Number of grains. Default 5000 (the paper scans 4800…5200 around N0 = 5127).
    pub n: usize,
    /// Box length along x, σ. Default 100 (paper).
    pub lx: f64,
    /// Box length along y, σ. Default 100 (paper).
    pub ly: f64,
    /// Box height (plate to lid), σ. Default 1.8 (paper): below 2σ grains cannot pass over
    /// each other. Must lie in (1, 2).
    pub lz: f64,
    /// Lateral boundaries. Default periodic (paper).
    pub boundary: Boundary,
    /// Plate motion. Default bi-parabolic (paper).
    pub drive: DriveKind,
    /// Drive amplitude A, σ. Default 0.064 (paper).
    pub amplitude: f64,
    /// How `amplitude` is read for the bi-parabolic drive. Default: peak displacement
    /// (physics.md §2). Ignored by the other drives.
    pub amplitude_convention: AmplitudeConvention,
    /// Drive angular frequency ω, √(g/σ). Default 8.56 (paper); T = 2π/ω ≈ 0.734.
    pub omega: f64,
    /// Grain–grain collision coefficients. Default: the paper's.
    pub grain: Contact,
    /// Grain–plate and grain–side-wall coefficients. Default: the same as grain–grain (paper).
    pub wall: Contact,
    /// Relative normal speed below which a grain hitting a plate that presses it sticks to the
    /// plate, √(gσ). Default 1e-4: four orders below the plate speed Aω ≈ 0.55, so the grains
    /// it affects have lost all memory of their bounce; it ends inelastic collapse after
    /// ~70 bounces at α_n = 0.87.
    pub stick_speed: f64,
    /// TC-model time, √(σ/g) (Luding & McNamara 1998): a grain–grain collision within this
    /// time of either grain's previous collision is elastic in the normal direction. This
    /// removes inelastic collapse in clusters (a grain wedged between a plate and a
    /// neighbour), which sticking alone cannot; such a collision also leaves the pair
    /// separating at least at `stick_speed`. Default 1e-6, four orders below the mean
    /// time between collisions (~0.1), so ordinary collisions are untouched.
    pub tc_time: f64,
    /// Slope of imperfect plates towards the cell centre, rad (physics.md §6). Each plate
    /// impulse J_n (and the pressing impulse over a sticking interval) gives the grain a
    /// horizontal impulse θ·J_n towards (Lx/2, Ly/2). Default 0: perfect plates (paper-md).
    pub plate_tilt: f64,
    /// Rms horizontal velocity kick added at each grain–plate collision, √(gσ) (plate
    /// roughness, physics.md §6). Default 0 (paper-md).
    pub roughness_kick: f64,
    /// Absorbing-state threshold on K_n = K/(m A² ω²). Default 1e-6: the fluid sits at
    /// K_n ~ 1e-2…1e-1, and in the absorbing state K decays exponentially (friction at every
    /// plate bounce), so τ depends on this choice only logarithmically (a few periods).
    pub absorbing_threshold: f64,
    /// Coulomb friction on grains at rest on a plate. A stuck grain's slip (its contact
    /// point's horizontal velocity relative to the plate) is removed, as far as μ_d times
    /// the plate's pressing impulse m(g ± a)·Δt over the rest of the press allows, at the
    /// moment it comes to rest (a real grain loses it within ~0.1 T). Off (default): a
    /// resting grain keeps its slip, the collapse limit of physics.md §4.
    pub resting_friction: bool,
    /// Rms velocity component of the random initial state, √(gσ). Default 0.5 (≈ Aω).
    pub initial_speed: f64,
    /// Rms spin component of the random initial state, √(g/σ). Default 1.
    pub initial_spin: f64,
    /// Upper bound on events per grain per unit time; exceeding it is reported as a stall
    /// ([`CellError::Stalled`]) instead of hanging. Default 1e5, three to four orders above
    /// the fluid's rate.
    pub max_event_rate: f64,
}

impl Default for Parameters {
    fn default() -> Self {
        Self {
            n: 5000,
            lx: 100.0,
            ly: 100.0,
            lz: 1.8,
            boundary: Boundary::Periodic,
            drive: DriveKind::Biparabolic,
            amplitude: 0.064,
            amplitude_convention: AmplitudeConvention::Displacement,
            omega: 8.56,
            grain: Contact::default(),
            wall: Contact::default(),
            stick_speed: 1e-4,
            tc_time: 1e-6,
            plate_tilt: 0.0,
            roughness_kick: 0.0,
            absorbing_threshold: 1e-6,
            resting_friction: false,
            initial_speed: 0.5,
            initial_spin: 1.0,
            max_event_rate: 1e5,
        }
    }
}

impl Parameters {
    /// The paper-md set.
    pub fn paper_md() -> Self {
        Self::from_toml(PAPER_MD_TOML).unwrap_or_default()
    }

    /// The experimental cell: N = 400, 33.3σ × 33.3σ, side walls, 70 Hz sinusoid at Γ = 2.2
    /// (σ = 3 mm, so ω = 7.69 √(g/σ) and A = Γ/ω² = 0.0372σ).
    pub fn experiment() -> Self {
        Self::from_toml(EXPERIMENT_TOML).unwrap_or_default()
    }

    /// Parse a TOML document; missing fields keep their paper-md defaults.
    pub fn from_toml(text: &str) -> Result<Self, CellError> {
        let p: Self = toml::from_str(text).map_err(|e| CellError::Config(e.to_string()))?;
        p.validate()?;
        Ok(p)
    }

    /// `paper-md`, `experiment`, or a path to a TOML file.
    pub fn load(name: &str) -> Result<Self, CellError> {
        match name {
            "paper-md" => Self::from_toml(PAPER_MD_TOML),
            "experiment" => Self::from_toml(EXPERIMENT_TOML),
            path => {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| CellError::Config(format!("reading {path}: {e}")))?;
                Self::from_toml(&text).map_err(|e| match e {
                    CellError::Config(m) => CellError::Config(format!("{path}: {m}")),
                    other => other,
                })
            }
        }
    }

    /// Drive period T = 2π/ω, √(σ/g).
    pub fn period(&self) -> f64 {
        std::f64::consts::TAU / self.omega
    }

    /// The plate's peak displacement, σ: `amplitude` read by `amplitude_convention` for the
    /// bi-parabolic drive, `amplitude` itself for the others.
    pub fn plate_amplitude(&self) -> f64 {
        let t = self.period();
        match (self.drive, self.amplitude_convention) {
            (DriveKind::Biparabolic, AmplitudeConvention::PeakAcceleration) => {
                self.amplitude * self.omega * self.omega * t * t / 32.0
            }
            (DriveKind::Biparabolic, AmplitudeConvention::PeakVelocity) => {
                self.amplitude * self.omega * t / 8.0
            }
            _ => self.amplitude,
        }
    }

    /// Dimensionless peak acceleration of the drive: Aω² (sinusoid) or 32A_p/T² (bi-parabolic,
    /// A_p the plate's peak displacement, [`Parameters::plate_amplitude`]).
    pub fn gamma(&self) -> f64 {
        match self.drive {
            DriveKind::Biparabolic => {
                32.0 * self.plate_amplitude() / (self.period() * self.period())
            }
            _ => self.amplitude * self.omega * self.omega,
        }
    }

    /// Energy scale of K_n: m A² ω², m g σ, with the nominal A (the paper's definition,
    /// whatever the amplitude convention).
    pub fn k_scale(&self) -> f64 {
        (self.amplitude * self.omega).powi(2)
    }

    /// Check ranges; says which field is wrong.
    pub fn validate(&self) -> Result<(), CellError> {
        let bad = |what: &str| Err(CellError::Config(what.to_string()));
        let fin = |x: f64| x.is_finite();
        if !(fin(self.lz) && self.lz > 1.0 && self.lz < 2.0) {
            return bad("lz must lie in (1, 2) σ");
        }
        let min_cells = match self.boundary {
            Boundary::Periodic => 4.0,
            Boundary::Walls => 1.0,
        };
        if !(fin(self.lx) && fin(self.ly) && self.lx >= min_cells && self.ly >= min_cells) {
            return bad("lx and ly must be finite and at least 4σ (periodic) or 1σ (walls)");
        }
        if self.lx > 1e6 || self.ly > 1e6 {
            return bad("lx and ly must be below 1e6σ");
        }
        if self.n >= (u32::MAX - 64) as usize {
            return bad("n too large");
        }
        if !(fin(self.amplitude) && self.amplitude >= 0.0 && self.amplitude < 0.5) {
            return bad("amplitude must lie in [0, 0.5) σ");
        }
        if self.plate_amplitude() >= 0.5 {
            return bad("the plate's displacement (amplitude read by amplitude_convention) must be below 0.5 σ");
        }
        if !(fin(self.omega) && self.omega > 0.0) {
            return bad("omega must be positive");
        }
        for (name, c) in [("grain", &self.grain), ("wall", &self.wall)] {
            if !(c.alpha_n >= 0.0 && c.alpha_n <= 1.0) {
                return Err(CellError::Config(format!(
                    "{name}.alpha_n must lie in [0, 1]"
                )));
            }
            if !(c.alpha_t >= -1.0 && c.alpha_t <= 1.0) {
                return Err(CellError::Config(format!(
                    "{name}.alpha_t must lie in [-1, 1]"
                )));
            }
            // A sliding impulse larger than the sticking one would create energy.
            if !(c.mu_s >= 0.0 && c.mu_d >= 0.0 && fin(c.mu_d) && c.mu_d <= c.mu_s) {
                return Err(CellError::Config(format!("{name}: need 0 <= mu_d <= mu_s")));
            }
        }
        for (name, x) in [
            ("stick_speed", self.stick_speed),
            ("tc_time", self.tc_time),
            ("plate_tilt", self.plate_tilt),
            ("roughness_kick", self.roughness_kick),
            ("absorbing_threshold", self.absorbing_threshold),
            ("initial_speed", self.initial_speed),
            ("initial_spin", self.initial_spin),
        ] {
            if !(fin(x) && x >= 0.0) {
                return Err(CellError::Config(format!("{name} must be finite and >= 0")));
            }
        }
        if self.resting_friction && self.drive == DriveKind::External {
            // Its press budget runs to the end of the current piece, which for the plant is
            // one coupling step (≈ T/29), not the press: the rule would mean other physics.
            return bad(
                "resting_friction is not available with the external drive (the plant's cell) yet",
            );
        }
        if self.max_event_rate.is_nan() || self.max_event_rate <= 0.0 {
            return bad("max_event_rate must be positive");
        }
        Ok(())
    }
}
