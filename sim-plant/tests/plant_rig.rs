//! The plant as a device: coupling, measurement chain, triggers, faults, determinism, config.

use drivers::{DriveOutput, Error as _, ErrorKind, SampleBatch, SampleSource, TriggerOutput};
use nalgebra::Complex;
use sim_plant::plant::amplifier::AmplifierMode;
use sim_plant::plant::camera::{measured_kinetic_energy, Frame};
use sim_plant::plant::config::{LoadConfig, PlantConfig};
use sim_plant::plant::coupling::{CellLoad, LoadError};
use sim_plant::plant::generator::{AmplitudeUpdate, Generator};
use sim_plant::plant::{GroundTruth, Plant};
use sim_plant::wall::{PlateImpulse, WallPiece};
use std::f64::consts::TAU;
use std::sync::{Arc, Mutex};

fn config() -> PlantConfig {
    PlantConfig::embedded_default().expect("embedded default parses")
}

fn voltage_mode(mut cfg: PlantConfig) -> PlantConfig {
    cfg.amplifier.mode = AmplifierMode::Voltage;
    cfg
}

/// Ground truth of the periods ending in `[from_s, to_s)`.
fn truth_between(plant: &mut Plant, from_s: f64, to_s: f64) -> Vec<GroundTruth> {
    let mut all = Vec::new();
    plant.drain_truth(&mut all);
    all.into_iter()
        .filter(|t| t.end_time_s >= from_s && t.end_time_s < to_s)
        .collect()
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    s / n as f64
}

/// A load that records every piece and, from `mass_on_at` (MD time) on, acts as a rigid mass.
struct Recorder {
    pieces: Arc<Mutex<Vec<WallPiece>>>,
    mass: f64,
    mass_on_at: f64,
    time: f64,
}

impl CellLoad for Recorder {
    fn advance(&mut self, piece: &WallPiece) -> Result<PlateImpulse, LoadError> {
        self.pieces
            .lock()
            .map_err(|_| "poisoned recorder")?
            .push(*piece);
        let on = self.time >= self.mass_on_at;
        self.time += piece.duration;
        let bottom = if on {
            -self.mass * (piece.a + 1.0) * piece.duration
        } else {
            0.0
        };
        Ok(PlateImpulse { bottom, lid: 0.0 })
    }
}

fn recorder(mass: f64, mass_on_at: f64) -> (Recorder, Arc<Mutex<Vec<WallPiece>>>) {
    let pieces = Arc::new(Mutex::new(Vec::new()));
    (
        Recorder {
            pieces: pieces.clone(),
            mass,
            mass_on_at,
            time: 0.0,
        },
        pieces,
    )
}

#[test]
fn plates_in_the_md_and_the_shaker_move_identically() {
    let cfg = config();
    let (load, pieces) = recorder(400.0, 0.0);
    let mut plant = Plant::with_load(&cfg, 1, Box::new(load)).expect("plant");
    // Camera pulses split steps: the split must not change the trajectory.
    plant
        .arm(&drivers::TriggerPattern {
            start_s: 0.0123,
            pair_spacing_s: 0.004,
            period_s: 0.0317,
            pairs: 20,
        })
        .expect("arm");
    let u = plant.units();
    let mut md_time = 0.0;
    let mut checked = 0;
    for _ in 0..2000 {
        plant.step().expect("step");
        let pieces = pieces.lock().expect("lock");
        let last = pieces.last().expect("a piece per step");
        md_time = pieces.iter().map(|p| p.duration).sum::<f64>();
        // The shaker's state at the step end is where the MD's plate ends up.
        let s = plant.shaker_state();
        let z_end = last.position(last.duration) * u.sigma_m;
        let v_end = last.velocity(last.duration) * u.velocity_m_per_s();
        assert!(
            (z_end - s.x_m).abs() < 1e-12 && (v_end - s.v_m_per_s).abs() < 1e-12,
            "step end: MD plate at {z_end} m, {v_end} m/s; shaker at {} m, {} m/s",
            s.x_m,
            s.v_m_per_s
        );
        checked += 1;
    }
    let pieces = pieces.lock().expect("lock");
    assert!(pieces.len() > 2000, "camera pulses split some steps");
    for w in pieces.windows(2) {
        let (p, q) = (w[0], w[1]);
        let dz = p.position(p.duration) - q.z0;
        let dv = p.velocity(p.duration) - q.v0;
        assert!(
            dz.abs() < 1e-9 && dv.abs() < 1e-9,
            "pieces not continuous: {p:?} then {q:?}"
        );
    }
    let plant_md_time = plant.time_s() / u.time_s();
    assert!(
        (md_time - plant_md_time).abs() < 1e-9 * plant_md_time,
        "MD advanced {md_time}, plant {plant_md_time} (MD units)"
    );
    assert_eq!(checked, 2000);
}

/// Steady Γ over [from, to) of a plant with `load` in `cfg`.
fn run_gamma(
    cfg: &PlantConfig,
    load: Recorder,
    until_s: f64,
    windows: &[(f64, f64)],
) -> Vec<(f64, f64)> {
    let mut plant = Plant::with_load(cfg, 7, Box::new(load)).expect("plant");
    let mut out = Vec::new();
    let mut all = Vec::new();
    while plant.time_s() < until_s {
        plant.advance_to(plant.time_s() + 0.5).expect("advance");
        plant.discard_buffered_samples();
        plant.drain_truth(&mut all);
    }
    for &(a, b) in windows {
        let sel: Vec<_> = all
            .iter()
            .filter(|t| t.end_time_s >= a && t.end_time_s < b)
            .collect();
        out.push((
            mean(sel.iter().map(|t| t.gamma)),
            mean(sel.iter().map(|t| t.electrical_power_w)),
        ));
    }
    out
}

#[test]
fn an_added_rigid_mass_lowers_gamma_as_the_lumped_model_says_in_both_amplifier_modes() {
    let cfg = config();
    let p = cfg.shaker;
    let f = cfg.generator.frequency_hz;
    let w = TAU * f;
    let extra_kg = 0.0444; // the 400 grains' mass
    let extra = extra_kg / cfg.cell.grain_mass_kg;
    let on_md = 3.0 / (cfg.cell.sigma_m / cfg.cell.g_m_per_s2).sqrt();
    let windows = [(2.5, 3.0), (7.0, 8.0)];

    // Analytic, with the coupling's one-step lag: the mass's reaction −m·a arrives late by
    // h, i.e. the added mass is m·e^{−jωh} (see sim_plant::plant::coupling).
    let h = cfg.step_s();
    let j = Complex::new(0.0, 1.0);
    let response = |m: f64| {
        let m_lagged = Complex::new(0.0, -w * h).exp() * m;
        let zx = Complex::new(
            p.stiffness_n_per_m - w * w * p.moving_mass_kg,
            w * p.damping_n_s_per_m,
        ) - m_lagged * (w * w);
        let ze = Complex::new(p.resistance_ohm, w * p.inductance_h);
        let bl = p.force_factor_n_per_a;
        let x_per_v = bl / (ze * zx + j * w * bl * bl);
        // Input impedance: coil plus motional part Bl²/(F/v), F/v = zx/(jω).
        let z_in = ze + bl * bl * j * w / zx;
        ((x_per_v * (w * w)).norm(), (1.0 / z_in).re)
    };
    let (a0, y0) = response(0.0);
    let (a1, y1) = response(extra_kg);
    // Without the lag the lumped model's own formula agrees (checks `response`).
    assert!((p.acceleration_per_volt(f, 0.0).norm() / a0 - 1.0).abs() < 1e-12);

    // Voltage mode: Γ falls by |a/V| ratio.
    let vcfg = voltage_mode(cfg.clone());
    let (load, _) = recorder(extra, on_md);
    let r = run_gamma(&vcfg, load, 8.0, &windows);
    let measured = r[1].0 / r[0].0;
    let expected = a1 / a0;
    assert!(
        (measured - expected).abs() < 3e-4,
        "voltage mode: Γ ratio {measured}, analytic {expected} (Γ {} → {})",
        r[0].0,
        r[1].0
    );
    // Absolute level: Γ = |a/V|·G·V_s/g, less the step's (ωh)²/12 (see the coupling doc).
    let gamma0 = a0 * vcfg.amplifier.voltage_gain * vcfg.initial_amplitude_v / cfg.cell.g_m_per_s2;
    let wh = w * cfg.step_s();
    let step_error = wh * wh / 12.0;
    assert!(
        (r[0].0 / gamma0 - 1.0 + step_error).abs() < 0.2 * step_error,
        "voltage mode: Γ {} vs analytic {gamma0}",
        r[0].0
    );

    // Constant-power mode: the power comes back, Γ falls by |a/V|·√(Re Y₀ / Re Y₁).
    let (load, _) = recorder(extra, on_md);
    let r = run_gamma(&cfg, load, 8.0, &windows);
    let measured = r[1].0 / r[0].0;
    let expected = a1 / a0 * (y0 / y1).sqrt();
    assert!(
        (r[1].1 / r[0].1 - 1.0).abs() < 3e-3,
        "power mode: power {} W → {} W",
        r[0].1,
        r[1].1
    );
    assert!(
        (measured - expected).abs() < 3e-4 && measured < 0.99,
        "power mode: Γ ratio {measured}, analytic {expected}"
    );
}

fn lock_in(samples: &[f32], first_index: u64, rate: f64, f: f64) -> Complex<f64> {
    let mut acc = Complex::new(0.0, 0.0);
    for (k, &s) in samples.iter().enumerate() {
        let t = (first_index + k as u64) as f64 / rate;
        acc += Complex::new((TAU * f * t).cos(), -(TAU * f * t).sin()) * f64::from(s);
    }
    acc * (2.0 / samples.len() as f64)
}

#[test]
fn the_sample_stream_is_continuous_with_exact_timestamps_and_calibrated() {
    let mut cfg = voltage_mode(config());
    cfg.accelerometer.noise_g_rms = 0.0;
    let rate = cfg.daq.sample_rate_hz;
    let f = cfg.generator.frequency_hz;
    let mut plant = Plant::from_config(&cfg, 3).expect("plant");
    let info = plant.stream_info().clone();
    let accel_ch = info
        .channel(drivers::ChannelRole::Acceleration)
        .expect("accel");
    let ref_ch = info
        .channel(drivers::ChannelRole::PhaseReference)
        .expect("ref");
    let mut batch = SampleBatch::default();
    let mut next = 0u64;
    let (mut accel, mut reference) = (Vec::new(), Vec::new());
    // 4 s of samples, whatever the batch size.
    while (next as f64) < 4.0 * rate {
        assert!(plant.read_batch(&mut batch).expect("batch"));
        assert_eq!(batch.first_index, next, "batches are contiguous");
        assert_eq!(batch.lost_before, 0);
        assert_eq!(batch.frames(), cfg.daq.batch_frames);
        next += batch.frames() as u64;
        accel.extend(batch.channel(accel_ch));
        reference.extend(batch.channel(ref_ch));
    }
    // Skip the first second (transients); measure over a whole number of periods.
    let start = rate as usize;
    let n = ((accel.len() - start) as f64 * f / rate).floor() / f * rate;
    let n = n.round() as usize;
    let fc = cfg.daq.antialias_cutoff_hz;
    let filter = 1.0 / Complex::new(1.0 - (f / fc).powi(2), std::f64::consts::SQRT_2 * f / fc);
    let r = lock_in(&reference[start..start + n], start as u64, rate, f);
    // Reference: monitor × gain × V_s·sin ωt through the anti-alias filter.
    let expected = Complex::new(0.0, -1.0)
        * filter
        * (cfg.amplifier.monitor_v_per_v * cfg.amplifier.voltage_gain * cfg.initial_amplitude_v);
    let phase_err = (r / expected).arg();
    // One sample of timing error would be ω/rate = 0.043 rad.
    assert!(
        phase_err.abs() < 2e-3 && (r.norm() / expected.norm() - 1.0).abs() < 2e-3,
        "reference phasor {r}, expected {expected}"
    );
    // Accelerometer: Γ from the samples matches the true Γ.
    let a = lock_in(&accel[start..start + n], start as u64, rate, f) / filter;
    let gamma_measured = a.norm() / cfg.accelerometer.sensitivity_v_per_g;
    let truth = truth_between(&mut plant, 1.0, 1e9);
    let gamma_true = mean(truth.iter().map(|t| t.gamma));
    assert!(
        (gamma_measured / gamma_true - 1.0).abs() < 2e-3,
        "Γ from the accelerometer samples {gamma_measured}, true {gamma_true}"
    );
}

fn run_batches(cfg: &PlantConfig, seed: u64, n: usize) -> (Vec<u32>, Vec<u64>) {
    let mut plant = Plant::from_config(cfg, seed).expect("plant");
    let mut batch = SampleBatch::default();
    let mut bits = Vec::new();
    for k in 0..n {
        if k == n / 2 {
            plant.set_amplitude(3.0).expect("amplitude");
        }
        plant.read_batch(&mut batch).expect("batch");
        bits.extend(batch.data.iter().map(|x| x.to_bits()));
    }
    let mut truth = Vec::new();
    plant.drain_truth(&mut truth);
    let tbits = truth
        .iter()
        .flat_map(|t| [t.gamma.to_bits(), t.electrical_power_w.to_bits()])
        .collect();
    (bits, tbits)
}

#[test]
fn the_same_seed_gives_the_same_bits() {
    let cfg = config();
    let a = run_batches(&cfg, 11, 20);
    let b = run_batches(&cfg, 11, 20);
    assert!(a == b, "two runs with seed 11 differ");
    let c = run_batches(&cfg, 12, 20);
    assert!(a.0 != c.0, "the seed does not reach the sensor noise");
}

#[test]
fn faults_disconnect_flatten_and_kill_as_configured() {
    let mut cfg = config();
    cfg.faults.sensor_disconnect_at_s = Some(1.0);
    cfg.faults.sensor_flat_at_s = Some(0.5);
    let rate = cfg.daq.sample_rate_hz;
    let mut plant = Plant::from_config(&cfg, 5).expect("plant");
    let mut batch = SampleBatch::default();
    let mut accel = Vec::new();
    let err = loop {
        match plant.read_batch(&mut batch) {
            Ok(_) => {
                for k in 0..batch.frames() {
                    accel.push((
                        (batch.first_index + k as u64) as f64 / rate,
                        batch.data[2 * k],
                    ));
                }
            }
            Err(e) => break e,
        }
    };
    assert_eq!(err.kind(), ErrorKind::Disconnected, "{err}");
    assert_eq!(
        accel.len() as f64,
        (1.0 * rate).ceil(),
        "every frame before the disconnect"
    );
    let flat: Vec<f32> = accel
        .iter()
        .filter(|(t, _)| *t >= 0.5)
        .map(|x| x.1)
        .collect();
    assert!(flat.windows(2).all(|w| w[0] == w[1]), "flat after 0.5 s");
    let live: Vec<f32> = accel
        .iter()
        .filter(|(t, _)| *t < 0.5 && *t > 0.25)
        .map(|x| x.1)
        .collect();
    assert!(live.windows(2).any(|w| w[0] != w[1]), "alive before 0.5 s");

    let mut cfg = config();
    cfg.faults.drive_ignored_at_s = Some(0.5);
    let mut plant = Plant::from_config(&cfg, 5).expect("plant");
    plant.advance_to(2.0).expect("advance");
    let before = truth_between(&mut plant, 0.3, 0.5);
    plant.set_amplitude(5.0).expect("accepted while dead");
    plant.advance_to(3.0).expect("advance");
    let after = truth_between(&mut plant, 2.5, 3.0);
    assert!(mean(before.iter().map(|t| t.gamma)) > 1.0);
    assert!(
        mean(after.iter().map(|t| t.gamma)) < 1e-3,
        "Γ after the amplifier died: {:?}",
        after.last()
    );
}

#[test]
fn bad_commands_are_invalid_arguments() {
    let mut plant = Plant::from_config(&config(), 1).expect("plant");
    for v in [-1.0, f64::NAN, f64::INFINITY, 1e3] {
        let e = plant.set_amplitude(v).expect_err("rejected");
        assert_eq!(e.kind(), ErrorKind::InvalidArgument, "{v}: {e}");
    }
    let e = plant
        .arm(&drivers::TriggerPattern {
            start_s: 0.0,
            pair_spacing_s: 0.3,
            period_s: 0.2,
            pairs: 3,
        })
        .expect_err("pairs overlap");
    assert_eq!(e.kind(), ErrorKind::InvalidArgument);
}

/// Grains gliding horizontally at constant velocity, ignoring the plates.
struct Gliders {
    start: Vec<[f64; 3]>,
    velocity: Vec<[f64; 2]>,
    time: f64,
}

impl CellLoad for Gliders {
    fn advance(&mut self, piece: &WallPiece) -> Result<PlateImpulse, LoadError> {
        self.time += piece.duration;
        Ok(PlateImpulse::default())
    }
    fn grains(&self) -> usize {
        self.start.len()
    }
    fn horizontal_kinetic_energy(&self) -> f64 {
        let s: f64 = self
            .velocity
            .iter()
            .map(|v| 0.5 * (v[0] * v[0] + v[1] * v[1]))
            .sum();
        s / self.start.len() as f64
    }
    fn positions(&self, out: &mut Vec<[f64; 3]>) {
        out.clear();
        out.extend(
            self.start
                .iter()
                .zip(&self.velocity)
                .map(|(p, v)| [p[0] + v[0] * self.time, p[1] + v[1] * self.time, p[2]]),
        );
    }
}

#[test]
fn camera_frames_come_at_the_pulses_and_give_k_from_pairs() {
    let mut cfg = config();
    cfg.camera.position_noise_m = 0.0;
    let n = 50;
    let gliders = Gliders {
        start: (0..n).map(|i| [i as f64, 0.5 * i as f64, 0.5]).collect(),
        velocity: (0..n)
            .map(|i| [0.01 * (i % 7) as f64, -0.02 * (i % 3) as f64])
            .collect(),
        time: 0.0,
    };
    let mut plant = Plant::with_load(&cfg, 2, Box::new(gliders)).expect("plant");
    let pattern = drivers::TriggerPattern {
        start_s: 0.2,
        pair_spacing_s: 0.004,
        period_s: 0.2,
        pairs: 4,
    };
    plant.arm(&pattern).expect("arm");
    plant.advance_to(1.5).expect("advance");
    let mut fired = Vec::new();
    plant.poll_fired(&mut fired).expect("poll");
    assert_eq!(fired.len(), 8);
    for (k, f) in fired.iter().enumerate() {
        assert_eq!(f.pulse, k as u32);
        assert_eq!(f.device_time_s, pattern.pulse_time(k as u32));
    }
    let mut frames: Vec<Frame> = Vec::new();
    plant.take_frames(&mut frames);
    assert_eq!(frames.len(), 8);
    for pair in frames.chunks(2) {
        let k = measured_kinetic_energy(&pair[0], &pair[1], cfg.cell.grain_mass_kg).expect("pair");
        let truth = pair[0].true_kinetic_energy_j;
        assert!(
            (k / truth - 1.0).abs() < 1e-9,
            "K from frames {k} J, true {truth} J"
        );
    }
    // Re-arming with a start in the past skips the past pulses.
    plant.arm(&pattern).expect("arm");
    plant.advance_to(2.0).expect("advance");
    fired.clear();
    plant.poll_fired(&mut fired).expect("poll");
    assert!(fired.is_empty(), "past pulses were fired: {fired:?}");
}

#[test]
fn the_shared_handles_drive_one_plant() {
    let shared = Plant::from_config(&config(), 4)
        .expect("plant")
        .into_shared();
    let mut drive = shared.drive();
    let mut samples = shared.samples();
    let mut trigger = shared.trigger();
    let mut batch = SampleBatch::default();
    samples.read_batch(&mut batch).expect("batch");
    drive.set_amplitude(2.0).expect("amplitude");
    trigger
        .arm(&drivers::TriggerPattern {
            start_s: 0.1,
            pair_spacing_s: 0.004,
            period_s: 0.2,
            pairs: 1,
        })
        .expect("arm");
    // Past the pair (0.1 s and 0.104 s), whatever the batch size.
    let rate = shared.lock().stream_info().sample_rate_hz;
    while ((batch.first_index + batch.frames() as u64) as f64) < 0.5 * rate {
        samples.read_batch(&mut batch).expect("batch");
    }
    let mut fired = Vec::new();
    trigger.poll_fired(&mut fired).expect("poll");
    assert_eq!(fired.len(), 2);
    assert!((shared.lock().drive_amplitude_v() - 2.0).abs() < 1e-12);
}

/// #18: in a paced run the drive command must not wait on the plant's lock while the
/// source thread steps the MD. Here the test thread itself holds the plant, so a handle that
/// waited for the lock would never return. The amplitude is programmed by the holder at its
/// next step, at the plant time a locked call made then would have used: the samples that
/// follow are the same bits as a single owner's programmed at that time. Pulses fired
/// meanwhile wait in the plant for a poll made once it is free.
#[test]
fn the_shared_handles_never_wait_on_a_held_plant() {
    let cfg = config();
    let mut alone = Plant::from_config(&cfg, 4).expect("plant");
    let shared = Plant::from_config(&cfg, 4).expect("plant").into_shared();
    let (mut drive, mut samples, mut trigger) =
        (shared.drive(), shared.samples(), shared.trigger());
    let (mut a, mut b) = (SampleBatch::default(), SampleBatch::default());
    alone.read_batch(&mut a).expect("batch");
    samples.read_batch(&mut b).expect("batch");
    let pattern = drivers::TriggerPattern {
        start_s: 0.002,
        pair_spacing_s: 0.004,
        period_s: 0.2,
        pairs: 1,
    };
    alone.arm(&pattern).expect("arm");
    trigger.arm(&pattern).expect("arm");
    let mut fired = Vec::new();
    {
        let mut held = shared.lock();
        let before = held.generator().programmed_v();
        drive.set_amplitude(2.0).expect("posted without the lock");
        let e = drive
            .set_amplitude(-1.0)
            .expect_err("checked without the lock");
        assert_eq!(e.kind(), ErrorKind::InvalidArgument);
        assert_eq!(
            held.generator().programmed_v(),
            before,
            "programmed past the holder"
        );
        alone.set_amplitude(2.0).expect("amplitude");
        held.step().expect("step");
        alone.step().expect("step");
        assert_eq!(
            held.generator().programmed_v().to_bits(),
            alone.generator().programmed_v().to_bits()
        );
        held.advance_to(0.01).expect("advance");
        trigger.poll_fired(&mut fired).expect("poll while held");
        assert!(fired.is_empty(), "collected while held: {fired:?}");
    }
    alone.advance_to(0.01).expect("advance");
    trigger.poll_fired(&mut fired).expect("poll");
    let mut fired_alone = Vec::new();
    alone.poll_fired(&mut fired_alone).expect("poll");
    assert_eq!(fired.len(), 2);
    assert_eq!(fired, fired_alone);
    for _ in 0..50 {
        alone.read_batch(&mut a).expect("batch");
        samples.read_batch(&mut b).expect("batch");
        assert_eq!(a.first_index, b.first_index);
        let bits = |x: &SampleBatch| x.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b), "batch at {}", a.first_index);
    }
    assert!((shared.lock().drive_amplitude_v() - 2.0).abs() < 1e-12);
}

#[test]
fn generator_amplitude_changes_at_the_next_zero_crossing_or_at_once() {
    let cfg = config();
    let mut g = Generator::new(cfg.generator, cfg.amplifier.input_impedance_ohm);
    let factor = g.real_per_programmed();
    // 50 Ω setting into 10 kΩ: 2·10000/10050.
    assert!((factor - 2.0 * 10000.0 / 10050.0).abs() < 1e-12);
    g.program(1.0, 0.0);
    g.commit(0.0);
    let period = 1.0 / cfg.generator.frequency_hz;
    let now = 0.3 * period;
    let at = g.program(2.0, now);
    assert!((at - 0.5 * period).abs() < 1e-15, "next zero crossing {at}");
    let eps = 1e-9;
    assert!(
        (g.amplitude_at(now + eps) - factor).abs() < 1e-12,
        "old amplitude until then"
    );
    assert!(
        (g.output(at - eps) - g.output(at + eps)).abs() < 1e-5,
        "continuous"
    );
    assert!((g.amplitude_at(at + eps) - 2.0 * factor).abs() < 1e-12);
    // A coupling step is a steady sine only if no change takes effect inside it.
    let h = cfg.step_s();
    assert_eq!(g.steady_amplitude(now, now + h), Some(factor));
    assert_eq!(g.steady_amplitude(at - 0.5 * h, at + 0.5 * h), None);
    assert_eq!(g.steady_amplitude(at, at + h), Some(2.0 * factor));

    let mut gcfg = cfg.generator;
    gcfg.amplitude_update = AmplitudeUpdate::Immediate;
    let mut g = Generator::new(gcfg, cfg.amplifier.input_impedance_ohm);
    g.program(1.0, 0.0);
    g.commit(0.0);
    let at = g.program(2.0, now);
    assert_eq!(at, now);
    assert!(
        (g.output(now + eps) - 2.0 * g.output(now - eps)).abs() < 1e-5,
        "jumps"
    );
}

#[test]
fn the_config_table_is_strict_inside_and_tolerant_outside() {
    let text = sim_plant::plant::config::EMBEDDED_DEFAULT;
    let with_other = format!("[daemon]\nanything = 1\n\n{text}");
    assert!(PlantConfig::from_toml_str(&with_other).is_ok());
    let bogus = text.replace("[plant.daq]\n", "[plant.daq]\nbogus = 1\n");
    let e = PlantConfig::from_toml_str(&bogus).expect_err("unknown field");
    assert!(e.to_string().contains("bogus"), "{e}");
    let bad = text.replace("sample_rate_hz = 10240.0", "sample_rate_hz = -1.0");
    let e = PlantConfig::from_toml_str(&bad).expect_err("negative rate");
    assert!(e.to_string().contains("daq.sample_rate_hz"), "{e}");
    // Swap the load table for another.
    let (head, rest) = text.split_at(text.find("[plant.cell.load]").expect("load table"));
    let tail = &rest[rest.find("[plant.truth]").expect("truth table")..];
    let with_load = |load: &str| format!("{head}[plant.cell.load]\n{load}\n\n{tail}");
    let cfg = PlantConfig::from_toml_str(&with_load("kind = \"rigid-mass\"\nmass_kg = 0.05"))
        .expect("rigid mass load");
    assert_eq!(cfg.cell.load, LoadConfig::RigidMass { mass_kg: 0.05 });
    assert!(PlantConfig::from_toml_str(&with_load("kind = \"sand\"")).is_err());
    // The MD table is strict too, and a partial one keeps the MD's defaults.
    let md = PlantConfig::from_toml_str(&with_load("kind = \"md\"\n[plant.cell.load.md]\nn = 10"))
        .expect("partial md table");
    assert!(matches!(md.cell.load, LoadConfig::Md { ref md } if md.n == 10));
    let e = PlantConfig::from_toml_str(&with_load(
        "kind = \"md\"\n[plant.cell.load.md]\ngrians = 10",
    ))
    .expect_err("typo in the md table");
    assert!(e.to_string().contains("grians"), "{e}");
}

#[test]
fn stages_find_the_transitions_and_the_drop() {
    use sim_plant::plant::stages::stages;
    use sim_plant::plant::CellState;
    // 300 fluid periods at Γ = 2.3, 300 absorbing at 2.2, 300 fluid again; noisy K.
    let rec = |i: usize| {
        let absorbing = (300..600).contains(&i);
        let wiggle = ((i * 7919) % 13) as f64 / 13.0 - 0.5;
        GroundTruth {
            cycle: i as u64,
            end_time_s: i as f64 / 70.0,
            gamma: if absorbing { 2.2 } else { 2.3 } + 0.01 * wiggle,
            acceleration_phase_rad: 0.0,
            drive_amplitude_v: 3.5,
            amplifier_gain: 0.8,
            electrical_power_w: 2.5,
            power_into_grains_w: 0.0,
            grain_force_mean_n: 0.0,
            grain_added_mass_kg: 0.0,
            grain_damping_n_s_per_m: 0.0,
            kinetic_energy_j: 0.0,
            kinetic_energy_normalised: if absorbing { 0.01 } else { 0.8 } * (1.0 + wiggle),
            state: CellState::Fluid,
        }
    };
    let records: Vec<GroundTruth> = (0..900).map(rec).collect();
    let s = stages(&records, 0.15, 35, 50);
    assert_eq!(s.transitions_to_absorbing, 1, "{:?}", s.stages);
    assert_eq!(s.refluidizations, 1);
    assert_eq!(s.drops_percent.len(), 1);
    let expected = 100.0 * (1.0 - 2.2 / 2.3);
    assert!(
        (s.mean_drop_percent - expected).abs() < 0.05,
        "drop {} %, expected {expected} %",
        s.mean_drop_percent
    );
    assert!((s.absorbing_fraction - 1.0 / 3.0).abs() < 0.03);
    // One complete residence and one complete fluid stage (the last one is censored), each
    // 300 periods up to the smoothing window; the exponential estimates count every period.
    assert_eq!(s.residences_periods.len(), 1);
    assert_eq!(s.fluid_periods.len(), 1);
    assert!(
        s.residences_periods[0].abs_diff(300) <= 35,
        "{:?}",
        s.residences_periods
    );
    assert!(
        s.fluid_periods[0].abs_diff(300) <= 35,
        "{:?}",
        s.fluid_periods
    );
    assert_eq!(s.residence.median, s.residences_periods[0] as f64);
    let tau = s.tau_mean_exp_periods.expect("one transition");
    assert!((tau - 600.0).abs() <= 35.0, "⟨τ⟩ estimate {tau}");
    let res = s.residence_mean_exp_periods.expect("one refluidization");
    assert_eq!(res, s.residences_periods[0] as f64);
}

#[test]
fn duration_statistics_take_the_median_of_odd_and_even_lists() {
    use sim_plant::plant::stages::DurationStats;
    let odd = DurationStats::of(&[900, 100, 300]);
    assert_eq!((odd.n, odd.median, odd.min, odd.max), (3, 300.0, 100, 900));
    assert!((odd.mean - 433.333).abs() < 1e-3);
    let even = DurationStats::of(&[100, 400, 200, 1000]);
    assert_eq!(even.median, 300.0);
    assert_eq!(DurationStats::of(&[]), DurationStats::default());
}

#[test]
fn the_grain_force_diagnostics_see_a_rigid_mass_as_that_mass() {
    let mut cfg = config();
    let m = 0.0444;
    cfg.cell.load = LoadConfig::RigidMass { mass_kg: m };
    let mut plant = Plant::from_config(&cfg, 1).expect("plant");
    plant.advance_to(1.0).expect("advance");
    let t = plant.latest_truth().expect("a period");
    let wh = TAU * cfg.generator.frequency_hz * cfg.step_s();
    let w = TAU * cfg.generator.frequency_hz;
    // The reaction −m·(a + g) arrives one step late: F₁/a₁ = −m·e^{−jωh}.
    assert!(
        (t.grain_added_mass_kg / (m * wh.cos()) - 1.0).abs() < 1e-2,
        "added mass {} kg for {m} kg",
        t.grain_added_mass_kg
    );
    assert!(
        (t.grain_damping_n_s_per_m / (w * m * wh.sin()) - 1.0).abs() < 2e-2,
        "lag damping {} N·s/m",
        t.grain_damping_n_s_per_m
    );
    assert!(
        (t.grain_force_mean_n / (-m * cfg.cell.g_m_per_s2) - 1.0).abs() < 1e-2,
        "mean force {} N",
        t.grain_force_mean_n
    );
}

#[test]
fn wall_clock_pacing_never_delivers_a_batch_before_its_time() {
    let mut cfg = config();
    cfg.cell.load = LoadConfig::Empty;
    cfg.pacing = sim_plant::plant::config::Pacing::WallClock;
    let mut plant = Plant::from_config(&cfg, 1).expect("plant");
    let mut batch = SampleBatch::default();
    let started = std::time::Instant::now();
    for _ in 0..4 {
        plant.read_batch(&mut batch).expect("batch");
    }
    let simulated = 4.0 * cfg.daq.batch_frames as f64 / cfg.daq.sample_rate_hz;
    // A lower bound only (sleeping never ends early); no upper bound on a shared machine.
    assert!(
        started.elapsed().as_secs_f64() >= simulated,
        "{} s of samples delivered after {:?}",
        simulated,
        started.elapsed()
    );
}

#[test]
fn the_plant_and_its_handles_can_move_to_other_threads() {
    fn send<T: Send + 'static>(_: &T) {}
    let plant = Plant::from_config(&config(), 1).expect("plant");
    send(&plant);
    let shared = plant.into_shared();
    send(&shared.drive());
    send(&shared.samples());
    send(&shared.trigger());
    let mut samples = shared.samples();
    let reader = std::thread::spawn(move || {
        let mut batch = SampleBatch::default();
        samples.read_batch(&mut batch).map(|_| batch.frames())
    });
    let frames = reader.join().expect("reader thread").expect("batch");
    assert_eq!(frames, config().daq.batch_frames);
}
