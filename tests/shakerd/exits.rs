//! Every way a run ends: the drive is off at the end (as the plant shows), the log says how
//! it ended, the exit status tells scripts, and nothing of the user's is deleted or
//! overwritten.

use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use daemon::api::{self, Request};
use daemon::control::{self, Ending};
use daemon::runtime::{self, RunOptions};

use crate::util::{
    self, config_text, finished, signal, spawn_paced, spawn_with_socket, summary_of, wait_running,
};

/// The drive is off where it counts: the plant's own amplitude after the daemon let go,
/// the last event says so, and the log's events are the summary's.
fn assert_drive_off(s: &runtime::Summary) {
    assert_eq!(
        s.plant_drive_after_exit_v,
        Some(0.0),
        "the plant still driven after the run: {:?}",
        s.events
    );
    assert_eq!(s.events.last().map(String::as_str), Some("drive_off"));
    let msgs = util::read_mcap(&s.recorder.files[0], false);
    assert_eq!(util::event_kinds(&msgs), s.events);
    let ev = util::json(&msgs, "/events");
    let off = ev.last().unwrap();
    assert_eq!(off["severity"], "info", "{off}");
}

/// A panic on the control path (here: in the sample reader, on the control thread in
/// virtual time) still ends with the drive off, a fault in the log and a summary.
#[test]
fn a_panic_on_the_control_path_ends_with_the_drive_off() {
    let text = config_text("reader_panic_at_s = 6.0", &[], "");
    let s = util::run("panic", &text, 20.0, None);
    assert_eq!(s.ending, Ending::Fault, "{:?}", s.events);
    assert_eq!(s.ending_fault.as_deref(), Some("control_panic"));
    let n = s.events.len();
    assert_eq!(s.events[n - 2..], ["control_panic", "drive_off"]);
    assert_drive_off(&s);
    // It panicked while driving.
    let msgs = util::read_mcap(&s.recorder.files[0], false);
    let control = util::json(&msgs, "/control");
    assert!(control.last().unwrap()["drive_v"].as_f64().unwrap() > 0.1);
    assert!((5.5..7.0).contains(&s.device_s), "{}", s.device_s);
}

/// A normal end: completed, and the drive off on the plant.
#[test]
fn a_completed_run_ends_with_the_drive_off() {
    let s = util::run("completed", &config_text("", &[], ""), 8.0, None);
    assert_eq!(s.ending, Ending::Completed, "{:?}", s.events);
    assert_eq!(s.ending_fault, None);
    assert_drive_off(&s);
}

fn opts(test: &str, socket: &Path) -> RunOptions {
    RunOptions {
        duration_s: Some(2.0),
        out_dir: Some(util::out_dir(test)),
        socket: Some(socket.to_path_buf()),
        name: Some(test.into()),
        ..RunOptions::default()
    }
}

/// `--socket` naming a file that is not a socket: refused, the file untouched.
#[test]
fn a_socket_path_that_is_a_file_is_left_alone() {
    let dir = util::out_dir("socket_is_file");
    let path = dir.join("notes.txt");
    std::fs::write(&path, "my notes\n").unwrap();
    let text = config_text("", &[], "");
    let cfg = daemon::config::Config::parse(&text, "t").unwrap();
    let o = opts("socket_is_file_run", &path);
    let err = runtime::run(&cfg, &text, &o).unwrap_err();
    let msg = format!("{err:#}");
    assert!(
        msg.contains("not a socket") && msg.contains("notes.txt"),
        "{msg}"
    );
    // A refused run leaves no log behind.
    let logs = std::fs::read_dir(o.out_dir.unwrap()).map_or(0, |d| d.count());
    assert_eq!(logs, 0, "a refused run wrote a log");
    assert_eq!(std::fs::read_to_string(&path).unwrap(), "my notes\n");
}

/// `--socket` naming another live daemon's socket: refused, and that socket still works.
#[test]
fn a_live_daemons_socket_is_left_alone() {
    let dir = util::out_dir("socket_live");
    let path = dir.join("other.sock");
    let other = std::os::unix::net::UnixListener::bind(&path).unwrap();
    let text = config_text("", &[], "");
    let cfg = daemon::config::Config::parse(&text, "t").unwrap();
    let err = runtime::run(&cfg, &text, &opts("socket_live_run", &path)).unwrap_err();
    assert!(format!("{err:#}").contains("in use"), "{err:#}");
    assert!(std::os::unix::net::UnixStream::connect(&path).is_ok());
    drop(other);
}

/// Two runs of the same name: the second gets the next free name, the first is intact.
#[test]
fn a_second_run_of_the_same_name_never_overwrites_the_first() {
    let dir = util::out_dir("same_name");
    let text = config_text("", &[], "");
    let cfg = daemon::config::Config::parse(&text, "t").unwrap();
    let o = RunOptions {
        duration_s: Some(2.0),
        out_dir: Some(dir.clone()),
        name: Some("same".into()),
        ..RunOptions::default()
    };
    let first = runtime::run(&cfg, &text, &o).unwrap();
    let f1 = first.recorder.files[0].clone();
    let bytes = std::fs::read(&f1).unwrap();
    let second = runtime::run(&cfg, &text, &o).unwrap();
    let f2 = second.recorder.files[0].clone();
    assert_ne!(f1, f2);
    assert_eq!(f2.file_name().unwrap(), "same-2_000.mcap");
    assert_eq!(std::fs::read(&f1).unwrap(), bytes, "the first log changed");
    util::read_mcap(&f2, false);
    // The second log's run metadata names the run as its files do.
    let run = util::run_metadata(&f2);
    assert_eq!(run.get("name").map(String::as_str), Some("same-2"));
}

/// A small tmpfs, unmounted when dropped.
struct Tmpfs(std::path::PathBuf);

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

/// The disk fills up mid-run (a 2 MB tmpfs): the recorder's failure is an event at once, on
/// stderr too, the run stops safely, and what was written before is readable.
#[test]
fn a_full_disk_stops_the_run_safely_and_says_so() {
    let root = Command::new("id").arg("-u").output().unwrap();
    if String::from_utf8_lossy(&root.stdout).trim() != "0" {
        assert!(
            std::env::var_os("SHAKERD_REQUIRE_ROOT").is_none(),
            "SHAKERD_REQUIRE_ROOT is set but the tests do not run as root"
        );
        eprintln!("SKIPPED: mounting a tmpfs (a real full disk) needs root");
        return;
    }
    let dir = util::out_dir("disk_full");
    let ok = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=2m", "tmpfs"])
        .arg(&dir)
        .status()
        .unwrap();
    assert!(ok.success(), "mounting a 2 MB tmpfs on {}", dir.display());
    let _mount = Tmpfs(dir.clone());
    let text = util::empty_cell(&config_text(
        "",
        &[],
        "[recorder]\nchunk_size_bytes = 65536\n",
    ));
    let cfg = daemon::config::Config::parse(&text, "t").unwrap();
    let o = RunOptions {
        duration_s: Some(600.0),
        out_dir: Some(dir.clone()),
        name: Some("full".into()),
        ..RunOptions::default()
    };
    let s = runtime::run(&cfg, &text, &o).unwrap();
    assert_eq!(s.ending, Ending::Fault, "{:?}", s.events);
    assert_eq!(s.ending_fault.as_deref(), Some("recorder_failed"));
    let err = s.recorder.error.as_deref().expect("the recorder's error");
    assert!(err.contains("No space left"), "{err}");
    assert!(s.device_s < 300.0, "ran on unrecorded to {} s", s.device_s);
    assert_eq!(s.plant_drive_after_exit_v, Some(0.0));
    assert!(s.events.iter().any(|e| e == "recorder_failed"));
    assert_eq!(s.events.last().map(String::as_str), Some("drive_off"));
    assert!(s.recorder.records_lost > 0);
    // What was written before the failure is there.
    let msgs = util::read_mcap(&s.recorder.files[0], true);
    assert!(msgs.get("/control").map_or(0, Vec::len) > 100);
}

fn shakerd(args: &[&str]) -> Output {
    Command::new(system_tests::shakerd())
        .args(args)
        .output()
        .unwrap()
}

/// Command-line overrides are checked like the config: a negative duration or a drive
/// beyond the limit is refused, naming the option.
#[test]
fn bad_command_line_overrides_are_refused() {
    let dir = util::out_dir("cli_overrides");
    let d = dir.to_str().unwrap();
    let out = shakerd(&["run", "--duration", "-1", "--out", d]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--duration") && err.contains("run.duration_s"),
        "{err}"
    );
    let out = shakerd(&["run", "--duration", "1", "--open-loop", "99", "--out", d]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--open-loop") && err.contains("amplitude_max_v"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_dir(&dir).unwrap().count(),
        0,
        "a refused run wrote files"
    );
}

/// SIGHUP (its default would kill the process with the drive on) soft-stops the run: exit
/// 0, drive off. An operator setpoint step is a ramp at `control.setpoint_rate_per_s`.
#[test]
fn sighup_soft_stops_and_a_setpoint_step_is_rate_limited() {
    let dir = util::out_dir("sighup");
    let (mut child, sock) =
        spawn_with_socket(&dir, "sighup", "[control]\nsetpoint_rate_per_s = 0.5\n");
    let st = wait_running(&sock, &mut child);
    let from = st["setpoint"].as_f64().unwrap();
    let to = from - 0.5;
    let r = api::client(
        &sock,
        &Request::Command(control::Command::SetSetpoint { gamma: to }),
    )
    .unwrap();
    assert_eq!(r["ok"], true, "{r}");
    // The ramp takes 1 s; wait for the setpoint to arrive (deadline), then hang up.
    wait_status(&sock, "at the new setpoint", |s| {
        (s["setpoint"].as_f64().unwrap() - to).abs() < 1e-9
    });
    signal(&child, "-HUP");
    let s = finished(child, 0);
    assert_eq!(s["ending"], "completed");
    let events = util::summary_events(&s);
    assert!(events.iter().any(|e| e == "stop_requested"), "{events:?}");
    assert_eq!(events.last().map(String::as_str), Some("drive_off"));
    assert_eq!(s["plant_drive_after_exit_v"].as_f64(), Some(0.0));
    // In the log: the setpoint moved from `from` to `to` at no more than 0.5 per second.
    let file = dir.join("sighup_000.mcap");
    let control = util::json(&util::read_mcap(&file, false), "/control");
    assert!(
        setpoint_within_rate(&control, 0.5),
        "the setpoint never moved in the log"
    );
}

/// SIGINT soft-stops; a second SIGINT aborts at once: exit 4 (ended by a fault or an
/// abort), drive off.
#[test]
fn a_second_sigint_aborts() {
    let dir = util::out_dir("sigint2");
    // A slow soft stop, so that the second signal lands during it.
    let (mut child, sock) = spawn_with_socket(
        &dir,
        "sigint2",
        "[supervisor]\nsoft_stop_rate_v_per_s = 0.05\n",
    );
    wait_running(&sock, &mut child);
    signal(&child, "-INT");
    wait_status(&sock, "stopping", |s| s["phase"] == "stopping");
    signal(&child, "-INT");
    let s = finished(child, 4);
    assert_eq!(s["ending"], "fault");
    assert_eq!(s["ending_fault"], "abort_requested");
    let events = util::summary_events(&s);
    let stop = events.iter().position(|e| e == "stop_requested").unwrap();
    let abort = events.iter().position(|e| e == "abort_requested").unwrap();
    assert!(stop < abort, "{events:?}");
    assert!(
        !events.iter().any(|e| e == "safe"),
        "the ramp finished first: {events:?}"
    );
    assert_eq!(events.last().map(String::as_str), Some("drive_off"));
    assert_eq!(s["plant_drive_after_exit_v"].as_f64(), Some(0.0));
}

/// A soft start that cannot settle (the drive limited below what the setpoint needs) is a
/// fault after `supervisor.soft_start_timeout_s`, not a soft start for ever.
#[test]
fn a_soft_start_that_never_settles_times_out() {
    let text = util::empty_cell(&config_text(
        "",
        &[],
        "[limits]\namplitude_max_v = 0.3\n[supervisor]\nsoft_start_timeout_s = 8.0\nopen_loop_time_s = 1000.0\n",
    ));
    let s = util::run("soft_start_timeout", &text, 60.0, None);
    assert_eq!(s.ending, Ending::Fault, "{:?}", s.events);
    assert_eq!(s.ending_fault.as_deref(), Some("soft_start_timeout"));
    assert!(s.device_s < 20.0, "{}", s.device_s);
    assert_drive_off(&s);
}

/// The exit status of a fault: 4, with the drive off.
#[test]
fn a_fault_exits_with_status_4() {
    let dir = util::out_dir("exit_fault");
    let cfg = dir.join("c.toml");
    std::fs::write(&cfg, config_text("sensor_flat_at_s = 6.0", &[], "")).unwrap();
    let out = shakerd(&[
        "run",
        "--duration",
        "20",
        "--json",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
        "--name",
        "f",
    ]);
    assert_eq!(
        out.status.code(),
        Some(4),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = summary_of(&out);
    assert_eq!(s["ending_fault"], "sensor_flat");
}

/// SIGKILL at random points of a paced run (`recorder.flush_interval_s = 0.25`): after
/// `shakerd recover`, the log reaches to within one flush interval (plus the ring's and the
/// chunk's slack) of the device time the run reported just before the kill.
#[test]
fn sigkill_loses_at_most_one_flush_interval() {
    let flush_s = 0.25;
    // Kill points, in s after the loop runs: fixed pseudo-random ones, so a failure repeats.
    for (k, after_s) in [0.37, 1.61, 2.93].into_iter().enumerate() {
        let name = format!("kill{k}");
        let dir = util::out_dir(&format!("sigkill_random_{k}"));
        let sock = dir.join("s.sock");
        let mut child = spawn_paced(
            &dir,
            &name,
            &format!("[recorder]\nflush_interval_s = {flush_s}\n"),
            &["--socket", sock.to_str().unwrap()],
        );
        let st = wait_running(&sock, &mut child);
        let t_run = st["t_s"].as_f64().unwrap();
        let mut t_status;
        loop {
            let r = api::client(&sock, &Request::Status {}).unwrap();
            t_status = r["status"]["t_s"].as_f64().unwrap();
            if t_status >= t_run + after_s {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        child.kill().unwrap();
        let _ = child.wait();
        let cut = dir.join(format!("{name}_000.mcap"));
        let recovered = dir.join("recovered.mcap");
        let out = shakerd(&[
            "recover",
            cut.to_str().unwrap(),
            "-o",
            recovered.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let control = util::json(&util::read_mcap(&recovered, false), "/control");
        let t_last = control.last().unwrap()["t_s"].as_f64().unwrap();
        let lost = t_status - t_last;
        println!("sigkill at t = {t_status:.3} s: the recovered log ends at {t_last:.3} s, {lost:.3} s lost");
        assert!(
            lost <= flush_s + 0.25,
            "lost {lost:.3} s of log at a kill at {t_status:.3} s (flush interval {flush_s} s)"
        );
    }
}

/// Status of the run behind `sock`.
fn status(sock: &Path) -> serde_json::Value {
    api::client(sock, &Request::Status {}).unwrap()["status"].clone()
}

/// Poll the status until `pred` holds (deadline 30 s).
fn wait_status(sock: &Path, what: &str, pred: impl Fn(&serde_json::Value) -> bool) {
    let t0 = Instant::now();
    loop {
        let st = status(sock);
        if pred(&st) {
            return;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "never {what}: {st}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// An operator setpoint suspends the config's protocol and says so (reply, status);
/// `ctl resume` ramps back to the protocol's setpoint at the configured rate and hands it
/// the setpoint again.
#[test]
fn an_operator_setpoint_suspends_the_protocol_until_resume() {
    let dir = util::out_dir("resume");
    let (mut child, sock) = spawn_with_socket(
        &dir,
        "resume",
        "[[protocol.step]]\nkind = \"hold\"\ngamma = 2.4\nduration_s = 100.0\n",
    );
    let st = wait_running(&sock, &mut child);
    assert_eq!(st["protocol_suspended"], false, "{st}");
    assert!(
        (st["setpoint"].as_f64().unwrap() - 2.4).abs() < 1e-9,
        "{st}"
    );
    let r = api::client(
        &sock,
        &Request::Command(control::Command::SetSetpoint { gamma: 2.2 }),
    )
    .unwrap();
    assert_eq!(r["ok"], true, "{r}");
    assert!(r["message"].as_str().unwrap().contains("suspended"), "{r}");
    wait_status(&sock, "suspended", |s| s["protocol_suspended"] == true);
    wait_status(&sock, "at 2.2", |s| {
        (s["setpoint"].as_f64().unwrap() - 2.2).abs() < 1e-9
    });
    let r = api::client(&sock, &Request::Command(control::Command::Resume {})).unwrap();
    assert!(r["ok"] == true && r["event"] == "resume", "{r}");
    wait_status(&sock, "back at the protocol's 2.4", |s| {
        (s["setpoint"].as_f64().unwrap() - 2.4).abs() < 1e-9 && s["protocol_suspended"] == false
    });
    // Nothing to resume now.
    let r = api::client(&sock, &Request::Command(control::Command::Resume {})).unwrap();
    assert!(r["ok"] == false && r["event"] == "command_refused", "{r}");
    signal(&child, "-TERM");
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Down and back up, never faster than the rate (0.5 per s by default).
    let control = util::json(
        &util::read_mcap(&dir.join("resume_000.mcap"), false),
        "/control",
    );
    let running: Vec<_> = control.iter().filter(|c| c["phase"] == "running").collect();
    let lowest = running
        .iter()
        .map(|c| c["setpoint"].as_f64().unwrap())
        .fold(f64::INFINITY, f64::min);
    assert!((lowest - 2.2).abs() < 1e-9, "{lowest}");
    assert!(setpoint_within_rate(&control, 0.5));
}

/// In the running phase the setpoint never moves faster than `rate` per s between cycles;
/// returns whether it moved at all.
fn setpoint_within_rate(control: &[serde_json::Value], rate: f64) -> bool {
    let mut moved = false;
    for w in control.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let ds = (b["setpoint"].as_f64().unwrap() - a["setpoint"].as_f64().unwrap()).abs();
        let dt = b["t_s"].as_f64().unwrap() - a["t_s"].as_f64().unwrap();
        if a["phase"] == "running" && b["phase"] == "running" {
            assert!(ds <= rate * dt + 1e-9, "setpoint moved {ds} in {dt} s");
            moved |= ds > 0.0;
        }
    }
    moved
}
