//! `shakerd replay` and `shakerd analyze` on logs written by the daemon itself (a short run on
//! the in-process plant in virtual time, small chunks, rotated every second) and on CSV files.
//!
//! The reference for "every message once, in order" is the `mcap` crate's own
//! `MessageStream` over each file, concatenated in file order and stably sorted by log time.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use daemon::config::{Config, EMBEDDED_DEFAULT};
use daemon::record::records::SamplesRecord;
use daemon::runtime::{self, RunOptions};
use serde_json::Value;

fn tmp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("shakerd-replay-tests")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The config text of the recorded runs: 16 KiB chunks, rotation every `rotate_s` s.
fn config_text(rotate_s: f64) -> String {
    format!(
        "{EMBEDDED_DEFAULT}\n[recorder]\nchunk_size_bytes = 16384\nrotate_duration_s = {rotate_s}\n"
    )
}

struct Log {
    dir: PathBuf,
    files: Vec<PathBuf>,
    config: PathBuf,
}

/// Run 2.5 s of device time (plus the soft stop) and keep the files.
fn record(name: &str, rotate_s: f64) -> Log {
    let dir = tmp(name);
    let text = config_text(rotate_s);
    let cfg = Config::parse(&text, name).unwrap();
    let opts = RunOptions {
        duration_s: Some(2.5),
        out_dir: Some(dir.join("log")),
        name: Some(name.to_string()),
        ..RunOptions::default()
    };
    let summary = runtime::run(&cfg, &text, &opts).unwrap();
    let config = dir.join("config.toml");
    std::fs::write(&config, &text).unwrap();
    Log {
        dir: dir.join("log"),
        files: summary.recorder.files,
        config,
    }
}

/// A run rotated every second (several files).
fn rotated() -> &'static Log {
    static LOG: OnceLock<Log> = OnceLock::new();
    LOG.get_or_init(|| record("rotated", 1.0))
}

/// A run in one file.
fn single() -> &'static Log {
    static LOG: OnceLock<Log> = OnceLock::new();
    LOG.get_or_init(|| record("single", 0.0))
}

fn shakerd(args: &[&str]) -> Output {
    Command::new(system_tests::shakerd())
        .args(args)
        .output()
        .unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// (topic, log_time, sequence, payload) in the reference order.
type Expected = Vec<(String, u64, u32, Vec<u8>)>;

/// Every message of `files` by the mcap crate; for a cut file (`allow_cut`), up to its
/// first error.
fn reference(files: &[PathBuf], allow_cut: bool) -> Expected {
    let mut all = Expected::new();
    for f in files {
        let buf = std::fs::read(f).unwrap();
        let stream = if allow_cut {
            mcap::MessageStream::new_with_options(&buf, mcap::read::Options::IgnoreEndMagic.into())
        } else {
            mcap::MessageStream::new(&buf)
        }
        .unwrap();
        for m in stream {
            match m {
                Ok(m) => all.push((
                    m.channel.topic.clone(),
                    m.log_time,
                    m.sequence,
                    m.data.into_owned(),
                )),
                Err(_) if allow_cut => break,
                Err(e) => panic!("{}: {e}", f.display()),
            }
        }
    }
    all.sort_by_key(|m| m.1);
    all
}

fn lines(out: &Output) -> Vec<Value> {
    assert!(
        out.status.success(),
        "shakerd failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone())
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

/// The replayed lines are exactly `expected`: same messages, same order, payloads decoded.
fn assert_same(got: &[Value], expected: &Expected) {
    assert_eq!(got.len(), expected.len(), "message count");
    for (k, (g, (topic, t, seq, data))) in got.iter().zip(expected).enumerate() {
        assert_eq!(g["topic"], *topic, "message {k}");
        assert_eq!(g["log_time"], *t, "message {k}");
        assert_eq!(g["sequence"], *seq, "message {k}");
        if topic == "/samples" {
            let r = SamplesRecord::decode(data).unwrap();
            assert_eq!(g["message"]["first_index"], r.first_index, "message {k}");
            let accel: Vec<f32> = g["message"]["accel"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect();
            assert_eq!(accel, r.accel, "message {k}: accel");
            assert_eq!(
                g["message"]["ref"].as_array().unwrap().len(),
                r.reference.len()
            );
        } else {
            let v: Value = serde_json::from_slice(data).unwrap();
            assert_eq!(g["message"], v, "message {k}");
        }
    }
}

#[test]
fn replay_returns_every_message_of_a_rotated_run_once_in_order() {
    let log = rotated();
    assert!(log.files.len() >= 3, "{} files", log.files.len());
    let expected = reference(&log.files, false);
    let topics: std::collections::BTreeSet<&str> = expected.iter().map(|m| m.0.as_str()).collect();
    assert!(topics.contains("/samples") && topics.contains("/control"));
    // The recorder writes a batch after the cycles it contains, so file order is not log
    // order: the replay must sort.
    let by_dir = lines(&shakerd(&["replay", s(&log.dir)]));
    assert_same(&by_dir, &expected);
    let times: Vec<u64> = by_dir
        .iter()
        .map(|v| v["log_time"].as_u64().unwrap())
        .collect();
    assert!(times.windows(2).all(|w| w[0] <= w[1]));
    // The first file names the run; all files given (in any order) are the same stream.
    let by_first = lines(&shakerd(&["replay", s(&log.files[0])]));
    assert_same(&by_first, &expected);
    let mut args = vec!["replay".to_string()];
    args.extend(log.files.iter().rev().map(|p| p.display().to_string()));
    let out = Command::new(system_tests::shakerd())
        .args(&args)
        .output()
        .unwrap();
    assert_same(&lines(&out), &expected);
}

#[test]
fn time_and_topic_filters_are_exact() {
    let log = rotated();
    let all = reference(&log.files, false);
    let t0 = all[0].1;
    let (a, b) = (0.5, 1.25);
    let expected: Expected = all
        .iter()
        .filter(|m| m.0 == "/control" || m.0 == "/events")
        .filter(|m| m.1 >= t0 + 500_000_000 && m.1 < t0 + 1_250_000_000)
        .cloned()
        .collect();
    assert!(expected.len() > 20);
    let got = lines(&shakerd(&[
        "replay",
        s(&log.dir),
        "--topics",
        "/control,/events",
        "--start",
        &a.to_string(),
        "--end",
        &b.to_string(),
    ]));
    assert_same(&got, &expected);

    // Absolute bounds are log times in s; a window on /samples only.
    let t_abs = (t0 as f64 * 1e-9) + 1.0;
    let expected: Expected = all
        .iter()
        .filter(|m| m.0 == "/samples" && m.1 >= (t_abs * 1e9).round() as u64)
        .cloned()
        .collect();
    let got = lines(&shakerd(&[
        "replay",
        s(&log.dir),
        "--topics",
        "/samples",
        "--absolute",
        "--start",
        &t_abs.to_string(),
    ]));
    assert!(!expected.is_empty());
    assert_same(&got, &expected);
}

#[test]
fn a_cut_file_replays_its_complete_chunks_and_warns() {
    let log = single();
    assert_eq!(log.files.len(), 1);
    let full = std::fs::read(&log.files[0]).unwrap();
    let dir = tmp("cut");
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &full[..full.len() * 3 / 5]).unwrap();
    let out = shakerd(&["replay", s(&cut)]);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        stderr.contains("warning") && stderr.contains("cut.mcap"),
        "{stderr}"
    );
    assert!(stderr.contains("cut at byte"), "{stderr}");
    let got = lines(&out);
    let expected = reference(&[cut], true);
    let total = reference(&log.files, false).len();
    assert!(
        !expected.is_empty() && expected.len() < total,
        "{} of {total}",
        expected.len()
    );
    assert_same(&got, &expected);
}

#[test]
fn garbage_and_corrupt_files_give_clear_errors() {
    let dir = tmp("garbage");
    let garbage = dir.join("garbage.mcap");
    let mut x = 0x2545_F491_4F6C_DD1Du64;
    let bytes: Vec<u8> = (0..4096)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 56) as u8
        })
        .collect();
    std::fs::write(&garbage, &bytes).unwrap();
    let out = shakerd(&["replay", s(&garbage)]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("garbage.mcap") && err.contains("not an MCAP file"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");

    // Flip bytes inside the second chunk of a good file: the chunk is complete but fails.
    let mut buf = std::fs::read(&single().files[0]).unwrap();
    let mid = buf.len() / 2;
    for b in &mut buf[mid..mid + 64] {
        *b ^= 0x5a;
    }
    let corrupt = dir.join("corrupt.mcap");
    std::fs::write(&corrupt, &buf).unwrap();
    let out = shakerd(&["replay", s(&corrupt)]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("corrupt.mcap") && err.contains("malformed") && err.contains("at byte"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

fn recontrol_rows(log: &Log, config: &Path) -> Vec<Value> {
    lines(&shakerd(&["replay", s(&log.dir), "--recontrol", s(config)]))
}

#[test]
fn recontrol_with_the_recorded_gains_reproduces_the_recorded_commands() {
    let log = rotated();
    let rows = recontrol_rows(log, &log.config);
    let recorded_updates = reference(&log.files, false)
        .iter()
        .filter(|m| m.0 == "/control")
        .filter(|m| serde_json::from_slice::<Value>(&m.3).unwrap()["pid_update"] == true)
        .count();
    let updates: Vec<&Value> = rows.iter().filter(|r| r["pid_update"] == true).collect();
    assert!(recorded_updates > 50);
    assert_eq!(updates.len(), recorded_updates);
    for r in &rows {
        // Same samples, same estimator, same PID: the same numbers up to rounding.
        let g = r["gamma"].as_f64().unwrap();
        let rg = r["recorded_gamma"].as_f64().unwrap();
        assert!((g - rg).abs() < 1e-9, "{r}");
        assert_eq!(r["pid_update"], r["recorded_pid_update"], "{r}");
        let c = r["command_v"].as_f64().unwrap();
        let rc = r["recorded_drive_v"].as_f64().unwrap();
        assert!((c - rc).abs() < 1e-9, "{r}");
    }

    // Other gains: other commands from the same measurements.
    let other = log.dir.parent().unwrap().join("kp.toml");
    std::fs::write(
        &other,
        format!("{}\n[control]\nkp = 0.25\n", config_text(1.0)),
    )
    .unwrap();
    let rows = recontrol_rows(log, &other);
    let max_diff = rows
        .iter()
        .filter(|r| r["pid_update"] == true)
        .map(|r| (r["command_v"].as_f64().unwrap() - r["recorded_drive_v"].as_f64().unwrap()).abs())
        .fold(0.0, f64::max);
    assert!(
        max_diff > 0.05,
        "kp halved changed the commands by {max_diff} V only"
    );
}

/// Exponential stages of mean `mean_s` at level 1 between absorbing ones at 0.05, with
/// noise; returns the CSV text.
fn telegraph_csv(rate: f64, stages: usize, mean_s: f64) -> String {
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let mut u = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        ((x >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let mut level = Vec::new();
    for _ in 0..stages {
        let absorbing = 20.0 - 20.0 * u().ln();
        level.extend(std::iter::repeat_n(false, (absorbing * rate) as usize));
        let tau = -mean_s * u().ln();
        level.extend(std::iter::repeat_n(true, (tau * rate).round() as usize));
    }
    level.extend(std::iter::repeat_n(false, (30.0 * rate) as usize));
    let mut csv = String::from("t,k,gamma\n");
    for (i, fluid) in level.iter().enumerate() {
        let g = (-2.0 * u().ln()).sqrt() * (std::f64::consts::TAU * u()).cos();
        let k = if *fluid {
            1.0 + 0.25 * g
        } else {
            0.05 + 0.05 * g
        };
        csv.push_str(&format!("{},{k},2.25\n", i as f64 / rate));
    }
    csv
}

#[test]
fn analyze_csv_gives_back_the_mean_fluidization_time_within_its_error() {
    let dir = tmp("analyze-csv");
    let csv = dir.join("telegraph.csv");
    let mean = 60.0;
    std::fs::write(&csv, telegraph_csv(5.0, 200, mean)).unwrap();
    let out = shakerd(&[
        "analyze",
        "--csv",
        s(&csv),
        "--column",
        "k",
        "--rate",
        "5",
        "--gamma-column",
        "gamma",
        "--tau-unit",
        "seconds",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["input"]["kind"], "csv");
    let w = &report["windows"][0];
    let n = w["n"].as_u64().unwrap();
    let tau = w["mean_tau"].as_f64().unwrap();
    let se = w["std_error"].as_f64().unwrap();
    assert!(n > 180 && n <= 200, "{n} stages of 200");
    assert!(
        (tau - mean).abs() < 3.0 * se,
        "⟨τ⟩ = {tau} ± {se}, true {mean}"
    );
}

#[test]
fn analyze_a_log_says_which_k_it_used() {
    let log = rotated();
    let run = |extra: &[&str]| {
        let mut args = vec![
            "analyze",
            s(&log.dir),
            "--all-phases",
            "--sample-rate",
            "70",
            "--json",
        ];
        args.extend_from_slice(extra);
        let out = shakerd(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<Value>(&out.stdout).unwrap()
    };
    let v = run(&[]);
    assert_eq!(v["input"]["k_source"], "voltage");
    assert!(v["runs"][0]["samples"].as_u64().unwrap() > 100);
    let notes = v["input"]["notes"].to_string();
    assert!(notes.contains("K_V"), "{notes}");
    let t = run(&["--k-source", "truth"]);
    assert_eq!(t["input"]["k_source"], "truth");
    // Frames are refused with the reason.
    let out = shakerd(&["analyze", s(&log.dir), "--k-source", "frames"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("positions"));
}

/// Offsets of the top-level records of an MCAP file, as (offset, opcode).
fn records(buf: &[u8]) -> Vec<(usize, u8)> {
    let mut out = Vec::new();
    let mut off = 8;
    while off + 9 <= buf.len() {
        let len = u64::from_le_bytes(buf[off + 1..off + 9].try_into().unwrap()) as usize;
        out.push((off, buf[off]));
        off += 9 + len;
    }
    out
}

#[test]
fn a_killed_writer_s_unfinished_chunk_is_dropped_with_a_warning() {
    // What the recorder leaves when killed inside a chunk: the chunk's placeholder length
    // (all ones) and part of its data.
    let full = std::fs::read(&single().files[0]).unwrap();
    let chunks: Vec<usize> = records(&full)
        .into_iter()
        .filter(|r| r.1 == 0x06)
        .map(|r| r.0)
        .collect();
    assert!(chunks.len() >= 4, "{} chunks", chunks.len());
    let at = chunks[3];
    let mut buf = full[..at + 200].to_vec();
    buf[at + 1..at + 9].copy_from_slice(&u64::MAX.to_le_bytes());
    let dir = tmp("killed");
    let killed = dir.join("killed.mcap");
    std::fs::write(&killed, &buf).unwrap();
    let out = shakerd(&["replay", s(&killed)]);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        err.contains(&format!("cut at byte {at}")) && err.contains("never written"),
        "{err}"
    );
    assert!(err.contains("read 3 complete chunks"), "{err}");
    let got = lines(&out);
    // Exactly the messages of the first three chunks.
    let expected = reference(&[single().files[0].clone()], false);
    let prefix = dir.join("prefix.mcap");
    std::fs::write(&prefix, &full[..at]).unwrap();
    let want = reference(&[prefix], true);
    assert!(!want.is_empty() && want.len() < expected.len());
    assert_same(&got, &want);
}
