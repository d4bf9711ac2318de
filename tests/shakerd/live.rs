//! The live view of a paced run, from outside: a Foxglove WebSocket client in Python
//! (`live_foxglove.py`, protocol `foxglove.sdk.v1`), headless Chromium on the dashboard
//! (`live_dashboard.py`), and raw HTTP for the token and the Host checks. What they saw is
//! checked against the run's MCAP file.
//!
//! The Python parts need `websockets`, `jsonschema`, `protobuf` and `selenium`, and Debian's
//! `chromium` and `chromium-driver`; without them the test says SKIPPED, unless
//! `SHAKERD_REQUIRE_LIVE=1` (CI), which makes a missing part a failure.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use daemon::api::{self, Request};

use crate::util::{self, finished, spawn_with_socket, wait_running};

/// The live view on any free ports, so that tests run side by side.
const LIVE: &str = "[live]\nenabled = true\nfoxglove_port = 0\nhttp_port = 0\n";

/// Whether `python3` imports `modules`; if not, SKIPPED (or a failure under
/// `SHAKERD_REQUIRE_LIVE=1`).
fn python_has(modules: &str, what: &str) -> bool {
    let ok = Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        assert!(
            std::env::var("SHAKERD_REQUIRE_LIVE").as_deref() != Ok("1"),
            "SHAKERD_REQUIRE_LIVE=1 but python3 cannot import {modules} ({what})"
        );
        eprintln!("SKIPPED {what}: python3 cannot import {modules}");
    }
    ok
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("shakerd")
        .join(name)
}

/// Run a checker script; its JSON report.
fn run_script(name: &str, args: &[&str]) -> serde_json::Value {
    let out = Command::new("python3")
        .arg(script(name))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{name} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{name}: {e}: {}", String::from_utf8_lossy(&out.stdout)))
}

/// A Prometheus text exposition parsed by `check_metrics.py`: sample name → value.
pub(crate) fn parse_metrics(text: &str) -> serde_json::Value {
    let mut child = Command::new("python3")
        .arg(script("check_metrics.py"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(text.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "check_metrics.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// One HTTP/1.1 request on a fresh connection; the status code and the body.
pub(crate) fn http(addr: &str, request: &str) -> (u16, String) {
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(std::time::Duration::from_secs(10)))
        .unwrap();
    s.write_all(request.as_bytes()).unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let code = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("not an HTTP response: {text:?}"));
    let body = text.split("\r\n\r\n").nth(1).unwrap_or("").to_string();
    (code, body)
}

fn post_command(addr: &str, auth: Option<&str>, body: &str) -> (u16, String) {
    let auth = auth.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
    http(
        addr,
        &format!(
            "POST /api/command HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}Content-Type: application/json\r\n\
             Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        ),
    )
}

/// Where the live view of the run on `sock` serves (the socket's status).
fn live_info(sock: &Path) -> serde_json::Value {
    let r = api::client(sock, &Request::Status {}).unwrap();
    assert!(r["live"].is_object(), "no live view in the status: {r}");
    r["live"].clone()
}

/// The run's only MCAP file.
fn the_log(dir: &Path, name: &str) -> util::Messages {
    util::read_mcap(&dir.join(format!("{name}_000.mcap")), false)
}

/// A Foxglove client subscribes during a paced run: messages arrive on every channel and
/// decode with the schemas the server advertised; over an interval their counts equal the
/// MCAP's; control needs the token; a service call changes the setpoint and a `/control`
/// record then carries it; a second client that never reads costs the run nothing (zero
/// dropped samples and records). The dashboard's HTTP side refuses control without the
/// token, and requests for another host name.
#[test]
fn a_foxglove_client_sees_the_log_live_and_commands_through_services() {
    if !python_has(
        "websockets, jsonschema, google.protobuf",
        "the Foxglove client",
    ) {
        return;
    }
    let dir = util::out_dir("live_foxglove");
    let (mut child, sock) = spawn_with_socket(&dir, "live_foxglove", LIVE);
    wait_running(&sock, &mut child);
    let live = live_info(&sock);
    let token = live["token"].as_str().unwrap().to_string();
    let http_addr = live["dashboard_url"]
        .as_str()
        .unwrap()
        .trim_start_matches("http://")
        .trim_end_matches('/')
        .to_string();

    // The token: none, a wrong one, then another host name (DNS rebinding).
    let stop = r#"{"cmd":"stop"}"#;
    let (code, body) = post_command(&http_addr, None, stop);
    assert_eq!(code, 401, "control without the token: {body}");
    let (code, body) = post_command(&http_addr, Some("not-the-token-at-all"), stop);
    assert_eq!(code, 401, "control with a wrong token: {body}");
    let (code, _) = http(
        &http_addr,
        "GET /api/status HTTP/1.1\r\nHost: attacker.example:80\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(code, 403, "a request for another host name was served");
    let (code, body) = http(
        &http_addr,
        "GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(code, 200);
    assert!(
        !body.contains(&token),
        "the live view's status gives the token away"
    );

    // The metrics, read with the Prometheus project's own parser.
    let (code, text) = http(
        &http_addr,
        "GET /metrics HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(code, 200, "{text}");
    let m = parse_metrics(&text);
    assert!(m["shakerd_cycles_total"].as_f64().unwrap() > 0.0, "{m}");
    assert_eq!(m["shakerd_dropped_samples_total"], 0.0, "{m}");
    assert_eq!(m["shakerd_phase{phase=running}"], 1.0, "{m}");
    assert!(
        m["shakerd_recorder_bytes_total"].as_f64().unwrap() > 0.0,
        "{m}"
    );
    assert!(m["shakerd_disk_free_bytes"].as_f64().unwrap() > 0.0, "{m}");
    let n = m["shakerd_control_latency_seconds_count"].as_f64().unwrap();
    assert!(
        n > 0.0 && n <= m["shakerd_pid_updates_total"].as_f64().unwrap(),
        "{m}"
    );
    assert_eq!(
        m["shakerd_control_latency_seconds_bucket{le=+Inf}"], n,
        "{m}"
    );
    let gamma = m["shakerd_gamma"].as_f64().unwrap();
    let held = daemon::config::Config::embedded().unwrap().control.setpoint;
    assert!(
        (gamma - held).abs() < 0.2,
        "Γ {gamma} far from the setpoint {held}"
    );

    let setpoint = 2.6;
    let report = run_script(
        "live_foxglove.py",
        &[
            "--url",
            live["foxglove_url"].as_str().unwrap(),
            "--token",
            &token,
            "--setpoint",
            &setpoint.to_string(),
            "--seconds",
            "3",
            "--stall-client",
            "--stop",
        ],
    );
    let summary = finished(child, 0);
    assert_eq!(summary["dropped_samples"], 0, "{summary}");
    assert_eq!(summary["dropped_records"], 0, "{summary}");

    let log = the_log(&dir, "live_foxglove");
    let topics: Vec<&str> = report["topics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    assert_eq!(
        topics,
        ["/control", "/events", "/samples", "/triggers", "/truth"]
    );
    // Every channel delivered, and over the interval exactly what the log holds.
    let (t1, t2) = (
        report["window_ns"][0].as_u64().unwrap(),
        report["window_ns"][1].as_u64().unwrap(),
    );
    assert!(t2 > t1 + 1_000_000_000, "a window under 1 s: {report}");
    for topic in topics {
        assert!(
            report["totals"][topic].as_u64().unwrap() > 0,
            "nothing on {topic}: {report}"
        );
        let in_log = log[topic]
            .iter()
            .filter(|(t, _)| (t1..=t2).contains(t))
            .count() as u64;
        assert_eq!(
            report["counts"][topic].as_u64().unwrap(),
            in_log,
            "{topic}: the client and the MCAP disagree over [{t1}, {t2}]"
        );
    }
    // The service's setpoint is in the log's /control record the client saw first with it.
    let seen = report["setpoint_seen_log_time_ns"].as_u64().unwrap();
    let (_, at_seen) = log["/control"]
        .iter()
        .find(|(t, _)| *t == seen)
        .expect("the /control record the client saw is in the log");
    let at_seen: serde_json::Value = serde_json::from_slice(at_seen).unwrap();
    assert_eq!(at_seen["setpoint"], setpoint);
    let kinds = util::event_kinds(&log);
    for k in ["setpoint", "video_start", "operator_stop"] {
        assert!(
            kinds.iter().any(|e| e == k),
            "no {k} event in the log: {kinds:?}"
        );
    }
    assert_eq!(report["parameters"]["setpoint"], setpoint);
}

/// Headless Chromium opens the dashboard during a paced run: it shows the events from before
/// it opened, Γ updates, abort asks for a confirmation (dismissed: no abort), the setpoint form changes the setpoint, and the stop
/// button ends the run; the log shows the setpoint, the stop and no abort.
#[test]
fn the_dashboard_in_headless_chromium_changes_the_setpoint() {
    if !python_has("selenium", "the dashboard in Chromium") {
        return;
    }
    let browser = ["chromium", "chromedriver"].iter().all(|b| {
        Command::new("which")
            .arg(b)
            .stdout(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    });
    if !browser {
        assert!(
            std::env::var("SHAKERD_REQUIRE_LIVE").as_deref() != Ok("1"),
            "SHAKERD_REQUIRE_LIVE=1 but chromium or chromedriver is missing"
        );
        eprintln!("SKIPPED the dashboard in Chromium: chromium or chromedriver is missing");
        return;
    }
    let dir = util::out_dir("live_dashboard");
    let (mut child, sock) = spawn_with_socket(&dir, "live_dashboard", LIVE);
    wait_running(&sock, &mut child);
    let live = live_info(&sock);
    // Kept where CI keeps its artifacts; beside the test's log otherwise.
    let shots = std::env::var_os("SHAKERD_ARTIFACTS").map_or(dir.clone(), PathBuf::from);
    std::fs::create_dir_all(&shots).unwrap();
    let shot = shots.join("dashboard.png");
    let setpoint = 2.62;
    let report = run_script(
        "live_dashboard.py",
        &[
            "--url",
            live["dashboard_url"].as_str().unwrap(),
            "--token",
            live["token"].as_str().unwrap(),
            "--setpoint",
            &setpoint.to_string(),
            "--screenshot",
            shot.to_str().unwrap(),
        ],
    );
    eprintln!("dashboard screenshot: {}", shot.display());
    let summary = finished(child, 0);
    assert_eq!(summary["dropped_samples"], 0, "{summary}");
    let t = |k: &str| {
        report[k]
            .as_f64()
            .unwrap_or_else(|| panic!("no {k}: {report}"))
    };
    assert!(t("t_later") > t("t_first"), "Γ did not update: {report}");
    assert!(std::fs::metadata(&shot).is_ok_and(|m| m.len() > 10_000));
    // The page opened on a running run shows the events of its soft start.
    assert!(
        t("earliest_event_t_s") < t("t_first"),
        "the page lacks the events from before it opened: {report}"
    );

    let log = the_log(&dir, "live_dashboard");
    let kinds = util::event_kinds(&log);
    assert!(kinds.iter().any(|e| e == "setpoint"), "{kinds:?}");
    assert!(kinds.iter().any(|e| e == "operator_stop"), "{kinds:?}");
    assert!(
        !kinds.iter().any(|e| e == "operator_abort"),
        "the dismissed abort was sent: {kinds:?}"
    );
    let control = util::json(&log, "/control");
    assert!(
        control.iter().any(|c| c["setpoint"] == setpoint),
        "no /control record at the page's setpoint {setpoint}"
    );
}

/// A live view whose port is taken refuses the run before it touches the drive or creates
/// its log, and says which key.
#[test]
fn a_taken_live_port_refuses_the_run_before_the_log() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let dir = util::out_dir("live_port_taken");
    let text = util::config_text(
        "",
        &[],
        &format!("[live]\nenabled = true\nfoxglove_port = 0\nhttp_port = {port}\n"),
    );
    let cfg = daemon::config::Config::parse(&text, "live_port_taken").unwrap();
    let opts = daemon::runtime::RunOptions {
        duration_s: Some(5.0),
        out_dir: Some(dir.clone()),
        name: Some("live_port_taken".into()),
        ..Default::default()
    };
    let err = daemon::runtime::run(&cfg, &text, &opts).unwrap_err();
    let msg = format!("{err:#}");
    assert!(
        msg.contains("live.http_port") && msg.contains(&port.to_string()),
        "{msg}"
    );
    assert_eq!(
        std::fs::read_dir(&dir).unwrap().count(),
        0,
        "a refused run wrote files"
    );
}

/// Off loopback (here 0.0.0.0) the config names the token; the dashboard then wants it for
/// views too, and Foxglove, whose protocol has no authentication, is not served unless
/// `live.foxglove_off_loopback` says so.
#[test]
fn off_loopback_views_need_the_token_and_foxglove_stays_off() {
    let token = "lab-token-0123456789";
    let dir = util::out_dir("live_off_loopback");
    let (mut child, sock) = spawn_with_socket(
        &dir,
        "live_off_loopback",
        &format!(
            "[live]\nenabled = true\naddress = \"0.0.0.0\"\ntoken = \"{token}\"\n\
             foxglove_port = 0\nhttp_port = 0\n"
        ),
    );
    wait_running(&sock, &mut child);
    let live = live_info(&sock);
    assert!(live["foxglove_url"].is_null(), "{live}");
    let port = live["dashboard_url"]
        .as_str()
        .unwrap()
        .trim_end_matches('/')
        .rsplit(':')
        .next()
        .unwrap()
        .to_string();
    let addr = format!("127.0.0.1:{port}");
    let get = |path: &str| {
        http(
            &addr,
            &format!("GET {path} HTTP/1.1\r\nHost: lab-pc.example\r\nConnection: close\r\n\r\n"),
        )
    };
    assert_eq!(get("/api/status").0, 401, "a view without the token");
    assert_eq!(get("/?token=wrong-token-0123456789").0, 401);
    let (code, body) = get(&format!("/api/status?token={token}"));
    assert_eq!(code, 200, "{body}");
    let (code, body) = post_command(&addr, Some(token), r#"{"cmd":"stop"}"#);
    assert_eq!(code, 200, "{body}");
    assert!(body.contains("operator_stop"), "{body}");
    finished(child, 0);
}

/// `shakerd view` serves a finished log: the page's data holds every `/control` record,
/// event and trigger of the MCAP file; other host names are refused; SIGTERM ends it
/// cleanly. A file that is not a log is refused with its name.
#[test]
fn view_serves_a_finished_log() {
    let name = "live_view";
    let summary = util::run(name, &util::config_text("", &[], ""), 20.0, None);
    let file = summary.recorder.files[0].clone();
    let dir = file.parent().unwrap().to_path_buf();
    let log = util::read_mcap(&file, false);
    let mut child = Command::new(system_tests::shakerd())
        .args(["view", "--port", "0"])
        .arg(&file)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The URL is its first line; read it with a deadline (the reader thread may block).
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = std::io::BufRead::read_line(&mut std::io::BufReader::new(stdout), &mut line);
        let _ = tx.send(line);
    });
    let url = rx
        .recv_timeout(std::time::Duration::from_secs(60))
        .expect("shakerd view printed its URL");
    let addr = url
        .trim()
        .trim_start_matches("http://")
        .trim_end_matches('/')
        .to_string();
    let (code, body) = http(
        &addr,
        "GET /api/log HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(code, 200, "{body}");
    let data: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(
        data["records"].as_u64().unwrap() as usize,
        log["/control"].len()
    );
    assert_eq!(data["stride"], 1);
    assert_eq!(
        data["control"]["gamma"].as_array().unwrap().len(),
        log["/control"].len()
    );
    assert_eq!(
        data["events"].as_array().unwrap().len(),
        log["/events"].len()
    );
    assert_eq!(
        data["triggers"].as_array().unwrap().len(),
        log.get("/triggers").map_or(0, Vec::len)
    );
    let (code, _) = http(
        &addr,
        "GET /api/log HTTP/1.1\r\nHost: attacker.example\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(code, 403);
    util::signal(&child, "-TERM");
    assert!(child.wait().unwrap().success());

    let not_a_log = dir.join("notes.txt");
    std::fs::write(&not_a_log, "not an MCAP file\n").unwrap();
    let out = Command::new(system_tests::shakerd())
        .args(["view", "--port", "0"])
        .arg(&not_a_log)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("notes.txt"), "{err}");
}

#[test]
fn metrics_without_the_live_view_are_served_on_their_own_port() {
    let dir = util::out_dir("metrics_own_port");
    let (mut child, sock) = spawn_with_socket(
        &dir,
        "metrics_own_port",
        "[api]\nmetrics = \"127.0.0.1:0\"\n",
    );
    wait_running(&sock, &mut child);
    // The port the daemon got, from the socket's status.
    let st = api::client(&sock, &Request::Status {}).unwrap();
    let url = st["metrics"]
        .as_str()
        .expect("the metrics' address in status");
    let addr = url
        .strip_prefix("http://")
        .and_then(|u| u.strip_suffix("/metrics"))
        .unwrap()
        .to_string();
    let (code, body) = http(
        &addr,
        &format!("GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"),
    );
    assert_eq!(code, 200, "{body}");
    let m = parse_metrics(&body);
    assert!(m["shakerd_gamma"].as_f64().unwrap() > 1.0, "{m:#}");
    assert!(m["shakerd_cycles_total"].as_f64().unwrap() > 0.0, "{m:#}");
    assert_eq!(m["shakerd_phase{phase=running}"], 1.0, "{m:#}");
    // No service here: one run.
    assert!(
        m.get("shakerd_service_state{state=idle}").is_none(),
        "{m:#}"
    );
    let r = api::client(&sock, &Request::Command(daemon::control::Command::Stop {})).unwrap();
    assert_eq!(r["ok"], true, "{r}");
    finished(child, 0);
}
