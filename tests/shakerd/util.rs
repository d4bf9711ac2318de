//! Shared helpers: configs derived from the embedded default, runs, and MCAP reading.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use daemon::config::{Config, EMBEDDED_DEFAULT};
use daemon::record::records::SamplesRecord;
use daemon::runtime::{self, RunOptions, Summary};

/// The embedded default without its quick-start run: the plant and the daemon's defaults.
pub fn plant_default() -> &'static str {
    assert!(
        EMBEDDED_DEFAULT.contains(sim_plant::plant::config::QUICK_START_MARK),
        "configs/sim.toml marks its quick-start run"
    );
    sim_plant::plant::config::embedded_without_quick_start()
}

/// The embedded default without its quick-start run, with `faults` inserted under
/// `[plant.faults]`, `plant_edits` applied as (from, to) replacements, and `extra` tables
/// appended.
pub fn config_text(faults: &str, plant_edits: &[(&str, &str)], extra: &str) -> String {
    let mut text =
        plant_default().replace("[plant.faults]", &format!("[plant.faults]\n{faults}\n"));
    for (from, to) in plant_edits {
        assert!(text.contains(from), "the embedded config has no {from:?}");
        text = text.replace(from, to);
    }
    text.push('\n');
    text.push_str(extra);
    text
}

/// `text` with the MD cell replaced by an empty cell (the shaker alone).
pub fn empty_cell(text: &str) -> String {
    let start = text
        .find("[plant.cell.load]")
        .expect("a [plant.cell.load] table");
    let end = text.find("[plant.truth]").expect("a [plant.truth] table");
    format!(
        "{}[plant.cell.load]\nkind = \"empty\"\n\n{}",
        &text[..start],
        &text[end..]
    )
}

/// A fresh, empty output directory for one test.
pub fn out_dir(test: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("shakerd-tests")
        .join(test);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Run in virtual time for `duration_s` with the given config text.
pub fn run(test: &str, text: &str, duration_s: f64, open_loop_v: Option<f64>) -> Summary {
    let cfg = Config::parse(text, test).unwrap_or_else(|e| panic!("{e}"));
    let opts = RunOptions {
        duration_s: Some(duration_s),
        out_dir: Some(out_dir(test)),
        open_loop_v,
        name: Some(test.to_string()),
        ..RunOptions::default()
    };
    runtime::run(&cfg, text, &opts).unwrap_or_else(|e| panic!("{e:#}"))
}

/// Every message of a file read with the crate's linear reader, by topic, as
/// `(log_time_ns, payload)`.
pub type Messages = BTreeMap<String, Vec<(u64, Vec<u8>)>>;

/// Read every message of a valid (or, with `allow_cut`, a cut) MCAP file.
pub fn read_mcap(path: &Path, allow_cut: bool) -> Messages {
    let buf = std::fs::read(path).unwrap();
    let stream = if allow_cut {
        mcap::MessageStream::new_with_options(&buf, mcap::read::Options::IgnoreEndMagic.into())
    } else {
        mcap::MessageStream::new(&buf)
    };
    let mut out = Messages::new();
    for m in stream.unwrap() {
        match m {
            Ok(m) => out
                .entry(m.channel.topic.clone())
                .or_default()
                .push((m.log_time, m.data.into_owned())),
            Err(_) if allow_cut => break,
            Err(e) => panic!("{}: {e}", path.display()),
        }
    }
    out
}

/// The `run` metadata record of a finished file (name, seed, log time zero, ...).
pub fn run_metadata(path: &Path) -> BTreeMap<String, String> {
    let buf = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&buf)
        .unwrap()
        .unwrap_or_else(|| panic!("{}: no summary section", path.display()));
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "run")
        .unwrap_or_else(|| panic!("{}: no run metadata", path.display()));
    mcap::read::metadata(&buf, index).unwrap().metadata
}

/// JSON payloads of `topic`.
pub fn json(msgs: &Messages, topic: &str) -> Vec<serde_json::Value> {
    msgs.get(topic)
        .map(|v| {
            v.iter()
                .map(|(_, d)| serde_json::from_slice(d).unwrap())
                .collect()
        })
        .unwrap_or_default()
}

/// Decoded raw-sample batches.
pub fn samples(msgs: &Messages) -> Vec<SamplesRecord> {
    msgs.get("/samples")
        .map(|v| {
            v.iter()
                .map(|(_, d)| SamplesRecord::decode(d).expect("a valid SampleBatch"))
                .collect()
        })
        .unwrap_or_default()
}

/// Event kinds recorded in the file.
pub fn event_kinds(msgs: &Messages) -> Vec<String> {
    json(msgs, "/events")
        .iter()
        .map(|e| e["kind"].as_str().unwrap().to_string())
        .collect()
}

/// The drive never exceeds `max_v` and never moves faster than `slew_v_per_s` between
/// consecutive cycles, except down to 0 V (an abort).
pub fn assert_drive_limits(control: &[serde_json::Value], max_v: f64, slew_v_per_s: f64) {
    for w in control.windows(2) {
        let (t0, v0) = (
            w[0]["t_s"].as_f64().unwrap(),
            w[0]["drive_v"].as_f64().unwrap(),
        );
        let (t1, v1) = (
            w[1]["t_s"].as_f64().unwrap(),
            w[1]["drive_v"].as_f64().unwrap(),
        );
        assert!(
            v1 <= max_v + 1e-12,
            "drive {v1} V above {max_v} V at t = {t1}"
        );
        if v1 != 0.0 {
            assert!(
                (v1 - v0).abs() <= slew_v_per_s * (t1 - t0) + 1e-9,
                "drive {v0} → {v1} V in {} s at t = {t1}",
                t1 - t0
            );
        }
    }
}

/// The event kinds of a run's summary, in order.
pub fn summary_events(s: &serde_json::Value) -> Vec<String> {
    s["events"]
        .as_array()
        .expect("the summary lists its events")
        .iter()
        .map(|e| e.as_str().expect("an event kind").to_string())
        .collect()
}

/// A paced run of the daemon in the background. The cell is empty so that the plant keeps
/// up with the wall clock on a loaded machine (these tests are about the process and its
/// file, not the grains).
pub fn spawn_paced(dir: &Path, name: &str, config_extra: &str, extra: &[&str]) -> Child {
    let cfg = dir.join(format!("{name}.toml"));
    std::fs::write(&cfg, empty_cell(&config_text("", &[], config_extra))).unwrap();
    let mut cmd = Command::new(system_tests::shakerd());
    cmd.args([
        "run",
        "--paced",
        "--duration",
        "120",
        "--json",
        "--name",
        name,
        "--out",
    ])
    .arg(dir)
    .arg("--config")
    .arg(cfg);
    cmd.args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    cmd.spawn().unwrap()
}

/// Wait until `path` holds at least `bytes` (the run is recording), at most 30 s.
pub fn wait_for_file(path: &Path, bytes: u64) {
    let t0 = Instant::now();
    while std::fs::metadata(path).map_or(0, |m| m.len()) < bytes {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "{} never grew",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

pub fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
}

/// A paced run in the background with its control socket in `dir`.
pub fn spawn_with_socket(
    dir: &Path,
    name: &str,
    config_extra: &str,
) -> (std::process::Child, PathBuf) {
    let sock = dir.join("s.sock");
    let child = spawn_paced(
        dir,
        name,
        config_extra,
        &["--socket", sock.to_str().unwrap()],
    );
    (child, sock)
}

/// Poll the run's status over its socket until it is `running` (deadline 60 s).
pub fn wait_running(sock: &Path, child: &mut std::process::Child) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        if let Ok(r) = daemon::api::client(sock, &daemon::api::Request::Status {}) {
            if r["status"]["phase"] == "running" {
                return r["status"].clone();
            }
        }
        if let Some(st) = child.try_wait().unwrap() {
            panic!("the run ended before running: {st}");
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "never running");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Wait for the run to end; its exit status must be `code`; its JSON summary.
pub fn finished(child: std::process::Child, code: i32) -> serde_json::Value {
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(code),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    summary_of(&out)
}

pub fn summary_of(out: &std::process::Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)))
}

/// The rms of `x` (sampled once per drive period) in the band of periods 0.7–1.4 `tu_s`,
/// and the period of its strongest line in that band, in s.
pub fn band_near(x: &[f64], tu_s: f64) -> (f64, f64) {
    let n = x.len();
    let mean = x.iter().sum::<f64>() / n as f64;
    let mut buf: Vec<rustfft::num_complex::Complex<f64>> = x
        .iter()
        .map(|v| rustfft::num_complex::Complex::new(v - mean, 0.0))
        .collect();
    rustfft::FftPlanner::new()
        .plan_fft_forward(n)
        .process(&mut buf);
    // Bin k is the period n / k samples of 1/70 s.
    let period = |k: usize| n as f64 / k as f64 / 70.0;
    let band: Vec<usize> = (1..n / 2)
        .filter(|&k| (0.7 * tu_s..1.4 * tu_s).contains(&period(k)))
        .collect();
    // Parseval: a one-sided bin k holds 2 |X_k|² / n² of the variance.
    let var: f64 = band.iter().map(|&k| 2.0 * buf[k].norm_sqr()).sum::<f64>() / (n * n) as f64;
    let peak = band
        .iter()
        .copied()
        .max_by(|a, b| buf[*a].norm().total_cmp(&buf[*b].norm()))
        .expect("bins in the band");
    (var.sqrt(), period(peak))
}
