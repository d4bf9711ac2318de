//! `shakerd serve`: the controller as a lab service. It brings up the control socket and
//! idles with the drive off; runs are queued through the socket (`shakerd ctl
//! queue|run|list|cancel`), each one protocol ([`spec`]) on the service's config with its own
//! MCAP file, one after the other, back to idle after each.
//!
//! At start it checks the rig as a run would open it (the instruments of `[devices]`
//! opened, the generator's output turned off, and closed again; or the plant built), and says
//! READY only then; each run opens the rig again, and closes it at its end.
//!
//! Threads: the main thread is the run worker (it takes the next run and runs it as `shakerd
//! run` would, on the threads of [`crate::runtime`]); `service` runs tokio for the socket, the
//! signals and systemd's notifications ([`notify`]).
//!
//! Signals: SIGTERM and SIGINT shut the service down (the run in progress soft-stops, the
//! queue is dropped; a second SIGINT aborts the run, drive safe at once); SIGHUP re-reads the
//! config file for the next run, never the current one, and says what changed or why it was
//! refused (the events of `status`, and the log).
//!
//! Exit status: 0 shut down by a signal, drive off; 5 a run ended with the drive's state
//! unknown (the last attempt to turn it off failed): the service stops taking runs and exits
//! (under systemd it is restarted, and its check at start turns a generator's output off;
//! check the rig); 2 the config or the command line is unusable (systemd:
//! `RestartPreventExitStatus=2`); 1 the service could not start (socket, output directory,
//! the rig) or failed (its socket's server, a run's control thread).

pub mod notify;
pub mod service;
pub mod spec;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{Context, Result};
use sd_notify::NotifyState;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt};
use tokio_util::sync::CancellationToken;

use crate::config::{Config, EMBEDDED_DEFAULT, EMBEDDED_NAME};
use crate::control::Ending;
use crate::runtime::signals::Signals;
use crate::runtime::{self, Attach, RunOptions};
pub use service::Service;
use service::{disk_check, unix_now, Finished, Loaded, Pending};

/// Exit status: the config or the command line is unusable.
const EXIT_CONFIG: u8 = 2;
/// Exit status: a run ended with the drive's state unknown.
const EXIT_DRIVE_UNKNOWN: u8 = 5;
/// Exit status: the service failed (its control socket's server, a run's control thread).
const EXIT_FAILED: u8 = 1;

/// `shakerd serve`'s command line.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// Configuration file (TOML), re-read at SIGHUP; default: the embedded
    /// `configs/sim.toml`.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Control socket (overrides `api.socket`; serving needs one).
    #[arg(long)]
    pub socket: Option<PathBuf>,
    /// Output directory of the runs' MCAP files (overrides `run.out_dir`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Pace the simulated plant to the wall clock.
    #[arg(long)]
    pub paced: bool,
    /// Serve the live view during each run (overrides `live.enabled`).
    #[arg(long)]
    pub live: bool,
}

/// Read the config `path` (or the embedded default).
fn load(path: Option<&PathBuf>) -> Result<Loaded, String> {
    match path {
        Some(p) => Config::load(p)
            .map(|cfg| Loaded {
                cfg,
                source: p.display().to_string(),
            })
            .map_err(|e| e.to_string()),
        None => Config::parse(EMBEDDED_DEFAULT, EMBEDDED_NAME)
            .map(|cfg| Loaded {
                cfg,
                source: EMBEDDED_NAME.into(),
            })
            .map_err(|e| e.to_string()),
    }
}

/// `shakerd serve`.
pub fn main(args: &ServeArgs) -> Result<ExitCode> {
    let loaded = match load(args.config.as_ref()) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("shakerd serve: {e}");
            return Ok(ExitCode::from(EXIT_CONFIG));
        }
    };
    if let Err((key, reason)) = loaded.cfg.rig_kind() {
        eprintln!("shakerd serve: {}: key `{key}`: {reason}", loaded.source);
        return Ok(ExitCode::from(EXIT_CONFIG));
    }
    let Some(socket) = args
        .socket
        .clone()
        .or_else(|| loaded.cfg.api.socket.clone())
    else {
        eprintln!(
            "shakerd serve: no control socket: set `api.socket` in the config or pass --socket \
             (runs are queued through it)"
        );
        return Ok(ExitCode::from(EXIT_CONFIG));
    };
    let out_dir = args
        .out
        .clone()
        .unwrap_or_else(|| loaded.cfg.run.out_dir.clone());
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("creating the output directory {}", out_dir.display()))?;

    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the service runtime")?;
    let signals = rt.block_on(async { Signals::new() })?;
    let listener = crate::api::Listener::bind(&socket)?;
    let metrics = loaded
        .cfg
        .api
        .metrics
        .map(crate::live::metrics::bind)
        .transpose()?;
    // The rig is there, and safe, before the service says it is ready.
    let rig = crate::rig::probe(&loaded.cfg).context("checking the rig")?;
    tracing::info!("rig: {rig}");
    let service = Arc::new(Service::new(loaded, args.config.clone(), out_dir));
    if let Some(addr) = metrics.as_ref().and_then(|l| l.local_addr().ok()) {
        let _ = service.metrics_url.set(format!("http://{addr}/metrics"));
    }
    let done = CancellationToken::new();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<()>>();
    let host = {
        let service = service.clone();
        let done = done.clone();
        std::thread::Builder::new()
            .name("service".into())
            .spawn(move || rt.block_on(host(service, listener, metrics, signals, done, ready_tx)))
            .context("starting the service thread")?
    };
    // The socket answers (or the service could not bring it up).
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            done.cancel();
            let _ = host.join();
            return Err(e);
        }
        Err(_) => {
            let _ = host.join();
            anyhow::bail!("the service thread ended before the socket answered");
        }
    }
    let code = worker(&service, args);
    notify::send(&[NotifyState::Stopping]);
    service.shutdown(false);
    done.cancel();
    match host.join() {
        Ok(HostEnd::Done) => Ok(ExitCode::from(code)),
        Ok(HostEnd::ApiFailed) => Ok(ExitCode::from(code.max(EXIT_FAILED))),
        Err(_) => anyhow::bail!("the service thread panicked (the service shut down)"),
    }
}

/// How the `service` thread ended.
enum HostEnd {
    /// Asked to (`done`).
    Done,
    /// The control socket's server ended: the service shut down, and fails.
    ApiFailed,
}

/// Shuts the service down when dropped: a panic on the `service` thread (no more signals,
/// no socket) does not leave the run worker serving.
struct ShutdownOnDrop(Arc<Service>);

impl Drop for ShutdownOnDrop {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.shutdown(false);
        }
    }
}

/// The `service` thread: the socket, the signals and systemd's notifications, until `done`.
async fn host(
    service: Arc<Service>,
    listener: crate::api::Listener,
    metrics: Option<std::net::TcpListener>,
    mut signals: Signals,
    done: CancellationToken,
    ready: std::sync::mpsc::Sender<Result<()>>,
) -> HostEnd {
    let _guard = ShutdownOnDrop(service.clone());
    let path = listener.path().to_path_buf();
    let api_stop = CancellationToken::new();
    let mut api = tokio::spawn(crate::api::serve(
        listener,
        crate::api::Host::Service(service.clone()),
        api_stop.clone(),
    ));
    // READY=1 only once the socket answers a request.
    match self_check(&path).await {
        Ok(()) => {
            notify::send(&[
                NotifyState::Ready,
                NotifyState::Status(&service.status_line()),
            ]);
            tracing::info!(socket = %path.display(), "shakerd serve: ready, idle with the drive off");
            let _ = ready.send(Ok(()));
        }
        Err(e) => {
            api_stop.cancel();
            let _ = api.await;
            let _ = ready.send(Err(e));
            return HostEnd::Done;
        }
    }
    let watch = tokio::spawn(notify::watch(service.clone(), done.clone()));
    let metrics = metrics.map(|l| {
        let registry = Arc::new(crate::live::metrics::registry(
            crate::live::metrics::Source::Service(service.clone()),
            service.out_dir.clone(),
        ));
        tokio::spawn(crate::live::metrics::serve(l, registry, done.clone()))
    });
    let mut interrupts = 0u32;
    let mut api_done = false;
    loop {
        tokio::select! {
            _ = done.cancelled() => break,
            _ = signals.int.recv() => {
                interrupts += 1;
                notify::send(&[NotifyState::Stopping]);
                service.shutdown(interrupts > 1);
            }
            _ = signals.term.recv() => {
                notify::send(&[NotifyState::Stopping]);
                service.shutdown(false);
            }
            _ = signals.hup.recv() => reload(&service),
            res = &mut api, if !api_done => {
                api_done = true;
                tracing::error!("the control socket's server ended ({res:?}): shutting down");
                notify::send(&[NotifyState::Stopping]);
                service.shutdown(false);
            }
        }
    }
    api_stop.cancel();
    if !api_done {
        let _ = api.await;
    }
    let _ = watch.await;
    if let Some(m) = metrics {
        let _ = m.await;
    }
    if api_done {
        HostEnd::ApiFailed
    } else {
        HostEnd::Done
    }
}

/// Ask the socket for the status, as a client would.
async fn self_check(path: &std::path::Path) -> Result<()> {
    let mut s = tokio::net::UnixStream::connect(path)
        .await
        .with_context(|| format!("connecting to the own socket {}", path.display()))?;
    s.write_all(b"{\"cmd\":\"status\"}\n").await?;
    let mut line = String::new();
    tokio::io::BufReader::new(s).read_line(&mut line).await?;
    let v: serde_json::Value = serde_json::from_str(line.trim())
        .with_context(|| format!("the own socket answered {line:?}"))?;
    anyhow::ensure!(v["ok"] == true, "the own socket answered {line:?}");
    Ok(())
}

/// SIGHUP: re-read the config for the next run; say what changed, or why it is refused.
fn reload(service: &Service) {
    let Some(path) = service.config_path.clone() else {
        service.event(
            "config_refused",
            "SIGHUP: the service runs on the embedded default config; there is no file to re-read"
                .into(),
        );
        return;
    };
    let old = service.config();
    let new = load(Some(&path)).and_then(|new| match new.cfg.rig_kind() {
        Ok(_) => Ok(new),
        Err((key, reason)) => Err(format!("{}: key `{key}`: {reason}", path.display())),
    });
    let new = new.and_then(|new| changed_keys(&old.cfg, &new.cfg).map(|c| (new, c)));
    match new {
        Err(e) => service.event(
            "config_refused",
            format!("SIGHUP: {e}; the config in force stays (the run in progress is not affected)"),
        ),
        Ok((new, changed)) => {
            let fixed: Vec<&str> = RESTART_KEYS
                .iter()
                .copied()
                .filter(|k| changed.iter().any(|c| c.starts_with(&format!("{k} "))))
                .collect();
            let mut msg = if changed.is_empty() {
                format!("SIGHUP: {} re-read, nothing changed", path.display())
            } else {
                format!(
                    "SIGHUP: {} re-read, for the next run: {}",
                    path.display(),
                    changed.join(", ")
                )
            };
            if !fixed.is_empty() {
                msg.push_str(&format!(
                    " ({} take effect when the service restarts)",
                    fixed.join(", ")
                ));
            }
            service.set_config(new);
            service.event("config_reloaded", msg);
        }
    }
}

/// Keys whose values are secrets: a change is reported, never the values.
const SECRET_KEYS: [&str; 1] = ["live.token"];

/// Keys the service reads once, at its start.
const RESTART_KEYS: [&str; 3] = ["api.socket", "api.metrics", "run.out_dir"];

/// The dotted keys whose values differ between `a` and `b`, with both values (secrets
/// withheld).
fn changed_keys(a: &Config, b: &Config) -> Result<Vec<String>, String> {
    fn flatten(prefix: &str, v: &toml::Value, out: &mut BTreeMap<String, String>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    flatten(&key, v, out);
                }
            }
            other => {
                out.insert(prefix.to_string(), other.to_string());
            }
        }
    }
    let map = |c: &Config| -> Result<BTreeMap<String, String>, String> {
        let v = toml::Value::try_from(c).map_err(|e| format!("comparing the configs: {e}"))?;
        let mut out = BTreeMap::new();
        flatten("", &v, &mut out);
        Ok(out)
    };
    let (a, b) = (map(a)?, map(b)?);
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    Ok(keys
        .into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| {
            if SECRET_KEYS.contains(&k.as_str()) {
                return format!("{k} (a secret: values not shown)");
            }
            let show = |m: &BTreeMap<String, String>| m.get(k).cloned().unwrap_or("-".into());
            format!("{k} {} → {}", show(&a), show(&b))
        })
        .collect())
}

/// The run worker: each queued run in turn, until the service shuts down; the exit status.
fn worker(service: &Arc<Service>, args: &ServeArgs) -> u8 {
    while let Some(p) = service.next_run() {
        if let Some(code) = run_one(service, args, p) {
            return code;
        }
    }
    0
}

/// One run; `Some(exit status)` if the service must stop.
fn run_one(service: &Arc<Service>, args: &ServeArgs, p: Pending) -> Option<u8> {
    let loaded = service.config();
    if let Err((key, reason)) = p.spec.check(&loaded.cfg) {
        let why = format!(
            "its protocol does not fit the config now in force ({}): key `{key}`: {reason}",
            loaded.source
        );
        service.refuse_current(p.info, why);
        return None;
    }
    if let Err(why) = disk_check(&loaded.cfg, &p.spec, &service.out_dir) {
        service.refuse_current(p.info, why);
        return None;
    }
    let mut cfg = p.spec.apply(&loaded.cfg);
    // The service's own ports, not the run's (and not a re-run's from its log).
    cfg.api.socket = None;
    cfg.api.metrics = None;
    // Each run its own realization of the simulated plant, reproducible from its log.
    cfg.run.seed = loaded.cfg.run.seed.wrapping_add(p.info.id - 1);
    cfg.run.out_dir = service.out_dir.clone();
    // The log carries the run's whole config: `shakerd run --config` on it repeats the run.
    let text = match toml::to_string(&cfg) {
        Ok(t) => t,
        Err(e) => {
            service.refuse_current(p.info, format!("writing the run's config failed: {e}"));
            return None;
        }
    };
    let id = p.info.id;
    let attach = {
        let service = service.clone();
        Attach(Arc::new(move |shared, commands| {
            service.attach(id, shared, commands)
        }))
    };
    let opts = RunOptions {
        out_dir: Some(service.out_dir.clone()),
        paced: args.paced.then_some(true),
        name: Some(p.info.name.clone()),
        live: args.live.then_some(true),
        attach: Some(attach),
        ..RunOptions::default()
    };
    service.event(
        "run_started",
        format!("run {id} ({}) on {}", p.info.name, loaded.source),
    );
    let mut finished = Finished {
        info: p.info,
        ending: "failed",
        message: None,
        started_unix_s: None,
        ended_unix_s: 0.0,
        files: Vec::new(),
        summary: None,
    };
    let mut exit = None;
    // A panic on this thread must not take the service down without its shutdown: the run's
    // own threads have made the drive safe by then (the control thread always ends so).
    let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        runtime::run(&cfg, &text, &opts)
    }))
    .unwrap_or_else(|panic| {
        Err(anyhow::anyhow!(
            "the run panicked: {}",
            panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_default()
        ))
    });
    match ran {
        Ok(s) => {
            let clean =
                s.dropped_samples == 0 && s.dropped_records == 0 && s.recorder.error.is_none();
            finished.ending = match s.ending {
                Ending::Completed if clean => "completed",
                Ending::Completed => "data_lost",
                Ending::Fault => "fault",
                Ending::DriveUnknown => "drive_unknown",
            };
            finished.message = s.ending_fault.clone().or(s.recorder.error.clone());
            if s.ending == Ending::DriveUnknown {
                tracing::error!(
                    "run {id}: the drive's state is unknown (the last attempt to turn it off \
                     failed): the service stops taking runs; check the rig"
                );
                exit = Some(EXIT_DRIVE_UNKNOWN);
            }
            finished.files = s.recorder.files.clone();
            finished.summary = serde_json::to_value(&s).ok();
        }
        Err(e) if e.downcast_ref::<runtime::NotStarted>().is_some() => {
            finished.ending = "cancelled";
            finished.message = Some(e.to_string());
        }
        Err(e) => {
            finished.message = Some(format!("{e:#}"));
            if let Some(died) = e.downcast_ref::<runtime::ControlDied>() {
                // The control path itself is broken: stop serving (systemd restarts the
                // service, whose check at start turns a generator's output off).
                if !died.drive_safe {
                    finished.ending = "drive_unknown";
                }
                tracing::error!("run {id}: {died}; the service stops taking runs");
                exit = Some(if died.drive_safe {
                    EXIT_FAILED
                } else {
                    EXIT_DRIVE_UNKNOWN
                });
            }
        }
    }
    finished.ended_unix_s = unix_now();
    service.finish(finished);
    exit
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reload_reports_the_keys_that_changed() {
        let a = Config::embedded().unwrap();
        let mut b = a.clone();
        b.control.kp *= 2.0;
        b.run.out_dir = "elsewhere".into();
        b.live.token = Some("s3cret".into());
        let c = changed_keys(&a, &b).unwrap();
        assert_eq!(c.len(), 3, "{c:?}");
        assert!(c[0].starts_with("control.kp "), "{c:?}");
        assert_eq!(c[1], "live.token (a secret: values not shown)", "{c:?}");
        assert!(
            c[2].starts_with("run.out_dir \"runs\" → \"elsewhere\""),
            "{c:?}"
        );
        assert!(changed_keys(&a, &a).unwrap().is_empty());
    }
}
