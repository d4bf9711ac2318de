//! The run's configuration: one TOML file, read through serde, every key documented with its
//! unit and default, unknown keys rejected.
//!
//! Every table and key is optional: a missing key takes the default written in its doc
//! comment. Errors name the file, the key and the reason ([`ConfigError`]).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// A whole `shakerd` configuration.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// `[run]`: seed, length and output directory of a run.
    pub run: RunConfig,
    /// `[sensor]`: how the acceleration and phase-reference channels are interpreted.
    pub sensor: SensorConfig,
    /// `[control]`: setpoint, PID gains and cadence.
    pub control: ControlConfig,
    /// `[limits]`: drive limits and the abort limit on Γ.
    pub limits: LimitsConfig,
    /// `[supervisor]`: soft start/stop and the fault detectors.
    pub supervisor: SupervisorConfig,
    /// `[recorder]`: MCAP chunking, compression, flushing and rotation.
    pub recorder: RecorderConfig,
    /// `[camera]`: the trigger pattern of a video.
    pub camera: CameraConfig,
    /// `[protocol]`: the run's schedule of setpoints and videos.
    pub protocol: ProtocolConfig,
    /// `[api]`: the control socket.
    pub api: ApiConfig,
    /// `[plant]`: the in-process simulated plant (`sim_plant::plant::PlantConfig`, whose
    /// keys are documented in `configs/sim.toml`). Absent means no in-process plant.
    /// Ignored by the daemon when `[devices]` is present (see [`Config::rig_kind`]).
    pub plant: Option<sim_plant::plant::PlantConfig>,
    /// `[devices]`: the rig's instruments on serial ports or TCP (a real rig, or `cellsim
    /// serve`'s virtual instruments). Present ⇒ the daemon drives these and ignores
    /// `[plant]`, which is then only read by `cellsim serve`. Default absent.
    pub devices: Option<DevicesConfig>,
}

/// What drives a run, from the tables present ([`Config::rig_kind`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RigKind {
    /// `[plant]` without `[devices]`: the in-process simulated plant.
    Plant,
    /// `[devices]` (with or without `[plant]`): instruments through the serial/TCP drivers.
    Devices,
}

/// `[devices]`: the three instruments of the rig. All three are required when the table is
/// present.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DevicesConfig {
    /// `[devices.generator]`: the SCPI function generator that drives the amplifier.
    pub generator: GeneratorDevice,
    /// `[devices.daq]`: the ADC streamer (acceleration and phase reference).
    pub daq: DaqDevice,
    /// `[devices.trigger]`: the camera trigger box.
    pub trigger: TriggerDevice,
    /// `[devices.reconnect]`: what the daemon does when the DAQ or the generator is lost
    /// mid-run. Default: disabled (the run ends cleanly, drive safe if it can be reached).
    #[serde(default)]
    pub reconnect: ReconnectConfig,
}

/// `[devices.reconnect]`: reopening a lost DAQ or generator with exponential backoff.
///
/// When the DAQ is lost (`sensor_lost`, `sensor_timeout`, `stream_ended`) the drive is ramped
/// down and made safe as always. Disabled, the run then ends. Enabled, the daemon waits in
/// the `reconnecting` phase (drive safe, generator output off) and reopens the DAQ after
/// `initial_backoff_s`, then after waits multiplied by `backoff_factor` up to
/// `max_backoff_s`, until it answers (`reconnected`: the supervisor starts again from
/// `starting`, with a soft start to the setpoint the schedule had at the loss; the
/// protocol's clock is paused for the outage) or until `max_attempts` or
/// `give_up_after_s` (`reconnect_gave_up`: the run ends). Every attempt is an event.
/// A signal, an operator stop or the run's duration end the run during the outage too.
///
/// When the generator is lost and cannot be switched off (`drive_error` with "making the
/// drive safe FAILED"), its output state is unknown: enabled, the daemon reopens it the same
/// way (its set-up, `*RST` and `OUTP OFF`, is the first thing it gets), recording the DAQ's
/// samples meanwhile (phase `reconnecting`), then starts again from `starting`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReconnectConfig {
    /// Reconnect at all. Default false.
    pub enabled: bool,
    /// Wait before the first attempt (from the drive being safe, or from the generator's
    /// failure), in s. Default 0.5 s.
    pub initial_backoff_s: f64,
    /// Factor between successive waits (≥ 1). Default 2.
    pub backoff_factor: f64,
    /// Longest wait between attempts, in s (≥ `initial_backoff_s`). Default 8 s.
    pub max_backoff_s: f64,
    /// Attempts per outage before giving up; 0 = no limit but `give_up_after_s`.
    /// Default 0.
    pub max_attempts: u32,
    /// Give up when the outage has lasted this long (from the loss, wall clock), in s.
    /// Default 60 s.
    pub give_up_after_s: f64,
}

impl Default for ReconnectConfig {
    fn default() -> Self {
        ReconnectConfig {
            enabled: false,
            initial_backoff_s: 0.5,
            backoff_factor: 2.0,
            max_backoff_s: 8.0,
            max_attempts: 0,
            give_up_after_s: 60.0,
        }
    }
}

impl ReconnectConfig {
    /// The wait before attempt `n` (1-based), in s: `initial_backoff_s ×
    /// backoff_factor^(n−1)`, capped at `max_backoff_s`.
    pub fn backoff_s(&self, n: u32) -> f64 {
        let exp = i32::try_from(n.saturating_sub(1)).unwrap_or(i32::MAX);
        (self.initial_backoff_s * self.backoff_factor.powi(exp)).min(self.max_backoff_s)
    }

    /// After failed attempt `attempt` (1-based) to reopen `device`, `elapsed` into the
    /// outage: the wait before the next attempt, in s, or (`Err`) the message giving up,
    /// when `max_attempts` are made or the next attempt would come after
    /// `give_up_after_s`. The one schedule of the DAQ's and the generator's reconnections.
    pub fn after_failure(
        &self,
        device: &str,
        attempt: u32,
        elapsed: std::time::Duration,
    ) -> Result<f64, String> {
        let next = self.backoff_s(attempt + 1);
        let elapsed = elapsed.as_secs_f64();
        let why = if self.max_attempts > 0 && attempt >= self.max_attempts {
            format!("{attempt} attempts made (devices.reconnect.max_attempts)")
        } else if elapsed + next > self.give_up_after_s {
            format!(
                "the next attempt would come {:.3} s after the loss, past \
                 devices.reconnect.give_up_after_s = {} s",
                elapsed + next,
                self.give_up_after_s
            )
        } else {
            return Ok(next);
        };
        Err(format!("{device} not reopened after {elapsed:.3} s: {why}"))
    }

    /// The plan in words, for the log: "reopening `device` after …".
    pub fn plan(&self, device: &str) -> String {
        format!(
            "reopening {device} after {} s, waits ×{} up to {} s, giving up after {} s{}",
            self.initial_backoff_s,
            self.backoff_factor,
            self.max_backoff_s,
            self.give_up_after_s,
            if self.max_attempts > 0 {
                format!(" or {} attempts", self.max_attempts)
            } else {
                String::new()
            }
        )
    }
}

/// A generator's output-load setting (`OUTP:LOAD`), or what its output really drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum LoadSetting {
    /// High impedance (`OUTP:LOAD INF`; an amplifier input).
    HighZ,
    /// 50 Ω (`OUTP:LOAD 50`; the instruments' power-on default).
    FiftyOhm,
}

impl LoadSetting {
    /// The driver's value.
    pub fn to_driver(self) -> drivers::scpi::Load {
        match self {
            LoadSetting::HighZ => drivers::scpi::Load::HighZ,
            LoadSetting::FiftyOhm => drivers::scpi::Load::Ohms50,
        }
    }
}

/// `[devices.generator]`: exactly one of `path` (RS-232) and `tcp` (LAN, raw SCPI socket).
/// The drive frequency is `sensor.drive_frequency_hz`; the largest amplitude is
/// `limits.amplitude_max_v` (real volts peak at the amplifier input).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct GeneratorDevice {
    /// Serial device of an RS-232 instrument (33120A/33250A class), e.g. `/dev/ttyUSB0`.
    /// Default absent.
    pub path: Option<PathBuf>,
    /// Baud rate of the serial port (8N1). Default 9600 (the instruments' usual setting;
    /// ignored by a pseudo-terminal).
    pub baud: u32,
    /// `host:port` of a LAN instrument's raw SCPI socket (33220A/33500B class: port 5025).
    /// Default absent.
    pub tcp: Option<String>,
    /// The output-load setting programmed (`OUTP:LOAD`). Default `"high-z"`.
    pub load_setting: LoadSetting,
    /// What the output really drives; the driver corrects the programmed amplitude so the
    /// daemon's volts are the real ones at this load. Default `"high-z"` (an amplifier
    /// input).
    pub actual_load: LoadSetting,
    /// Smallest amplitude the instrument produces, in V peak; a smaller command switches
    /// the output off. Default 0.005 V.
    pub min_amplitude_v: f64,
    /// Shortest interval between two amplitude commands, in s (later ones are held and
    /// merged). Default 0.02 s.
    pub min_update_interval_s: f64,
    /// Send `*RST` before the set-up. Default true.
    pub reset: bool,
    /// Deadline of each reply, in s. The make-safe wait it implies
    /// ([`GeneratorDevice::safe_wait_s`], 1.7 s at this default) must be shorter than
    /// `supervisor.watchdog_timeout_s`, so a rig needs a watchdog above the default 1 s
    /// (`configs/rig.toml`: 2 s). Default 0.5 s.
    pub reply_timeout_s: f64,
}

impl GeneratorDevice {
    /// How long making the drive safe waits for the generator's confirmation, in s:
    /// `3 × reply_timeout_s + 0.2`, for an amplitude command in flight and then `OUTP OFF`,
    /// each a command and its `SYST:ERR?` reply, plus a margin. The control thread makes no
    /// heartbeat meanwhile, so this must stay below `supervisor.watchdog_timeout_s`.
    pub fn safe_wait_s(&self) -> f64 {
        3.0 * self.reply_timeout_s + 0.2
    }
}

impl Default for GeneratorDevice {
    fn default() -> Self {
        GeneratorDevice {
            path: None,
            baud: 9600,
            tcp: None,
            load_setting: LoadSetting::HighZ,
            actual_load: LoadSetting::HighZ,
            min_amplitude_v: 0.005,
            min_update_interval_s: 0.02,
            reset: true,
            reply_timeout_s: 0.5,
        }
    }
}

/// `[devices.daq]`: the ADC streamer (`drivers/PROTOCOLS.md`). It streams two channels, in
/// this order: `accel` (acceleration, V) and `ref` (phase reference, V), as the simulated
/// plant's DAQ.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaqDevice {
    /// Serial device, e.g. `/dev/ttyACM0`. Required.
    pub path: PathBuf,
    /// Baud rate (ignored by USB CDC devices and pseudo-terminals). Default 921600.
    pub baud: u32,
    /// Sample rate, in Hz; against `cellsim serve` it must equal `plant.daq.sample_rate_hz`.
    /// Default 10240 Hz.
    pub sample_rate_hz: f64,
    /// Input range, ± V full scale. Default 5 V.
    pub range_v: f64,
    /// Frames per binary frame. Default 256 (25 ms at 10.24 kHz).
    pub block_frames: u16,
    /// Deadline of each command reply, in s. Default 1 s.
    pub reply_timeout_s: f64,
    /// Longest silence of the stream before the source reports the DAQ lost, in s; must be
    /// below `supervisor.sensor_timeout_s`, so the driver's detector fires first (it says
    /// why). Default 0.3 s.
    pub data_timeout_s: f64,
}

impl Default for DaqDevice {
    fn default() -> Self {
        DaqDevice {
            path: PathBuf::new(),
            baud: 921_600,
            sample_rate_hz: 10240.0,
            range_v: 5.0,
            block_frames: 256,
            reply_timeout_s: 1.0,
            data_timeout_s: 0.3,
        }
    }
}

/// `[devices.trigger]`: the camera trigger box (`drivers/PROTOCOLS.md`); it counts ticks
/// at the DAQ's sample rate, on the DAQ's clock.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct TriggerDevice {
    /// Serial device, e.g. `/dev/ttyACM1`. Required.
    pub path: PathBuf,
    /// Baud rate. Default 115200.
    pub baud: u32,
    /// Deadline of each command reply, in s. Default 0.5 s.
    pub reply_timeout_s: f64,
}

impl Default for TriggerDevice {
    fn default() -> Self {
        TriggerDevice {
            path: PathBuf::new(),
            baud: 115_200,
            reply_timeout_s: 0.5,
        }
    }
}

/// `[run]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Seed of the simulated plant's random numbers. Default 1.
    pub seed: u64,
    /// Device time at which the run begins its soft stop, in s; `0` = only when the protocol
    /// ends or a signal arrives. `--duration` overrides it. Default 60 s.
    pub duration_s: f64,
    /// Directory the MCAP files go to; `--out` overrides it. Default `"runs"`.
    pub out_dir: PathBuf,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            seed: 1,
            duration_s: 60.0,
            out_dir: PathBuf::from("runs"),
        }
    }
}

/// `[sensor]`: the measurement chain as the daemon sees it.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Accelerometer sensitivity at the DAQ input, in V per g (g = 9.80665 m/s²); Γ is the
    /// fundamental acceleration amplitude in volts divided by it. Default 0.1 V/g.
    pub accel_sensitivity_v_per_g: f64,
    /// Nominal drive frequency, in Hz. A cycle of the phase reference whose frequency is off
    /// by more than `frequency_tolerance` (relative) is rejected. Default 70 Hz.
    pub drive_frequency_hz: f64,
    /// Accepted relative deviation of a reference cycle's frequency from
    /// `drive_frequency_hz`. Default 0.2.
    pub frequency_tolerance: f64,
    /// Hysteresis of the reference's zero-crossing detector, as a fraction of the previous
    /// cycle's peak amplitude. Default 0.1.
    pub ref_hysteresis_fraction: f64,
    /// Smallest hysteresis of the reference's zero-crossing detector, in V; a reference
    /// below it gives no cycles. Default 0.005 V.
    pub ref_min_hysteresis_v: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            accel_sensitivity_v_per_g: 0.1,
            drive_frequency_hz: 70.0,
            frequency_tolerance: 0.2,
            ref_hysteresis_fraction: 0.1,
            ref_min_hysteresis_v: 0.005,
        }
    }
}

/// `[control]`: the Γ loop.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// Γ setpoint (dimensionless) held after the soft start when the protocol is empty.
    /// Default 2.75: where the embedded MD plant's fluid is metastable (its calibration in
    /// `configs/sim.toml`; the paper's experiment runs at ≈ 2.3).
    pub setpoint: f64,
    /// Lowest setpoint the protocol or the API may ask for. Default 0.5.
    pub setpoint_min: f64,
    /// Highest setpoint the protocol or the API may ask for; must stay below
    /// `limits.gamma_abort`. Default 3.0.
    pub setpoint_max: f64,
    /// The PID runs every this many drive cycles, on their mean Γ. Default 1.
    pub cycles_per_update: u32,
    /// Proportional gain, in V per unit Γ error. Default 1.0 V: tuned on the embedded MD
    /// plant (≈ 0.8 Γ/V behind a constant-power amplifier with a 0.5 s power loop) over
    /// 300 s with transitions: Γ std 0.45 % of the setpoint (kp 0.5, ti 0.15 s gave 0.65 %;
    /// kp 1.5 oscillated).
    pub kp: f64,
    /// Integral time, in s; `0` = no integral action. Default 0.1 s.
    pub ti_s: f64,
    /// Derivative time, in s; `0` = none. Default 0.
    pub td_s: f64,
    /// Derivative filter time constant, in s. Default 0.01 s.
    pub tf_s: f64,
    /// Setpoint weight of the P term (0..=1). Default 1.
    pub b: f64,
    /// Anti-windup tracking time, in s. Default 0.1 s (= `ti_s`, as for a PI).
    pub tt_s: f64,
    /// Rate of the ramp an operator's setpoint step is turned into, in Γ per s (> 0), so a
    /// step never jumps at once. Default 0.5 /s.
    pub setpoint_rate_per_s: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig {
            setpoint: 2.75,
            setpoint_min: 0.5,
            setpoint_max: 3.0,
            cycles_per_update: 1,
            kp: 1.0,
            ti_s: 0.1,
            td_s: 0.0,
            tf_s: 0.01,
            b: 1.0,
            tt_s: 0.1,
            setpoint_rate_per_s: 0.5,
        }
    }
}

/// `[limits]`: what the drive may never do.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    /// Largest drive amplitude, in V peak at the amplifier input. Default 5 V.
    pub amplitude_max_v: f64,
    /// Largest rate of change of the drive amplitude, in V/s. Default 5 V/s.
    pub slew_rate_v_per_s: f64,
    /// Γ above which the run aborts: the drive goes to its safe state at once. Default 4.
    pub gamma_abort: f64,
    /// Largest |a| of a raw accelerometer sample, in g (the sample in volts divided by
    /// `sensor.accel_sensitivity_v_per_g`); one sample above it aborts the run, whatever the
    /// Γ estimator says. Must exceed `limits.gamma_abort`. Default 10 g.
    pub accel_peak_max_g: f64,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        LimitsConfig {
            amplitude_max_v: 5.0,
            slew_rate_v_per_s: 5.0,
            gamma_abort: 4.0,
            accel_peak_max_g: 10.0,
        }
    }
}

/// `[supervisor]`: soft start and stop, and the fault detectors.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorConfig {
    /// Drive amplitude the run starts with, open loop, until the reference locks, in V peak;
    /// with `[devices]`, at least `devices.generator.min_amplitude_v`. Default 0.05 V.
    pub initial_amplitude_v: f64,
    /// Rate of the soft start's setpoint ramp from the first measured Γ to the target, in
    /// Γ per s. Default 1 /s.
    pub soft_start_rate_per_s: f64,
    /// Longest soft start, in s of device time: a soft start that has not reached `running`
    /// this long after it began is a fault. Default 60 s.
    pub soft_start_timeout_s: f64,
    /// Rate at which a soft stop ramps the drive down, in V/s; at most
    /// `limits.slew_rate_v_per_s`. Default 2 V/s.
    pub soft_stop_rate_v_per_s: f64,
    /// Sensor loss: no sample batch for this long (wall clock), in s; with `[devices]`, above
    /// `devices.daq.data_timeout_s`. Default 0.5 s.
    pub sensor_timeout_s: f64,
    /// Sensor loss: no reference cycle for this long on the device clock while driving, in
    /// s. Default 0.2 s.
    pub reference_timeout_s: f64,
    /// Flat signal: the acceleration's peak-to-peak below this, in V, for
    /// `flat_cycles` cycles while the drive is above `min_drive_for_checks_v`.
    /// Default 0.002 V.
    pub flat_accel_v: f64,
    /// Consecutive flat cycles that declare the sensor lost. Default 20.
    pub flat_cycles: u32,
    /// Implausible signal: a per-cycle Γ above this (or not finite), whatever the drive.
    /// Must exceed `limits.gamma_abort`. Default 20.
    pub gamma_implausible: f64,
    /// Drive amplitude above which the flat-signal and open-loop checks are active, in V.
    /// Default 0.1 V.
    pub min_drive_for_checks_v: f64,
    /// Open loop: the drive at its limit while Γ is below this fraction of the setpoint for
    /// `open_loop_time_s`. Default 0.5.
    pub open_loop_fraction: f64,
    /// Open loop: how long the condition must last, in s of device time. Default 1 s.
    pub open_loop_time_s: f64,
    /// Watchdog: the control thread must make progress at least this often (wall clock), in
    /// s; otherwise the watchdog makes the drive safe. In virtual time the control thread
    /// computes the plant itself, so a plant batch slower than this trips it too. With
    /// `[devices]` it must exceed the generator's make-safe wait
    /// ([`GeneratorDevice::safe_wait_s`]: 1.7 s at the default reply timeout), so a rig
    /// needs more than this default. Default 1 s.
    pub watchdog_timeout_s: f64,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        SupervisorConfig {
            initial_amplitude_v: 0.05,
            soft_start_rate_per_s: 1.0,
            soft_start_timeout_s: 60.0,
            soft_stop_rate_v_per_s: 2.0,
            sensor_timeout_s: 0.5,
            reference_timeout_s: 0.2,
            flat_accel_v: 0.002,
            flat_cycles: 20,
            gamma_implausible: 20.0,
            min_drive_for_checks_v: 0.1,
            open_loop_fraction: 0.5,
            open_loop_time_s: 1.0,
            watchdog_timeout_s: 1.0,
        }
    }
}

/// `[recorder]`: the MCAP files.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// Target uncompressed chunk size, in bytes. Default 1 MiB.
    pub chunk_size_bytes: u64,
    /// zstd level (1..=19). Default 3.
    pub zstd_level: u32,
    /// Close the open chunk and flush the file at least this often (wall clock), in s, so a
    /// killed process loses at most this much. Default 1 s.
    pub flush_interval_s: f64,
    /// Start a new file when the current one reaches this size, in bytes. Default 1 GiB.
    pub rotate_size_bytes: u64,
    /// Start a new file after this much device time, in s; `0` = never. Default 3600 s.
    pub rotate_duration_s: f64,
    /// Capacity of the ring from the control thread to the recorder, in records. Default
    /// 65536.
    pub ring_capacity: usize,
    /// Frames per recorded raw-sample message: batches from the source are regrouped to
    /// this size. Default 1000.
    pub frames_per_message: usize,
    /// A write failure of the recorder (disk full, I/O error) stops the run safely: the
    /// drive ramps down as for an operator stop. `false`: the run goes on unrecorded.
    /// Default true.
    pub stop_on_failure: bool,
    /// `fsync` the file at every flush (`flush_interval_s`), so a power cut, not only a
    /// killed process, loses at most that much. Default true.
    pub fsync: bool,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig {
            chunk_size_bytes: 1 << 20,
            zstd_level: 3,
            flush_interval_s: 1.0,
            rotate_size_bytes: 1 << 30,
            rotate_duration_s: 3600.0,
            ring_capacity: 65536,
            frames_per_message: 1000,
            stop_on_failure: true,
            fsync: true,
        }
    }
}

/// `[camera]`: the pattern of a video (the paper's protocol by default).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Spacing of the two frames of a pair (δt), in s. Default 0.004 s.
    pub pair_spacing_s: f64,
    /// Spacing of successive pairs (Δt), in s. Default 0.2 s.
    pub period_s: f64,
    /// Longest video the camera's memory holds, in s. Default 300 s.
    pub max_video_s: f64,
    /// Delay from the command to the first trigger, in s of device time. Default 0.01 s.
    pub lead_s: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            pair_spacing_s: 0.004,
            period_s: 0.2,
            max_video_s: 300.0,
            lead_s: 0.01,
        }
    }
}

/// `[protocol]`: the run's schedule. Times count from the end of the soft start (the
/// moment Γ first reaches the first setpoint), on the device clock.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProtocolConfig {
    /// `[[protocol.step]]`, executed in order; empty = hold `control.setpoint`. After the
    /// last step the run soft-stops.
    pub step: Vec<Step>,
    /// `[[protocol.video]]`: camera videos.
    pub video: Vec<VideoWindow>,
}

/// One step of a protocol.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum Step {
    /// Hold Γ at `gamma` for `duration_s` seconds.
    Hold {
        /// Setpoint (dimensionless).
        gamma: f64,
        /// Duration, in s.
        duration_s: f64,
    },
    /// Ramp the setpoint linearly from its current value to `gamma` over `duration_s`.
    Ramp {
        /// Final setpoint (dimensionless).
        gamma: f64,
        /// Duration, in s.
        duration_s: f64,
    },
    /// The paper's quench: hold `settle_gamma` (Γ_f, default 2) for `settle_s`, then jump
    /// to `gamma` and hold it for `duration_s`.
    SettleThenJump {
        /// Settling setpoint Γ_f. Default 2.
        #[serde(default = "default_settle_gamma")]
        settle_gamma: f64,
        /// Settling time, in s.
        settle_s: f64,
        /// Setpoint after the jump.
        gamma: f64,
        /// Time held after the jump, in s.
        duration_s: f64,
    },
}

fn default_settle_gamma() -> f64 {
    2.0
}

/// A camera video: start at `start_s` (protocol time), last `duration_s`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct VideoWindow {
    /// Start, in s of protocol time.
    pub start_s: f64,
    /// Length, in s; at most `camera.max_video_s`.
    pub duration_s: f64,
}

/// `[api]`: the control socket.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApiConfig {
    /// Path of the Unix socket (mode 0600); absent = no API. `--socket` overrides it.
    /// Default absent.
    pub socket: Option<PathBuf>,
}

/// What is wrong with a configuration.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The file.
        file: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not TOML, or a key unknown, misspelt or of the wrong type.
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// toml's message: line, column, key and reason.
        message: String,
    },
    /// A value out of its range.
    #[error("{file}: key `{key}`: {reason}")]
    Invalid {
        /// The file.
        file: String,
        /// Dotted key path.
        key: String,
        /// Why the value is refused.
        reason: String,
    },
}

/// The embedded default configuration: `configs/sim.toml`, the in-process plant in virtual
/// time with the daemon's defaults.
pub const EMBEDDED_DEFAULT: &str = include_str!("../../configs/sim.toml");

/// Name under which the embedded default appears in messages and logs.
pub const EMBEDDED_NAME: &str = "<embedded configs/sim.toml>";

impl Config {
    /// The embedded default configuration.
    pub fn embedded() -> Result<Config, ConfigError> {
        Config::parse(EMBEDDED_DEFAULT, EMBEDDED_NAME)
    }

    /// Read and validate a configuration file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            file: file.clone(),
            source,
        })?;
        Config::parse(&text, &file)
    }

    /// Parse and validate configuration text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Config, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            file: file.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        config
            .validate()
            .map_err(|(key, reason)| ConfigError::Invalid {
                file: file.to_string(),
                key,
                reason,
            })?;
        Ok(config)
    }

    /// What drives a run: `[devices]` if present (then `[plant]` is ignored), else
    /// `[plant]`; neither is a [`ConfigError::Invalid`] naming both tables.
    pub fn rig_kind(&self) -> Result<RigKind, (String, String)> {
        match (&self.devices, &self.plant) {
            (Some(_), _) => Ok(RigKind::Devices),
            (None, Some(_)) => Ok(RigKind::Plant),
            (None, None) => Err((
                "plant".into(),
                "the config has neither a [plant] table (in-process simulated plant) nor a \
                 [devices] table (instruments on serial ports or TCP): nothing to drive"
                    .into(),
            )),
        }
    }

    /// Check ranges and the relations between keys; `Err((key, reason))`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        fn pos(key: &str, v: f64) -> Result<(), (String, String)> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err((key.into(), format!("must be a finite number > 0 (got {v})")))
            }
        }
        fn nonneg(key: &str, v: f64) -> Result<(), (String, String)> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err((
                    key.into(),
                    format!("must be a finite number >= 0 (got {v})"),
                ))
            }
        }
        fn check(ok: bool, key: &str, reason: String) -> Result<(), (String, String)> {
            if ok {
                Ok(())
            } else {
                Err((key.into(), reason))
            }
        }
        let c = self;
        nonneg("run.duration_s", c.run.duration_s)?;
        pos(
            "sensor.accel_sensitivity_v_per_g",
            c.sensor.accel_sensitivity_v_per_g,
        )?;
        pos("sensor.drive_frequency_hz", c.sensor.drive_frequency_hz)?;
        pos("sensor.frequency_tolerance", c.sensor.frequency_tolerance)?;
        check(
            c.sensor.frequency_tolerance < 1.0,
            "sensor.frequency_tolerance",
            format!("must be < 1 (got {})", c.sensor.frequency_tolerance),
        )?;
        nonneg(
            "sensor.ref_hysteresis_fraction",
            c.sensor.ref_hysteresis_fraction,
        )?;
        check(
            c.sensor.ref_hysteresis_fraction < 1.0,
            "sensor.ref_hysteresis_fraction",
            format!("must be < 1 (got {})", c.sensor.ref_hysteresis_fraction),
        )?;
        pos("sensor.ref_min_hysteresis_v", c.sensor.ref_min_hysteresis_v)?;

        pos("control.setpoint_min", c.control.setpoint_min)?;
        pos("control.setpoint_max", c.control.setpoint_max)?;
        check(
            c.control.setpoint_min <= c.control.setpoint_max,
            "control.setpoint_min",
            format!(
                "must not exceed control.setpoint_max ({} > {})",
                c.control.setpoint_min, c.control.setpoint_max
            ),
        )?;
        check(
            c.control.setpoint >= c.control.setpoint_min
                && c.control.setpoint <= c.control.setpoint_max,
            "control.setpoint",
            format!(
                "must lie in [control.setpoint_min, control.setpoint_max] = [{}, {}] (got {})",
                c.control.setpoint_min, c.control.setpoint_max, c.control.setpoint
            ),
        )?;
        check(
            c.control.cycles_per_update >= 1,
            "control.cycles_per_update",
            "must be at least 1".into(),
        )?;
        pos("control.kp", c.control.kp)?;
        nonneg("control.ti_s", c.control.ti_s)?;
        nonneg("control.td_s", c.control.td_s)?;
        pos("control.tf_s", c.control.tf_s)?;
        check(
            (0.0..=1.0).contains(&c.control.b),
            "control.b",
            format!("must lie in [0, 1] (got {})", c.control.b),
        )?;
        pos("control.tt_s", c.control.tt_s)?;
        pos("control.setpoint_rate_per_s", c.control.setpoint_rate_per_s)?;

        pos("limits.amplitude_max_v", c.limits.amplitude_max_v)?;
        pos("limits.slew_rate_v_per_s", c.limits.slew_rate_v_per_s)?;
        pos("limits.gamma_abort", c.limits.gamma_abort)?;
        check(
            c.control.setpoint_max < c.limits.gamma_abort,
            "control.setpoint_max",
            format!(
                "must be below limits.gamma_abort ({} >= {})",
                c.control.setpoint_max, c.limits.gamma_abort
            ),
        )?;
        pos("limits.accel_peak_max_g", c.limits.accel_peak_max_g)?;
        check(
            c.limits.accel_peak_max_g > c.limits.gamma_abort,
            "limits.accel_peak_max_g",
            format!(
                "must exceed limits.gamma_abort ({} g <= {}): a raw sample's peak is at least \
                 the fundamental's amplitude Γ, so a lower limit would abort below the Γ limit",
                c.limits.accel_peak_max_g, c.limits.gamma_abort
            ),
        )?;

        let s = &c.supervisor;
        pos("supervisor.initial_amplitude_v", s.initial_amplitude_v)?;
        check(
            s.initial_amplitude_v <= c.limits.amplitude_max_v,
            "supervisor.initial_amplitude_v",
            format!(
                "must not exceed limits.amplitude_max_v ({} > {})",
                s.initial_amplitude_v, c.limits.amplitude_max_v
            ),
        )?;
        pos("supervisor.soft_start_rate_per_s", s.soft_start_rate_per_s)?;
        pos("supervisor.soft_start_timeout_s", s.soft_start_timeout_s)?;
        pos(
            "supervisor.soft_stop_rate_v_per_s",
            s.soft_stop_rate_v_per_s,
        )?;
        check(
            s.soft_stop_rate_v_per_s <= c.limits.slew_rate_v_per_s,
            "supervisor.soft_stop_rate_v_per_s",
            format!(
                "must not exceed limits.slew_rate_v_per_s ({} V/s > {} V/s): a soft stop may \
                 not move the drive faster than the drive's slew limit",
                s.soft_stop_rate_v_per_s, c.limits.slew_rate_v_per_s
            ),
        )?;
        pos("supervisor.sensor_timeout_s", s.sensor_timeout_s)?;
        pos("supervisor.reference_timeout_s", s.reference_timeout_s)?;
        nonneg("supervisor.flat_accel_v", s.flat_accel_v)?;
        check(
            s.flat_cycles >= 1,
            "supervisor.flat_cycles",
            "must be at least 1".into(),
        )?;
        pos("supervisor.gamma_implausible", s.gamma_implausible)?;
        check(
            s.gamma_implausible > c.limits.gamma_abort,
            "supervisor.gamma_implausible",
            format!(
                "must exceed limits.gamma_abort ({} <= {})",
                s.gamma_implausible, c.limits.gamma_abort
            ),
        )?;
        nonneg(
            "supervisor.min_drive_for_checks_v",
            s.min_drive_for_checks_v,
        )?;
        check(
            s.open_loop_fraction > 0.0 && s.open_loop_fraction < 1.0,
            "supervisor.open_loop_fraction",
            format!("must lie in (0, 1) (got {})", s.open_loop_fraction),
        )?;
        pos("supervisor.open_loop_time_s", s.open_loop_time_s)?;
        pos("supervisor.watchdog_timeout_s", s.watchdog_timeout_s)?;

        let r = &c.recorder;
        check(
            r.chunk_size_bytes >= 1024,
            "recorder.chunk_size_bytes",
            format!("must be at least 1024 (got {})", r.chunk_size_bytes),
        )?;
        check(
            (1..=19).contains(&r.zstd_level),
            "recorder.zstd_level",
            format!("must lie in 1..=19 (got {})", r.zstd_level),
        )?;
        pos("recorder.flush_interval_s", r.flush_interval_s)?;
        check(
            r.rotate_size_bytes >= r.chunk_size_bytes,
            "recorder.rotate_size_bytes",
            format!(
                "must be at least recorder.chunk_size_bytes ({} < {})",
                r.rotate_size_bytes, r.chunk_size_bytes
            ),
        )?;
        nonneg("recorder.rotate_duration_s", r.rotate_duration_s)?;
        check(
            r.ring_capacity >= 64,
            "recorder.ring_capacity",
            format!("must be at least 64 (got {})", r.ring_capacity),
        )?;
        check(
            r.frames_per_message >= 1,
            "recorder.frames_per_message",
            "must be at least 1".into(),
        )?;

        c.gains()
            .validate()
            .map_err(|e| ("control".to_string(), format!("PID gains refused: {e}")))?;

        if let Some(p) = &c.plant {
            use sim_plant::plant::PlantError;
            if let Err(e) = p.validate() {
                return Err(match e {
                    PlantError::Config { field, reason } => (format!("plant.{field}"), reason),
                    other => ("plant".into(), other.to_string()),
                });
            }
        }

        if let Some(d) = &c.devices {
            let g = &d.generator;
            match (&g.path, &g.tcp) {
                (Some(_), Some(_)) | (None, None) => {
                    return Err((
                        "devices.generator".into(),
                        "give exactly one of `path` (serial port) and `tcp` (host:port)".into(),
                    ))
                }
                (None, Some(addr)) => {
                    check(
                        addr.parse::<std::net::SocketAddr>().is_ok(),
                        "devices.generator.tcp",
                        format!("must be an address like \"192.168.1.20:5025\" (got {addr:?})"),
                    )?;
                }
                (Some(_), None) => {}
            }
            check(g.baud > 0, "devices.generator.baud", "must be > 0".into())?;
            nonneg("devices.generator.min_amplitude_v", g.min_amplitude_v)?;
            nonneg(
                "devices.generator.min_update_interval_s",
                g.min_update_interval_s,
            )?;
            pos("devices.generator.reply_timeout_s", g.reply_timeout_s)?;
            check(
                g.safe_wait_s() < s.watchdog_timeout_s,
                "devices.generator.reply_timeout_s",
                format!(
                    "the make-safe wait it implies, 3 × devices.generator.reply_timeout_s + \
                     0.2 s with reply_timeout_s = {} s, must be below \
                     supervisor.watchdog_timeout_s ({} s >= {} s): a make-safe wait longer \
                     than the watchdog, which gets no heartbeat meanwhile, trips it; raise \
                     supervisor.watchdog_timeout_s or lower the reply timeout",
                    g.reply_timeout_s,
                    g.safe_wait_s(),
                    s.watchdog_timeout_s
                ),
            )?;
            check(
                s.initial_amplitude_v >= g.min_amplitude_v,
                "supervisor.initial_amplitude_v",
                format!(
                    "must be at least devices.generator.min_amplitude_v ({} V < {} V): the \
                     generator cannot output less, a smaller command switches its output off",
                    s.initial_amplitude_v, g.min_amplitude_v
                ),
            )?;
            let q = &d.daq;
            check(
                !q.path.as_os_str().is_empty(),
                "devices.daq.path",
                "is required".into(),
            )?;
            check(q.baud > 0, "devices.daq.baud", "must be > 0".into())?;
            pos("devices.daq.sample_rate_hz", q.sample_rate_hz)?;
            check(
                q.sample_rate_hz > 4.0 * c.sensor.drive_frequency_hz,
                "devices.daq.sample_rate_hz",
                format!(
                    "must exceed 4 × sensor.drive_frequency_hz ({} <= {})",
                    q.sample_rate_hz,
                    4.0 * c.sensor.drive_frequency_hz
                ),
            )?;
            pos("devices.daq.range_v", q.range_v)?;
            check(
                q.block_frames >= 1,
                "devices.daq.block_frames",
                "must be at least 1".into(),
            )?;
            pos("devices.daq.reply_timeout_s", q.reply_timeout_s)?;
            pos("devices.daq.data_timeout_s", q.data_timeout_s)?;
            check(
                q.data_timeout_s < s.sensor_timeout_s,
                "devices.daq.data_timeout_s",
                format!(
                    "must be below supervisor.sensor_timeout_s ({} s >= {} s): the driver's \
                     silence detector must fire before the supervisor's, so the loss is \
                     reported with the driver's reason",
                    q.data_timeout_s, s.sensor_timeout_s
                ),
            )?;
            let t = &d.trigger;
            check(
                !t.path.as_os_str().is_empty(),
                "devices.trigger.path",
                "is required".into(),
            )?;
            check(t.baud > 0, "devices.trigger.baud", "must be > 0".into())?;
            pos("devices.trigger.reply_timeout_s", t.reply_timeout_s)?;
            let r = &d.reconnect;
            pos("devices.reconnect.initial_backoff_s", r.initial_backoff_s)?;
            check(
                r.backoff_factor.is_finite() && r.backoff_factor >= 1.0,
                "devices.reconnect.backoff_factor",
                format!("must be a finite number >= 1 (got {})", r.backoff_factor),
            )?;
            pos("devices.reconnect.max_backoff_s", r.max_backoff_s)?;
            check(
                r.max_backoff_s >= r.initial_backoff_s,
                "devices.reconnect.max_backoff_s",
                format!(
                    "must be at least devices.reconnect.initial_backoff_s ({} < {})",
                    r.max_backoff_s, r.initial_backoff_s
                ),
            )?;
            pos("devices.reconnect.give_up_after_s", r.give_up_after_s)?;
        }

        let k = &c.camera;
        pos("camera.pair_spacing_s", k.pair_spacing_s)?;
        pos("camera.period_s", k.period_s)?;
        check(
            k.pair_spacing_s < k.period_s,
            "camera.pair_spacing_s",
            format!(
                "must be smaller than camera.period_s ({} >= {})",
                k.pair_spacing_s, k.period_s
            ),
        )?;
        pos("camera.max_video_s", k.max_video_s)?;
        nonneg("camera.lead_s", k.lead_s)?;

        let in_bounds = |key: String, g: f64| -> Result<(), (String, String)> {
            check(
                g.is_finite() && g >= c.control.setpoint_min && g <= c.control.setpoint_max,
                &key,
                format!(
                    "must lie in [control.setpoint_min, control.setpoint_max] = [{}, {}] (got {g})",
                    c.control.setpoint_min, c.control.setpoint_max
                ),
            )
        };
        for (i, step) in c.protocol.step.iter().enumerate() {
            let key = |k: &str| format!("protocol.step[{i}].{k}");
            match *step {
                Step::Hold { gamma, duration_s } | Step::Ramp { gamma, duration_s } => {
                    in_bounds(key("gamma"), gamma)?;
                    pos(&key("duration_s"), duration_s)?;
                }
                Step::SettleThenJump {
                    settle_gamma,
                    settle_s,
                    gamma,
                    duration_s,
                } => {
                    in_bounds(key("settle_gamma"), settle_gamma)?;
                    pos(&key("settle_s"), settle_s)?;
                    in_bounds(key("gamma"), gamma)?;
                    pos(&key("duration_s"), duration_s)?;
                }
            }
        }
        for (i, v) in c.protocol.video.iter().enumerate() {
            nonneg(&format!("protocol.video[{i}].start_s"), v.start_s)?;
            pos(&format!("protocol.video[{i}].duration_s"), v.duration_s)?;
            check(
                v.duration_s <= k.max_video_s,
                &format!("protocol.video[{i}].duration_s"),
                format!(
                    "exceeds the camera's memory, camera.max_video_s ({} > {})",
                    v.duration_s, k.max_video_s
                ),
            )?;
        }
        Ok(())
    }

    /// The PID gains this configuration asks for.
    pub fn gains(&self) -> pid::Gains {
        let c = &self.control;
        pid::Gains {
            kp: c.kp,
            ti: if c.ti_s > 0.0 { c.ti_s } else { f64::INFINITY },
            td: c.td_s,
            tf: c.tf_s,
            b: c.b,
            c: 0.0,
            tt: c.tt_s,
            out_min: 0.0,
            out_max: self.limits.amplitude_max_v,
            slew_rate: self.limits.slew_rate_v_per_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_is_valid_and_has_a_plant() {
        let c = Config::embedded().unwrap();
        assert!(c.plant.is_some());
    }

    #[test]
    fn unknown_key_inside_plant_is_refused() {
        let text =
            EMBEDDED_DEFAULT.replace("[plant.shaker]", "[plant.shaker]\nmoving_mas_kg = 1.0");
        let e = Config::parse(&text, "p.toml").unwrap_err();
        assert!(e.to_string().contains("moving_mas_kg"), "{e}");
    }

    #[test]
    fn defaults_are_valid_and_empty_file_gives_defaults() {
        let c = Config::parse("", "empty.toml").unwrap();
        assert_eq!(c, Config::default());
    }

    #[test]
    fn unknown_key_is_refused_with_file_and_key() {
        let e = Config::parse("[control]\nsetpont = 2.3\n", "a.toml").unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with("a.toml:"), "{msg}");
        assert!(msg.contains("setpont"), "{msg}");
        assert!(msg.contains("line 2"), "{msg}");
    }

    #[test]
    fn unknown_table_is_refused() {
        let e = Config::parse("[contrl]\nsetpoint = 2.3\n", "a.toml").unwrap_err();
        assert!(e.to_string().contains("contrl"), "{e}");
    }

    #[test]
    fn wrong_type_is_refused() {
        let e = Config::parse("[control]\nsetpoint = \"high\"\n", "b.toml").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("b.toml") && msg.contains("setpoint"), "{msg}");
    }

    #[test]
    fn out_of_range_names_key_and_reason() {
        let e = Config::parse("[control]\nsetpoint = 3.5\n", "c.toml").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("c.toml: key `control.setpoint`"), "{msg}");
        assert!(msg.contains("3.5"), "{msg}");

        let e = Config::parse("[limits]\ngamma_abort = 2.0\n", "d.toml").unwrap_err();
        assert!(e.to_string().contains("control.setpoint_max"), "{e}");
    }

    #[test]
    fn protocol_steps_parse_and_are_checked() {
        let text = r#"
[[protocol.step]]
kind = "settle_then_jump"
settle_s = 10
gamma = 2.4
duration_s = 100

[[protocol.step]]
kind = "ramp"
gamma = 2.6
duration_s = 20

[[protocol.video]]
start_s = 5
duration_s = 60
"#;
        let c = Config::parse(text, "p.toml").unwrap();
        assert_eq!(
            c.protocol.step[0],
            Step::SettleThenJump {
                settle_gamma: 2.0,
                settle_s: 10.0,
                gamma: 2.4,
                duration_s: 100.0
            }
        );
        let bad = text.replace("gamma = 2.6", "gamma = 9");
        let e = Config::parse(&bad, "p.toml").unwrap_err();
        assert!(e.to_string().contains("protocol.step[1].gamma"), "{e}");
        let long = text.replace("duration_s = 60", "duration_s = 400");
        let e = Config::parse(&long, "p.toml").unwrap_err();
        assert!(e.to_string().contains("camera's memory"), "{e}");
    }

    /// The three instruments with their defaults, and the watchdog long enough for the
    /// generator's make-safe wait (1.7 s at the default reply timeout).
    const DEVICES: &str = r#"
[supervisor]
watchdog_timeout_s = 2.0
[devices.generator]
path = "/dev/ttyUSB0"
[devices.daq]
path = "/dev/ttyACM0"
[devices.trigger]
path = "/dev/ttyACM1"
"#;

    #[test]
    fn devices_take_precedence_over_plant_and_neither_is_an_error() {
        let c = Config::parse(&format!("{EMBEDDED_DEFAULT}\n{DEVICES}"), "d.toml").unwrap();
        assert_eq!(c.rig_kind().unwrap(), RigKind::Devices);
        let d = c.devices.unwrap();
        assert_eq!(d.generator.baud, 9600);
        assert_eq!(d.daq.sample_rate_hz, 10240.0);
        assert_eq!(
            Config::embedded().unwrap().rig_kind().unwrap(),
            RigKind::Plant
        );
        let (key, reason) = Config::parse("", "e.toml").unwrap().rig_kind().unwrap_err();
        assert_eq!(key, "plant");
        assert!(reason.contains("[devices]"), "{reason}");
    }

    #[test]
    fn generator_needs_exactly_one_transport() {
        let both = DEVICES.replace(
            "path = \"/dev/ttyUSB0\"",
            "path = \"/dev/ttyUSB0\"\ntcp = \"127.0.0.1:5025\"",
        );
        let e = Config::parse(&both, "g.toml").unwrap_err();
        assert!(e.to_string().contains("devices.generator"), "{e}");
        let tcp = DEVICES.replace("path = \"/dev/ttyUSB0\"", "tcp = \"127.0.0.1:5025\"");
        assert!(Config::parse(&tcp, "g.toml").is_ok());
        let bad = DEVICES.replace("path = \"/dev/ttyUSB0\"", "tcp = \"localhost\"");
        let e = Config::parse(&bad, "g.toml").unwrap_err();
        assert!(e.to_string().contains("devices.generator.tcp"), "{e}");
    }

    #[test]
    fn devices_need_their_paths_and_known_keys() {
        let e =
            Config::parse(&DEVICES.replace("path = \"/dev/ttyACM0\"", ""), "p.toml").unwrap_err();
        assert!(e.to_string().contains("devices.daq.path"), "{e}");
        let e = Config::parse(
            &DEVICES.replace("[devices.trigger]", "[devices.trigger]\nbaudrate = 9600"),
            "p.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("baudrate"), "{e}");
        let e = Config::parse(
            &DEVICES.replace(
                "[devices.generator]",
                "[devices.generator]\nload_setting = \"75-ohm\"",
            ),
            "p.toml",
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("load_setting") || e.to_string().contains("75-ohm"),
            "{e}"
        );
    }

    #[test]
    fn reconnect_gives_up_at_the_attempt_limit_or_the_time_limit() {
        use std::time::Duration;
        let r = ReconnectConfig {
            enabled: true,
            initial_backoff_s: 1.0,
            backoff_factor: 2.0,
            max_backoff_s: 4.0,
            max_attempts: 0,
            give_up_after_s: 10.0,
        };
        // Attempts at 1, 3, 7 s: after the third fails the next would come at 11 s > 10 s.
        assert_eq!(r.after_failure("daq", 1, Duration::from_secs(1)), Ok(2.0));
        assert_eq!(r.after_failure("daq", 2, Duration::from_secs(3)), Ok(4.0));
        let e = r
            .after_failure("daq", 3, Duration::from_secs(7))
            .unwrap_err();
        assert!(e.starts_with("daq not reopened after 7.000 s"), "{e}");
        assert!(e.contains("give_up_after_s = 10 s"), "{e}");
        let r = ReconnectConfig {
            max_attempts: 2,
            give_up_after_s: 1e9,
            ..r
        };
        assert_eq!(r.after_failure("gen", 1, Duration::ZERO), Ok(2.0));
        let e = r.after_failure("gen", 2, Duration::ZERO).unwrap_err();
        assert!(
            e.contains("2 attempts made (devices.reconnect.max_attempts)"),
            "{e}"
        );
    }

    #[test]
    fn reconnect_is_off_by_default_and_validated() {
        let c = Config::parse(DEVICES, "r.toml").unwrap();
        let r = c.devices.unwrap().reconnect;
        assert!(!r.enabled);
        let on = format!(
            "{DEVICES}\n[devices.reconnect]\nenabled = true\ninitial_backoff_s = 0.25\nmax_backoff_s = 1\n"
        );
        let r = Config::parse(&on, "r.toml")
            .unwrap()
            .devices
            .unwrap()
            .reconnect;
        assert!(r.enabled);
        let waits: Vec<f64> = (1..=5).map(|n| r.backoff_s(n)).collect();
        assert_eq!(waits, [0.25, 0.5, 1.0, 1.0, 1.0]);
        for (bad, key) in [
            (
                "initial_backoff_s = 0",
                "devices.reconnect.initial_backoff_s",
            ),
            ("backoff_factor = 0.5", "devices.reconnect.backoff_factor"),
            ("max_backoff_s = 0.1", "devices.reconnect.max_backoff_s"),
            ("give_up_after_s = -1", "devices.reconnect.give_up_after_s"),
        ] {
            let text = format!("{DEVICES}\n[devices.reconnect]\nenabled = true\n{bad}\n");
            let e = Config::parse(&text, "r.toml").unwrap_err();
            assert!(e.to_string().contains(key), "{bad}: {e}");
        }
        let e = Config::parse(
            &format!("{DEVICES}\n[devices.reconnect]\nretries = 3\n"),
            "r.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("retries"), "{e}");
    }

    #[test]
    fn shipped_device_configs_are_valid() {
        for (name, text) in [
            (
                "configs/hil-pty.toml",
                include_str!("../../configs/hil-pty.toml"),
            ),
            ("configs/rig.toml", include_str!("../../configs/rig.toml")),
        ] {
            let c = Config::parse(text, name).unwrap();
            assert_eq!(c.rig_kind().unwrap(), RigKind::Devices, "{name}");
        }
        // The HIL config's DAQ rate is the virtual DAQ's, i.e. its plant's.
        let c = Config::parse(include_str!("../../configs/hil-pty.toml"), "hil").unwrap();
        let (plant, devices) = (c.plant.unwrap(), c.devices.unwrap());
        assert_eq!(plant.daq.sample_rate_hz, devices.daq.sample_rate_hz);
        assert_eq!(plant.daq.range_v, devices.daq.range_v);
    }

    /// The key and reason of a configuration refused by its checks.
    fn refused(text: &str) -> (String, String) {
        match Config::parse(text, "x.toml") {
            Err(ConfigError::Invalid { key, reason, .. }) => (key, reason),
            other => panic!("expected a refused value, got {other:?}"),
        }
    }

    #[test]
    fn make_safe_wait_must_be_shorter_than_the_watchdog() {
        // 3 × 0.5 s + 0.2 s = 1.7 s against the default 1 s watchdog.
        let (key, reason) = refused(&DEVICES.replace("watchdog_timeout_s = 2.0", ""));
        assert_eq!(key, "devices.generator.reply_timeout_s", "{reason}");
        assert!(reason.contains("supervisor.watchdog_timeout_s"), "{reason}");
        assert!(reason.contains("(1.7 s >= 1 s)"), "{reason}");
        assert!(reason.contains("reply_timeout_s = 0.5 s"), "{reason}");
        // 3 × 0.25 s + 0.2 s = 0.95 s < 1 s.
        let short = DEVICES.replace("watchdog_timeout_s = 2.0", "").replace(
            "[devices.generator]",
            "[devices.generator]\nreply_timeout_s = 0.25",
        );
        assert!(Config::parse(&short, "x.toml").is_ok());
        // Without instruments there is no make-safe wait: a short watchdog is fine.
        let plant = format!("{EMBEDDED_DEFAULT}\n[supervisor]\nwatchdog_timeout_s = 0.02\n");
        assert!(Config::parse(&plant, "x.toml").is_ok());
    }

    #[test]
    fn daq_silence_must_be_detected_before_the_supervisors() {
        let text = DEVICES.replace(
            "watchdog_timeout_s = 2.0",
            "watchdog_timeout_s = 2.0\nsensor_timeout_s = 0.3",
        );
        let (key, reason) = refused(&text);
        assert_eq!(key, "devices.daq.data_timeout_s", "{reason}");
        assert!(reason.contains("supervisor.sensor_timeout_s"), "{reason}");
        assert!(reason.contains("(0.3 s >= 0.3 s)"), "{reason}");
        let ok = text.replace("[devices.daq]", "[devices.daq]\ndata_timeout_s = 0.25");
        assert!(Config::parse(&ok, "x.toml").is_ok());
        let plant = format!("{EMBEDDED_DEFAULT}\n[supervisor]\nsensor_timeout_s = 0.3\n");
        assert!(Config::parse(&plant, "x.toml").is_ok());
    }

    #[test]
    fn initial_amplitude_must_be_one_the_generator_can_output() {
        let text = DEVICES.replace(
            "watchdog_timeout_s = 2.0",
            "watchdog_timeout_s = 2.0\ninitial_amplitude_v = 0.001",
        );
        let (key, reason) = refused(&text);
        assert_eq!(key, "supervisor.initial_amplitude_v", "{reason}");
        assert!(
            reason.contains("devices.generator.min_amplitude_v"),
            "{reason}"
        );
        assert!(reason.contains("(0.001 V < 0.005 V)"), "{reason}");
        let at_min = text.replace("initial_amplitude_v = 0.001", "initial_amplitude_v = 0.005");
        assert!(Config::parse(&at_min, "x.toml").is_ok());
        let plant = format!("{EMBEDDED_DEFAULT}\n[supervisor]\ninitial_amplitude_v = 0.001\n");
        assert!(Config::parse(&plant, "x.toml").is_ok());
    }

    #[test]
    fn soft_stop_must_not_be_faster_than_the_slew_limit() {
        let (key, reason) = refused("[supervisor]\nsoft_stop_rate_v_per_s = 50.0\n");
        assert_eq!(key, "supervisor.soft_stop_rate_v_per_s", "{reason}");
        assert!(reason.contains("limits.slew_rate_v_per_s"), "{reason}");
        assert!(reason.contains("(50 V/s > 5 V/s)"), "{reason}");
        let equal = "[supervisor]\nsoft_stop_rate_v_per_s = 5.0\n";
        assert!(Config::parse(equal, "x.toml").is_ok());
        let both =
            "[supervisor]\nsoft_stop_rate_v_per_s = 50.0\n[limits]\nslew_rate_v_per_s = 50.0\n";
        assert!(Config::parse(both, "x.toml").is_ok());
    }

    #[test]
    fn generator_safe_wait_is_three_replies_and_a_margin() {
        let g = GeneratorDevice::default();
        assert_eq!(g.safe_wait_s(), 3.0 * 0.5 + 0.2);
        let g = GeneratorDevice {
            reply_timeout_s: 0.1,
            ..g
        };
        assert_eq!(g.safe_wait_s(), 3.0 * 0.1 + 0.2);
    }

    #[test]
    fn new_keys_have_their_defaults_and_are_read() {
        let c = Config::parse("", "x.toml").unwrap();
        assert_eq!(c.supervisor.soft_start_timeout_s, 60.0);
        assert_eq!(c.limits.accel_peak_max_g, 10.0);
        assert_eq!(c.control.setpoint_rate_per_s, 0.5);
        assert!(c.recorder.stop_on_failure);
        assert!(c.recorder.fsync);
        let text = "[supervisor]\nsoft_start_timeout_s = 30\n\
                    [limits]\naccel_peak_max_g = 6.5\n\
                    [control]\nsetpoint_rate_per_s = 0.2\n\
                    [recorder]\nstop_on_failure = false\nfsync = false\n";
        let c = Config::parse(text, "x.toml").unwrap();
        assert_eq!(c.supervisor.soft_start_timeout_s, 30.0);
        assert_eq!(c.limits.accel_peak_max_g, 6.5);
        assert_eq!(c.control.setpoint_rate_per_s, 0.2);
        assert!(!c.recorder.stop_on_failure);
        assert!(!c.recorder.fsync);
        // `check-config --resolved` prints the serialised struct: the new keys are in it,
        // and it reads back as the same configuration.
        let resolved = toml::to_string(&c).unwrap();
        for key in [
            "soft_start_timeout_s = 30.0",
            "accel_peak_max_g = 6.5",
            "setpoint_rate_per_s = 0.2",
            "stop_on_failure = false",
            "fsync = false",
        ] {
            assert!(resolved.contains(key), "{key} not in\n{resolved}");
        }
        assert_eq!(Config::parse(&resolved, "resolved.toml").unwrap(), c);
    }

    #[test]
    fn new_keys_are_range_checked() {
        for (text, key) in [
            (
                "[supervisor]\nsoft_start_timeout_s = 0\n",
                "supervisor.soft_start_timeout_s",
            ),
            (
                "[supervisor]\nsoft_start_timeout_s = inf\n",
                "supervisor.soft_start_timeout_s",
            ),
            (
                "[limits]\naccel_peak_max_g = -1\n",
                "limits.accel_peak_max_g",
            ),
            (
                "[limits]\naccel_peak_max_g = nan\n",
                "limits.accel_peak_max_g",
            ),
            (
                "[control]\nsetpoint_rate_per_s = 0\n",
                "control.setpoint_rate_per_s",
            ),
            (
                "[control]\nsetpoint_rate_per_s = -0.5\n",
                "control.setpoint_rate_per_s",
            ),
        ] {
            let (k, reason) = refused(text);
            assert_eq!(k, key, "{text}: {reason}");
        }
        let e = Config::parse("[recorder]\nfsync = 1\n", "x.toml").unwrap_err();
        assert!(e.to_string().contains("fsync"), "{e}");
    }

    #[test]
    fn accel_peak_limit_must_exceed_the_gamma_limit() {
        let (key, reason) = refused("[limits]\naccel_peak_max_g = 3.5\n");
        assert_eq!(key, "limits.accel_peak_max_g", "{reason}");
        assert!(reason.contains("limits.gamma_abort"), "{reason}");
        assert!(reason.contains("(3.5 g <= 4)"), "{reason}");
        let (key, _) = refused("[limits]\naccel_peak_max_g = 4.0\n");
        assert_eq!(key, "limits.accel_peak_max_g");
        assert!(Config::parse("[limits]\naccel_peak_max_g = 4.01\n", "x.toml").is_ok());
    }

    #[test]
    fn missing_file_names_it() {
        let e = Config::load(Path::new("/nonexistent/x.toml")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x.toml"), "{e}");
    }
}
