//! `shakerd serve`'s state: the config in force, the run queue, the run in progress (its
//! published state and command queue, for the socket), the finished runs and the service's
//! events; and the answers to the socket's requests.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Duration;

use serde::Serialize;

use super::spec::RunSpec;
use crate::api::{Request, RunRequest, ServiceRequest};
use crate::config::Config;
use crate::control::{CommandQueue, Shared};

/// Finished runs kept for `list`.
const FINISHED_KEPT: usize = 100;
/// Service events kept for `status` and `list`.
const EVENTS_KEPT: usize = 200;
/// Runs that may wait in the queue.
pub const QUEUE_MAX: usize = 1000;

/// The config the service runs with: the next run starts on it.
#[derive(Debug)]
pub struct Loaded {
    /// The config.
    pub cfg: Config,
    /// Where it came from (a file, or the embedded default).
    pub source: String,
}

/// A queued run, as `list` shows it.
#[derive(Debug, Clone, Serialize)]
pub struct RunInfo {
    /// The run's id (1, 2, …).
    pub id: u64,
    /// Its name, the prefix of its files.
    pub name: String,
    /// Where its protocol came from.
    pub source: String,
    /// The longest it can take on the device clock, in s (`None`: until stopped).
    pub longest_s: Option<f64>,
    /// When it was queued (Unix time, s).
    pub queued_unix_s: f64,
}

/// A run waiting its turn.
#[derive(Debug, Clone)]
pub struct Pending {
    /// What `list` shows.
    pub info: RunInfo,
    /// Its protocol.
    pub spec: RunSpec,
}

/// The run in progress.
struct Current {
    info: RunInfo,
    started_unix_s: f64,
    /// Its published state and command queue, once the run has made them.
    run: Option<(Arc<Shared>, Arc<CommandQueue>)>,
    cancelled: bool,
}

impl Current {
    /// As `status` and `list` show it.
    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "run": self.info,
            "started_unix_s": self.started_unix_s,
            "cancelled": self.cancelled,
        })
    }
}

/// What became of a run.
#[derive(Debug, Clone, Serialize)]
pub struct Finished {
    /// The run.
    #[serde(flatten)]
    pub info: RunInfo,
    /// `completed`, `data_lost`, `fault`, `drive_unknown` (the last attempt to turn the
    /// drive off failed), `cancelled` (left the queue, or soft-stopped by a cancel: its log
    /// complete, the drive off), `refused` (not started: its protocol or the disk) or
    /// `failed` (could not start, or the daemon failed).
    pub ending: &'static str,
    /// Why, for the endings other than `completed`.
    pub message: Option<String>,
    /// When it started and ended (Unix time, s); no start for a run that never did.
    pub started_unix_s: Option<f64>,
    /// When it ended, or left the queue.
    pub ended_unix_s: f64,
    /// Its log files.
    pub files: Vec<PathBuf>,
    /// The run's summary (as `shakerd run --json` prints it), if it ran.
    pub summary: Option<serde_json::Value>,
}

/// Something the service did, for `status`, `list` and the log.
#[derive(Debug, Clone, Serialize)]
pub struct ServiceEvent {
    /// Unix time, s.
    pub unix_s: f64,
    /// `run_queued`, `run_started`, `run_finished`, `run_refused`, `run_cancelled`,
    /// `config_reloaded`, `config_refused`, `disk_low`, `shutdown`.
    pub kind: &'static str,
    /// What happened.
    pub message: String,
}

/// What `/metrics` shows of the service.
#[derive(Debug, Clone)]
pub struct MetricsView {
    /// `idle`, `running` or `stopping`.
    pub state: &'static str,
    /// Runs in the queue.
    pub queued: usize,
    /// Runs ended since the service started, by ending.
    pub endings: std::collections::BTreeMap<&'static str, u64>,
    /// The run in progress's state, once it made it.
    pub current: Option<Arc<Shared>>,
}

#[derive(Default)]
struct State {
    next_id: u64,
    queue: VecDeque<Pending>,
    current: Option<Current>,
    finished: VecDeque<Finished>,
    events: VecDeque<ServiceEvent>,
    shutting_down: bool,
    /// The last run's `disk_low` warning was given (once per run).
    disk_warned: bool,
    /// Runs ended since the start, by ending (`finished` keeps only the last ones).
    endings: std::collections::BTreeMap<&'static str, u64>,
}

/// `shakerd serve`'s shared state (the socket's tasks, the signals, the run worker).
pub struct Service {
    state: Mutex<State>,
    wake: Condvar,
    config: Mutex<Arc<Loaded>>,
    /// The config file SIGHUP re-reads (`None`: the embedded default).
    pub config_path: Option<PathBuf>,
    /// Where the runs' logs go.
    pub out_dir: PathBuf,
    /// Bumped by the run worker while it waits for a run: the service watchdog's proof of
    /// life when no control loop runs.
    idle_beat: AtomicU64,
    /// Where `/metrics` serves (`api.metrics`), once bound.
    pub metrics_url: std::sync::OnceLock<String>,
}

/// Unix time now, in s.
pub fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// What the watchdog compares between two looks: the run in progress (0: none) and its
/// control thread's heartbeat, or the idle worker's beat.
pub type Progress = (u64, u64);

impl Service {
    /// A service on `loaded`, writing to `out_dir`.
    pub fn new(loaded: Loaded, config_path: Option<PathBuf>, out_dir: PathBuf) -> Service {
        Service {
            state: Mutex::new(State {
                next_id: 1,
                ..State::default()
            }),
            wake: Condvar::new(),
            config: Mutex::new(Arc::new(loaded)),
            config_path,
            out_dir,
            idle_beat: AtomicU64::new(0),
            metrics_url: std::sync::OnceLock::new(),
        }
    }

    fn state(&self) -> MutexGuard<'_, State> {
        // A panic elsewhere with the lock held leaves data that is still consistent enough
        // to report and to stop on.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The config the next run starts on.
    pub fn config(&self) -> Arc<Loaded> {
        self.config
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Replace the config for the next runs.
    pub fn set_config(&self, loaded: Loaded) {
        *self.config.lock().unwrap_or_else(|p| p.into_inner()) = Arc::new(loaded);
    }

    /// Log a service event (kept for `status`, and in the daemon's log).
    pub fn event(&self, kind: &'static str, message: String) {
        match kind {
            "config_refused" | "run_refused" | "disk_low" => tracing::warn!(kind, "{message}"),
            _ => tracing::info!(kind, "{message}"),
        }
        let mut st = self.state();
        if st.events.len() == EVENTS_KEPT {
            st.events.pop_front();
        }
        st.events.push_back(ServiceEvent {
            unix_s: unix_now(),
            kind,
            message,
        });
    }

    /// The watchdog's view of the service's progress.
    pub fn progress(&self) -> Progress {
        let st = self.state();
        match st.current.as_ref() {
            Some(c) => (
                c.info.id,
                c.run
                    .as_ref()
                    .map_or(0, |(s, _)| s.heartbeat.load(Ordering::Relaxed)),
            ),
            None => (0, self.idle_beat.load(Ordering::Relaxed)),
        }
    }

    /// One line for systemd's `STATUS=`.
    pub fn status_line(&self) -> String {
        let st = self.state();
        let queued = st.queue.len();
        if st.shutting_down {
            return "stopping".into();
        }
        match &st.current {
            None => format!("idle, drive off; {queued} queued"),
            Some(c) => {
                let s = c
                    .run
                    .as_ref()
                    .map(|(s, _)| s.status_snapshot())
                    .filter(|s| !s.phase.is_empty());
                match s {
                    Some(s) => format!(
                        "run {} ({}): {} at Γ {:.3} (setpoint {:.3}), drive {:.3} V; {queued} queued",
                        c.info.id, c.info.name, s.phase, s.gamma, s.setpoint, s.drive_v
                    ),
                    None => format!(
                        "run {} ({}): starting; {queued} queued",
                        c.info.id, c.info.name
                    ),
                }
            }
        }
    }

    /// The run worker's wait for the next run: `None` once the service shuts down.
    pub fn next_run(&self) -> Option<Pending> {
        let mut st = self.state();
        loop {
            if st.shutting_down {
                return None;
            }
            if let Some(p) = st.queue.pop_front() {
                st.current = Some(Current {
                    info: p.info.clone(),
                    started_unix_s: unix_now(),
                    run: None,
                    cancelled: false,
                });
                st.disk_warned = false;
                return Some(p);
            }
            self.idle_beat.fetch_add(1, Ordering::Relaxed);
            st = self
                .wake
                .wait_timeout(st, Duration::from_millis(100))
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }

    /// The run in progress made its state and command queue (before its log and before the
    /// drive): the socket reaches it now. `false` if it was cancelled meanwhile, or the
    /// service is shutting down: it must not start.
    pub fn attach(&self, id: u64, shared: Arc<Shared>, commands: Arc<CommandQueue>) -> bool {
        let mut st = self.state();
        let stopping = st.shutting_down;
        match st.current.as_mut().filter(|c| c.info.id == id) {
            Some(c) if !c.cancelled && !stopping => {
                c.run = Some((shared, commands));
                true
            }
            _ => false,
        }
    }

    /// The run in progress is over.
    pub fn finish(&self, mut f: Finished) {
        let mut st = self.state();
        let stopping = st.shutting_down;
        if let Some(c) = st.current.take() {
            f.started_unix_s = Some(c.started_unix_s);
            if f.ending == "completed" && (c.cancelled || stopping) {
                f.ending = "cancelled";
                f.message = Some(if c.cancelled {
                    "cancelled while running: soft-stopped, drive off".into()
                } else {
                    "the service shut down: soft-stopped, drive off".into()
                });
            }
        }
        let msg = format!(
            "run {} ({}) {}{}",
            f.info.id,
            f.info.name,
            f.ending,
            f.message
                .as_deref()
                .map(|m| format!(": {m}"))
                .unwrap_or_default()
        );
        push_finished(&mut st, f);
        drop(st);
        self.event("run_finished", msg);
    }

    /// A run taken from the queue was not started (its protocol no longer fits the config,
    /// or the disk is short).
    pub fn refuse_current(&self, info: RunInfo, why: String) {
        let msg = format!("run {} ({}): {why}", info.id, info.name);
        {
            let mut st = self.state();
            st.current = None;
            push_finished(
                &mut st,
                Finished {
                    info,
                    ending: "refused",
                    message: Some(why),
                    started_unix_s: None,
                    ended_unix_s: unix_now(),
                    files: Vec::new(),
                    summary: None,
                },
            );
        }
        self.event("run_refused", msg);
    }

    /// Begin shutting down: no run starts any more, the queue is dropped (each run said so),
    /// the run in progress soft-stops (`abort`: drive safe at once).
    pub fn shutdown(&self, abort: bool) {
        let mut st = self.state();
        let first = !st.shutting_down;
        st.shutting_down = true;
        if let Some((shared, _)) = st.current.as_ref().and_then(|c| c.run.as_ref()) {
            let flag = if abort {
                &shared.abort_requested
            } else {
                &shared.stop_requested
            };
            flag.store(true, Ordering::Release);
        }
        let dropped: Vec<Pending> = st.queue.drain(..).collect();
        for p in &dropped {
            push_finished(
                &mut st,
                Finished {
                    info: p.info.clone(),
                    ending: "cancelled",
                    message: Some("the service shut down before it started".into()),
                    started_unix_s: None,
                    ended_unix_s: unix_now(),
                    files: Vec::new(),
                    summary: None,
                },
            );
        }
        drop(st);
        self.wake.notify_all();
        if first {
            let ids: Vec<String> = dropped
                .iter()
                .map(|p| format!("{} ({})", p.info.id, p.info.name))
                .collect();
            self.event(
                "shutdown",
                format!(
                    "shutting down ({}); {} queued runs dropped{}{}",
                    if abort { "abort" } else { "soft stop" },
                    dropped.len(),
                    if ids.is_empty() { "" } else { ": " },
                    ids.join(", ")
                ),
            );
        }
    }

    /// What `/metrics` shows.
    pub fn metrics_view(&self) -> MetricsView {
        let st = self.state();
        MetricsView {
            state: state_name(&st),
            queued: st.queue.len(),
            endings: st.endings.clone(),
            current: st
                .current
                .as_ref()
                .and_then(|c| c.run.as_ref().map(|(s, _)| s.clone())),
        }
    }

    /// Warn once per run when the log's disk falls below the reserve.
    pub fn check_disk(&self) {
        let cfg = self.config();
        let reserve = cfg.cfg.recorder.disk_reserve_mb * 1e6;
        let Some(free) = crate::record::disk_free_bytes(&self.out_dir) else {
            return;
        };
        let mut st = self.state();
        if st.current.is_none() || st.disk_warned || (free as f64) >= reserve {
            return;
        }
        st.disk_warned = true;
        drop(st);
        self.event(
            "disk_low",
            format!(
                "{:.0} MB free on {}, below recorder.disk_reserve_mb = {:.0} MB; the run goes on \
                 (the recorder stops it safely if the disk fills)",
                free as f64 / 1e6,
                self.out_dir.display(),
                cfg.cfg.recorder.disk_reserve_mb
            ),
        );
    }

    /// Answer a socket request.
    pub async fn answer(&self, req: Request) -> serde_json::Value {
        match req {
            Request::Status {} => self.status(),
            Request::Service(ServiceRequest::Queue(r)) => self.enqueue(r, false),
            Request::Service(ServiceRequest::Run(r)) => self.enqueue(r, true),
            Request::Service(ServiceRequest::List {}) => self.list(),
            Request::Service(ServiceRequest::Cancel { id }) => self.cancel(id),
            Request::Command(cmd) => {
                let current = self
                    .state()
                    .current
                    .as_ref()
                    .map(|c| (c.info.id, c.run.clone()));
                match current {
                    Some((id, None)) => serde_json::json!({
                        "ok": false,
                        "error": format!("run {id} is being set up; try again in a moment")
                    }),
                    Some((_, Some((shared, commands)))) => {
                        crate::api::server::answer_socket(Request::Command(cmd), &shared, &commands)
                            .await
                    }
                    None => serde_json::json!({
                        "ok": false,
                        "error": "no run in progress (the service is idle): queue one with \
                                  `shakerd ctl queue FILE`"
                    }),
                }
            }
        }
    }

    fn status(&self) -> serde_json::Value {
        let cfg = self.config();
        let line = self.status_line();
        let free = crate::record::disk_free_bytes(&self.out_dir);
        let st = self.state();
        let current = st.current.as_ref().map(Current::to_json);
        let run = st.current.as_ref().and_then(|c| c.run.as_ref());
        let mut reply = serde_json::json!({
            "ok": true,
            "service": {
                "state": state_name(&st),
                "summary": line,
                "current": current,
                "queued": st.queue.len(),
                "finished": st.finished.len(),
                "config": cfg.source,
                "rig": if cfg.cfg.devices.is_some() { "devices" } else { "plant" },
                "out_dir": self.out_dir,
                "disk_free_bytes": free,
                "metrics": self.metrics_url.get(),
                "events": st.events.iter().rev().take(20).collect::<Vec<_>>(),
            },
        });
        if let Some((shared, _)) = run {
            reply["status"] = serde_json::to_value(shared.status_snapshot()).unwrap_or_default();
            crate::api::server::add_where(&mut reply, shared);
        }
        reply
    }

    fn list(&self) -> serde_json::Value {
        let st = self.state();
        serde_json::json!({
            "ok": true,
            "current": st.current.as_ref().map(Current::to_json),
            "queue": st.queue.iter().map(|p| &p.info).collect::<Vec<_>>(),
            "finished": st.finished,
        })
    }

    fn enqueue(&self, r: RunRequest, now: bool) -> serde_json::Value {
        let source = r.source.clone().unwrap_or_else(|| "<inline>".into());
        let Some(text) = r.protocol.as_deref() else {
            return serde_json::json!({
                "ok": false,
                "error": "no protocol: send its TOML text as `protocol` (`shakerd ctl queue FILE` \
                          reads FILE)"
            });
        };
        let loaded = self.config();
        let spec = match RunSpec::parse(text, &source, &loaded.cfg) {
            Ok(s) => s,
            Err(e) => {
                return serde_json::json!({
                    "ok": false,
                    "error": format!("protocol refused, queue unchanged: {e}"),
                    "line": e.line,
                })
            }
        };
        if let Some(Err(e)) = r.name.as_deref().map(crate::runtime::check_run_name) {
            return serde_json::json!({ "ok": false, "error": e });
        }
        if let Err(why) = disk_check(&loaded.cfg, &spec, &self.out_dir) {
            return serde_json::json!({ "ok": false, "error": why });
        }
        let mut st = self.state();
        if st.shutting_down {
            return serde_json::json!({ "ok": false, "error": "the service is shutting down" });
        }
        if now && (st.current.is_some() || !st.queue.is_empty()) {
            return serde_json::json!({
                "ok": false,
                "error": format!(
                    "busy: {} in progress and {} queued; `queue` adds a run after them",
                    if st.current.is_some() { "a run is" } else { "no run is" },
                    st.queue.len()
                )
            });
        }
        if st.queue.len() >= QUEUE_MAX {
            return serde_json::json!({
                "ok": false,
                "error": format!("the queue is full ({QUEUE_MAX} runs)")
            });
        }
        let id = st.next_id;
        st.next_id += 1;
        let name = r
            .name
            .clone()
            .or_else(|| spec.name.clone())
            .map_or_else(|| format!("run-{id}"), |n| format!("{n}-{id}"));
        let info = RunInfo {
            id,
            name,
            source,
            longest_s: spec.longest_s(&loaded.cfg),
            queued_unix_s: unix_now(),
        };
        let position = st.queue.len() + usize::from(st.current.is_some());
        st.queue.push_back(Pending {
            info: info.clone(),
            spec,
        });
        drop(st);
        self.wake.notify_all();
        self.event(
            "run_queued",
            format!("run {id} ({}) from {}", info.name, info.source),
        );
        serde_json::json!({ "ok": true, "id": id, "name": info.name, "ahead": position })
    }

    fn cancel(&self, id: u64) -> serde_json::Value {
        let mut st = self.state();
        if let Some(i) = st.queue.iter().position(|p| p.info.id == id) {
            let p = st.queue.remove(i).expect("found");
            push_finished(
                &mut st,
                Finished {
                    info: p.info.clone(),
                    ending: "cancelled",
                    message: Some("cancelled before it started".into()),
                    started_unix_s: None,
                    ended_unix_s: unix_now(),
                    files: Vec::new(),
                    summary: None,
                },
            );
            drop(st);
            self.event("run_cancelled", format!("run {id} left the queue"));
            return serde_json::json!({ "ok": true, "message": format!("run {id} left the queue") });
        }
        if let Some(c) = st.current.as_mut().filter(|c| c.info.id == id) {
            c.cancelled = true;
            let message = match &c.run {
                Some((shared, _)) => {
                    shared.stop_requested.store(true, Ordering::Release);
                    format!("run {id}: soft stop (drive ramped down and off)")
                }
                None => format!("run {id}: cancelled while being set up; it will not start"),
            };
            drop(st);
            self.event("run_cancelled", message.clone());
            return serde_json::json!({ "ok": true, "message": message });
        }
        let known = st.finished.iter().any(|f| f.info.id == id);
        serde_json::json!({
            "ok": false,
            "error": if known {
                format!("run {id} has already ended")
            } else {
                format!("no run {id} in the queue or in progress")
            }
        })
    }
}

/// `idle`, `running` or `stopping`.
fn state_name(st: &State) -> &'static str {
    if st.shutting_down {
        "stopping"
    } else if st.current.is_some() {
        "running"
    } else {
        "idle"
    }
}

fn push_finished(st: &mut State, f: Finished) {
    *st.endings.entry(f.ending).or_default() += 1;
    if st.finished.len() == FINISHED_KEPT {
        st.finished.pop_front();
    }
    st.finished.push_back(f);
}

/// Whether `dir`'s file system has room for `spec`'s run: its longest length at
/// `recorder.data_rate_mb_per_hour`, plus `recorder.disk_reserve_mb`.
pub fn disk_check(cfg: &Config, spec: &RunSpec, dir: &Path) -> Result<(), String> {
    let r = &cfg.recorder;
    let longest = spec.longest_s(cfg);
    let data = longest.map_or(0.0, |t| t / 3600.0 * r.data_rate_mb_per_hour * 1e6);
    let need = data + r.disk_reserve_mb * 1e6;
    let Some(free) = crate::record::disk_free_bytes(dir) else {
        return Err(format!(
            "cannot ask {} for its free space (statvfs failed); not starting a run blind",
            dir.display()
        ));
    };
    if (free as f64) < need {
        return Err(format!(
            "not enough disk: the run needs {:.0} MB ({} at recorder.data_rate_mb_per_hour = \
             {} MB/h, plus recorder.disk_reserve_mb = {} MB), {:.0} MB free on {}",
            need / 1e6,
            longest.map_or("no bounded length".to_string(), |t| format!("{t:.0} s")),
            r.data_rate_mb_per_hour,
            r.disk_reserve_mb,
            free as f64 / 1e6,
            dir.display()
        ));
    }
    Ok(())
}
