//! The plant: generator → amplifier → shaker ⇄ cell, with the sensors, as one device.
//!
//! [`Plant`] implements the three device traits of the `drivers` crate itself
//! ([`DriveOutput`], [`SampleSource`], [`TriggerOutput`]); [`Plant::into_shared`] splits it
//! into three handles that share one plant, for a daemon that owns them separately.
//!
//! # One coupling step (`h = samples_per_step / sample_rate`)
//! 1. Faults whose time has come take effect.
//! 2. The shaker advances on one parabola with the amplifier output `G·V_gen(t)` and the
//!    load force of the previous step ([`super::coupling`]).
//! 3. The cell follows that parabola; the piece is split at camera pulses, where a frame is
//!    taken at the exact pulse time. The grains' impulse becomes the next load force.
//! 4. The DAQ emits its `samples_per_step` frames (accelerometer, phase reference) at exact
//!    times `k / sample_rate`.
//! 5. Ground truth accumulates; each completed drive period yields a [`GroundTruth`].
//! 6. The amplifier's detectors and power loop update; a pending generator amplitude
//!    becomes current once its zero crossing has passed.
//!
//! Before phase 1, a drive amplitude posted through a [`PlantDrive`] while another thread
//! held the plant (a paced run's source thread, stepping the MD through a batch) is
//! programmed into the generator (the plant's drive mailbox).

use super::accelerometer::Accelerometer;
use super::amplifier::Amplifier;
use super::camera::{take_frame, Frame};
use super::config::{LoadConfig, Pacing, PlantConfig, PlantFaults};
use super::coupling::{CellLoad, EmptyCell, MdUnits, RigidMass};
use super::daq::{AntiAliasFilter, DaqParams, ReferenceSource};
use super::generator::Generator;
use super::shaker::{Shaker, ShakerState, StepOutcome};
use super::PlantError;
use drivers::{
    ChannelInfo, DriveOutput, FiredTrigger, SampleBatch, SampleSource, StreamInfo, TriggerOutput,
    TriggerPattern,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;
use std::f64::consts::TAU;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};
use std::time::{Duration, Instant};

/// The grains' state over one drive period, from the ground-truth K.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum CellState {
    /// No grains in the cell.
    NoGrains,
    /// Fluidized: `K/(m(Aω)²)` at or above the threshold.
    Fluid,
    /// (Quasi-)absorbing: below the threshold.
    Absorbing,
}

/// What really happened over one drive period (simulation only).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct GroundTruth {
    /// Drive period number (period `k` spans `[k·T, (k+1)·T)`).
    pub cycle: u64,
    /// End of the period, in s.
    pub end_time_s: f64,
    /// True Γ: amplitude of the fundamental of the table acceleration over the period, / g.
    pub gamma: f64,
    /// Phase of that fundamental against the generator's sine, in rad
    /// (`a ≈ Γg·sin(ωt + φ)`).
    pub acceleration_phase_rad: f64,
    /// Drive amplitude at the amplifier input at the period's end, in volts peak.
    pub drive_amplitude_v: f64,
    /// Amplifier internal gain at the period's end, in V/V.
    pub amplifier_gain: f64,
    /// Mean electrical power from the amplifier, in W.
    pub electrical_power_w: f64,
    /// Mean mechanical power from the table into the grains, `−⟨F_load·ẋ⟩`, in W.
    pub power_into_grains_w: f64,
    /// Mean force of the grains on the table over the period (≈ −their weight), in N.
    pub grain_force_mean_n: f64,
    /// The grains' reaction at the drive frequency as an added mass, `−Re(F₁/a₁)`, in kg
    /// (a rigidly attached mass m gives m; the fluid gives little).
    pub grain_added_mass_kg: f64,
    /// The same as a viscous damping on the table, `ω·Im(F₁/a₁)`, in N·s/m.
    pub grain_damping_n_s_per_m: f64,
    /// Horizontal kinetic energy per grain at the period's end, in J.
    pub kinetic_energy_j: f64,
    /// The same normalised by `m(Aω)²` with the period's true `A = Γg/ω²`.
    pub kinetic_energy_normalised: f64,
    /// Classification by [`super::config::TruthParams::absorbing_below_kn`].
    pub state: CellState,
}

#[derive(Debug, Clone, Default)]
struct CycleAccumulator {
    lock_in_re: f64,
    lock_in_im: f64,
    force_re: f64,
    force_im: f64,
    force_j: f64,
    electrical_j: f64,
    grains_j: f64,
    duration_s: f64,
}

/// The simulated rig as one device.
pub struct Plant {
    cfg: PlantConfig,
    units: MdUnits,
    generator: Generator,
    amplifier: Amplifier,
    shaker: Shaker,
    load: Box<dyn CellLoad + Send>,
    accelerometer: Accelerometer,
    daq: DaqParams,
    aa_accel: AntiAliasFilter,
    aa_ref: AntiAliasFilter,
    h: f64,
    step_index: u64,
    load_force_n: f64,
    step_force_n: f64,
    rng: ChaCha8Rng,
    stream: StreamInfo,
    buffer: VecDeque<f32>,
    delivered_index: u64,
    flat_value: Option<f32>,
    trigger: Option<(TriggerPattern, u32)>,
    fired: Vec<FiredTrigger>,
    frames: VecDeque<Frame>,
    frames_dropped: u64,
    cycle: CycleAccumulator,
    cycle_index: u64,
    truth: VecDeque<GroundTruth>,
    truth_dropped: u64,
    latest: Option<GroundTruth>,
    last_step: StepOutcome,
    positions: Vec<[f64; 3]>,
    pace_start: Option<Instant>,
    failed: Option<String>,
    rotations: Rotations,
    /// Drive amplitudes posted by [`PlantDrive`] handles, taken at each step's start.
    posted: Arc<DriveMailbox>,
}

/// A single-slot mailbox for the generator's programmed amplitude (volts peak of the
/// instrument), lock-free: a [`PlantDrive`] posts into it without waiting on the plant's
/// lock, the plant takes it when it next holds its state (at the start of a coupling step,
/// or when a [`SharedPlant`] handle locks it). A newer amplitude replaces one not yet taken,
/// as a second programming at the same plant time would have replaced the first.
#[derive(Debug)]
pub(crate) struct DriveMailbox(AtomicU64);

impl DriveMailbox {
    /// The empty slot: a NaN, which no checked amplitude is.
    const EMPTY: u64 = u64::MAX;

    fn new() -> DriveMailbox {
        DriveMailbox(AtomicU64::new(Self::EMPTY))
    }

    /// Post a checked programmed amplitude.
    fn post(&self, programmed_v: f64) {
        self.0.store(programmed_v.to_bits(), Ordering::Release);
    }

    /// The amplitude posted since the last take, if any.
    fn take(&self) -> Option<f64> {
        match self.0.swap(Self::EMPTY, Ordering::Acquire) {
            Self::EMPTY => None,
            bits => Some(f64::from_bits(bits)),
        }
    }
}

/// `(cos, sin)` of the drive phase advances the step needs, fixed by `h`, the DAQ rate and
/// the frequency: so that a step with a steady sine evaluates one `sin_cos` instead of one
/// `sin` per voltage sample.
#[derive(Debug, Clone)]
struct Rotations {
    /// ω·h/2 and ω·h.
    half_step: (f64, f64),
    step: (f64, f64),
    /// ω·(j + ½)/f_s for the DAQ frames j of a step (the reference is sampled mid-frame).
    frames: Vec<(f64, f64)>,
}

impl Rotations {
    fn new(cfg: &PlantConfig) -> Rotations {
        let w = TAU * cfg.generator.frequency_hz;
        let h = cfg.step_s();
        let dt = 1.0 / cfg.daq.sample_rate_hz;
        let cs = |x: f64| {
            let (s, c) = x.sin_cos();
            (c, s)
        };
        Rotations {
            half_step: cs(0.5 * w * h),
            step: cs(w * h),
            frames: (0..cfg.samples_per_step)
                .map(|j| cs(w * (f64::from(j) + 0.5) * dt))
                .collect(),
        }
    }
}

/// The drive over one coupling step when it is a steady sine: generator amplitude constant
/// over the step, amplifier linear (not clipping).
#[derive(Debug, Clone, Copy)]
struct SteadySine {
    /// Amplitude at the amplifier input, V peak.
    input_v: f64,
    /// Amplitude at the amplifier output, V peak.
    output_v: f64,
    /// Sine and cosine of the phase at the step start.
    sin0: f64,
    cos0: f64,
}

impl SteadySine {
    /// `sin(phase + δ)` for a rotation `(cos δ, sin δ)`.
    fn sin_after(&self, (c, s): (f64, f64)) -> f64 {
        self.sin0 * c + self.cos0 * s
    }

    /// `cos(phase + δ)` for a rotation `(cos δ, sin δ)`.
    fn cos_after(&self, (c, s): (f64, f64)) -> f64 {
        self.cos0 * c - self.sin0 * s
    }
}

impl std::fmt::Debug for Plant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Plant")
            .field("time_s", &self.time_s())
            .field("shaker", &self.shaker.state())
            .field("grains", &self.load.grains())
            .finish_non_exhaustive()
    }
}

impl Plant {
    /// Build the plant of `cfg` with the load it names; `seed` fixes every random draw.
    pub fn from_config(cfg: &PlantConfig, seed: u64) -> Result<Plant, PlantError> {
        cfg.validate()?;
        let units = units_of(cfg);
        let load: Box<dyn CellLoad + Send> =
            match &cfg.cell.load {
                LoadConfig::Empty => Box::new(EmptyCell),
                LoadConfig::RigidMass { mass_kg } => Box::new(RigidMass {
                    mass: mass_kg / units.grain_mass_kg,
                }),
                LoadConfig::Md { md } => {
                    let mut params = md.clone();
                    params.omega = TAU * cfg.generator.frequency_hz * units.time_s();
                    // The cell gets its own stream, decorrelated from the sensors'.
                    let cell_seed = seed ^ 0x9e37_79b9_7f4a_7c15;
                    let cell = crate::cell::Cell::new_external(params, cell_seed, 0.0, 0.0)
                        .map_err(|e| PlantError::Config {
                            field: "cell.load.md".into(),
                            reason: e.to_string(),
                        })?;
                    Box::new(cell)
                }
            };
        Self::with_load(cfg, seed, load)
    }

    /// Build the plant of `cfg` around a load of the caller's (the config's `cell.load` is
    /// ignored; `cell.sigma_m`, `cell.grain_mass_kg` give the load's units).
    pub fn with_load(
        cfg: &PlantConfig,
        seed: u64,
        load: Box<dyn CellLoad + Send>,
    ) -> Result<Plant, PlantError> {
        cfg.validate()?;
        let units = units_of(cfg);
        let mut generator = Generator::new(cfg.generator, cfg.amplifier.input_impedance_ohm);
        let programmed = cfg.initial_amplitude_v / generator.real_per_programmed();
        if programmed > cfg.generator.max_programmed_v {
            return Err(PlantError::Config {
                field: "initial_amplitude_v".into(),
                reason: format!(
                    "{} V needs {programmed} V programmed, above generator.max_programmed_v",
                    cfg.initial_amplitude_v
                ),
            });
        }
        generator.program(programmed, 0.0);
        let dt = 1.0 / cfg.daq.sample_rate_hz;
        let stream = StreamInfo {
            sample_rate_hz: cfg.daq.sample_rate_hz,
            channels: ChannelInfo::accel_and_reference(),
        };
        Ok(Plant {
            units,
            generator,
            amplifier: Amplifier::new(cfg.amplifier),
            shaker: Shaker::new(cfg.shaker),
            load,
            accelerometer: Accelerometer::new(cfg.accelerometer),
            daq: cfg.daq,
            aa_accel: AntiAliasFilter::new(cfg.daq.antialias_cutoff_hz, dt),
            aa_ref: AntiAliasFilter::new(cfg.daq.antialias_cutoff_hz, dt),
            h: cfg.step_s(),
            step_index: 0,
            load_force_n: 0.0,
            step_force_n: 0.0,
            rng: ChaCha8Rng::seed_from_u64(seed),
            stream,
            buffer: VecDeque::new(),
            delivered_index: 0,
            flat_value: None,
            trigger: None,
            fired: Vec::new(),
            frames: VecDeque::new(),
            frames_dropped: 0,
            cycle: CycleAccumulator::default(),
            cycle_index: 0,
            truth: VecDeque::new(),
            truth_dropped: 0,
            latest: None,
            last_step: StepOutcome::default(),
            positions: Vec::new(),
            pace_start: None,
            failed: None,
            rotations: Rotations::new(cfg),
            posted: Arc::new(DriveMailbox::new()),
            cfg: cfg.clone(),
        })
    }

    /// Split into three device handles sharing this plant (plus [`SharedPlant`] itself for
    /// ground truth and faults).
    pub fn into_shared(self) -> SharedPlant {
        SharedPlant {
            drive: DriveLimits {
                real_per_programmed: self.generator.real_per_programmed(),
                max_programmed_v: self.cfg.generator.max_programmed_v,
            },
            posted: self.posted.clone(),
            plant: Arc::new(Mutex::new(self)),
        }
    }

    /// Program the amplitude a [`PlantDrive`] posted, if any, at the plant's time now (it
    /// reaches the output as [`DriveOutput::set_amplitude`] says).
    fn take_posted(&mut self) {
        if let Some(programmed) = self.posted.take() {
            let now = self.time_s();
            self.generator.program(programmed, now);
        }
    }

    /// The configuration the plant was built from.
    pub fn config(&self) -> &PlantConfig {
        &self.cfg
    }

    /// The MD units of the load.
    pub fn units(&self) -> MdUnits {
        self.units
    }

    /// Plant time (start of the next coupling step) on the DAQ clock, in s.
    pub fn time_s(&self) -> f64 {
        self.sample_time(self.step_index * u64::from(self.cfg.samples_per_step))
    }

    /// The coupling step, in s.
    pub fn step_s(&self) -> f64 {
        self.h
    }

    fn sample_time(&self, index: u64) -> f64 {
        index as f64 / self.daq.sample_rate_hz
    }

    /// The shaker's state now.
    pub fn shaker_state(&self) -> ShakerState {
        self.shaker.state()
    }

    /// The energy flows of the last coupling step.
    pub fn last_step(&self) -> &StepOutcome {
        &self.last_step
    }

    /// Stored energy of the shaker (kinetic, spring, magnetic), in J.
    pub fn shaker_stored_energy_j(&self) -> f64 {
        self.shaker.stored_energy_j()
    }

    /// The cell load (read only).
    pub fn load(&self) -> &(dyn CellLoad + Send) {
        self.load.as_ref()
    }

    /// The amplifier.
    pub fn amplifier(&self) -> &Amplifier {
        &self.amplifier
    }

    /// The generator.
    pub fn generator(&self) -> &Generator {
        &self.generator
    }

    /// Drive amplitude in effect now, in volts peak at the amplifier input.
    pub fn drive_amplitude_v(&self) -> f64 {
        self.generator.amplitude_at(self.time_s())
    }

    /// The most recent completed drive period's ground truth.
    pub fn latest_truth(&self) -> Option<GroundTruth> {
        self.latest
    }

    /// Move the per-period ground-truth records accumulated so far to `out`, oldest first.
    pub fn drain_truth(&mut self, out: &mut Vec<GroundTruth>) {
        out.extend(self.truth.drain(..));
    }

    /// Ground-truth records dropped because nobody drained them.
    pub fn truth_dropped(&self) -> u64 {
        self.truth_dropped
    }

    /// Move the camera frames taken so far to `out`, oldest first.
    pub fn take_frames(&mut self, out: &mut Vec<Frame>) {
        out.extend(self.frames.drain(..));
    }

    /// Camera frames dropped because nobody took them.
    pub fn frames_dropped(&self) -> u64 {
        self.frames_dropped
    }

    /// The faults in effect (changeable at run time).
    pub fn faults_mut(&mut self) -> &mut PlantFaults {
        &mut self.cfg.faults
    }

    /// Run coupling steps until the plant time reaches `t_s` (samples pile up in the
    /// source's buffer; use this only when nobody reads them, or drain them after).
    pub fn advance_to(&mut self, t_s: f64) -> Result<(), PlantError> {
        while self.time_s() < t_s {
            self.step()?;
        }
        Ok(())
    }

    /// Discard the samples produced but not yet delivered; the next batch starts after a
    /// gap reported in `lost_before`.
    pub fn discard_buffered_samples(&mut self) {
        self.buffer.clear();
    }

    /// Advance one coupling step.
    pub fn step(&mut self) -> Result<(), PlantError> {
        if let Some(reason) = &self.failed {
            return Err(PlantError::Failed(reason.clone()));
        }
        self.take_posted();
        match self.step_inner() {
            Ok(()) => Ok(()),
            Err(e) => {
                self.failed = Some(e.to_string());
                Err(e)
            }
        }
    }

    fn step_inner(&mut self) -> Result<(), PlantError> {
        let t0 = self.time_s();
        let h = self.h;
        if let Some(t) = self.cfg.faults.drive_ignored_at_s {
            if t0 >= t {
                self.amplifier.set_dead(true);
            }
        }

        // Phase 2: the shaker on one parabola (from its precomputed sine response when the
        // drive is a steady sine over the step, the same scheme as the general step).
        let sine = self.steady_sine(t0);
        let out = match sine {
            Some(d) => self.shaker.step_sine(
                h,
                d.output_v,
                (d.sin0, d.cos0),
                TAU * self.cfg.generator.frequency_hz,
                self.load_force_n,
            ),
            None => {
                let amp = &self.amplifier;
                let generator = &self.generator;
                self.shaker.step(
                    h,
                    |tau| amp.output(generator.output(t0 + tau)),
                    self.load_force_n,
                )
            }
        };
        self.last_step = out;
        self.step_force_n = self.load_force_n;

        // Phase 3: the cell on the same parabola, split at camera pulses.
        let impulse = self.advance_load(t0, &out)?;
        self.load_force_n = impulse * self.units.impulse_n_s() / h;

        // Phase 4: DAQ frames.
        self.emit_samples(out.a_m_per_s2, sine.as_ref());

        // Phase 5: ground truth.
        self.accumulate_truth(t0, &out, sine.as_ref());

        // Phase 6: amplifier detectors, generator commit.
        let vin_ms = match sine {
            Some(d) => {
                let v1 = d.input_v * d.sin_after(self.rotations.half_step);
                let v2 = d.input_v * d.sin_after(self.rotations.step);
                let v0 = d.input_v * d.sin0;
                (v0 * v0 + 4.0 * v1 * v1 + v2 * v2) / 6.0
            }
            None => {
                let vin = |t: f64| self.generator.output(t).powi(2);
                (vin(t0) + 4.0 * vin(t0 + 0.5 * h) + vin(t0 + h)) / 6.0
            }
        };
        self.amplifier
            .update(h, out.electrical_energy_j / h, vin_ms);
        self.step_index += 1;
        self.generator.commit(self.time_s());
        Ok(())
    }

    /// The drive over the step from `t0` if it is a steady sine (see [`SteadySine`]).
    fn steady_sine(&self, t0: f64) -> Option<SteadySine> {
        let input_v = self.generator.steady_amplitude(t0, t0 + self.h)?;
        let gain = self.amplifier.linear_gain(input_v)?;
        let (sin0, cos0) = self.generator.phase_rad(t0).sin_cos();
        Some(SteadySine {
            input_v,
            output_v: gain * input_v,
            sin0,
            cos0,
        })
    }

    fn advance_load(&mut self, t0: f64, out: &StepOutcome) -> Result<f64, PlantError> {
        let h = self.h;
        let t1 = t0 + h;
        let mut done = 0.0;
        let mut total = 0.0;
        loop {
            let next = match self.trigger {
                Some((p, k)) if k < p.pulses() && p.pulse_time(k) < t1 => {
                    Some((k, p.pulse_time(k)))
                }
                _ => None,
            };
            let (k, tp) = match next {
                Some(x) => x,
                None => break,
            };
            let tau = (tp - t0).max(done);
            total += self.advance_piece(t0, out, done, tau)?;
            done = tau;
            self.fire(k, tp);
            if let Some((_, next_k)) = &mut self.trigger {
                *next_k = k + 1;
            }
        }
        total += self.advance_piece(t0, out, done, h)?;
        Ok(total)
    }

    fn advance_piece(
        &mut self,
        t0: f64,
        out: &StepOutcome,
        from: f64,
        to: f64,
    ) -> Result<f64, PlantError> {
        let d = to - from;
        if d.is_nan() || d <= 1e-12 * self.h {
            return Ok(0.0);
        }
        let x = out.x0_m + from * (out.v0_m_per_s + 0.5 * out.a_m_per_s2 * from);
        let v = out.v0_m_per_s + out.a_m_per_s2 * from;
        let piece = self.units.piece(d, x, v, out.a_m_per_s2);
        match self.load.advance(&piece) {
            Ok(j) => Ok(j.total()),
            Err(source) => Err(PlantError::Load {
                time_s: t0 + from,
                source,
            }),
        }
    }

    fn fire(&mut self, pulse: u32, time_s: f64) {
        self.fired.push(FiredTrigger {
            pulse,
            device_time_s: time_s,
        });
        if self.load.grains() == 0 {
            return;
        }
        self.load.positions(&mut self.positions);
        let k = self.load.horizontal_kinetic_energy() * self.units.energy_j();
        let frame = take_frame(
            &self.cfg.camera,
            pulse,
            time_s,
            &self.positions,
            self.units.sigma_m,
            k,
            &mut self.rng,
        );
        if self.frames.len() >= self.cfg.camera.max_buffered_frames {
            self.frames.pop_front();
            self.frames_dropped += 1;
        }
        self.frames.push_back(frame);
    }

    fn emit_samples(&mut self, a_m_per_s2: f64, sine: Option<&SteadySine>) {
        let dt = 1.0 / self.daq.sample_rate_hz;
        let accel_in = self.accelerometer.volts(a_m_per_s2 / self.units.g_m_per_s2);
        let first = self.step_index * u64::from(self.cfg.samples_per_step);
        for j in 0..u64::from(self.cfg.samples_per_step) {
            let ts = self.sample_time(first + j);
            let mut accel = self
                .daq
                .quantise(self.aa_accel.output() + self.accelerometer.noise(&mut self.rng));
            if let Some(t) = self.cfg.faults.sensor_flat_at_s {
                if ts >= t {
                    accel = *self.flat_value.get_or_insert(accel);
                }
            }
            let reference = self.daq.quantise(self.aa_ref.output());
            self.buffer.push_back(accel);
            self.buffer.push_back(reference);
            let tm = ts + 0.5 * dt;
            let ref_in = match (self.daq.reference, sine) {
                (ReferenceSource::AmplifierMonitor, Some(d)) => {
                    d.output_v
                        * d.sin_after(self.rotations.frames[j as usize])
                        * self.amplifier.params().monitor_v_per_v
                }
                (ReferenceSource::AmplifierMonitor, None) => {
                    self.amplifier.output(self.generator.output(tm))
                        * self.amplifier.params().monitor_v_per_v
                }
                (ReferenceSource::GeneratorSync, _) => self.generator.sync(tm),
            };
            self.aa_accel.advance(accel_in);
            self.aa_ref.advance(ref_in);
        }
    }

    fn accumulate_truth(&mut self, t0: f64, out: &StepOutcome, sine: Option<&SteadySine>) {
        let f = self.cfg.generator.frequency_hz;
        let w = TAU * f;
        let period = 1.0 / f;
        let t1 = t0 + self.h;
        let a = out.a_m_per_s2;
        let force = self.step_force_n;
        // sin, cos of the drive phase at t (at the step's ends from the steady sine if any).
        let rot = self.rotations.step;
        let phase = |t: f64| match sine {
            Some(d) if t == t0 => (d.sin0, d.cos0),
            Some(d) if t == t1 => (d.sin_after(rot), d.cos_after(rot)),
            _ => (TAU * (f * t).fract()).sin_cos(),
        };
        // ∫ a·e^{−iωt} dt over [ta, tb] for constant a: a·(e^{−iωtb} − e^{−iωta})/(−iω).
        let lock_in = |ta: f64, tb: f64, acc: &mut CycleAccumulator| {
            let (sa, ca) = phase(ta);
            let (sb, cb) = phase(tb);
            // (e^{−iθb} − e^{−iθa}) = (cb − ca) − i(sb − sa); divided by −iω.
            let re = (cb - ca, -(sb - sa));
            acc.lock_in_re += a * (-re.1) / w;
            acc.lock_in_im += a * re.0 / w;
            acc.force_re += force * (-re.1) / w;
            acc.force_im += force * re.0 / w;
            acc.force_j += force * (tb - ta);
            acc.duration_s += tb - ta;
        };
        let boundary = (self.cycle_index + 1) as f64 * period;
        let mid = t0 + 0.5 * self.h;
        if t1 < boundary {
            lock_in(t0, t1, &mut self.cycle);
            self.cycle.electrical_j += out.electrical_energy_j;
            self.cycle.grains_j += out.work_on_load_j;
        } else {
            let mut cur = std::mem::take(&mut self.cycle);
            lock_in(t0, boundary, &mut cur);
            let mut next = CycleAccumulator::default();
            lock_in(boundary, t1, &mut next);
            // Energies go to the period holding the step's middle.
            let target = if mid < boundary { &mut cur } else { &mut next };
            target.electrical_j += out.electrical_energy_j;
            target.grains_j += out.work_on_load_j;
            self.finish_cycle(&cur, period, boundary);
            self.cycle = next;
            self.cycle_index += 1;
        }
    }

    fn finish_cycle(&mut self, acc: &CycleAccumulator, period: f64, end_s: f64) {
        let w = TAU / period;
        let g = self.units.g_m_per_s2;
        // a ≈ A_a·sin(ωt + φ) ⇒ ∫a·e^{−iωt} = A_a·T/2·(sin φ − i cos φ).
        let amp = 2.0 / period * acc.lock_in_re.hypot(acc.lock_in_im);
        let phase = (acc.lock_in_re).atan2(-acc.lock_in_im);
        let gamma = amp / g;
        // F₁/a₁ from the two lock-in sums (the common factor T/2 cancels).
        let a1 = nalgebra::Complex::new(acc.lock_in_re, acc.lock_in_im);
        let f1 = nalgebra::Complex::new(acc.force_re, acc.force_im);
        let ratio = if a1.norm() > 0.0 {
            f1 / a1
        } else {
            nalgebra::Complex::new(0.0, 0.0)
        };
        let grains = self.load.grains();
        let k = self.load.horizontal_kinetic_energy() * self.units.energy_j();
        let a_omega = amp / w;
        let kn = if a_omega > 0.0 {
            k / (self.units.grain_mass_kg * a_omega * a_omega)
        } else {
            0.0
        };
        let state = if grains == 0 {
            CellState::NoGrains
        } else if kn < self.cfg.truth.absorbing_below_kn {
            CellState::Absorbing
        } else {
            CellState::Fluid
        };
        let record = GroundTruth {
            cycle: self.cycle_index,
            end_time_s: end_s,
            gamma,
            acceleration_phase_rad: phase,
            drive_amplitude_v: self.generator.amplitude_at(end_s),
            amplifier_gain: self.amplifier.gain(),
            electrical_power_w: acc.electrical_j / period,
            power_into_grains_w: acc.grains_j / period,
            grain_force_mean_n: acc.force_j / acc.duration_s.max(f64::MIN_POSITIVE),
            grain_added_mass_kg: -ratio.re,
            grain_damping_n_s_per_m: w * ratio.im,
            kinetic_energy_j: k,
            kinetic_energy_normalised: kn,
            state,
        };
        self.latest = Some(record);
        if self.truth.len() >= self.cfg.truth.max_buffered_cycles {
            self.truth.pop_front();
            self.truth_dropped += 1;
        }
        self.truth.push_back(record);
    }

    fn buffered_frames(&self) -> usize {
        self.buffer.len() / 2
    }

    fn check_amplitude(&self, volts_peak: f64) -> Result<f64, PlantError> {
        DriveLimits {
            real_per_programmed: self.generator.real_per_programmed(),
            max_programmed_v: self.cfg.generator.max_programmed_v,
        }
        .check(volts_peak)
    }
}

/// What a drive amplitude is checked against: the generator's fixed output-load factor and
/// its largest programmable amplitude.
#[derive(Debug, Clone, Copy)]
struct DriveLimits {
    real_per_programmed: f64,
    max_programmed_v: f64,
}

impl DriveLimits {
    /// The programmed amplitude for `volts_peak` at the amplifier input, or why it is
    /// refused.
    fn check(&self, volts_peak: f64) -> Result<f64, PlantError> {
        if !volts_peak.is_finite() || volts_peak < 0.0 {
            return Err(PlantError::InvalidArgument(format!(
                "drive amplitude {volts_peak} V: must be finite and non-negative"
            )));
        }
        let programmed = volts_peak / self.real_per_programmed;
        if programmed > self.max_programmed_v {
            return Err(PlantError::InvalidArgument(format!(
                "drive amplitude {volts_peak} V needs {programmed:.4} V programmed, above the \
                 generator's {} V",
                self.max_programmed_v
            )));
        }
        Ok(programmed)
    }
}

fn units_of(cfg: &PlantConfig) -> MdUnits {
    MdUnits {
        sigma_m: cfg.cell.sigma_m,
        grain_mass_kg: cfg.cell.grain_mass_kg,
        g_m_per_s2: cfg.cell.g_m_per_s2,
    }
}

impl DriveOutput for Plant {
    type Error = PlantError;

    /// Programs the generator with `volts_peak / real_per_programmed` (so the amplifier input
    /// sees `volts_peak`); it reaches the output at the next zero crossing by default.
    fn set_amplitude(&mut self, volts_peak: f64) -> Result<(), PlantError> {
        let programmed = self.check_amplitude(volts_peak)?;
        let now = self.time_s();
        self.generator.program(programmed, now);
        Ok(())
    }
}

impl SampleSource for Plant {
    type Error = PlantError;

    fn stream_info(&self) -> &StreamInfo {
        &self.stream
    }

    /// Delivers `daq.batch_frames` frames, running the plant as far as needed. With
    /// wall-clock pacing it then sleeps until the last frame's time has passed.
    fn read_batch(&mut self, batch: &mut SampleBatch) -> Result<bool, PlantError> {
        let due = self.produce_batch(batch)?;
        sleep_until(due);
        Ok(true)
    }
}

fn sleep_until(due: Option<Instant>) {
    if let Some(due) = due {
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
    }
}

impl Plant {
    /// Fill `batch` like [`SampleSource::read_batch`] without sleeping; returns when, under
    /// wall-clock pacing, the batch is due.
    pub fn produce_batch(
        &mut self,
        batch: &mut SampleBatch,
    ) -> Result<Option<Instant>, PlantError> {
        let want = self.daq.batch_frames;
        let disconnect_index = self
            .cfg
            .faults
            .sensor_disconnect_at_s
            .map(|t| (t * self.daq.sample_rate_hz).ceil().max(0.0) as u64);
        let produced_end = |p: &Plant| p.step_index * u64::from(p.cfg.samples_per_step);
        let first = produced_end(self) - self.buffered_frames() as u64;
        let lost = first - self.delivered_index;
        let limit = disconnect_index.unwrap_or(u64::MAX);
        if first >= limit {
            return Err(PlantError::Disconnected {
                at_s: self.sample_time(limit),
            });
        }
        while self.buffered_frames() < want && produced_end(self) < limit {
            self.step()?;
        }
        let n = want
            .min(self.buffered_frames())
            .min((limit - first).min(usize::MAX as u64) as usize);
        batch.first_index = first;
        batch.channels = 2;
        batch.lost_before = lost;
        batch.data.clear();
        batch.data.extend(self.buffer.drain(..2 * n));
        self.delivered_index = first + n as u64;
        if self.cfg.pacing == Pacing::WallClock {
            let t_first = self.sample_time(first);
            let t_end = self.sample_time(self.delivered_index);
            let start = *self.pace_start.get_or_insert_with(|| {
                Instant::now()
                    .checked_sub(Duration::from_secs_f64(t_first))
                    .unwrap_or_else(Instant::now)
            });
            return Ok(Some(start + Duration::from_secs_f64(t_end)));
        }
        Ok(None)
    }
}

impl TriggerOutput for Plant {
    type Error = PlantError;

    /// Pulses whose time is already past (the plant runs up to one batch ahead of the
    /// reader) are skipped, never fired late.
    fn arm(&mut self, pattern: &TriggerPattern) -> Result<(), PlantError> {
        let ok = pattern.start_s.is_finite()
            && pattern.start_s >= 0.0
            && pattern.pair_spacing_s.is_finite()
            && pattern.pair_spacing_s >= 0.0
            && pattern.period_s.is_finite()
            && (pattern.pairs <= 1 || pattern.period_s > pattern.pair_spacing_s);
        if !ok {
            return Err(PlantError::InvalidArgument(format!(
                "trigger pattern {pattern:?}: times must be finite and non-negative, pairs \
                 further apart than their two pulses"
            )));
        }
        let now = self.time_s();
        let mut k = 0;
        while k < pattern.pulses() && pattern.pulse_time(k) < now {
            k += 1;
        }
        self.trigger = Some((*pattern, k));
        Ok(())
    }

    fn disarm(&mut self) -> Result<(), PlantError> {
        self.trigger = None;
        Ok(())
    }

    fn poll_fired(&mut self, out: &mut Vec<FiredTrigger>) -> Result<(), PlantError> {
        out.append(&mut self.fired);
        Ok(())
    }
}

/// One plant shared by several owners (the daemon's drive, sample and trigger paths).
#[derive(Debug, Clone)]
pub struct SharedPlant {
    plant: Arc<Mutex<Plant>>,
    /// The plant's drive mailbox, reached without its lock.
    posted: Arc<DriveMailbox>,
    /// What the drive handles check amplitudes against without the lock.
    drive: DriveLimits,
}

impl SharedPlant {
    /// Lock the plant (for ground truth, frames, faults). Never hold it across a blocking
    /// wait: the sample handle needs it to run the plant. A drive amplitude posted while
    /// another owner held it is programmed first, so the holder sees the latest command.
    pub fn lock(&self) -> MutexGuard<'_, Plant> {
        let mut p = self.plant.lock().unwrap_or_else(|e| e.into_inner());
        p.take_posted();
        p
    }

    /// The plant, locked, if no other owner holds it now (a paced source thread stepping
    /// the MD through a batch does); as [`SharedPlant::lock`] otherwise.
    pub fn try_lock(&self) -> Option<MutexGuard<'_, Plant>> {
        let mut p = match self.plant.try_lock() {
            Ok(p) => p,
            Err(TryLockError::Poisoned(e)) => e.into_inner(),
            Err(TryLockError::WouldBlock) => return None,
        };
        p.take_posted();
        Some(p)
    }

    /// A drive-output handle.
    pub fn drive(&self) -> PlantDrive {
        PlantDrive(self.clone())
    }

    /// A sample-source handle.
    pub fn samples(&self) -> PlantSamples {
        let info = self.lock().stream.clone();
        PlantSamples {
            plant: self.clone(),
            info,
        }
    }

    /// A trigger-output handle.
    pub fn trigger(&self) -> PlantTrigger {
        PlantTrigger(self.clone())
    }
}

/// [`DriveOutput`] handle of a [`SharedPlant`]. It never waits on the plant's lock: a
/// checked amplitude goes into the plant's mailbox, programmed at once if the plant is free,
/// else by its holder at the start of the next coupling step (in a paced run, while the
/// source thread steps the MD through a batch), i.e. at the same plant time as if this
/// handle had waited for the lock, or earlier. The generator then applies it as
/// [`Plant`]'s [`DriveOutput::set_amplitude`] does (at the next zero crossing by default).
#[derive(Debug, Clone)]
pub struct PlantDrive(SharedPlant);

impl DriveOutput for PlantDrive {
    type Error = PlantError;
    fn set_amplitude(&mut self, volts_peak: f64) -> Result<(), PlantError> {
        let programmed = self.0.drive.check(volts_peak)?;
        self.0.posted.post(programmed);
        // Free (always, in virtual time): programmed now, as a locked call would have.
        drop(self.0.try_lock());
        Ok(())
    }
}

/// [`SampleSource`] handle of a [`SharedPlant`].
#[derive(Debug, Clone)]
pub struct PlantSamples {
    plant: SharedPlant,
    info: StreamInfo,
}

impl SampleSource for PlantSamples {
    type Error = PlantError;
    fn stream_info(&self) -> &StreamInfo {
        &self.info
    }
    /// With wall-clock pacing the sleep happens after the plant is unlocked.
    fn read_batch(&mut self, batch: &mut SampleBatch) -> Result<bool, PlantError> {
        let panic_at = {
            let p = self.plant.lock();
            p.cfg.faults.reader_panic_at_s.filter(|&t| p.time_s() >= t)
        };
        if let Some(t) = panic_at {
            panic!(
                "injected fault: the sample reader panics at t >= {t} s (faults.reader_panic_at_s)"
            );
        }
        let due = self.plant.lock().produce_batch(batch)?;
        sleep_until(due);
        Ok(true)
    }
}

/// [`TriggerOutput`] handle of a [`SharedPlant`].
#[derive(Debug, Clone)]
pub struct PlantTrigger(SharedPlant);

impl TriggerOutput for PlantTrigger {
    type Error = PlantError;
    fn arm(&mut self, pattern: &TriggerPattern) -> Result<(), PlantError> {
        self.0.lock().arm(pattern)
    }
    fn disarm(&mut self) -> Result<(), PlantError> {
        self.0.lock().disarm()
    }
    /// Collects nothing while another owner holds the plant (a paced run's source thread
    /// stepping the MD): the pulses wait in the plant for a later poll, so that a control
    /// thread polling every batch never waits on the MD.
    fn poll_fired(&mut self, out: &mut Vec<FiredTrigger>) -> Result<(), PlantError> {
        match self.0.try_lock() {
            Some(mut p) => p.poll_fired(out),
            None => Ok(()),
        }
    }
}
