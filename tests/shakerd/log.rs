//! The MCAP files: the Rust and Python readers, SIGTERM, SIGKILL and `shakerd recover`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::{self, config_text, signal, spawn_paced, wait_for_file};

/// Python with the `mcap` package, if present.
fn python_mcap() -> Option<&'static str> {
    let ok = Command::new("python3")
        .args(["-c", "import mcap"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    ok.then_some("python3")
}

fn python_check(args: &[&str]) -> Option<serde_json::Value> {
    let Some(py) = python_mcap() else {
        eprintln!("SKIPPED the Python part: python3 with the `mcap` package is not installed (pip install mcap)");
        return None;
    };
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("shakerd/check_mcap.py");
    let out = Command::new(py).arg(script).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "check_mcap.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

/// The finished file decodes with the Rust reader and with Python's `mcap`, which agree
/// with the recorder's counts, the summary statistics and the metadata.
/// The wall clock, in ns since the Unix epoch.
fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

#[test]
fn finished_file_decodes_in_rust_and_python() {
    let extra = "[[protocol.video]]\nstart_s = 0.5\nduration_s = 1.0\n[[protocol.step]]\nkind = \"hold\"\ngamma = 2.3\nduration_s = 2.0\n";
    let before_ns = wall_ns();
    let s = util::run("finished_file", &config_text("", &[], extra), 0.0, None);
    let after_ns = wall_ns();
    let file = &s.recorder.files[0];
    let buf = std::fs::read(file).unwrap();
    let summary = mcap::Summary::read(&buf)
        .unwrap()
        .expect("a summary section");
    // Log times are on the wall clock: the run's start plus device time, which the messages
    // keep. A viewer shows the run on its date, not on 1970-01-01.
    let zero: u64 = util::run_metadata(file)["log_time_zero_ns"]
        .parse()
        .unwrap();
    assert!(
        (before_ns..=after_ns).contains(&zero),
        "log time zero {zero} outside the run's wall-clock span {before_ns}..{after_ns}"
    );
    let stats = summary.stats.as_ref().expect("statistics");
    assert!(stats.message_start_time >= zero, "{stats:?}");
    for (topic, field) in [
        ("/control", "t_s"),
        ("/events", "t_s"),
        ("/triggers", "acknowledged_s"),
        ("/truth", "t_s"),
    ] {
        for (log_time, payload) in &util::read_mcap(file, false)[topic] {
            let v: serde_json::Value = serde_json::from_slice(payload).unwrap();
            let t = v[field]
                .as_f64()
                .unwrap_or_else(|| panic!("{topic}: no {field}: {v}"));
            let device_ns = (t * 1e9).round().max(0.0) as u64;
            assert_eq!(*log_time, zero + device_ns, "{topic}: {v}");
        }
    }
    let topics: Vec<_> = summary.channels.values().map(|c| c.topic.clone()).collect();
    for t in daemon::record::recorder::TOPICS {
        assert!(topics.iter().any(|x| x == t), "no channel {t}");
    }
    for c in summary.channels.values() {
        let schema = c.schema.as_ref().expect("every channel has a schema");
        assert!(!schema.data.is_empty());
    }
    let msgs = util::read_mcap(file, false);
    for (topic, n) in &s.recorder.messages {
        assert_eq!(msgs.get(topic).map_or(0, Vec::len) as u64, *n, "{topic}");
    }
    assert_eq!(util::json(&msgs, "/triggers").len(), 10);

    if let Some(py) = python_check(&[file.to_str().unwrap()]) {
        for (topic, n) in &s.recorder.messages {
            assert_eq!(
                py["counts"][topic].as_u64(),
                Some(*n),
                "python count of {topic}"
            );
            assert_eq!(
                py["summary_counts"][topic].as_u64(),
                Some(*n),
                "summary count of {topic}"
            );
        }
        assert_eq!(py["frames"].as_u64(), Some(s.frames));
        // Every JSON message validates against its channel's schema (python-jsonschema).
        let json_messages: u64 = s
            .recorder
            .messages
            .iter()
            .filter(|(t, _)| *t != "/samples")
            .map(|(_, n)| n)
            .sum();
        assert_eq!(py["schema_validated"].as_u64(), Some(json_messages));
        assert!(py["metadata"]
            .as_array()
            .unwrap()
            .iter()
            .any(|m| m == "config"));
        assert!(py["attachments"]
            .as_array()
            .unwrap()
            .iter()
            .any(|m| m == "config.toml"));
        if let Some(n) = py["protobuf_decoder"].as_u64() {
            assert_eq!(Some(n), s.recorder.messages.get("/samples").copied());
        }
        if let Some(f) = py["descriptor_fields"].as_array() {
            if !f.is_empty() {
                assert!(
                    f.iter().any(|x| x == "accel") && f.iter().any(|x| x == "ref"),
                    "{f:?}"
                );
            }
        }
    }
}

/// SIGTERM: soft stop, then a finished, indexed file.
#[test]
fn sigterm_soft_stops_and_closes_a_valid_file() {
    let dir = util::out_dir("sigterm");
    let file = dir.join("sigterm_000.mcap");
    let child = spawn_paced(&dir, "sigterm", "", &[]);
    wait_for_file(&file, 20_000);
    std::thread::sleep(Duration::from_millis(500));
    signal(&child, "-TERM");
    let s = util::finished(child, 0);
    let events = util::summary_events(&s);
    assert!(events.iter().any(|e| e == "stop_requested"), "{events:?}");
    assert_eq!(
        events[events.len().saturating_sub(2)..],
        ["safe", "drive_off"],
        "{events:?}"
    );
    assert_eq!(s["dropped_samples"].as_u64(), Some(0));
    assert_eq!(s["dropped_records"].as_u64(), Some(0));
    let buf = std::fs::read(&file).unwrap();
    assert!(mcap::Summary::read(&buf).unwrap().is_some());
    let msgs = util::read_mcap(&file, false);
    assert_eq!(util::event_kinds(&msgs), events);
    python_check(&[file.to_str().unwrap()]);
}

/// SIGKILL leaves a file without a footer; `shakerd recover` rewrites every complete chunk
/// into a valid file, with the raw samples contiguous from the start.
#[test]
fn sigkill_then_recover_gives_a_valid_file() {
    let dir = util::out_dir("sigkill");
    let file = dir.join("sigkill_000.mcap");
    let mut child = spawn_paced(&dir, "sigkill", "[recorder]\nflush_interval_s = 0.2\n", &[]);
    wait_for_file(&file, 20_000);
    std::thread::sleep(Duration::from_millis(1500));
    child.kill().unwrap();
    child.wait().unwrap();

    let buf = std::fs::read(&file).unwrap();
    assert!(
        mcap::Summary::read(&buf).map_or(true, |s| s.is_none()),
        "a killed writer left a summary"
    );
    let cut = util::read_mcap(&file, true);
    let cut_samples = cut.get("/samples").map_or(0, Vec::len);
    assert!(
        cut_samples > 10,
        "only {cut_samples} /samples messages survived"
    );

    let recovered: PathBuf = dir.join("recovered.mcap");
    let out = Command::new(system_tests::shakerd())
        .arg("recover")
        .arg(&file)
        .arg("-o")
        .arg(&recovered)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rbuf = std::fs::read(&recovered).unwrap();
    assert!(mcap::Summary::read(&rbuf).unwrap().is_some());
    let rec = util::read_mcap(&recovered, false);
    for (topic, v) in &cut {
        assert_eq!(rec.get(topic).map_or(0, Vec::len), v.len(), "{topic}");
    }
    let batches = util::samples(&rec);
    assert_eq!(batches[0].first_index, 0);
    for w in batches.windows(2) {
        assert_eq!(w[1].first_index, w[0].first_index + w[0].accel.len() as u64);
    }
    if let Some(py) = python_check(&["--cut", file.to_str().unwrap()]) {
        assert_eq!(py["counts"]["/samples"].as_u64(), Some(cut_samples as u64));
    }
    python_check(&[recovered.to_str().unwrap()]);
}

/// The control API over the socket: status, a refused and an accepted setpoint, a video,
/// a stop; the socket is mode 0600 and gone afterwards.
#[test]
fn control_api_over_the_socket() {
    use std::os::unix::fs::PermissionsExt;
    let dir = util::out_dir("api");
    let sock = dir.join("shakerd.sock");
    let file = dir.join("api_000.mcap");
    // A slow soft stop, so that a command during it can be refused.
    let child = spawn_paced(
        &dir,
        "api",
        "[supervisor]\nsoft_stop_rate_v_per_s = 0.2\n",
        &["--socket", sock.to_str().unwrap()],
    );
    wait_for_file(&file, 10_000);
    let t0 = Instant::now();
    while !sock.exists() {
        assert!(t0.elapsed() < Duration::from_secs(10));
        std::thread::sleep(Duration::from_millis(20));
    }
    let mode = std::fs::metadata(&sock).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
    let ctl = |args: &[&str]| {
        let out = Command::new(system_tests::shakerd())
            .arg("ctl")
            .arg("--socket")
            .arg(&sock)
            .args(args)
            .output()
            .unwrap();
        (
            out.status.success(),
            serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap(),
        )
    };
    let (ok, st) = ctl(&["status"]);
    assert!(ok, "{st}");
    assert!(st["status"]["phase"].is_string());
    // Out of bounds: refused by the control thread, the one check every interface meets,
    // and logged as an event.
    let (ok, r) = ctl(&["setpoint", "9.0"]);
    assert!(
        !ok && r["event"] == "command_refused" && r["error"].as_str().unwrap().contains("bounds"),
        "{r}"
    );
    // Replies come once the control thread has applied the command, with its event.
    let (ok, r) = ctl(&["setpoint", "2.2"]);
    assert!(ok && r["event"] == "setpoint", "{r}");
    assert!(r["message"].as_str().unwrap().contains("2.2"), "{r}");
    let (ok, r) = ctl(&["video-start", "0.5"]);
    assert!(ok && r["event"] == "video_start", "{r}");
    // A request line beyond the limit is refused, not buffered without end.
    {
        use std::io::{BufRead, Write};
        let mut s = std::os::unix::net::UnixStream::connect(&sock).unwrap();
        let long = vec![b'x'; daemon::api::MAX_LINE_BYTES + 10];
        let _ = s.write_all(&long);
        let mut line = String::new();
        std::io::BufReader::new(s).read_line(&mut line).unwrap();
        let r: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert!(r["error"].as_str().unwrap().contains("longer than"), "{r}");
    }
    let (ok, r) = ctl(&["stop"]);
    assert!(ok && r["event"] == "operator_stop", "{r}");
    // Refused by the control thread (it is stopping), and the reply says so.
    let (ok, r) = ctl(&["video-start", "0.5"]);
    assert!(!ok && r["event"] == "command_refused", "{r}");
    let s = util::finished(child, 0);
    let events = util::summary_events(&s);
    for kind in ["setpoint", "video_start", "operator_stop", "safe"] {
        assert!(events.iter().any(|e| e == kind), "no {kind} in {events:?}");
    }
    assert!(!sock.exists());
}

/// Rotation by duration: every file is complete on its own (schemas, channels, config) and
/// together they hold every message, the raw samples contiguous across files.
#[test]
fn rotation_splits_the_run_into_valid_files() {
    let text = config_text("", &[], "[recorder]\nrotate_duration_s = 2.0\n");
    let s = util::run("rotation", &text, 5.0, None);
    assert!(s.recorder.files.len() >= 3, "{:?}", s.recorder.files);
    let mut total = std::collections::BTreeMap::<String, u64>::new();
    let mut next = 0u64;
    for f in &s.recorder.files {
        let buf = std::fs::read(f).unwrap();
        let summary = mcap::Summary::read(&buf).unwrap().expect("a summary");
        assert_eq!(
            summary.channels.len(),
            daemon::record::recorder::TOPICS.len()
        );
        assert!(summary.metadata_indexes.iter().any(|m| m.name == "config"));
        let msgs = util::read_mcap(f, false);
        for (t, v) in &msgs {
            *total.entry(t.clone()).or_default() += v.len() as u64;
        }
        for b in util::samples(&msgs) {
            assert_eq!(b.first_index, next);
            next += b.accel.len() as u64;
        }
    }
    assert_eq!(total, s.recorder.messages);
    assert_eq!(next, s.frames);
}
