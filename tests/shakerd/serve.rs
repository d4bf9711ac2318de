//! `shakerd serve`: queued runs on the simulated plant, each with its own log and the drive off
//! between them (on the plant's output); cancel; malformed protocols; SIGHUP; systemd's
//! notification protocol over a real datagram socket; the unit file.

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::util;

/// A `shakerd serve` in the background, its socket and directory.
struct Serve {
    child: Child,
    sock: PathBuf,
    dir: PathBuf,
    config: PathBuf,
    /// Its stderr, read as it comes (a full pipe would block it).
    stderr: Option<std::thread::JoinHandle<String>>,
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The plant default with an empty cell (the shaker alone: these tests are about the service,
/// not the grains), `extra` appended.
fn config(extra: &str) -> String {
    util::empty_cell(&util::config_text("", &[], extra))
}

fn start(test: &str, cfg_text: &str, args: &[&str], env: &[(&str, String)]) -> Serve {
    start_in(util::out_dir(test), cfg_text, args, env)
}

/// [`start`] in `dir`, which exists.
fn start_in(dir: PathBuf, cfg_text: &str, args: &[&str], env: &[(&str, String)]) -> Serve {
    let config = dir.join("service.toml");
    std::fs::write(&config, cfg_text).unwrap();
    let sock = dir.join("s.sock");
    let mut child = Command::new(system_tests::shakerd())
        .arg("serve")
        .arg("--config")
        .arg(&config)
        .arg("--socket")
        .arg(&sock)
        .arg("--out")
        .arg(dir.join("runs"))
        .args(args)
        .envs(env.iter().map(|(k, v)| (k, v)))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut pipe = child.stderr.take().unwrap();
    let stderr = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = std::io::Read::read_to_string(&mut pipe, &mut text);
        text
    });
    Serve {
        child,
        sock,
        dir,
        config,
        stderr: Some(stderr),
    }
}

impl Serve {
    /// One request (its JSON form) and the reply.
    fn ask(&self, req: serde_json::Value) -> serde_json::Value {
        let req: daemon::api::Request = serde_json::from_value(req).unwrap();
        daemon::api::client(&self.sock, &req).unwrap()
    }

    /// Wait until the socket answers (deadline 30 s).
    fn wait_up(&mut self) {
        let t0 = Instant::now();
        while daemon::api::client(&self.sock, &daemon::api::Request::Status {}).is_err() {
            if let Some(st) = self.child.try_wait().unwrap() {
                panic!("shakerd serve exited: {st}");
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "the socket never answered"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Poll `list` until `done` holds (deadline `limit`).
    fn wait_list(
        &self,
        limit: Duration,
        what: &str,
        done: impl Fn(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        let t0 = Instant::now();
        loop {
            let l = self.ask(serde_json::json!({"cmd": "list"}));
            if done(&l) {
                return l;
            }
            assert!(t0.elapsed() < limit, "{what}: not within {limit:?}: {l:#}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The service's events, newest first.
    fn events(&self) -> Vec<serde_json::Value> {
        self.ask(serde_json::json!({"cmd": "status"}))["service"]["events"]
            .as_array()
            .cloned()
            .unwrap_or_default()
    }

    /// Wait for the service's event `kind` (deadline `limit`).
    fn wait_event(&self, kind: &str, limit: Duration) -> serde_json::Value {
        let t0 = Instant::now();
        loop {
            if let Some(e) = self.events().into_iter().find(|e| e["kind"] == kind) {
                return e;
            }
            assert!(t0.elapsed() < limit, "no {kind} event within {limit:?}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// SIGTERM; the exit status and stderr.
    fn terminate(mut self) -> (Option<i32>, String) {
        util::signal(&self.child, "-TERM");
        let t0 = Instant::now();
        let status = loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                break st;
            }
            if t0.elapsed() > Duration::from_secs(60) {
                let _ = self.child.kill();
                panic!("shakerd serve did not exit within 60 s of SIGTERM");
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let stderr = self
            .stderr
            .take()
            .map(|h| h.join().unwrap())
            .unwrap_or_default();
        (status.code(), stderr)
    }
}

/// The config a log recorded (metadata `config`), parsed.
fn config_in_log(file: &Path) -> daemon::config::Config {
    let buf = std::fs::read(file).unwrap();
    let summary = mcap::Summary::read(&buf).unwrap().expect("a summary");
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "config")
        .expect("config metadata");
    let meta = mcap::read::metadata(&buf, index).unwrap().metadata;
    daemon::config::Config::parse(&meta["toml"], &file.display().to_string())
        .unwrap_or_else(|e| panic!("{e}"))
}

fn finished_runs(l: &serde_json::Value) -> Vec<serde_json::Value> {
    l["finished"].as_array().cloned().unwrap_or_default()
}

/// Read `file` with Python's `mcap` (an independent reader): its messages per topic.
fn python_topics(file: &Path) -> Option<serde_json::Value> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("shakerd/check_mcap.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(file)
        .output()
        .ok()?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        if err.contains("No module named") && std::env::var_os("SHAKERD_REQUIRE_LIVE").is_none() {
            eprintln!("skipping the Python MCAP check: {err}");
            return None;
        }
        panic!("check_mcap.py {}: {err}", file.display());
    }
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

#[test]
fn serve_runs_a_queue_with_the_drive_off_between_runs_and_refuses_bad_protocols() {
    let mut s = start("serve_queue", &config(""), &[], &[]);
    s.wait_up();
    let idle = s.ask(serde_json::json!({"cmd": "status"}));
    assert_eq!(idle["service"]["state"], "idle", "{idle:#}");
    // A command with no run: refused, nothing to command.
    let r = s.ask(serde_json::json!({"cmd": "set_setpoint", "gamma": 2.5}));
    assert_eq!(r["ok"], false, "{r}");
    assert!(
        r["error"].as_str().unwrap().contains("no run in progress"),
        "{r}"
    );

    // A malformed protocol: refused with its line and key, the queue untouched.
    let bad = "name = \"bad\"\n[[step]]\nkind = \"hold\"\ngamma = 2.7\nduration_s = 2\n\
               [[step]]\nkind = \"hold\"\ngamma = 7.5\nduration_s = 2\n";
    let r = s.ask(serde_json::json!({"cmd": "queue", "protocol": bad, "source": "bad.toml"}));
    assert_eq!(r["ok"], false, "{r}");
    let e = r["error"].as_str().unwrap();
    assert!(e.contains("bad.toml:8: key `step[1].gamma`"), "{e}");
    let r = s.ask(serde_json::json!({"cmd": "queue", "protocol": "duraton_s = 3\n"}));
    assert!(
        r["error"].as_str().unwrap().contains("<inline>:1") && r["line"] == 1,
        "{r}"
    );
    let l = s.ask(serde_json::json!({"cmd": "list"}));
    assert!(
        l["queue"].as_array().unwrap().is_empty() && finished_runs(&l).is_empty(),
        "{l:#}"
    );

    // Three runs queued at once; each its own log; one after the other.
    let protocols = [
        "name = \"hold\"\nduration_s = 4\n",
        "name = \"ramp\"\n[[step]]\nkind = \"ramp\"\ngamma = 2.6\nduration_s = 1\n\
         [[step]]\nkind = \"hold\"\ngamma = 2.6\nduration_s = 2\n",
        "name = \"quench\"\n[[step]]\nkind = \"settle_then_jump\"\nsettle_gamma = 2.5\n\
         settle_s = 1\ngamma = 2.8\nduration_s = 2\n",
    ];
    let mut ids = Vec::new();
    for p in protocols {
        let r = s.ask(serde_json::json!({"cmd": "queue", "protocol": p}));
        assert_eq!(r["ok"], true, "{r}");
        ids.push(r["id"].as_u64().unwrap());
    }
    assert_eq!(ids, [1, 2, 3], "the refused protocols took no id");
    // `run` is for an idle service only.
    let r = s.ask(serde_json::json!({"cmd": "run", "protocol": "duration_s = 1\n"}));
    assert_eq!(r["ok"], false, "{r}");
    assert!(r["error"].as_str().unwrap().starts_with("busy"), "{r}");
    let l = s.wait_list(Duration::from_secs(240), "three runs", |l| {
        finished_runs(l).len() == 3
    });
    let runs = finished_runs(&l);
    let mut last_end = 0.0;
    let base_seed = daemon::config::Config::parse(&config(""), "c")
        .unwrap()
        .run
        .seed;
    for (i, (run, want)) in runs
        .iter()
        .zip(["hold-1", "ramp-2", "quench-3"])
        .enumerate()
    {
        assert_eq!(run["name"], want, "{run:#}");
        assert_eq!(run["ending"], "completed", "{run:#}");
        let sum = &run["summary"];
        // The plant's own generator output, two periods after each run: off.
        assert_eq!(sum["plant_drive_after_exit_v"], 0.0, "{run:#}");
        assert!(util::summary_events(sum).iter().any(|e| e == "drive_off"));
        let (t0, t1) = (
            run["started_unix_s"].as_f64().unwrap(),
            run["ended_unix_s"].as_f64().unwrap(),
        );
        assert!(t0 >= last_end, "runs overlap: {run:#}");
        last_end = t1;
        let files = run["files"].as_array().unwrap();
        assert_eq!(files.len(), 1, "{run:#}");
        let file = PathBuf::from(files[0].as_str().unwrap());
        assert!(file.starts_with(s.dir.join("runs")), "{}", file.display());
        // The log holds the run's own config: its protocol, and a seed of its own.
        let logged = config_in_log(&file);
        assert_eq!(logged.run.seed, base_seed + i as u64, "{want}");
        assert_eq!(logged.protocol.step.len(), [0, 2, 1][i], "{want}");
        assert!(logged.api.socket.is_none(), "{want}");
        let msgs = util::read_mcap(&file, false);
        // The plant's truth and the controller's record, in each run's own file.
        let truth = util::json(&msgs, "/truth");
        assert!(!truth.is_empty(), "{want}: no /truth");
        let control = util::json(&msgs, "/control");
        assert!(!control.is_empty(), "{want}: no /control");
        if let Some(py) = python_topics(&file) {
            assert!(
                py["counts"]["/control"].as_u64().unwrap_or(0) > 0,
                "{want}: {py}"
            );
        }
    }
    // The ramp run reached its protocol's Γ.
    assert!(
        (runs[1]["summary"]["setpoint"].as_f64().unwrap() - 2.6).abs() < 1e-9,
        "{:#}",
        runs[1]
    );
    let (code, stderr) = s.terminate();
    assert_eq!(code, Some(0), "{stderr}");
}

/// Wait for the service to report its run `id` in the `running` phase (deadline 60 s).
fn wait_running(s: &Serve, id: u64) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        let st = s.ask(serde_json::json!({"cmd": "status"}));
        if st["service"]["current"]["run"]["id"] == id && st["status"]["phase"] == "running" {
            return st;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "run {id} never running: {st:#}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Scrape the service's `/metrics` (its address from `status`), parsed.
fn scrape(s: &Serve) -> serde_json::Value {
    let st = s.ask(serde_json::json!({"cmd": "status"}));
    let url = st["service"]["metrics"]
        .as_str()
        .expect("a metrics address");
    let addr = url
        .strip_prefix("http://")
        .and_then(|u| u.strip_suffix("/metrics"))
        .unwrap();
    let (code, body) = crate::live::http(
        addr,
        &format!("GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"),
    );
    assert_eq!(code, 200, "{body}");
    crate::live::parse_metrics(&body)
}

#[test]
fn cancel_ends_a_running_run_safely_and_removes_a_queued_one() {
    let cfg = config("[api]\nmetrics = \"127.0.0.1:0\"\n");
    let mut s = start("serve_cancel", &cfg, &["--paced"], &[]);
    s.wait_up();
    for name in ["long", "next"] {
        let p = format!("name = \"{name}\"\nduration_s = 120\n");
        let r = s.ask(serde_json::json!({"cmd": "queue", "protocol": p}));
        assert_eq!(r["ok"], true, "{r}");
    }
    let st = wait_running(&s, 1);
    // Commands reach the run in progress through the service's socket.
    let r = s.ask(serde_json::json!({"cmd": "set_setpoint", "gamma": 2.6}));
    assert_eq!(r["ok"], true, "{r}");
    assert_eq!(r["event"], "setpoint", "{r}");
    assert!(st["service"]["summary"]
        .as_str()
        .unwrap()
        .starts_with("run 1 (long-1)"));
    // The queued one leaves the queue, the running one soft-stops.
    let r = s.ask(serde_json::json!({"cmd": "cancel", "id": 2}));
    assert_eq!(r["ok"], true, "{r}");
    let r = s.ask(serde_json::json!({"cmd": "cancel", "id": 1}));
    assert_eq!(r["ok"], true, "{r}");
    let l = s.wait_list(Duration::from_secs(60), "the cancelled run's end", |l| {
        finished_runs(l).len() == 2
    });
    let runs = finished_runs(&l);
    let queued = runs.iter().find(|r| r["id"] == 2).unwrap();
    assert_eq!(queued["ending"], "cancelled", "{queued:#}");
    assert!(queued["files"].as_array().unwrap().is_empty());
    let run = runs.iter().find(|r| r["id"] == 1).unwrap();
    assert_eq!(run["ending"], "cancelled", "{run:#}");
    assert_eq!(run["summary"]["ending"], "completed", "{run:#}");
    let sum = &run["summary"];
    assert!(sum["device_s"].as_f64().unwrap() < 60.0, "{sum:#}");
    // The plant's generator output after the run: off.
    assert_eq!(sum["plant_drive_after_exit_v"], 0.0, "{sum:#}");
    let msgs = util::read_mcap(&PathBuf::from(run["files"][0].as_str().unwrap()), false);
    let kinds = util::event_kinds(&msgs);
    assert!(kinds.iter().any(|k| k == "stop_requested"), "{kinds:?}");
    assert!(kinds.iter().any(|k| k == "drive_off"), "{kinds:?}");
    let again = s.ask(serde_json::json!({"cmd": "cancel", "id": 1}));
    assert!(
        again["error"].as_str().unwrap().contains("already ended"),
        "{again}"
    );
    let idle = s.ask(serde_json::json!({"cmd": "status"}));
    assert_eq!(idle["service"]["state"], "idle", "{idle:#}");
    // Idle: the service's metrics, no run's.
    let m = scrape(&s);
    assert_eq!(
        m["shakerd_service_state{state=idle}"].as_f64(),
        Some(1.0),
        "{m:#}"
    );
    // Both runs: the one that left the queue and the one soft-stopped.
    assert_eq!(
        m["shakerd_runs_finished_total{ending=cancelled}"].as_f64(),
        Some(2.0),
        "{m:#}"
    );
    assert!(m.get("shakerd_gamma").is_none(), "{m:#}");
    let (code, stderr) = s.terminate();
    assert_eq!(code, Some(0), "{stderr}");
}

#[test]
fn sighup_refuses_a_bad_config_without_touching_the_run_and_applies_a_good_one_next() {
    let mut s = start("serve_sighup", &config(""), &["--paced"], &[]);
    s.wait_up();
    let r = s.ask(serde_json::json!({"cmd": "queue", "protocol": "duration_s = 12\n"}));
    assert_eq!(r["ok"], true, "{r}");
    wait_running(&s, 1);
    let good = std::fs::read_to_string(&s.config).unwrap();
    std::fs::write(
        &s.config,
        format!("{good}\n[limits]\namplitude_max_v = -1\n"),
    )
    .unwrap();
    util::signal(&s.child, "-HUP");
    let refused = s.wait_event("config_refused", Duration::from_secs(10));
    let msg = refused["message"].as_str().unwrap();
    assert!(msg.contains("limits.amplitude_max_v"), "{msg}");
    // The run goes on, and ends as it would have.
    let st = s.ask(serde_json::json!({"cmd": "status"}));
    assert_eq!(st["status"]["phase"], "running", "{st:#}");
    // A good config: applied to the next run, never the current one.
    let kp = daemon::config::Config::parse(&good, "g")
        .unwrap()
        .control
        .kp;
    std::fs::write(&s.config, format!("{good}\n[control]\nkp = {}\n", kp * 0.5)).unwrap();
    util::signal(&s.child, "-HUP");
    let reloaded = s.wait_event("config_reloaded", Duration::from_secs(10));
    let msg = reloaded["message"].as_str().unwrap();
    assert!(msg.contains("control.kp"), "{msg}");
    let r = s.ask(serde_json::json!({"cmd": "queue", "protocol": "duration_s = 2\n"}));
    assert_eq!(r["ok"], true, "{r}");
    let l = s.wait_list(Duration::from_secs(60), "two runs", |l| {
        finished_runs(l).len() == 2
    });
    let runs = finished_runs(&l);
    for r in &runs {
        assert_eq!(r["ending"], "completed", "{r:#}");
    }
    let file = |r: &serde_json::Value| PathBuf::from(r["files"][0].as_str().unwrap());
    assert_eq!(
        config_in_log(&file(&runs[0])).control.kp,
        kp,
        "the current run kept its config"
    );
    assert_eq!(
        config_in_log(&file(&runs[1])).control.kp,
        kp * 0.5,
        "the next run has the new one"
    );
    // The first run ran its whole length, through both signals.
    let ended = runs[0]["ended_unix_s"].as_f64().unwrap();
    for e in [&refused, &reloaded] {
        assert!(
            e["unix_s"].as_f64().unwrap() < ended,
            "{e} after run 1 ended"
        );
    }
    let device_s = runs[0]["summary"]["device_s"].as_f64().unwrap();
    assert!((12.0..16.0).contains(&device_s), "{:#}", runs[0]["summary"]);
    let (code, stderr) = s.terminate();
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        stderr.contains("config_refused"),
        "the refusal is in the log too: {stderr}"
    );
}

/// What systemd heard on `$NOTIFY_SOCKET`: each datagram with its arrival (Unix time, s).
struct Heard(mpsc::Receiver<(f64, String)>, Vec<(f64, String)>);

impl Heard {
    fn listen(path: &Path) -> Heard {
        let sock = UnixDatagram::bind(path).unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut buf = vec![0u8; 4096];
            while let Ok(n) = sock.recv(&mut buf) {
                let now = daemon::serve::service::unix_now();
                let msg = String::from_utf8_lossy(&buf[..n]).into_owned();
                if tx.send((now, msg)).is_err() {
                    return;
                }
            }
        });
        Heard(rx, Vec::new())
    }

    /// Wait for a datagram with `line` (deadline `limit`); its arrival.
    fn wait(&mut self, line: &str, limit: Duration) -> f64 {
        let t0 = Instant::now();
        loop {
            if let Some((t, _)) = self.1.iter().find(|(_, m)| m.lines().any(|l| l == line)) {
                return *t;
            }
            let left = limit.saturating_sub(t0.elapsed());
            assert!(!left.is_zero(), "no {line} within {limit:?}: {:?}", self.1);
            if let Ok(m) = self.0.recv_timeout(left) {
                self.1.push(m);
            }
        }
    }

    /// Arrivals of `line`.
    /// Wait until `n` datagrams with `line` arrived after `after` (deadline `limit`).
    fn wait_count(&mut self, line: &str, after: f64, n: usize, limit: Duration) {
        let t0 = Instant::now();
        while self.times(line).iter().filter(|t| **t > after).count() < n {
            let left = limit.saturating_sub(t0.elapsed());
            assert!(
                !left.is_zero(),
                "fewer than {n} {line} after {after}: {:?}",
                self.1
            );
            if let Ok(m) = self.0.recv_timeout(left) {
                self.1.push(m);
            }
        }
    }

    fn times(&self, line: &str) -> Vec<f64> {
        self.1
            .iter()
            .filter(|(_, m)| m.lines().any(|l| l == line))
            .map(|(t, _)| *t)
            .collect()
    }
}

#[test]
fn systemd_hears_ready_once_the_socket_answers_and_no_watchdog_while_the_loop_is_stalled() {
    let dir = util::out_dir("serve_notify");
    let mut heard = Heard::listen(&dir.join("notify.sock"));
    let env = [
        (
            "NOTIFY_SOCKET",
            dir.join("notify.sock").display().to_string(),
        ),
        // systemd's WatchdogSec=1.5: the service looks every 0.5 s.
        ("WATCHDOG_USEC", "1500000".to_string()),
        // The run's control thread wedges for 4 s at 4 s of device time.
        (daemon::runtime::INJECT_STALL_ENV, "4,4".to_string()),
    ];
    let s = start_in(dir.clone(), &config(""), &["--paced"], &env);
    heard.wait("READY=1", Duration::from_secs(30));
    // READY=1 came once the socket answers: it answers now, with nothing retried.
    let st = daemon::api::client(&s.sock, &daemon::api::Request::Status {}).unwrap();
    assert_eq!(st["service"]["state"], "idle", "{st:#}");
    assert!(
        heard.1[0].1.lines().any(|l| l == "READY=1"),
        "READY=1 is the first thing systemd hears: {:?}",
        heard.1
    );
    // Idle, the service pings: the run worker goes round its wait.
    let idle_from = daemon::serve::service::unix_now();
    heard.wait_count("WATCHDOG=1", idle_from, 3, Duration::from_secs(10));

    let r = s.ask(
        serde_json::json!({"cmd": "queue", "protocol": "name = \"stall\"\nduration_s = 12\n"}),
    );
    assert_eq!(r["ok"], true, "{r}");
    let l = s.wait_list(Duration::from_secs(60), "the stalled run's end", |l| {
        !finished_runs(l).is_empty()
    });
    let run = &finished_runs(&l)[0];
    // The daemon's own watchdog made the plant's drive safe behind the wedged thread.
    assert_eq!(run["ending"], "fault", "{run:#}");
    let sum = &run["summary"];
    assert!(
        util::summary_events(sum)
            .iter()
            .any(|e| e == "watchdog_tripped"),
        "{sum:#}"
    );
    assert_eq!(sum["plant_drive_after_exit_v"], 0.0, "{sum:#}");
    let (t0, t1) = (
        run["started_unix_s"].as_f64().unwrap(),
        run["ended_unix_s"].as_f64().unwrap(),
    );
    // Idle again, the pings resume.
    heard.wait_count("WATCHDOG=1", t1, 2, Duration::from_secs(10));
    let pings = heard.times("WATCHDOG=1");
    // The run's pings, and the first after it (the stall ends the run: its silence runs
    // up to the service's first look once idle again).
    let mut during: Vec<f64> = pings
        .iter()
        .copied()
        .filter(|t| *t >= t0 && *t <= t1)
        .collect();
    during.extend(pings.iter().copied().find(|t| *t > t1));
    let gaps: Vec<f64> = during.windows(2).map(|w| w[1] - w[0]).collect();
    let (at, longest) =
        gaps.iter().enumerate().fold(
            (0, 0.0),
            |best, (i, g)| if *g > best.1 { (i, *g) } else { best },
        );
    // No ping while the loop stood still (4 s), pings before it (the run advanced) ...
    assert!(
        longest >= 3.5,
        "longest silence {longest:.2} s in {during:?}"
    );
    assert!(at >= 3, "pings before the stall: {during:?}");
    // ... and otherwise every look that found progress pinged.
    let others = gaps.iter().enumerate().filter(|(i, _)| *i != at);
    // (within the simulated WatchdogSec, 1.5 s: systemd would not have fired; the run's set-up
    // and teardown, bounded, with no control loop to advance, hold a look at most)
    assert!(others.clone().all(|(_, g)| *g < 1.5), "gaps {gaps:?}");
    assert!(
        pings.iter().filter(|t| **t > t1).count() >= 2,
        "pings resume when idle again: {pings:?}"
    );
    let statuses: Vec<&str> = heard
        .1
        .iter()
        .flat_map(|(_, m)| m.lines())
        .filter_map(|l| l.strip_prefix("STATUS="))
        .collect();
    assert!(
        statuses.iter().any(|s| s.starts_with("run 1 (stall-1)")),
        "{statuses:?}"
    );
    assert!(
        statuses.iter().any(|s| s.starts_with("idle")),
        "{statuses:?}"
    );

    let (code, stderr) = s.terminate();
    assert_eq!(code, Some(0), "{stderr}");
    heard.wait("STOPPING=1", Duration::from_secs(10));
    assert!(stderr.contains("WATCHDOG=1 withheld"), "{stderr}");
}

#[test]
fn systemd_analyze_verify_accepts_the_unit_file() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let unit = std::fs::read_to_string(repo.join("systemd/shakerd.service")).unwrap();
    // verify checks that ExecStart's program exists: the one just built stands in for the
    // installed /usr/local/bin/shakerd.
    let bin = system_tests::shakerd();
    assert!(
        unit.contains("ExecStart=/usr/local/bin/shakerd serve "),
        "{unit}"
    );
    let dir = util::out_dir("serve_unit");
    let path = dir.join("shakerd.service");
    std::fs::write(
        &path,
        unit.replace("/usr/local/bin/shakerd", &bin.display().to_string()),
    )
    .unwrap();
    let out = match Command::new("systemd-analyze")
        .arg("verify")
        .arg(&path)
        .output()
    {
        Ok(o) => o,
        Err(e) if std::env::var_os("SHAKERD_REQUIRE_LIVE").is_none() => {
            eprintln!("SKIPPED: systemd-analyze ({e}); Debian's `systemd` package has it");
            return;
        }
        Err(e) => panic!("systemd-analyze: {e}"),
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    // A warning (an unknown key, a bad value) is a failure too.
    assert!(
        out.status.success() && stderr.trim().is_empty(),
        "systemd-analyze verify: {}\n{stderr}",
        out.status
    );
}
