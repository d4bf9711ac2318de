//! `shakerd run`: wires the plant, the control thread, the recorder, the watchdog, the API
//! and the signals together, and summarises the run.
//!
//! Threads: `control` (the control path, [`crate::control`]; under `SCHED_FIFO` with
//! `[realtime] enabled`, [`realtime`]); in a paced run a `source`
//! thread that reads the sample source and hands batches over an SPSC ring (in virtual time
//! the control thread reads the plant itself, in lock step, so a run is deterministic for a
//! seed); with `[devices]`, a `drive` thread that owns the function generator and takes the
//! control thread's amplitudes through a mailbox ([`crate::io::drive`]); `recorder`; `watchdog`;
//! with `--live`, `live`, the runtime of the live view ([`crate::live`]), fed by the recorder;
//! and the main thread running tokio for signals and the API.

mod loops;
pub mod realtime;
pub(crate) mod signals;
mod summary;

pub use realtime::RealtimeReport;
pub use summary::{process_cpu_s, Summary};

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use drivers::{SampleSource, StreamInfo};
use tokio_util::sync::CancellationToken;

use crate::config::{Config, RigKind};
use crate::control::relay::RelaySettings;
use crate::control::{CommandQueue, Controller, Shared};
use crate::io::source::Reopener;
use crate::io::watchdog::Watchdog;
use crate::live::LiveServer;
use crate::record::recorder::{self, FileHeader};
use crate::record::records::Severity;
#[cfg(feature = "sim")]
use crate::rig::plant;
use crate::rig::{devices, Rig};
use loops::{inline_loop, threaded_loop};
use signals::Signals;

/// `shakerd serve`'s hold on a run it starts: called with the run's published state and
/// command queue before the log exists and before the drive is touched, so that the
/// service's socket and signals reach this run (the run then opens neither a socket nor
/// signal handlers of its own). `false`: the run was cancelled meanwhile and does not start
/// ([`NotStarted`]).
#[derive(Clone)]
pub struct Attach(pub Arc<dyn Fn(Arc<Shared>, Arc<CommandQueue>) -> bool + Send + Sync>);

/// A run of `shakerd serve` cancelled (or the service shut down) while it was being set up:
/// it did not start, no log was created, the drive was not touched.
#[derive(Debug, thiserror::Error)]
#[error("cancelled before it started: no log, the drive not touched")]
pub struct NotStarted;

/// The control thread died outside its own panic handling; `drive_safe` says whether the
/// drive was made safe anyway (by the watchdog, or at exit before it died).
#[derive(Debug, thiserror::Error)]
#[error("the control thread died: {how}")]
pub struct ControlDied {
    /// Whether the drive is known to be safe.
    pub drive_safe: bool,
    /// What made it safe, or why that failed.
    pub how: String,
}

impl std::fmt::Debug for Attach {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Attach(..)")
    }
}

/// Fault injection for the system tests: `SHAKERD_INJECT_STALL=<at_s>,<for_s>` stalls the
/// control thread once, at device time `at_s`, for `for_s` seconds of wall time (what a
/// wedged driver call or a swapped-out process does to it).
pub const INJECT_STALL_ENV: &str = "SHAKERD_INJECT_STALL";

/// [`INJECT_STALL_ENV`], read.
fn injected_stall() -> Result<Option<(f64, Duration)>> {
    let Ok(v) = std::env::var(INJECT_STALL_ENV) else {
        return Ok(None);
    };
    let parsed = v.split_once(',').and_then(|(a, b)| {
        let (at, dur) = (a.trim().parse::<f64>().ok()?, b.trim().parse::<f64>().ok()?);
        (at.is_finite() && (0.0..=3600.0).contains(&dur))
            .then(|| (at, Duration::from_secs_f64(dur)))
    });
    match parsed {
        Some(p) => Ok(Some(p)),
        None => {
            bail!("{INJECT_STALL_ENV}={v:?}: expected <at_s>,<for_s> (two numbers, for_s >= 0)")
        }
    }
}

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
    /// Run `shakerd tune`'s relay experiment once running, then stop
    /// ([`crate::control::relay`]).
    pub relay: Option<RelaySettings>,
    /// Tie the plant to the wall clock (overrides `plant.pacing`).
    pub paced: Option<bool>,
    /// Run name (file prefix); default `run-<unix seconds>`.
    pub name: Option<String>,
    /// Serve the live view (overrides `live.enabled`).
    pub live: Option<bool>,
    /// The run belongs to `shakerd serve` ([`Attach`]).
    pub attach: Option<Attach>,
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
        #[cfg(feature = "sim")]
        RigKind::Plant => plant::run_plant(cfg, config_text, opts),
        #[cfg(not(feature = "sim"))]
        RigKind::Plant => bail!(
            "this shakerd is built without the simulated plant (cargo feature `sim`): the \
             config needs a [devices] table (its [plant] table is for `cellsim serve`)"
        ),
        RigKind::Devices => devices::run_devices(cfg, config_text, opts),
    }
}

/// Longest run name, in bytes (its files add `-N_000.mcap`).
pub const RUN_NAME_MAX: usize = 100;

/// A run's name is the prefix of its files and goes into status lines (systemd's `STATUS=`):
/// 1 to [`RUN_NAME_MAX`] letters, digits, `.`, `_`, `+`, `-`, not starting with `.` or `-`.
pub fn check_run_name(name: &str) -> std::result::Result<(), String> {
    let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '+' | '-');
    if name.is_empty() || name.len() > RUN_NAME_MAX {
        Err(format!(
            "run name of {} bytes: must be 1 to {RUN_NAME_MAX}",
            name.len()
        ))
    } else if let Some(c) = name.chars().find(|c| !ok_char(*c)) {
        Err(format!(
            "run name {name:?}: {c:?} is not allowed (letters, digits, '.', '_', '+', '-')"
        ))
    } else if name.starts_with(['.', '-']) {
        Err(format!("run name {name:?} must not start with '.' or '-'"))
    } else {
        Ok(())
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
        check_run_name(name).map_err(|e| anyhow::anyhow!("--name: {e}"))?;
    }
    if opts.relay.is_some() && opts.open_loop_v.is_some() {
        bail!("a relay experiment closes its own loop: it cannot run with --open-loop");
    }
    Ok(())
}

/// The run proper, for any rig and sample source: recorder, watchdog (`make_safe` is its
/// action), control thread, signals and API; returns the summary (without the plant's
/// stage analysis), the controller, the rig and, in a paced run, the source.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_with<R, S>(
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
    // A run of `shakerd serve` has the service's.
    let own = match opts.attach {
        Some(_) => None,
        None => {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .context("starting the signal and API runtime")?;
            let signals = rt.block_on(async { Signals::new() })?;
            let socket = opts.socket.clone().or_else(|| cfg.api.socket.clone());
            let listener = socket
                .as_deref()
                .map(crate::api::Listener::bind)
                .transpose()?;
            let metrics = cfg
                .api
                .metrics
                .map(crate::live::metrics::bind)
                .transpose()?;
            Some((rt, signals, listener, metrics))
        }
    };
    let stall = injected_stall()?;
    let shared = Arc::new(Shared::default());
    let (commands, cmd_cons) = CommandQueue::new();
    let commands = Arc::new(commands);
    if let Some(a) = &opts.attach {
        if !(a.0)(shared.clone(), commands.clone()) {
            return Err(NotStarted.into());
        }
    }
    // The live view's ports, like the socket, are taken before the log exists.
    let (live, tap) = if opts.live.unwrap_or(cfg.live.enabled) {
        let (server, tap) =
            LiveServer::start(&cfg.live, shared.clone(), commands.clone(), &out_dir)?;
        (Some(server), Some(tap))
    } else {
        (None, None)
    };

    let (mut sink, rec_handle) = recorder::spawn(
        &cfg.recorder,
        &out_dir,
        &name,
        FileHeader {
            config_toml: config_text.to_string(),
            run_metadata: run_meta,
            // Device time starts with the control thread, a moment from now.
            log_time_zero_ns: recorder::now_ns(),
        },
        tap,
        shared.recorder_bytes.clone(),
    )?;

    // Watchdog: makes the drive safe if the control thread stops making progress.
    let watchdog = Watchdog::spawn(
        shared.clone(),
        Duration::from_secs_f64(cfg.supervisor.watchdog_timeout_s),
        make_safe,
    )?;

    let mut ctl = Controller::new(cfg, &stream, duration_s, opts.open_loop_v, shared.clone())?;
    if let Some((at_s, dur)) = stall {
        ctl.inject_stall(at_s, dur);
    }
    if let Some(r) = opts.relay {
        ctl.set_relay(r);
    }
    let sensor_timeout = Duration::from_secs_f64(cfg.supervisor.sensor_timeout_s);
    let rt_cfg = cfg.realtime.clone();
    let control = std::thread::Builder::new()
        .name("control".into())
        .spawn(move || {
            let mut rig = rig;
            // Before the drive is first touched: the whole control path runs under it.
            let rt = realtime::apply(&rt_cfg);
            if let Some(why) = &rt.refused {
                ctl.host_event(
                    &mut sink,
                    "realtime_refused",
                    Severity::Warning,
                    why.clone(),
                );
            } else if rt.requested {
                let msg = format!(
                    "the control thread under SCHED_FIFO priority {}{}",
                    rt_cfg.priority,
                    if rt.memory_locked {
                        ", memory locked"
                    } else {
                        ""
                    }
                );
                ctl.host_event(&mut sink, "realtime", Severity::Info, msg);
            }
            // A panic on the control path still ends with the drive off, said in the log.
            let body = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                ctl.start(&mut rig, &mut sink);
                if paced {
                    threaded_loop(
                        &mut ctl,
                        &mut rig,
                        samples,
                        &mut sink,
                        &cmd_cons,
                        sensor_timeout,
                        reopener,
                    )
                } else {
                    inline_loop(&mut ctl, &mut rig, samples, &mut sink, &cmd_cons);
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
            (ctl, dropped, rig, source, rt)
        })?;
    // Signals and the API on tokio, until the control thread is done (a service's run: the
    // service's).
    if let Some((rt, mut signals, listener, metrics)) = own {
        rt.block_on(async {
            let api_shutdown = CancellationToken::new();
            let metrics = metrics.map(|l| {
                if let Ok(a) = l.local_addr() {
                    let _ = shared.metrics_url.set(format!("http://{a}/metrics"));
                }
                let registry = Arc::new(crate::live::metrics::registry(
                    crate::live::metrics::Source::Run(shared.clone()),
                    out_dir.clone(),
                ));
                tokio::spawn(crate::live::metrics::serve(
                    l,
                    registry,
                    api_shutdown.clone(),
                ))
            });
            let mut api = listener.map(|l| {
                let host = crate::api::Host::Run {
                    shared: shared.clone(),
                    commands: commands.clone(),
                };
                tokio::spawn(crate::api::serve(l, host, api_shutdown.clone()))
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
            // The server and its connections end at the cancellation; the socket is removed
            // as the server drops its listener.
            api_shutdown.cancel();
            if let Some(a) = api {
                let _ = a.await;
            }
            if let Some(m) = metrics {
                let _ = m.await;
            }
        });
    }
    let (ctl, dropped_records, rig, source, realtime) = match control.join() {
        Ok(done) => done,
        Err(_) => {
            // Died outside its own panic handling (making the drive safe or closing the
            // log): the watchdog, whose heartbeat now stands still, makes the drive safe.
            let (drive_safe, how) = match watchdog.trip_after_death() {
                Some(Ok(())) => (true, "the watchdog made the drive safe".to_string()),
                Some(Err(e)) => (false, format!("the watchdog's make-safe FAILED: {e}")),
                None => (true, "the drive had been turned off at exit".to_string()),
            };
            let _ = rec_handle.join();
            return Err(ControlDied { drive_safe, how }.into());
        }
    };
    let watchdog = watchdog.stop();
    let watchdog_tripped = watchdog.is_some();
    let report = rec_handle
        .join()
        .map_err(|_| anyhow::anyhow!("the recorder thread panicked"))??;
    // After the recorder, whose last messages it still serves.
    if let Some(live) = live {
        live.stop();
    }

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
        excursions: ctl.excursions.report(),
        running_cycles: st.n,
        cycles: ctl.counters.cycles,
        rejected_cycles: ctl.counters.rejected_cycles,
        pid_updates: ctl.counters.pid_updates,
        transitions: 0,
        #[cfg(feature = "sim")]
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
        realtime,
        plant_drive_after_exit_v: None,
        open_loop: opts.open_loop_v.is_some(),
        relay: ctl.relay_report().cloned(),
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

/// The message of a caught panic.
pub(crate) fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(a panic without a message)".into())
}
