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
    let dir = util::out_dir(test);
    let config = dir.join("service.toml");
    std::fs::write(&config, cfg_text).unwrap();
    let sock = dir.join("s.sock");
    let child = Command::new(system_tests::shakerd())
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
    Serve {
        child,
        sock,
        dir,
        config,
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

    /// SIGTERM; the exit status and stderr.
    fn terminate(mut self) -> (Option<i32>, String) {
        util::signal(&self.child, "-TERM");
        let child = std::mem::replace(&mut self.child, Command::new("true").spawn().unwrap());
        let out = child.wait_with_output().unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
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
        // The plant's truth at the start of each run: the drive comes up from rest.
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
