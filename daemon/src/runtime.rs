//! `shakerd run`: wires the plant, the control thread, the recorder, the watchdog, the API
//! and the signals together, and summarises the run.
//!
//! Threads: `control` (the control path, [`crate::control`]); in a paced run a `source`
//! thread that reads the sample source and hands batches over an SPSC ring (in virtual time
//! the control thread reads the plant itself, in lock step, so a run is deterministic for a
//! seed); with `[devices]`, a `drive` thread that owns the function generator and takes the
//! control thread's amplitudes through a mailbox ([`crate::io::drive`]); `recorder`; `watchdog`;
//! and the main thread running tokio for signals and the API.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use drivers::daq::{DaqConfig, DaqStream, StreamStats};
use drivers::scpi::{FunctionGenerator, GeneratorConfig};
use drivers::trigger_box::TriggerBox;
use drivers::{ChannelInfo, DriveOutput, SampleBatch, SampleSource, StreamInfo, TriggerOutput};
use ringbuf::traits::{Consumer, Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};
use serde::Serialize;
use sim_plant::plant::stages::MeanSd;
use sim_plant::plant::{CellState, Plant, PlantDrive, PlantTrigger, SharedPlant};

use crate::config::{Config, RigKind};
use crate::control::{Command, CommandReply, Controller, Ending, Phase, Rig, Shared};
use crate::io::drive::{DriveMailbox, DriveThread, ReconnectReport, Reopen};
use crate::record::recorder::{self, FileHeader, RecorderReport, RecorderSink};
use crate::record::records::TruthRecord;
use crate::io::watchdog::Watchdog;

/// Everything `shakerd run` needs besides the config.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Device-time length of the run, in s (overrides `run.duration_s`).
    pub duration_s: Option<f64>,
    /// Output directory (overrides `run.out_dir`).
    pub out_dir: Option<PathBuf>,
    /// Control socket (overrides `api.socket`).
    pub socket: Option<PathBuf>,
    /// Hold this constant drive (V) after the soft start instead of closing the loop.
    pub open_loop_v: Option<f64>,
    /// Tie the plant to the wall clock (overrides `plant.pacing`).
    pub paced: Option<bool>,
    /// Run name (file prefix); default `run-<unix seconds>`.
    pub name: Option<String>,
}

/// The run's summary (`--json` prints it as is).
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// How the run ended (the exit status follows from it).
    pub ending: Ending,
    /// The event kind of the fault that ended it, if one did (`drive_off` when only the
    /// last make-safe failed).
    pub ending_fault: Option<String>,
    /// Final setpoint.
    pub setpoint: f64,
    /// Mean Γ over the cycles of the `running` phase.
    pub gamma_mean: f64,
    /// Standard deviation of Γ over the same cycles.
    pub gamma_std: f64,
    /// `gamma_std / setpoint`, in %.
    pub gamma_std_percent: f64,
    /// Largest |setpoint − Γ| over the same cycles.
    pub max_abs_error: f64,
    /// Cycles in the `running` phase.
    pub running_cycles: u64,
    /// All measured cycles.
    pub cycles: u64,
    /// Cycles the estimator rejected.
    pub rejected_cycles: u64,
    /// PID updates.
    pub pid_updates: u64,
    /// Transitions (fluid → absorbing and back) in the `running` phase, from the plant's
    /// ground truth with the plant's stage detection (simulation only; 0 without grains).
    pub transitions: u64,
    /// Stage analysis of the `running` phase (simulation only).
    pub stages: Option<StageReport>,
    /// Frames lost before the control thread (must be 0).
    pub dropped_samples: u64,
    /// Records dropped on the way to the recorder (must be 0).
    pub dropped_records: u64,
    /// Frames received.
    pub frames: u64,
    /// Camera triggers logged.
    pub triggers: u64,
    /// Videos.
    pub videos: u32,
    /// Event kinds in order.
    pub events: Vec<String>,
    /// Latency from a cycle's last sample to its drive command, median, in s.
    pub latency_p50_s: Option<f64>,
    /// The same, 99th percentile, in s.
    pub latency_p99_s: Option<f64>,
    /// Host part of the latency (batch arrival to drive command), median, in s. The rest is
    /// the samples that follow the cycle's last one in its batch.
    pub host_latency_p50_s: Option<f64>,
    /// The same, 99th percentile, in s.
    pub host_latency_p99_s: Option<f64>,
    /// Device time covered, in s.
    pub device_s: f64,
    /// Wall time, in s.
    pub wall_s: f64,
    /// CPU time of the whole process (all threads), in s.
    pub cpu_s: f64,
    /// Whether the plant was paced to the wall clock.
    pub paced: bool,
    /// The simulated plant's drive amplitude (V peak at the amplifier input) two drive
    /// periods after the daemon let go of it: what the last make-safe did to the world
    /// (simulation only; `None` on instruments, or if the plant could not be advanced).
    pub plant_drive_after_exit_v: Option<f64>,
    /// Whether the loop was open (constant drive).
    pub open_loop: bool,
    /// Sample rate, in Hz.
    pub sample_rate_hz: f64,
    /// What the recorder wrote.
    pub recorder: RecorderReport,
    /// What the drivers counted (runs on `[devices]` only).
    pub devices: Option<DevicesReport>,
    /// If the watchdog tripped: `ok`, or why its make-safe failed.
    pub watchdog_make_safe: Option<String>,
    /// Losses of the DAQ or the generator that the run waited out in `reconnecting`
    /// (`[devices.reconnect]`).
    pub outages: u64,
    /// Successful reconnections (DAQ or generator).
    pub reconnects: u64,
    /// Time spent in `reconnecting`, in s (wall clock).
    pub outage_s: f64,
}

/// CPU time (user + system) of this process so far, in s (Linux; 0 elsewhere).
pub fn process_cpu_s() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let Some(rest) = stat.rsplit_once(')').map(|r| r.1) else {
        return 0.0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // Clock ticks are 100 Hz on Linux in practice (sysconf(_SC_CLK_TCK)).
    (ticks(11) + ticks(12)) / 100.0
}

/// The in-process plant as the control thread's devices.
struct PlantRig {
    plant: SharedPlant,
    drive: PlantDrive,
    trigger: PlantTrigger,
    truth: Vec<sim_plant::plant::GroundTruth>,
    /// Every period's ground truth, for the stage analysis of the summary (simulation only;
    /// reserved for the run's length up front).
    history: Vec<sim_plant::plant::GroundTruth>,
}

impl Rig for PlantRig {
    type Drive = PlantDrive;
    type Trigger = PlantTrigger;
    fn drive(&mut self) -> &mut PlantDrive {
        &mut self.drive
    }
    fn trigger(&mut self) -> &mut PlantTrigger {
        &mut self.trigger
    }
    fn drain_truth(&mut self, out: &mut Vec<TruthRecord>) {
        self.truth.clear();
        self.plant.lock().drain_truth(&mut self.truth);
        self.history.extend_from_slice(&self.truth);
        out.extend(self.truth.iter().map(|g| TruthRecord {
            t_s: g.end_time_s,
            cycle: g.cycle,
            gamma: g.gamma,
            drive_v: g.drive_amplitude_v,
            amplifier_gain: g.amplifier_gain,
            electrical_power_w: g.electrical_power_w,
            power_into_grains_w: g.power_into_grains_w,
            k_n: g.kinetic_energy_normalised,
            state: match g.state {
                CellState::NoGrains => "no-grains",
                CellState::Fluid => "fluid",
                CellState::Absorbing => "absorbing",
            },
            absorbing: g.state == CellState::Absorbing,
            has_grains: g.state != CellState::NoGrains,
        }));
    }
}

/// What the source thread hands the control thread, in order: batches of the stream and,
/// around a loss, what became of the source.
enum Incoming {
    /// A batch (device indices of the current stream) and when it reached the host.
    Batch {
        batch: SampleBatch,
        received: Instant,
    },
    /// The source failed or ended (`kind`: `sensor_lost` or `stream_ended`).
    Lost { kind: &'static str, message: String },
    /// A reopening attempt failed; the next follows after `next_wait_s` (`None`: gave up).
    AttemptFailed {
        attempt: u32,
        error: String,
        next_wait_s: Option<f64>,
    },
    /// The source is open again and streaming from its index 0, started at `started`.
    Reconnected { attempt: u32, started: Instant },
    /// No more attempts.
    GaveUp { message: String },
}

/// How the source thread reopens a lost sample source (`[devices.reconnect]`): as the drive
/// thread reopens the generator ([`Reopen`]: `open` sets the source up and starts it from
/// its index 0), and what becomes of the lost one.
pub(crate) struct Reopener<S> {
    reopen: Reopen<S>,
    /// Take a lost source's counters before it is dropped (which closes its port).
    retire: Box<dyn FnMut(S) + Send>,
}

/// A command and where its reply goes.
pub struct Queued {
    cmd: Command,
    reply: Option<tokio::sync::oneshot::Sender<CommandReply>>,
}

/// The control thread's command inbox, and the API's end of it: every interface that
/// commands the rig goes through here, and hears back what the control thread did.
pub struct CommandQueue {
    prod: Mutex<HeapProd<Queued>>,
}

impl CommandQueue {
    /// Queue a command for the control thread; its reply arrives on the receiver once the
    /// control thread has applied or refused it (dropped unanswered if the run ends first).
    /// `None` if the queue is full.
    pub fn send(&self, cmd: Command) -> Option<tokio::sync::oneshot::Receiver<CommandReply>> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let q = Queued {
            cmd,
            reply: Some(tx),
        };
        match self.prod.lock() {
            Ok(mut p) => p.try_push(q).is_ok().then_some(rx),
            Err(_) => None,
        }
    }
}

/// What the drivers counted in a run on `[devices]` (absent for the in-process plant).
#[derive(Debug, Clone, Serialize, Default)]
pub struct DevicesReport {
    /// The generator's `*IDN?` reply.
    pub generator_identity: String,
    /// Sample frames the DAQ driver received.
    pub daq_samples: u64,
    /// Sample frames lost in the DAQ's sequence gaps (must be 0).
    pub daq_lost_samples: u64,
    /// Duplicate binary frames dropped.
    pub daq_stale_frames: u64,
    /// Frames the DAQ flagged as following a buffer overflow.
    pub daq_overflows: u64,
    /// Corrupt frames skipped.
    pub daq_corrupt_frames: u64,
    /// Garbage bytes skipped.
    pub daq_skipped_bytes: u64,
    /// Pulses the trigger box reported fired.
    pub triggers_fired: u64,
    /// Lines from the trigger box that were not reports.
    pub trigger_garbage_lines: u64,
    /// Amplitudes the drive thread sent to the generator.
    pub drive_commands: u64,
    /// Amplitudes replaced by a newer one before the generator took them (the generator
    /// was busy with the previous one).
    pub drive_merged: u64,
    /// From the control thread's post of an amplitude to the generator's acknowledgement,
    /// median, in s (`host_latency_*` ends at the post).
    pub drive_latency_p50_s: Option<f64>,
    /// The same, 99th percentile, in s.
    pub drive_latency_p99_s: Option<f64>,
}

/// A trigger box on the DAQ's clock, seen on the run's clock: after a reconnection the
/// DAQ's (and so the box's) time 0 is `offset_s` into the run.
struct ShiftedTrigger<T> {
    inner: T,
    offset_s: f64,
}

impl<T: TriggerOutput> TriggerOutput for ShiftedTrigger<T> {
    type Error = T::Error;
    fn arm(&mut self, pattern: &drivers::TriggerPattern) -> Result<(), T::Error> {
        let mut p = *pattern;
        p.start_s -= self.offset_s;
        self.inner.arm(&p)
    }
    fn disarm(&mut self) -> Result<(), T::Error> {
        self.inner.disarm()
    }
    fn poll_fired(&mut self, out: &mut Vec<drivers::FiredTrigger>) -> Result<(), T::Error> {
        let from = out.len();
        self.inner.poll_fired(out)?;
        for f in &mut out[from..] {
            f.device_time_s += self.offset_s;
        }
        Ok(())
    }
}

/// The instruments of `[devices]` as the control thread's devices: the function generator
/// (on the drive thread, behind its mailbox) and a trigger box (the DAQ is read by the
/// source thread). No ground truth.
struct DevicesRig<T> {
    drive: DriveMailbox,
    trigger: ShiftedTrigger<T>,
    /// The drive thread can reopen the generator (`[devices.reconnect]`).
    drive_reopens: bool,
}

impl<T: TriggerOutput> Rig for DevicesRig<T> {
    type Drive = DriveMailbox;
    type Trigger = ShiftedTrigger<T>;
    fn drive(&mut self) -> &mut DriveMailbox {
        &mut self.drive
    }
    fn trigger(&mut self) -> &mut ShiftedTrigger<T> {
        &mut self.trigger
    }
    fn restart_clock(&mut self, offset_s: f64) {
        self.trigger.offset_s = offset_s;
    }
    fn reconnect_drive(&mut self) -> bool {
        if self.drive_reopens {
            self.drive.reconnect();
        }
        self.drive_reopens
    }
    fn poll_drive_reconnect(&mut self) -> Option<crate::io::drive::ReconnectReport> {
        self.drive.poll_reconnect()
    }
}

/// `a + b`, counter by counter.
fn add_stats(a: StreamStats, b: StreamStats) -> StreamStats {
    StreamStats {
        samples: a.samples + b.samples,
        lost_samples: a.lost_samples + b.lost_samples,
        stale_frames: a.stale_frames + b.stale_frames,
        overflows: a.overflows + b.overflows,
        corrupt_frames: a.corrupt_frames + b.corrupt_frames,
        skipped_bytes: a.skipped_bytes + b.skipped_bytes,
        unsolicited_replies: a.unsolicited_replies + b.unsolicited_replies,
    }
}

/// Run the daemon with `cfg` (whose original text is `config_text`) until its duration, its
/// protocol's end, a fault or a signal; return the summary. `[devices]` present ⇒ the
/// instruments through the serial/TCP drivers, paced by the DAQ (`[plant]` is ignored);
/// otherwise the in-process plant of `[plant]`.
pub fn run(cfg: &Config, config_text: &str, opts: &RunOptions) -> Result<Summary> {
    check_options(cfg, opts)?;
    match cfg
        .rig_kind()
        .map_err(|(key, reason)| anyhow::anyhow!("key `{key}`: {reason}"))?
    {
        RigKind::Plant => run_plant(cfg, config_text, opts),
        RigKind::Devices => run_devices(cfg, config_text, opts),
    }
}

/// The command line's overrides are checked like the config's own keys: applied to a copy
/// of the config, which must still validate.
pub fn check_options(cfg: &Config, opts: &RunOptions) -> Result<()> {
    let mut c = cfg.clone();
    let mut flags = Vec::new();
    if let Some(d) = opts.duration_s {
        c.run.duration_s = d;
        flags.push(("run.duration_s", "--duration"));
    }
    if let Some(o) = &opts.out_dir {
        c.run.out_dir = o.clone();
        flags.push(("run.out_dir", "--out"));
    }
    if let Some(s) = &opts.socket {
        c.api.socket = Some(s.clone());
        flags.push(("api.socket", "--socket"));
    }
    if let Err((key, reason)) = c.validate() {
        let flag = flags
            .iter()
            .find(|(k, _)| *k == key)
            .map_or(String::new(), |(_, f)| format!("{f}: "));
        bail!("{flag}{key} {reason}");
    }
    if let Some(v) = opts.open_loop_v {
        let max = c.limits.amplitude_max_v;
        if !(v.is_finite() && v >= 0.0 && v <= max) {
            bail!("--open-loop: {v} V must be a finite drive within 0..={max} V (limits.amplitude_max_v)");
        }
    }
    if let Some(name) = &opts.name {
        if name.is_empty() || name.contains('/') || name == "." || name == ".." {
            bail!("--name: {name:?} must be a non-empty file name without '/'");
        }
    }
    Ok(())
}

fn run_plant(cfg: &Config, config_text: &str, opts: &RunOptions) -> Result<Summary> {
    let Some(plant_cfg) = cfg.plant.clone() else {
        bail!("the config has no [plant] table");
    };
    let mut plant_cfg = plant_cfg;
    // The rig is at rest when the daemon starts: the generator at the daemon's first drive.
    plant_cfg.initial_amplitude_v = cfg.supervisor.initial_amplitude_v;
    if let Some(p) = opts.paced {
        plant_cfg.pacing = if p {
            sim_plant::plant::config::Pacing::WallClock
        } else {
            sim_plant::plant::config::Pacing::Virtual
        };
    }
    let paced = plant_cfg.pacing == sim_plant::plant::config::Pacing::WallClock;
    let plant =
        Plant::from_config(&plant_cfg, cfg.run.seed).context("building the simulated plant")?;
    let stream = plant.stream_info().clone();
    let shared_plant = plant.into_shared();
    let duration_s = opts.duration_s.unwrap_or(cfg.run.duration_s);
    let history_capacity = if duration_s > 0.0 {
        ((duration_s + 30.0) * cfg.sensor.drive_frequency_hz * 1.2) as usize
    } else {
        1 << 16
    };
    let truth_threshold = plant_cfg.truth.absorbing_below_kn;
    let rig = PlantRig {
        drive: shared_plant.drive(),
        trigger: shared_plant.trigger(),
        plant: shared_plant.clone(),
        truth: Vec::with_capacity(1024),
        history: Vec::with_capacity(history_capacity),
    };
    let mut wd_drive = shared_plant.drive();
    let (mut summary, ctl, rig, _) = run_with(
        cfg,
        config_text,
        opts,
        rig,
        shared_plant.samples(),
        stream,
        paced,
        Box::new(move || wd_drive.make_safe().map_err(|e| e.to_string())),
        None,
    )?;
    let stages = ctl
        .running_window()
        .map(|(t0, t1)| stage_report(&rig.history, t0, t1, truth_threshold))
        .filter(|r| r.periods > 0);
    summary.transitions = stages.as_ref().map_or(0, |r| {
        (r.transitions_to_absorbing + r.refluidizations) as u64
    });
    summary.stages = stages;
    summary.plant_drive_after_exit_v = {
        let mut p = shared_plant.lock();
        let t = p.time_s() + 2.0 / cfg.sensor.drive_frequency_hz;
        match p.advance_to(t) {
            Ok(()) => Some(p.drive_amplitude_v()),
            Err(e) => {
                tracing::warn!("advancing the plant after the run failed: {e}");
                None
            }
        }
    };
    Ok(summary)
}

fn run_devices(cfg: &Config, config_text: &str, opts: &RunOptions) -> Result<Summary> {
    let Some(dev) = &cfg.devices else {
        bail!("the config has no [devices] table");
    };
    if opts.paced == Some(false) {
        tracing::warn!("--paced false ignored: the instruments run on their own clock");
    }
    let g = &dev.generator;
    let gen_cfg = GeneratorConfig {
        frequency_hz: cfg.sensor.drive_frequency_hz,
        load_setting: g.load_setting.to_driver(),
        actual_load: g.actual_load.to_driver(),
        max_amplitude_v: cfg.limits.amplitude_max_v,
        min_amplitude_v: g.min_amplitude_v,
        min_update_interval: Duration::from_secs_f64(g.min_update_interval_s),
        reset: g.reset,
        reply_timeout: Duration::from_secs_f64(g.reply_timeout_s),
    };
    match (&g.path, &g.tcp) {
        (Some(path), _) => {
            let path = path.display().to_string();
            let gen = FunctionGenerator::open_serial(&path, g.baud, gen_cfg.clone())
                .with_context(|| format!("setting up the function generator on {path}"))?;
            let (p, baud) = (path.clone(), g.baud);
            let again = generator_reopen(
                &dev.reconnect,
                path,
                Box::new(move || {
                    FunctionGenerator::open_serial(&p, baud, gen_cfg.clone())
                        .map_err(|e| e.to_string())
                }),
            );
            run_devices_with(cfg, config_text, opts, gen, again)
        }
        (None, Some(addr)) => {
            let sock: std::net::SocketAddr = addr
                .parse()
                .with_context(|| format!("devices.generator.tcp: {addr:?}"))?;
            let gen = FunctionGenerator::open_tcp(sock, gen_cfg.clone())
                .with_context(|| format!("setting up the function generator at {addr}"))?;
            let again = generator_reopen(
                &dev.reconnect,
                addr.clone(),
                Box::new(move || {
                    FunctionGenerator::open_tcp(sock, gen_cfg.clone()).map_err(|e| e.to_string())
                }),
            );
            run_devices_with(cfg, config_text, opts, gen, again)
        }
        (None, None) => bail!("devices.generator: neither `path` nor `tcp` given"),
    }
}

/// With `[devices.reconnect] enabled`: how the drive thread reopens the generator.
fn generator_reopen<D>(
    r: &crate::config::ReconnectConfig,
    device: String,
    open: Box<dyn FnMut() -> std::result::Result<D, String> + Send>,
) -> Option<Reopen<D>> {
    r.enabled.then(|| Reopen {
        cfg: r.clone(),
        device,
        open,
    })
}

fn run_devices_with<P>(
    cfg: &Config,
    config_text: &str,
    opts: &RunOptions,
    mut generator: FunctionGenerator<P>,
    reopen_generator: Option<Reopen<FunctionGenerator<P>>>,
) -> Result<Summary>
where
    P: std::io::Read + std::io::Write + Send + 'static,
{
    let Some(dev) = &cfg.devices else {
        bail!("the config has no [devices] table");
    };
    let identity = generator.identity().to_string();
    let q = &dev.daq;
    let daq_cfg = DaqConfig {
        sample_rate_hz: q.sample_rate_hz,
        channels: ChannelInfo::accel_and_reference(),
        range_v: q.range_v,
        block_frames: q.block_frames,
        reply_timeout: Duration::from_secs_f64(q.reply_timeout_s),
        data_timeout: Duration::from_secs_f64(q.data_timeout_s),
    };
    let t = &dev.trigger;
    let trigger_path = t.path.display().to_string();
    let trigger = match TriggerBox::open_serial(
        &trigger_path,
        t.baud,
        q.sample_rate_hz,
        Duration::from_secs_f64(t.reply_timeout_s),
    ) {
        Ok(t) => t,
        Err(e) => {
            let _ = generator.make_safe();
            return Err(e).with_context(|| format!("setting up the trigger box on {trigger_path}"));
        }
    };
    let daq_path = q.path.display().to_string();
    let daq = match DaqStream::open_serial(&daq_path, q.baud, daq_cfg.clone()) {
        Ok(d) => d,
        Err(e) => {
            let _ = generator.make_safe();
            return Err(e).with_context(|| format!("setting up the DAQ on {daq_path}"));
        }
    };
    let stream = daq.stream_info().clone();
    // The trigger box's serial I/O on its own thread: arming it never holds up the control
    // path.
    let (trigger_thread, trigger) = crate::io::trigger::TriggerThread::spawn(trigger)
        .context("starting the trigger thread")?;
    // The generator's I/O on its own thread: a slow reply never holds up the control path.
    // `make_safe` waits for its confirmation: an amplitude command in flight, then
    // `OUTP OFF`, each a command and its `SYST:ERR?` reply.
    let safe_timeout = Duration::from_secs_f64(dev.generator.safe_wait_s());
    let drive_reopens = reopen_generator.is_some();
    let (drive_thread, mailbox, wd_drive) =
        DriveThread::spawn(generator, safe_timeout, reopen_generator)
            .context("starting the drive thread")?;
    let rig = DevicesRig {
        drive_reopens,
        drive: mailbox,
        trigger: ShiftedTrigger {
            inner: trigger,
            offset_s: 0.0,
        },
    };
    // The counters of the DAQ streams lost during the run (with `[devices.reconnect]`).
    let retired = Arc::new(Mutex::new(StreamStats::default()));
    let reopener = dev.reconnect.enabled.then(|| {
        let (path, baud, retired) = (daq_path.clone(), q.baud, retired.clone());
        Reopener {
            reopen: Reopen {
                cfg: dev.reconnect.clone(),
                device: daq_path.clone(),
                open: Box::new(move || {
                    DaqStream::open_serial(&path, baud, daq_cfg.clone()).map_err(|e| e.to_string())
                }),
            },
            retire: Box::new(move |old: DaqStream<_>| {
                let mut r = retired.lock().unwrap_or_else(|e| e.into_inner());
                *r = add_stats(*r, old.stats());
            }),
        }
    });
    let run = run_with(
        cfg,
        config_text,
        opts,
        rig,
        daq,
        stream,
        true,
        Box::new(move || wd_drive.make_safe_latched().map_err(|e| e.to_string())),
        reopener,
    );
    let drive_stats = drive_thread.stop().map(|(_, s)| s);
    let (mut summary, _ctl, rig, daq) = match run {
        Ok(r) => r,
        Err(e) => {
            // The trigger box disarmed even when the run failed.
            if let Some(mut tb) = trigger_thread.stop() {
                let _ = drivers::TriggerOutput::disarm(&mut tb);
            }
            return Err(e);
        }
    };
    let mut report = DevicesReport {
        generator_identity: identity,
        ..DevicesReport::default()
    };
    if let Some(d) = drive_stats {
        report.drive_commands = d.sent;
        report.drive_merged = d.merged;
        report.drive_latency_p50_s = d.latency.quantile(0.5);
        report.drive_latency_p99_s = d.latency.quantile(0.99);
    }
    let mut s = *retired.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(mut daq) = daq {
        // Before `STOP`, whose reply wait drops (and counts) the frames still streaming.
        s = add_stats(s, daq.stats());
        let _ = daq.stop();
    }
    {
        report.daq_samples = s.samples;
        report.daq_lost_samples = s.lost_samples;
        report.daq_stale_frames = s.stale_frames;
        report.daq_overflows = s.overflows;
        report.daq_corrupt_frames = s.corrupt_frames;
        report.daq_skipped_bytes = s.skipped_bytes;
        summary.dropped_samples = summary.dropped_samples.max(s.lost_samples);
    }
    drop(rig);
    if let Some(tb) = trigger_thread.stop() {
        let ts = tb.stats();
        report.triggers_fired = ts.fired;
        report.trigger_garbage_lines = ts.garbage_lines;
    }
    summary.devices = Some(report);
    Ok(summary)
}

/// The run proper, for any rig and sample source: recorder, watchdog (`make_safe` is its
/// action), control thread, signals and API; returns the summary (without the plant's
/// stage analysis), the controller, the rig and, in a paced run, the source.
#[allow(clippy::too_many_arguments)]
fn run_with<R, S>(
    cfg: &Config,
    config_text: &str,
    opts: &RunOptions,
    rig: R,
    samples: S,
    stream: StreamInfo,
    paced: bool,
    make_safe: Box<dyn FnMut() -> std::result::Result<(), String> + Send>,
    reopener: Option<Reopener<S>>,
) -> Result<(Summary, Controller, R, Option<S>)>
where
    R: Rig + Send + 'static,
    S: SampleSource + Send + 'static,
{
    let wall0 = Instant::now();
    let cpu0 = process_cpu_s();
    let duration_s = opts.duration_s.unwrap_or(cfg.run.duration_s);
    let out_dir = opts
        .out_dir
        .clone()
        .unwrap_or_else(|| cfg.run.out_dir.clone());
    let name = opts.name.clone().unwrap_or_else(|| {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        format!("run-{secs}")
    });
    let mut run_meta = std::collections::BTreeMap::new();
    run_meta.insert("seed".into(), cfg.run.seed.to_string());
    run_meta.insert("sample_rate_hz".into(), stream.sample_rate_hz.to_string());
    run_meta.insert(
        "channels".into(),
        stream
            .channels
            .iter()
            .map(|c| c.name.clone())
            .collect::<Vec<_>>()
            .join(","),
    );
    run_meta.insert("name".into(), name.clone());
    run_meta.insert("paced".into(), paced.to_string());
    run_meta.insert(
        "rig".into(),
        if cfg.devices.is_some() {
            "devices"
        } else {
            "plant"
        }
        .into(),
    );
    run_meta.insert(
        "open_loop_v".into(),
        opts.open_loop_v.map(|v| v.to_string()).unwrap_or_default(),
    );
    run_meta.insert("shakerd_version".into(), env!("CARGO_PKG_VERSION").into());
    // Everything that can fail on the main thread comes before the drive is first touched
    // and before the log is created (a refused run leaves no file): the runtime, the signal
    // handlers and the control socket.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the signal and API runtime")?;
    let mut signals = rt.block_on(async { Signals::new() })?;
    let socket = opts.socket.clone().or_else(|| cfg.api.socket.clone());
    let listener = socket
        .as_deref()
        .map(crate::api::Listener::bind)
        .transpose()?;

    let (mut sink, rec_handle) = recorder::spawn(
        &cfg.recorder,
        &out_dir,
        &name,
        FileHeader {
            config_toml: config_text.to_string(),
            run_metadata: run_meta,
        },
    )?;

    let shared = Arc::new(Shared::default());
    let (cmd_prod, mut cmd_cons) = HeapRb::<Queued>::new(64).split();
    let commands = Arc::new(CommandQueue {
        prod: Mutex::new(cmd_prod),
    });

    // Watchdog: makes the drive safe if the control thread stops making progress.
    let watchdog = Watchdog::spawn(
        shared.clone(),
        Duration::from_secs_f64(cfg.supervisor.watchdog_timeout_s),
        make_safe,
    )?;

    let mut ctl = Controller::new(cfg, &stream, duration_s, opts.open_loop_v, shared.clone())?;
    let sensor_timeout = Duration::from_secs_f64(cfg.supervisor.sensor_timeout_s);
    let control = std::thread::Builder::new()
        .name("control".into())
        .spawn(move || {
            let mut rig = rig;
            // A panic on the control path still ends with the drive off, said in the log.
            let body = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                ctl.start(&mut rig, &mut sink);
                if paced {
                    threaded_loop(
                        &mut ctl,
                        &mut rig,
                        samples,
                        &mut sink,
                        &mut cmd_cons,
                        sensor_timeout,
                        reopener,
                    )
                } else {
                    inline_loop(&mut ctl, &mut rig, samples, &mut sink, &mut cmd_cons);
                    None
                }
            }));
            let source = match body {
                Ok(source) => source,
                Err(panic) => {
                    ctl.panicked(&mut sink, &panic_message(&*panic));
                    None
                }
            };
            ctl.shared.heartbeat.fetch_add(1, Ordering::Relaxed);
            ctl.drive_off_at_exit(&mut rig, &mut sink);
            ctl.shared.control_done.store(true, Ordering::Release);
            let dropped = sink.dropped();
            sink.close();
            (ctl, dropped, rig, source)
        })?;
    // Signals and the API on tokio, until the control thread is done.
    let bounds = (
        cfg.control.setpoint_min,
        cfg.control.setpoint_max,
        cfg.camera.max_video_s,
    );
    rt.block_on(async {
        let api_shutdown = Arc::new(tokio::sync::Notify::new());
        let mut api = listener.map(|l| {
            tokio::spawn(crate::api::serve(
                l,
                shared.clone(),
                commands.clone(),
                bounds,
                api_shutdown.clone(),
            ))
        });
        let mut tick = tokio::time::interval(Duration::from_millis(20));
        let mut interrupts = 0u32;
        while !control.is_finished() {
            tokio::select! {
                _ = signals.int.recv() => {
                    interrupts += 1;
                    if interrupts == 1 {
                        tracing::warn!("SIGINT: soft stop (a second SIGINT aborts)");
                        shared.stop_requested.store(true, Ordering::Release);
                    } else {
                        tracing::warn!("second SIGINT: abort, drive safe at once");
                        shared.abort_requested.store(true, Ordering::Release);
                    }
                }
                _ = signals.term.recv() => {
                    tracing::warn!("SIGTERM: soft stop");
                    shared.stop_requested.store(true, Ordering::Release);
                }
                _ = signals.hup.recv() => {
                    tracing::warn!("SIGHUP: soft stop");
                    shared.stop_requested.store(true, Ordering::Release);
                }
                _ = tick.tick() => {}
                res = async { api.as_mut().expect("guarded").await }, if api.is_some() => {
                    api = None;
                    let why = match res {
                        Ok(Ok(())) => "the control API ended".to_string(),
                        Ok(Err(e)) => format!("the control API failed: {e:#}"),
                        Err(e) => format!("the control API task failed: {e}"),
                    };
                    // The operator lost the way to stop the run: stop it.
                    tracing::error!("{why}; stopping the run");
                    shared.stop_requested.store(true, Ordering::Release);
                }
            }
        }
        api_shutdown.notify_waiters();
        if let Some(a) = api {
            // A notification finds only the waiters already there: cancel the server (its
            // socket is removed as it drops).
            a.abort();
            let _ = a.await;
        }
    });
    let (ctl, dropped_records, rig, source) = match control.join() {
        Ok(done) => done,
        Err(_) => {
            // Died outside its own panic handling (making the drive safe or closing the
            // log): the watchdog, whose heartbeat now stands still, makes the drive safe.
            let safe = match watchdog.trip_after_death() {
                Some(Ok(())) => "the watchdog made the drive safe".to_string(),
                Some(Err(e)) => format!("the watchdog's make-safe FAILED: {e}"),
                None => "the drive had been turned off at exit".to_string(),
            };
            let _ = rec_handle.join();
            bail!("the control thread died: {safe}");
        }
    };
    let watchdog = watchdog.stop();
    let watchdog_tripped = watchdog.is_some();
    let report = rec_handle
        .join()
        .map_err(|_| anyhow::anyhow!("the recorder thread panicked"))??;

    let st = ctl.running_stats;
    let setpoint = ctl.setpoint();
    let (ending, ending_fault) = ctl.ending();
    let summary = Summary {
        ending,
        ending_fault: ending_fault.map(str::to_string),
        setpoint,
        gamma_mean: st.mean,
        gamma_std: st.std(),
        gamma_std_percent: if setpoint > 0.0 {
            100.0 * st.std() / setpoint
        } else {
            0.0
        },
        max_abs_error: st.max_abs_error,
        running_cycles: st.n,
        cycles: ctl.counters.cycles,
        rejected_cycles: ctl.counters.rejected_cycles,
        pid_updates: ctl.counters.pid_updates,
        transitions: 0,
        stages: None,
        dropped_samples: ctl.counters.dropped_samples,
        dropped_records,
        frames: ctl.counters.frames,
        triggers: ctl.counters.triggers,
        videos: ctl.counters.videos,
        events: {
            let mut e = ctl.counters.events.clone();
            // The watchdog acts behind a stalled control thread, which logs the event only
            // if it resumes; the summary says it either way.
            if watchdog_tripped && !e.iter().any(|k| k == "watchdog_tripped") {
                e.push("watchdog_tripped".into());
            }
            e
        },
        latency_p50_s: ctl.latency.quantile(0.5),
        latency_p99_s: ctl.latency.quantile(0.99),
        host_latency_p50_s: ctl.host_latency.quantile(0.5),
        host_latency_p99_s: ctl.host_latency.quantile(0.99),
        device_s: ctl.time_s(),
        wall_s: wall0.elapsed().as_secs_f64(),
        cpu_s: process_cpu_s() - cpu0,
        paced,
        plant_drive_after_exit_v: None,
        open_loop: opts.open_loop_v.is_some(),
        sample_rate_hz: stream.sample_rate_hz,
        recorder: report,
        devices: None,
        watchdog_make_safe: watchdog.map(|r| r.err().unwrap_or_else(|| "ok".into())),
        outages: ctl.counters.outages,
        reconnects: ctl.counters.reconnects,
        outage_s: ctl.counters.outage_s,
    };
    Ok((summary, ctl, rig, source))
}

/// The signals a run answers: SIGINT (soft stop; a second one aborts), SIGTERM and SIGHUP
/// (soft stop; SIGHUP's default would kill the process with the drive on).
struct Signals {
    int: tokio::signal::unix::Signal,
    term: tokio::signal::unix::Signal,
    hup: tokio::signal::unix::Signal,
}

impl Signals {
    fn new() -> Result<Signals> {
        use tokio::signal::unix::{signal, SignalKind};
        let on = |k: SignalKind, name: &str| {
            signal(k).with_context(|| format!("installing the {name} handler"))
        };
        Ok(Signals {
            int: on(SignalKind::interrupt(), "SIGINT")?,
            term: on(SignalKind::terminate(), "SIGTERM")?,
            hup: on(SignalKind::hangup(), "SIGHUP")?,
        })
    }
}

/// The message of a caught panic.
fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(a panic without a message)".into())
}

fn drain_commands<R: Rig>(
    ctl: &mut Controller,
    rig: &mut R,
    sink: &mut RecorderSink,
    cmds: &mut HeapCons<Queued>,
) {
    ctl.abort_if_requested(rig, sink);
    while let Some(q) = cmds.try_pop() {
        // A command may wait on a device (an abort's make-safe): one beat per command.
        ctl.shared.heartbeat.fetch_add(1, Ordering::Relaxed);
        let reply = ctl.command(q.cmd, rig, sink);
        if let Some(tx) = q.reply {
            // The asker may have given up waiting; the event is in the log either way.
            let _ = tx.send(reply);
        }
    }
}

/// Virtual time: the control thread runs the plant itself, batch by batch.
fn inline_loop<R: Rig, S: SampleSource>(
    ctl: &mut Controller,
    rig: &mut R,
    mut samples: S,
    sink: &mut RecorderSink,
    cmds: &mut HeapCons<Queued>,
) {
    let mut batch = SampleBatch::default();
    while !ctl.finished() {
        drain_commands(ctl, rig, sink, cmds);
        match samples.read_batch(&mut batch) {
            Ok(true) => ctl.on_batch(&batch, Instant::now(), rig, sink),
            Ok(false) => ctl.lost_samples_shutdown(
                rig,
                sink,
                "stream_ended",
                "the sample stream ended".into(),
            ),
            Err(e) => ctl.lost_samples_shutdown(
                rig,
                sink,
                "sensor_lost",
                format!("sample source failed ({}): {e}", drivers::Error::kind(&e)),
            ),
        }
    }
}

/// Push a message (not a batch) to the control thread: waits for room rather than drop it,
/// unless the run is stopping.
fn push_message(prod: &mut HeapProd<Incoming>, mut msg: Incoming, stop: &AtomicBool) {
    loop {
        match prod.try_push(msg) {
            Ok(()) => return,
            Err(m) if !stop.load(Ordering::Acquire) => {
                msg = m;
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(_) => return,
        }
    }
}

/// Sleep until `until`, in slices, returning `false` at once if `stop` is set.
fn sleep_until(until: Instant, stop: &AtomicBool) -> bool {
    loop {
        if stop.load(Ordering::Acquire) {
            return false;
        }
        let now = Instant::now();
        if now >= until {
            return true;
        }
        std::thread::sleep((until - now).min(Duration::from_millis(10)));
    }
}

/// The source thread's side of an outage: wait until the control thread has made the drive
/// safe (`safe`), then reopen the source with backoff, reporting every attempt. `lost_at` is
/// when the loss was seen. Returns the reopened source, or `None` (gave up, or stopping).
fn reopen<S>(
    r: &mut Reopener<S>,
    lost_at: Instant,
    stop: &AtomicBool,
    safe: &AtomicBool,
    abandon: &AtomicBool,
    out: &mut HeapProd<Incoming>,
    control: &std::thread::Thread,
) -> Option<S> {
    while !safe.swap(false, Ordering::AcqRel) {
        if !sleep_until(Instant::now() + Duration::from_millis(5), stop) {
            return None;
        }
    }
    // The control thread sets `abandon` only before it makes the drive safe: a request
    // still pending concerns the old source, not the one about to be opened.
    abandon.store(false, Ordering::Release);
    let mut attempt = 0u32;
    loop {
        attempt += 1;
        let wait = Duration::from_secs_f64(r.reopen.cfg.backoff_s(attempt));
        if !sleep_until(Instant::now() + wait, stop) {
            return None;
        }
        match (r.reopen.open)() {
            Ok(s) => {
                let started = Instant::now();
                push_message(out, Incoming::Reconnected { attempt, started }, stop);
                control.unpark();
                return Some(s);
            }
            Err(error) => {
                let next = r
                    .reopen
                    .cfg
                    .after_failure(&r.reopen.device, attempt, lost_at.elapsed());
                push_message(
                    out,
                    Incoming::AttemptFailed {
                        attempt,
                        error,
                        next_wait_s: next.as_ref().ok().copied(),
                    },
                    stop,
                );
                if let Err(message) = next {
                    push_message(out, Incoming::GaveUp { message }, stop);
                    control.unpark();
                    return None;
                }
                control.unpark();
            }
        }
    }
}

/// Paced: a source thread reads batches into a ring; the control thread waits on it. With
/// a `reopener`, a lost source is reopened ([`Controller::begin_outage`] and on). Returns the
/// source when its thread ends normally.
fn threaded_loop<R: Rig, S: SampleSource + Send + 'static>(
    ctl: &mut Controller,
    rig: &mut R,
    samples: S,
    sink: &mut RecorderSink,
    cmds: &mut HeapCons<Queued>,
    sensor_timeout: Duration,
    reopener: Option<Reopener<S>>,
) -> Option<S> {
    let (mut full_prod, mut full_cons) = HeapRb::<Incoming>::new(64).split();
    let (mut free_prod, mut free_cons) = HeapRb::<SampleBatch>::new(64).split();
    let stop = Arc::new(AtomicBool::new(false));
    let overflow = Arc::new(AtomicU64::new(0));
    // Control → source: give up the current source (the control thread declared it lost).
    let abandon = Arc::new(AtomicBool::new(false));
    // Control → source: the drive is safe, reopen the source.
    let safe = Arc::new(AtomicBool::new(false));
    let plan = reopener
        .as_ref()
        .map(|r| r.reopen.cfg.plan(&r.reopen.device));
    let control_thread = std::thread::current();
    let (src_stop, src_overflow) = (stop.clone(), overflow.clone());
    let (src_abandon, src_safe) = (abandon.clone(), safe.clone());
    let source = std::thread::Builder::new()
        .name("source".into())
        .spawn(move || {
            let mut reopener = reopener;
            let mut current = Some(samples);
            let mut lost_at = Instant::now();
            while !src_stop.load(Ordering::Acquire) {
                let Some(src) = current.as_mut() else {
                    let Some(r) = reopener.as_mut() else { break };
                    current = reopen(
                        r,
                        lost_at,
                        &src_stop,
                        &src_safe,
                        &src_abandon,
                        &mut full_prod,
                        &control_thread,
                    );
                    if current.is_none() {
                        break;
                    }
                    continue;
                };
                let mut batch = free_cons.try_pop().unwrap_or_default();
                let res = src.read_batch(&mut batch);
                if src_abandon.swap(false, Ordering::AcqRel) {
                    // Declared lost by the control thread meanwhile: whatever came back
                    // belongs to the outage.
                    lost_at = Instant::now();
                    if let (Some(old), Some(r)) = (current.take(), reopener.as_mut()) {
                        (r.retire)(old);
                    }
                    continue;
                }
                let lost = match res {
                    Ok(true) => {
                        let frames = batch.frames() as u64;
                        let inc = Incoming::Batch {
                            batch,
                            received: Instant::now(),
                        };
                        if full_prod.try_push(inc).is_err() {
                            src_overflow.fetch_add(frames, Ordering::Relaxed);
                        }
                        control_thread.unpark();
                        continue;
                    }
                    Ok(false) => Incoming::Lost {
                        kind: "stream_ended",
                        message: "the sample stream ended".into(),
                    },
                    Err(e) => Incoming::Lost {
                        kind: "sensor_lost",
                        message: format!(
                            "sample source failed ({}): {e}",
                            drivers::Error::kind(&e)
                        ),
                    },
                };
                lost_at = Instant::now();
                push_message(&mut full_prod, lost, &src_stop);
                control_thread.unpark();
                match reopener.as_mut() {
                    Some(r) => {
                        if let Some(old) = current.take() {
                            (r.retire)(old);
                        }
                    }
                    None => break,
                }
            }
            current
        });
    let mut last_rx = Instant::now();
    // Added to the device indices of the current stream: its index 0 on the run's clock.
    let mut index_offset = 0u64;
    let mut outage_frames = 0u64;
    while !ctl.finished() {
        ctl.shared.heartbeat.fetch_add(1, Ordering::Relaxed);
        drain_commands(ctl, rig, sink, cmds);
        while let Some(r) = rig.poll_drive_reconnect() {
            match r {
                ReconnectReport::AttemptFailed {
                    attempt,
                    error,
                    next_wait_s,
                } => ctl.reconnect_failed(sink, attempt, &error, next_wait_s),
                ReconnectReport::Reconnected { attempt } => {
                    ctl.drive_reconnected(rig, sink, attempt)
                }
                ReconnectReport::GaveUp { message } => ctl.reconnect_gave_up(sink, message),
            }
        }
        if let Some(inc) = full_cons.try_pop() {
            match inc {
                Incoming::Batch {
                    mut batch,
                    received,
                } => {
                    if ctl.phase() == Phase::Reconnecting && !ctl.waiting_for_drive() {
                        // Read before the loss was declared, after the stream was given up.
                        outage_frames += batch.frames() as u64;
                    } else {
                        batch.first_index += index_offset;
                        ctl.on_batch(&batch, received, rig, sink);
                        last_rx = Instant::now();
                    }
                    let _ = free_prod.try_push(batch);
                }
                Incoming::Lost { kind, message } => {
                    if ctl.phase() != Phase::Reconnecting || ctl.waiting_for_drive() {
                        ctl.lost_samples_shutdown(rig, sink, kind, message);
                        wait_out(ctl, sink, plan.as_deref(), last_rx, &safe);
                    }
                }
                Incoming::AttemptFailed {
                    attempt,
                    error,
                    next_wait_s,
                } => ctl.reconnect_failed(sink, attempt, &error, next_wait_s),
                Incoming::Reconnected { attempt, started } => {
                    if ctl.phase() == Phase::Reconnecting {
                        let mut detail = format!("DAQ reopened at attempt {attempt}");
                        if outage_frames > 0 {
                            detail += &format!(
                                "; {outage_frames} frames read after the loss was declared \
                                 were discarded with the old stream"
                            );
                        }
                        outage_frames = 0;
                        index_offset = ctl.reconnected(rig, sink, started, &detail);
                        last_rx = Instant::now();
                    }
                }
                Incoming::GaveUp { message } => ctl.reconnect_gave_up(sink, message),
            }
            continue;
        }
        if ctl.phase() == Phase::Reconnecting && !ctl.waiting_for_drive() {
            ctl.outage_tick(sink);
            std::thread::park_timeout(Duration::from_millis(5));
        } else if last_rx.elapsed() > sensor_timeout {
            let msg = format!(
                "no samples for {:.3} s (limit {:.3} s)",
                last_rx.elapsed().as_secs_f64(),
                sensor_timeout.as_secs_f64()
            );
            if plan.is_some() {
                abandon.store(true, Ordering::Release);
            }
            ctl.lost_samples_shutdown(rig, sink, "sensor_timeout", msg);
            wait_out(ctl, sink, plan.as_deref(), last_rx, &safe);
        } else {
            std::thread::park_timeout(Duration::from_millis(5));
        }
    }
    ctl.shared.control_done.store(true, Ordering::Release);
    stop.store(true, Ordering::Release);
    let samples = source.ok().and_then(|h| h.join().ok()).flatten();
    // A batch dropped in the ring shows as an index gap to the controller unless it was the
    // last one; count whichever is larger.
    let overflow = overflow.load(Ordering::Relaxed);
    ctl.counters.dropped_samples = ctl.counters.dropped_samples.max(overflow);
    samples
}

/// After a loss and its shutdown: with reconnection configured and the drive safe, enter
/// `reconnecting` and let the source thread reopen the source.
fn wait_out(
    ctl: &mut Controller,
    sink: &mut RecorderSink,
    plan: Option<&str>,
    last_rx: Instant,
    safe: &AtomicBool,
) {
    if let Some(plan) = plan {
        if ctl.can_wait_for_source() {
            ctl.begin_outage(sink, last_rx, plan);
            safe.store(true, Ordering::Release);
        }
    }
}

/// What the grains did during the `running` phase, and what the drive did about it.
#[derive(Debug, Clone, Serialize)]
pub struct StageReport {
    /// Drive periods analysed.
    pub periods: usize,
    /// Fluid → absorbing transitions.
    pub transitions_to_absorbing: usize,
    /// Absorbing → fluid refluidizations.
    pub refluidizations: usize,
    /// True Γ over settled fluid periods.
    pub gamma_fluid: MeanSd,
    /// True Γ over settled absorbing periods.
    pub gamma_absorbing: MeanSd,
    /// Drive amplitude V_s over settled fluid periods, in V.
    pub drive_fluid_v: MeanSd,
    /// Drive amplitude V_s over settled absorbing periods, in V.
    pub drive_absorbing_v: MeanSd,
    /// `drive_absorbing_v / drive_fluid_v − 1`, in %: the PID's answer to the grains'
    /// extra dissipation (the paper's `fig.voltagePID`). `None` unless both states have
    /// settled periods.
    pub drive_rise_percent: Option<f64>,
    /// Fraction of periods in absorbing stages.
    pub absorbing_fraction: f64,
}

/// Smoothing window of the stage detection, in drive periods (as `cellsim plant`'s default).
const STAGE_WINDOW: usize = 35;
/// Periods at the start of each stage left out of the per-state statistics (as `cellsim
/// plant`'s default).
pub const STAGE_SETTLE: usize = 105;

fn stage_report(
    history: &[sim_plant::plant::GroundTruth],
    t0: f64,
    t1: f64,
    threshold: f64,
) -> StageReport {
    let recs: Vec<_> = history
        .iter()
        .filter(|g| g.end_time_s >= t0 && g.end_time_s <= t1 && g.state != CellState::NoGrains)
        .copied()
        .collect();
    let sum = sim_plant::plant::stages::stages(&recs, threshold, STAGE_WINDOW, STAGE_SETTLE);
    let drive = |absorbing: bool| {
        MeanSd::of(
            sum.stages
                .iter()
                .filter(|s| s.absorbing == absorbing)
                .flat_map(|s| recs[(s.start + STAGE_SETTLE).min(s.end)..s.end].iter())
                .map(|g| g.drive_amplitude_v),
        )
    };
    let (df, da) = (drive(false), drive(true));
    StageReport {
        periods: recs.len(),
        transitions_to_absorbing: sum.transitions_to_absorbing,
        refluidizations: sum.refluidizations,
        gamma_fluid: sum.gamma_fluid,
        gamma_absorbing: sum.gamma_absorbing,
        drive_rise_percent: (df.n > 0 && da.n > 0 && df.mean > 0.0)
            .then(|| 100.0 * (da.mean / df.mean - 1.0)),
        drive_fluid_v: df,
        drive_absorbing_v: da,
        absorbing_fraction: sum.absorbing_fraction,
    }
}
