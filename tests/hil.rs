//! Hardware-in-the-loop: `shakerd run` and `shakerd serve` (the real binary) against the
//! virtual instruments on pseudo-terminals, through the serial drivers, with the instruments
//! in a separate process.
//!
//! The instrument process is this test binary re-executed with `SHAKERD_HIL_SERVE=<config>`:
//! it serves the same `InstrumentServer` on the same `Pty`s as `cellsim serve`, plus the
//! test-only faults `cellsim serve` has no options for (a DAQ gone silent, a cut generator
//! link, late generator replies, the generator's bytes and outage state logged to files), and
//! the test kills it with SIGKILL for the unplugged case, so the kernel closes the
//! instruments' pseudo-terminals exactly as when `cellsim serve` dies.
//!
//! For the reconnection runs the instrument process unplugs its DAQ on cue
//! (`SHAKERD_HIL_UNPLUG_DAQ=<at>,<for>`, as `cellsim serve --unplug-daq-at/--unplug-daq-for`):
//! the DAQ's pty closes and its path disappears, and a fresh DAQ is plugged in at the same
//! path later.
//!
//! The lock-in run uses `configs/hil-lockin.toml` the same way: the instrument process
//! serves the generator and a virtual SR830 on the plant's accelerometer
//! (`SHAKERD_HIL_UNPLUG_LOCKIN=<at>,<for>` unplugs it), and logs the plant's true Γ of every
//! drive period (`SHAKERD_HIL_TRUTH_LOG`), what the test holds the run to.
//!
//! The T7 run uses `configs/hil-t7.toml`: the instrument process serves the generator and a
//! virtual LabJack T7 on two free loopback ports (AIN0 the plant's accelerometer, AIN1 its
//! reference; `SHAKERD_HIL_UNPLUG_T7=<at>,<for>` unplugs it), with the same truth log.
//!
//! The config is `configs/hil-pty.toml` with the paths in a temporary directory and an empty
//! cell (`[plant.cell.load] kind = "empty"`): the MD cell costs ≈ 1/14 of a core in real
//! time, which a loaded 2-core CI machine may not spare for a paced plant.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[allow(dead_code)]
#[path = "shakerd/util.rs"]
mod util;

const SERVE_ENV: &str = "SHAKERD_HIL_SERVE";
/// Seconds after which the instrument process's DAQ goes silent (its writes are dropped).
const MUTE_ENV: &str = "SHAKERD_HIL_MUTE_DAQ_AFTER_S";
/// File the instrument process copies every byte the generator receives to.
const GEN_LOG_ENV: &str = "SHAKERD_HIL_GENERATOR_LOG";
/// `<at>,<for>`: unplug the DAQ `at` s after the start, plug a fresh one in `for` s later
/// (`for` = `inf`: never).
const UNPLUG_ENV: &str = "SHAKERD_HIL_UNPLUG_DAQ";
/// `<at>,<for>`: cut the generator's link `at` s after the start (its pty closes; the
/// instrument keeps its output), restore it at the same path `for` s later.
const UNPLUG_GEN_ENV: &str = "SHAKERD_HIL_UNPLUG_GENERATOR";
/// File the instrument process writes the generator's state during the outage to (JSON).
const OUTAGE_LOG_ENV: &str = "SHAKERD_HIL_OUTAGE_LOG";
/// Milliseconds by which the instrument process delays every generator reply.
const GEN_DELAY_ENV: &str = "SHAKERD_HIL_GENERATOR_DELAY_MS";
/// Set: the instrument process serves the generator on a loopback TCP port (the raw SCPI
/// socket of LAN instruments) instead of a pty, and prints `ready <address>`.
const SCPI_TCP_ENV: &str = "SHAKERD_HIL_SCPI_TCP";
/// File the instrument process appends the generator's output state to, the plant's truth:
/// a line `<unix time, s> <1: output on, 0: off> <the plant's drive amplitude, V peak>` every
/// ≈ 10 ms, and at once when the output switches.
const OUTPUT_LOG_ENV: &str = "SHAKERD_HIL_OUTPUT_LOG";
const HIL_PTY: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../configs/hil-pty.toml"
));
const HIL_LOCKIN: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../configs/hil-lockin.toml"
));
/// `<at>,<for>`: unplug the lock-in `at` s after the start, plug a fresh one in `for` s
/// later.
const UNPLUG_LOCKIN_ENV: &str = "SHAKERD_HIL_UNPLUG_LOCKIN";
/// File the instrument process appends the plant's ground truth to, one line per drive
/// period: `<unix time, s> <period> <the plant's true Γ>`.
const TRUTH_LOG_ENV: &str = "SHAKERD_HIL_TRUTH_LOG";
/// Where the instruments write the rising edges the virtual T7's output lines made, as JSON
/// `[[device, stream, scan, line], …]` (device 1 the T7 plugged in first): what the camera's
/// trigger input saw.
const T7_EDGES_ENV: &str = "SHAKERD_HIL_T7_EDGES";
const HIL_T7: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../configs/hil-t7.toml"
));
/// `<at>,<for>`: unplug the T7 `at` s after the start (its sockets close), plug a fresh one
/// in on the same ports `for` s later.
const UNPLUG_T7_ENV: &str = "SHAKERD_HIL_UNPLUG_T7";

fn main() {
    if let Ok(config) = std::env::var(SERVE_ENV) {
        serve(Path::new(&config));
        return;
    }
    // The binaries are built before any instrument process starts (that process lives for a
    // bounded time, and a first build takes a minute).
    let _ = system_tests::shakerd();
    // `cargo test -p system-tests --test hil -- WORD` runs the tests whose name contains WORD.
    let filter: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let tests: [(&str, fn()); 12] = [
        (
            "nominal_run_holds_gamma_and_fires_the_triggers",
            nominal_run_holds_gamma_and_fires_the_triggers,
        ),
        (
            "instruments_killed_mid_run_stop_the_daemon_cleanly",
            instruments_killed_mid_run_stop_the_daemon_cleanly,
        ),
        (
            "daq_silent_mid_run_turns_the_generator_off",
            daq_silent_mid_run_turns_the_generator_off,
        ),
        ("tcp_generator_holds_gamma", tcp_generator_holds_gamma),
        (
            "daq_unplugged_and_back_is_reconnected_and_the_run_recovers",
            daq_unplugged_and_back_is_reconnected_and_the_run_recovers,
        ),
        (
            "generator_link_cut_and_back_is_reconnected",
            generator_link_cut_and_back_is_reconnected,
        ),
        (
            "daq_that_stays_away_is_given_up_cleanly",
            daq_that_stays_away_is_given_up_cleanly,
        ),
        (
            "sigint_while_reconnecting_ends_the_run",
            sigint_while_reconnecting_ends_the_run,
        ),
        (
            "serve_queue_keeps_the_generator_off_between_runs",
            serve_queue_keeps_the_generator_off_between_runs,
        ),
        (
            "lockin_holds_gamma_records_every_reading_and_survives_an_unplug",
            lockin_holds_gamma_records_every_reading_and_survives_an_unplug,
        ),
        (
            "t7_holds_gamma_loses_no_scan_and_survives_an_unplug",
            t7_holds_gamma_loses_no_scan_and_survives_an_unplug,
        ),
        (
            "tune_finds_the_shakers_limit_cycle_through_the_instruments",
            tune_finds_the_shakers_limit_cycle_through_the_instruments,
        ),
    ];
    let mut ran = 0;
    // A measurement, not a test: only when asked for by its name.
    if filter.iter().any(|f| f == "measure_slow_generator") {
        measure_slow_generator();
        return;
    }
    for (name, test) in tests {
        if filter.is_empty() || filter.iter().any(|f| name.contains(f.as_str())) {
            println!("hil: {name}");
            test();
            ran += 1;
        }
    }
    println!("hil: {ran} tests passed");
}

/// A port whose writes vanish after `mute_at` (a DAQ that stops sending, cable still in).
struct Mute<S> {
    inner: S,
    mute_at: Option<Instant>,
}

impl<S: std::io::Read> std::io::Read for Mute<S> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.inner.read(buf)
    }
}

impl<S: std::io::Write> std::io::Write for Mute<S> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.mute_at.is_some_and(|t| Instant::now() >= t) {
            return Ok(buf.len());
        }
        self.inner.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// A port that copies what it reads to a log file, and holds what is written to it for
/// `delay` (a slow instrument: its replies come `delay` late; the server does not wait).
struct Tap<S> {
    inner: S,
    log: Option<std::fs::File>,
    delay: Duration,
    held: std::collections::VecDeque<(Instant, Vec<u8>)>,
}

impl<S: std::io::Write> Tap<S> {
    fn release(&mut self) -> std::io::Result<()> {
        while self.held.front().is_some_and(|(t, _)| *t <= Instant::now()) {
            if let Some((_, bytes)) = self.held.pop_front() {
                self.inner.write_all(&bytes)?;
            }
        }
        Ok(())
    }
}

impl<S: std::io::Read + std::io::Write> std::io::Read for Tap<S> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.release()?;
        let n = self.inner.read(buf)?;
        if let Some(log) = &mut self.log {
            use std::io::Write;
            let _ = log.write_all(&buf[..n]);
        }
        Ok(n)
    }
}

impl<S: std::io::Write> std::io::Write for Tap<S> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.delay.is_zero() {
            return self.inner.write(buf);
        }
        self.held
            .push_back((Instant::now() + self.delay, buf.to_vec()));
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// The instrument process: the plant of `[plant]` behind a generator, a DAQ and a trigger
/// box on pseudo-terminals linked at the `[devices]` paths; prints `ready` and serves for at
/// most 60 s.
fn serve(config: &Path) {
    use sim_plant::instruments::pty::Pty;
    use sim_plant::instruments::server::InstrumentServer;
    let text = std::fs::read_to_string(config).expect("reading the HIL config");
    let cfg = daemon::config::Config::parse(&text, "hil").expect("HIL config");
    let dev = cfg.devices.expect("[devices]");
    let plant_cfg = sim_plant::plant::PlantConfig::from_toml_str(&text).expect("[plant]");
    let plant = sim_plant::plant::Plant::from_config(&plant_cfg, 1).expect("plant");
    let open = |p: &Path| Pty::open(Some(p)).expect("pty");
    let tcp = std::env::var_os(SCPI_TCP_ENV).is_some();
    let (g, gen_io, ready): (_, Box<dyn sim_plant::instruments::server::Stream>, _) = if tcp {
        let endpoint = sim_plant::instruments::tcp::TcpEndpoint::bind(([127, 0, 0, 1], 0).into())
            .expect("binding the SCPI port");
        let addr = endpoint.local_addr().expect("address");
        (None, Box::new(endpoint), format!("ready {addr}"))
    } else {
        let g = open(dev.generator.path.as_deref().expect("generator path"));
        let io = Box::new(g.master.try_clone_native().expect("clone"));
        (Some(g), io, "ready".to_string())
    };
    let d = dev.daq.as_ref().map(|q| open(&q.path));
    let t = dev.trigger.as_ref().map(|t| open(&t.path));
    let lockin = dev
        .lockin
        .as_ref()
        .map(|l| (l.to_driver().model, open(&l.path)));
    let parse_unplug = |v: String| {
        let (at, dur) = v.split_once(',').expect("<at>,<for>");
        (
            at.parse::<f64>().expect("unplug time"),
            dur.parse::<f64>().expect("outage length"),
        )
    };
    let unplug_lockin = std::env::var(UNPLUG_LOCKIN_ENV).ok().map(parse_unplug);
    let unplug_t7 = std::env::var(UNPLUG_T7_ENV).ok().map(parse_unplug);
    let t7 = dev
        .t7
        .as_ref()
        .map(|t| t.endpoints().expect("[devices.t7] endpoints"));
    let bind_t7 = |e: daemon::config::T7Endpoints| {
        sim_plant::instruments::t7::T7Ports::bind(e.command, e.stream).expect("binding the T7")
    };
    let mut truth_log = std::env::var(TRUTH_LOG_ENV)
        .ok()
        .map(|p| std::fs::File::create(p).expect("truth log"));
    let mut truth_cycle = None;
    let unplug = std::env::var(UNPLUG_ENV).ok().map(|v| {
        let (at, dur) = v.split_once(',').expect("<at>,<for>");
        (
            at.parse::<f64>().expect("unplug time"),
            dur.parse::<f64>().expect("outage length"),
        )
    });
    let outage_log = std::env::var(OUTAGE_LOG_ENV).ok();
    let unplug_gen = std::env::var(UNPLUG_GEN_ENV).ok().map(|v| {
        let (at, dur) = v.split_once(',').expect("<at>,<for>");
        (
            at.parse::<f64>().expect("unplug time"),
            dur.parse::<f64>().expect("outage length"),
        )
    });
    let mute_at = std::env::var(MUTE_ENV)
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .map(|s| Instant::now() + Duration::from_secs_f64(s));
    let log = std::env::var(GEN_LOG_ENV)
        .ok()
        .map(|p| std::fs::File::create(p).expect("generator log"));
    let mut server = InstrumentServer::new(plant, plant_cfg.generator.frequency_hz).with_generator(
        Box::new(Tap {
            inner: gen_io,
            log,
            delay: Duration::from_secs_f64(
                std::env::var(GEN_DELAY_ENV)
                    .ok()
                    .and_then(|v| v.parse::<f64>().ok())
                    .unwrap_or(0.0)
                    / 1e3,
            ),
            held: Default::default(),
        }),
    );
    if let Some(d) = &d {
        server = server.with_daq(Box::new(Mute {
            inner: d.master.try_clone_native().expect("clone"),
            mute_at,
        }));
    }
    if let Some(t) = &t {
        server = server.with_trigger_box(Box::new(t.master.try_clone_native().expect("clone")));
    }
    if let Some(e) = t7 {
        server = server.with_t7(bind_t7(e));
    }
    let mut lockin_pty = None;
    if let Some((model, pty)) = lockin {
        server = server.with_lockin(
            model,
            Box::new(pty.master.try_clone_native().expect("clone")),
        );
        lockin_pty = Some(pty);
    }
    let shutdown = Arc::new(AtomicBool::new(false));
    let stop = shutdown.clone();
    std::thread::spawn(move || {
        std::thread::sleep(Duration::from_secs(60));
        stop.store(true, Ordering::Relaxed);
    });
    println!("{ready}");
    // The DAQ's pty: dropped to unplug it (with the server's handle), reopened to plug a
    // fresh one in.
    let mut daq_pty = d;
    let mut state = serde_json::Map::new();
    let mut logged = 0;
    let mut gen_pty = g;
    let gen_log = std::env::var(GEN_LOG_ENV).ok();
    let mut output_log = std::env::var(OUTPUT_LOG_ENV)
        .ok()
        .map(|p| std::fs::File::create(p).expect("output log"));
    // When the last line was written, and the output state it gave.
    let mut output_logged: Option<(Instant, Option<bool>)> = None;
    let t7_edges_log = std::env::var(T7_EDGES_ENV).ok();
    // The edges recorded so far, the T7 plugged in now (1, 2, …) and how many of its edges
    // are in the record.
    let (mut t7_edges, mut t7_device, mut t7_edges_seen) = (Vec::new(), 1u64, 0usize);
    let mut fault = |server: &mut InstrumentServer<sim_plant::plant::Plant>, elapsed: Duration| {
        let e = elapsed.as_secs_f64();
        if let (Some(path), Some(d)) = (&t7_edges_log, server.t7()) {
            if d.fio_edges().len() > t7_edges_seen {
                for edge in d.fio_edges().skip(t7_edges_seen) {
                    t7_edges.push(serde_json::json!([
                        t7_device,
                        edge.stream,
                        edge.scan,
                        edge.line
                    ]));
                }
                t7_edges_seen = d.fio_edges().len();
                let _ = std::fs::write(path, serde_json::Value::from(t7_edges.clone()).to_string());
            }
        }
        if let Some(file) = &mut truth_log {
            if let Some(g) = server.backend().latest_truth() {
                if truth_cycle != Some(g.cycle) {
                    use std::io::Write;
                    let unix = std::time::SystemTime::now()
                        .duration_since(std::time::UNIX_EPOCH)
                        .map_or(0.0, |d| d.as_secs_f64());
                    // Unbuffered: the process ends by SIGKILL.
                    let _ = writeln!(file, "{unix:.6} {} {:.6}", g.cycle, g.gamma);
                    truth_cycle = Some(g.cycle);
                }
            }
        }
        if let Some((at, dur)) = unplug_lockin {
            if e >= at && !state.contains_key("lockin_unplugged_s") {
                server.unplug_lockin();
                lockin_pty = None;
                state.insert("lockin_unplugged_s".into(), e.into());
            }
            if lockin_pty.is_none()
                && state.contains_key("lockin_unplugged_s")
                && !state.contains_key("lockin_output_off_s")
                && server.generator_output_on() == Some(false)
            {
                state.insert("lockin_output_off_s".into(), (e - at).into());
            }
            if e >= at + dur && !state.contains_key("lockin_replugged_s") {
                state.insert(
                    "output_on_at_lockin_replug".into(),
                    server.generator_output_on().unwrap_or(true).into(),
                );
                let l = dev.lockin.as_ref().expect("[devices.lockin]");
                let pty = open(&l.path);
                server.plug_lockin(Box::new(pty.master.try_clone_native().expect("clone")));
                lockin_pty = Some(pty);
                state.insert("lockin_replugged_s".into(), e.into());
            }
        }
        if let (Some((at, dur)), Some(ports)) = (unplug_t7, t7) {
            if e >= at && !state.contains_key("t7_unplugged_s") {
                server.unplug_t7();
                (t7_device, t7_edges_seen) = (t7_device + 1, 0);
                state.insert("t7_unplugged_s".into(), e.into());
            }
            if state.contains_key("t7_unplugged_s")
                && !state.contains_key("t7_replugged_s")
                && !state.contains_key("t7_output_off_s")
                && server.generator_output_on() == Some(false)
            {
                state.insert("t7_output_off_s".into(), (e - at).into());
            }
            if e >= at + dur && !state.contains_key("t7_replugged_s") {
                state.insert(
                    "output_on_at_t7_replug".into(),
                    server.generator_output_on().unwrap_or(true).into(),
                );
                server.plug_t7(bind_t7(ports));
                state.insert("t7_replugged_s".into(), e.into());
            }
        }
        if t7.is_some() {
            // The twins' own count of what they could not deliver: a key only once nonzero.
            // (Not their Modbus exceptions: the driver's set-up stops a stream left running
            // first, which a stopped device refuses, once per connection, as expected.)
            let t = server.stats().t7;
            for (key, v) in [
                ("t7_scans_skipped", t.scans_skipped),
                ("t7_dropped_packets", t.dropped_packets),
            ] {
                if v > 0 {
                    state.insert(key.into(), v.into());
                }
            }
        }
        if let Some(file) = &mut output_log {
            let on = server.generator_output_on();
            let now = Instant::now();
            if output_logged.is_none_or(|(t, was)| {
                was != on || now.duration_since(t) >= Duration::from_millis(10)
            }) {
                use std::io::Write;
                let unix = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0.0, |d| d.as_secs_f64());
                // Unbuffered: the process ends by SIGKILL.
                let _ = writeln!(
                    file,
                    "{unix:.6} {} {:.6}",
                    u8::from(on == Some(true)),
                    server.backend().drive_amplitude_v()
                );
                output_logged = Some((now, on));
            }
        }
        if let Some((at, dur)) = unplug_gen {
            if e >= at && !state.contains_key("gen_unplugged_s") {
                state.insert(
                    "gen_output_on_at_unplug".into(),
                    server.generator_output_on().unwrap_or(false).into(),
                );
                server.unplug_generator();
                gen_pty = None;
                state.insert("gen_unplugged_s".into(), e.into());
            }
            if e >= at + dur && !state.contains_key("gen_replugged_s") {
                state.insert(
                    "gen_output_on_at_replug".into(),
                    server.generator_output_on().unwrap_or(false).into(),
                );
                let path = dev.generator.path.as_deref().expect("generator path");
                let pty = open(path);
                let log = gen_log.as_ref().map(|p| {
                    std::fs::OpenOptions::new()
                        .append(true)
                        .open(p)
                        .expect("generator log")
                });
                server.plug_generator(Box::new(Tap {
                    inner: pty.master.try_clone_native().expect("clone"),
                    log,
                    delay: Duration::ZERO,
                    held: Default::default(),
                }));
                gen_pty = Some(pty);
                state.insert("gen_replugged_s".into(), e.into());
            }
        }
        let Some((at, dur)) = unplug.filter(|(at, _)| e >= *at) else {
            if state.len() != logged {
                logged = state.len();
                if let Some(path) = &outage_log {
                    let _ =
                        std::fs::write(path, serde_json::Value::Object(state.clone()).to_string());
                }
            }
            return;
        };
        if daq_pty.is_some() && !state.contains_key("unplugged_s") {
            server.unplug_daq();
            daq_pty = None;
            state.insert("unplugged_s".into(), e.into());
        }
        if daq_pty.is_none() {
            if server.generator_output_on() == Some(false)
                && !state.contains_key("output_off_after_unplug_s")
            {
                state.insert("output_off_after_unplug_s".into(), (e - at).into());
            }
            if e >= at + dur {
                state.insert(
                    "output_on_at_replug".into(),
                    server.generator_output_on().unwrap_or(true).into(),
                );
                let pty = open(&dev.daq.as_ref().expect("[devices.daq]").path);
                server.plug_daq(Box::new(Mute {
                    inner: pty.master.try_clone_native().expect("clone"),
                    mute_at: None,
                }));
                daq_pty = Some(pty);
                state.insert("replugged_s".into(), e.into());
            }
        }
        if state.len() != logged {
            logged = state.len();
            if let Some(path) = &outage_log {
                let _ = std::fs::write(path, serde_json::Value::Object(state.clone()).to_string());
            }
        }
    };
    server.run_with(&shutdown, &mut fault).expect("serving");
    drop((gen_pty, daq_pty, t, lockin_pty));
}

struct Hil {
    dir: PathBuf,
    config: PathBuf,
    instruments: Child,
}

impl Drop for Hil {
    fn drop(&mut self) {
        let _ = self.instruments.kill();
        let _ = self.instruments.wait();
    }
}

/// Write the test's config into a fresh directory and start the instrument process.
fn start(test: &str) -> Hil {
    start_with(test, &[])
}

/// [`start`], with extra environment for the instrument process.
fn start_with(test: &str, env: &[(&str, String)]) -> Hil {
    start_cfg(test, env, |_| {})
}

/// [`start_with`], with `edit` applied to the config.
fn start_cfg(test: &str, env: &[(&str, String)], edit: impl FnOnce(&mut toml::Table)) -> Hil {
    start_from(HIL_PTY, test, env, edit)
}

/// [`start_cfg`] on the config `base` (`configs/hil-pty.toml` or `configs/hil-lockin.toml`):
/// every device of its `[devices]` gets a path in the test's directory.
fn start_from(
    base: &str,
    test: &str,
    env: &[(&str, String)],
    edit: impl FnOnce(&mut toml::Table),
) -> Hil {
    let dir = std::env::temp_dir().join(format!("shakerd-hil-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut doc: toml::Table = toml::from_str(base).unwrap();
    for dev in ["generator", "daq", "trigger", "lockin"] {
        if let Some(t) = doc["devices"].get_mut(dev).and_then(|t| t.as_table_mut()) {
            let path = dir.join(dev).display().to_string();
            t.insert("path".into(), toml::Value::String(path));
        }
    }
    let mut load = toml::Table::new();
    load.insert("kind".into(), "empty".into());
    doc["plant"]["cell"]["load"] = toml::Value::Table(load);
    doc["run"]["out_dir"] = toml::Value::String(dir.join("runs").display().to_string());
    edit(&mut doc);
    let config = dir.join("hil.toml");
    std::fs::write(&config, toml::to_string(&doc).unwrap()).unwrap();

    let mut instruments = Command::new(std::env::current_exe().unwrap())
        .env(SERVE_ENV, &config)
        .env(GEN_LOG_ENV, dir.join("generator.log"))
        .envs(env.iter().map(|(k, v)| (k, v)))
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(instruments.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line.trim().strip_prefix("ready");
    assert!(
        addr.is_some(),
        "the instrument process did not start: {line:?}"
    );
    if let Some(addr) = addr.map(str::trim).filter(|a| !a.is_empty()) {
        // The generator on TCP: the daemon connects to the port the instruments got.
        let g = doc["devices"]["generator"].as_table_mut().unwrap();
        g.remove("path");
        g.insert("tcp".into(), addr.into());
        std::fs::write(&config, toml::to_string(&doc).unwrap()).unwrap();
    }
    Hil {
        dir,
        config,
        instruments,
    }
}

fn shakerd(hil: &Hil, duration_s: f64) -> Child {
    Command::new(system_tests::shakerd())
        .arg("run")
        .arg("--config")
        .arg(&hil.config)
        .args([
            "--duration",
            &duration_s.to_string(),
            "--json",
            "--name",
            "hil",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn summary(child: Child) -> (std::process::ExitStatus, serde_json::Value, String) {
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let v = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("no JSON summary ({e}); stderr:\n{stderr}"));
    (out.status, v, stderr)
}

fn mcap_file(s: &serde_json::Value) -> PathBuf {
    PathBuf::from(s["recorder"]["files"][0].as_str().expect("a recorded file"))
}

fn nominal_run_holds_gamma_and_fires_the_triggers() {
    let hil = start("nominal");
    let (status, s, stderr) = summary(shakerd(&hil, 7.0));
    assert!(
        status.success(),
        "shakerd failed: {status}\n{stderr}\n{s:#}"
    );
    println!(
        "hil nominal: Γ {:.4} ± {:.3} % (setpoint {}), {} running cycles, dropped {}, DAQ lost {}, latency p50 {:?} p99 {:?} s, host p50 {:?} p99 {:?} s, triggers {}, wall {:.1} s, cpu {:.2} s",
        s["gamma_mean"].as_f64().unwrap(),
        s["gamma_std_percent"].as_f64().unwrap(),
        s["setpoint"],
        s["running_cycles"],
        s["dropped_samples"],
        s["devices"]["daq_lost_samples"],
        s["latency_p50_s"].as_f64(),
        s["latency_p99_s"].as_f64(),
        s["host_latency_p50_s"].as_f64(),
        s["host_latency_p99_s"].as_f64(),
        s["triggers"],
        s["wall_s"].as_f64().unwrap(),
        s["cpu_s"].as_f64().unwrap(),
    );
    let setpoint = s["setpoint"].as_f64().unwrap();
    let mean = s["gamma_mean"].as_f64().unwrap();
    assert!(
        (mean - setpoint).abs() < 0.02 * setpoint,
        "Γ {mean} not held at {setpoint}: {s:#}"
    );
    assert!(s["gamma_std_percent"].as_f64().unwrap() < 2.0, "{s:#}");
    assert!(s["running_cycles"].as_u64().unwrap() > 100, "{s:#}");
    assert_eq!(s["dropped_samples"], 0, "{s:#}");
    assert_eq!(s["devices"]["daq_lost_samples"], 0, "{s:#}");
    assert_eq!(s["devices"]["daq_corrupt_frames"], 0, "{s:#}");
    // The video of configs/hil-pty.toml: pairs every camera.period_s for its duration.
    let cfg = daemon::config::Config::load(&hil.config).unwrap();
    let video = &cfg.protocol.video[0];
    let pulses = 2 * (video.duration_s / cfg.camera.period_s).round() as u64;
    assert_eq!(s["videos"], 1, "{s:#}");
    assert_eq!(s["triggers"], pulses, "{s:#}");
    assert_eq!(s["devices"]["triggers_fired"], pulses, "{s:#}");

    let msgs = util::read_mcap(&mcap_file(&s), false);
    let triggers = util::json(&msgs, "/triggers");
    assert_eq!(triggers.len() as u64, pulses);
    // Pairs δt apart, Δt between pairs, on the device clock.
    let t: Vec<f64> = triggers
        .iter()
        .map(|r| r["acknowledged_s"].as_f64().unwrap())
        .collect();
    for pair in t.chunks(2) {
        assert!(
            (pair[1] - pair[0] - cfg.camera.pair_spacing_s).abs() < 2e-4,
            "{pair:?}"
        );
    }
    for w in t.chunks(2).collect::<Vec<_>>().windows(2) {
        assert!(
            (w[1][0] - w[0][0] - cfg.camera.period_s).abs() < 2e-4,
            "{w:?}"
        );
    }
    let kinds = util::event_kinds(&msgs);
    assert!(kinds.iter().any(|k| k == "duration_reached"), "{kinds:?}");
    assert_eq!(
        kinds[kinds.len().saturating_sub(2)..],
        ["safe", "drive_off"],
        "{kinds:?}"
    );
    assert_eq!(s["ending"], "completed", "{s:#}");
    let _ = std::fs::remove_dir_all(&hil.dir);
}

fn instruments_killed_mid_run_stop_the_daemon_cleanly() {
    let mut hil = start("killed");
    let daemon = shakerd(&hil, 30.0);
    // Kill the instruments once the loop is running (the log, flushed every second, says
    // so), or after 15 s at most.
    assert!(
        wait_for_event(&hil, "running", Duration::from_secs(15)),
        "the loop never ran before the kill"
    );
    hil.instruments.kill().unwrap();
    let _ = hil.instruments.wait();
    let (status, s, stderr) = summary(daemon);
    println!(
        "hil killed: events {}, device time {:.2} s, wall {:.1} s, exit {status}",
        s["events"], s["device_s"], s["wall_s"]
    );
    assert!(
        s["device_s"].as_f64().unwrap() < 25.0,
        "the run went on after the kill: {s:#}"
    );
    let events = util::summary_events(&s);
    let lost = [
        "sensor_lost",
        "sensor_timeout",
        "stream_ended",
        "drive_error",
    ];
    assert!(
        events.iter().any(|e| lost.contains(&e.as_str())),
        "no device-loss event: {events:?}\n{stderr}"
    );
    // The log is a valid, closed MCAP file with the same story.
    let msgs = util::read_mcap(&mcap_file(&s), false);
    let kinds = util::event_kinds(&msgs);
    assert!(
        kinds.iter().any(|e| lost.contains(&e.as_str())),
        "{kinds:?}"
    );
    // The generator died with the instruments: nothing can confirm its output off. The last
    // attempt is logged as failed, and the exit status says the drive's state is unknown.
    let logged = util::json(&msgs, "/events");
    let last = logged.last().unwrap();
    let msg = last["message"].as_str().unwrap_or_default();
    println!("hil killed: last event {}: {msg}", last["kind"]);
    assert_eq!(last["kind"], "drive_off", "{last:#}");
    assert_eq!(last["severity"], "fault", "{last:#}");
    assert!(msg.contains("FAILED"), "{last:#}");
    assert_eq!(s["ending"], "drive_unknown", "{s:#}");
    assert_eq!(status.code(), Some(5), "{status}\n{stderr}");
    let _ = std::fs::remove_dir_all(&hil.dir);
}

fn daq_silent_mid_run_turns_the_generator_off() {
    // Silent 5 s after the instruments start: the loop is running by then (soft start ≈ 3 s).
    let hil = start_with("daq-silent", &[(MUTE_ENV, "5".into())]);
    let (status, s, stderr) = summary(shakerd(&hil, 30.0));
    let events = util::summary_events(&s);
    println!(
        "hil daq silent: events {events:?}, device time {:.2} s",
        s["device_s"]
    );
    assert!(
        events.iter().any(|e| e == "running"),
        "the DAQ went silent before the loop ran: {events:?}\n{stderr}"
    );
    assert!(
        events
            .iter()
            .any(|e| e == "sensor_lost" || e == "sensor_timeout"),
        "DAQ loss not detected: {events:?}\n{stderr}"
    );
    assert!(s["device_s"].as_f64().unwrap() < 10.0, "{s:#}");
    // The drive was ramped down and made safe through the still-reachable generator, and
    // turned off once more at exit, confirmed.
    let msgs = util::read_mcap(&mcap_file(&s), false);
    let logged = util::json(&msgs, "/events");
    let n = logged.len();
    assert_eq!(logged[n - 2]["kind"], "safe", "{:#}", logged[n - 2]);
    assert_eq!(logged[n - 1]["kind"], "drive_off", "{:#}", logged[n - 1]);
    for e in &logged[n - 2..] {
        assert!(
            !e["message"].as_str().unwrap_or_default().contains("FAILED"),
            "{e:#}"
        );
    }
    assert_eq!(s["ending"], "fault", "{s:#}");
    assert_eq!(status.code(), Some(4), "{status}\n{stderr}");
    // …and the generator's last command (besides the error queries) is `OUTP OFF`.
    assert_generator_left_off(&hil);
    let _ = std::fs::remove_dir_all(&hil.dir);
}

/// `[devices.reconnect]` enabled, with short waits (0.25 s, ×2, at most 1 s).
/// The generator's last command (besides error queries) was `OUTP OFF`: what the
/// instrument was left doing.
fn assert_generator_left_off(hil: &Hil) {
    let log = std::fs::read_to_string(hil.dir.join("generator.log")).unwrap();
    let last_cmd = log
        .lines()
        .rev()
        .find(|l| !l.trim().eq_ignore_ascii_case("SYST:ERR?"))
        .unwrap_or_default();
    assert_eq!(
        last_cmd.trim(),
        "OUTP OFF",
        "generator log tail: {log:.200}"
    );
}

fn reconnect_enabled(give_up_after_s: f64) -> impl FnOnce(&mut toml::Table) {
    move |doc: &mut toml::Table| {
        let mut r = toml::Table::new();
        r.insert("enabled".into(), true.into());
        r.insert("initial_backoff_s".into(), 0.25.into());
        r.insert("backoff_factor".into(), 2.0.into());
        r.insert("max_backoff_s".into(), 1.0.into());
        r.insert("give_up_after_s".into(), give_up_after_s.into());
        doc["devices"]
            .as_table_mut()
            .unwrap()
            .insert("reconnect".into(), toml::Value::Table(r));
    }
}

/// Wait until the run's log (flushed every second) records an event of `kind`, for at most
/// `limit`; returns whether it did.
/// Index of the first event `kind` at or after `from` in the logged event kinds.
fn event_after(kinds: &[&str], kind: &str, from: usize) -> usize {
    kinds[from..]
        .iter()
        .position(|x| *x == kind)
        .map(|p| p + from)
        .unwrap_or_else(|| panic!("no {kind} after #{from}: {kinds:?}"))
}

/// Γ/setpoint over the `running` cycles logged in `/control` after `t_s` (the run's
/// recovery from an outage): more than 100 of them, within 2 % of 1 on average.
fn assert_gamma_held_after(control: &[serde_json::Value], t_s: f64, label: &str) {
    let ratio: Vec<f64> = control
        .iter()
        .filter(|c| c["t_s"].as_f64().unwrap() > t_s && c["phase"] == "running")
        .map(|c| c["gamma"].as_f64().unwrap() / c["setpoint"].as_f64().unwrap())
        .collect();
    assert!(
        ratio.len() > 100,
        "{label}: {} running cycles after the recovery",
        ratio.len()
    );
    let mean = ratio.iter().sum::<f64>() / ratio.len() as f64;
    println!(
        "{label}: Γ/setpoint {mean:.4} over {} cycles after the recovery",
        ratio.len()
    );
    assert!(
        (mean - 1.0).abs() < 0.02,
        "{label}: Γ/setpoint {mean} after the recovery"
    );
}

fn wait_for_event(hil: &Hil, kind: &str, limit: Duration) -> bool {
    let runs = hil.dir.join("runs");
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        std::thread::sleep(Duration::from_millis(200));
        let file = std::fs::read_dir(&runs)
            .ok()
            .and_then(|mut d| d.next())
            .and_then(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| std::fs::metadata(p).is_ok_and(|m| m.len() > 4096));
        if let Some(file) = file {
            if util::event_kinds(&util::read_mcap(&file, true))
                .iter()
                .any(|k| k == kind)
            {
                return true;
            }
        }
    }
    false
}

fn daq_unplugged_and_back_is_reconnected_and_the_run_recovers() {
    // Unplugged 6 s after the instruments start (the loop runs by then: soft start ≈ 3 s),
    // for 4 s: the ramp down (≤ 2 s) and two or more failed attempts fit in the outage.
    let (at, outage) = (6.0, 4.0);
    // In the test's directory, which `start_cfg` makes afresh.
    let dir_probe =
        std::env::temp_dir().join(format!("shakerd-hil-{}-reconnect", std::process::id()));
    let outage_log = dir_probe.join("outage.json");
    let hil = start_cfg(
        "reconnect",
        &[
            (UNPLUG_ENV, format!("{at},{outage}")),
            (OUTAGE_LOG_ENV, outage_log.display().to_string()),
        ],
        reconnect_enabled(20.0),
    );
    let (status, s, stderr) = summary(shakerd(&hil, 22.0));
    assert!(
        status.success(),
        "shakerd failed: {status}\n{stderr}\n{s:#}"
    );
    let events = util::summary_events(&s);
    println!(
        "hil reconnect: events {events:?}, outages {}, reconnects {}, outage {:.2} s, \
         running cycles {}, Γ {:.4} ± {:.3} %, dropped {}, DAQ lost {}, device {:.2} s, wall {:.1} s",
        s["outages"],
        s["reconnects"],
        s["outage_s"].as_f64().unwrap(),
        s["running_cycles"],
        s["gamma_mean"].as_f64().unwrap(),
        s["gamma_std_percent"].as_f64().unwrap(),
        s["dropped_samples"],
        s["devices"]["daq_lost_samples"],
        s["device_s"].as_f64().unwrap(),
        s["wall_s"].as_f64().unwrap(),
    );
    assert_eq!(s["outages"], 1, "{s:#}");
    assert_eq!(s["reconnects"], 1, "{s:#}");
    // The outage is one logged gap: no sample counted lost, by the controller or the driver.
    assert_eq!(s["dropped_samples"], 0, "{s:#}");
    assert_eq!(s["devices"]["daq_lost_samples"], 0, "{s:#}");
    assert_eq!(s["devices"]["daq_corrupt_frames"], 0, "{s:#}");

    // The generator was off during the outage and when the DAQ came back.
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&outage_log).unwrap()).unwrap();
    println!("hil reconnect: instruments saw {state}");
    assert_eq!(state["output_on_at_replug"], false, "{state}");
    assert!(
        state["output_off_after_unplug_s"].as_f64().unwrap() < outage,
        "{state}"
    );

    // The story in the file, in order.
    let msgs = util::read_mcap(&mcap_file(&s), false);
    let logged = util::json(&msgs, "/events");
    let kinds: Vec<&str> = logged.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    let pos = |k: &str, from: usize| event_after(&kinds, k, from);
    let first_running = pos("running", 0);
    let lost = pos("sensor_lost", first_running);
    let safe = pos("safe", lost);
    let waiting = pos("reconnecting", safe);
    let failed = pos("reconnect_failed", waiting);
    let back = pos("reconnected", failed);
    let soft = pos("soft_start", back);
    let running = pos("running", soft);
    assert!(
        !kinds[waiting..back]
            .iter()
            .any(|k| *k != "reconnect_failed" && *k != "reconnecting"),
        "{kinds:?}"
    );
    assert!(
        !logged[safe]["message"].as_str().unwrap().contains("FAILED"),
        "{:#}",
        logged[safe]
    );
    let attempts = kinds[waiting..back]
        .iter()
        .filter(|k| **k == "reconnect_failed")
        .count();
    println!(
        "hil reconnect: {attempts} failed attempts; {}",
        logged[back]["message"]
    );
    assert!(attempts >= 1, "{kinds:?}");
    assert_eq!(kinds[kinds.len() - 2..], ["safe", "drive_off"], "{kinds:?}");
    let t_back = logged[back]["t_s"].as_f64().unwrap();
    let t_lost = logged[lost]["t_s"].as_f64().unwrap();
    assert!(t_back - t_lost > 0.5 * outage, "{t_lost} → {t_back}");

    // The samples: contiguous before and after, with one gap at the reconnection, as long
    // as the outage (within the ramp, the backoff and a block), and ordered in time.
    let batches = util::samples(&msgs);
    let mut gaps = Vec::new();
    for w in batches.windows(2) {
        let end = w[0].first_index + w[0].accel.len() as u64;
        assert!(w[1].first_index >= end, "samples out of order at {end}");
        assert_eq!(w[1].lost_before, 0);
        if w[1].first_index != end {
            gaps.push((end, w[1].first_index));
        }
    }
    assert_eq!(gaps.len(), 1, "{gaps:?}");
    let rate = s["sample_rate_hz"].as_f64().unwrap();
    let (g0, g1) = gaps[0];
    let gap_s = (g1 - g0) as f64 / rate;
    println!(
        "hil reconnect: one sample gap of {gap_s:.3} s at t = {:.3} s",
        g0 as f64 / rate
    );
    assert!(
        gap_s > 0.5 * outage && gap_s < outage + 3.0,
        "gap {gap_s} s for a {outage} s outage"
    );

    // Γ held again after the recovery.
    let t_running = logged[running]["t_s"].as_f64().unwrap();
    assert_gamma_held_after(&util::json(&msgs, "/control"), t_running, "hil reconnect");
    let _ = std::fs::remove_dir_all(&hil.dir);
}

fn sigint_while_reconnecting_ends_the_run() {
    // The DAQ never comes back; SIGINT while the daemon waits between attempts.
    let hil = start_cfg(
        "reconnect-sigint",
        &[(UNPLUG_ENV, "6,1000".into())],
        reconnect_enabled(50.0),
    );
    let daemon = shakerd(&hil, 60.0);
    let waiting = wait_for_event(&hil, "reconnect_failed", Duration::from_secs(20));
    let sent = Command::new("kill")
        .args(["-INT", &daemon.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let (status, s, stderr) = summary(daemon);
    assert!(waiting, "no reconnect attempt logged: {s:#}\n{stderr}");
    let events = util::summary_events(&s);
    println!(
        "hil reconnect sigint: events {events:?}, device {:.2} s, wall {:.1} s, exit {status}",
        s["device_s"], s["wall_s"]
    );
    // The DAQ's loss ended the driving; the operator's stop ended the wait for it.
    assert_eq!(status.code(), Some(4), "{status}\n{stderr}");
    assert_eq!(s["ending_fault"], "sensor_lost", "{s:#}");
    assert_eq!(
        events[events.len().saturating_sub(2)..],
        ["stop_requested", "drive_off"],
        "{events:?}"
    );
    assert!(events.iter().any(|e| e == "reconnecting"), "{events:?}");
    assert_eq!(s["reconnects"], 0, "{s:#}");
    // Ended by the signal, long before giving up.
    assert!(
        !events.iter().any(|e| e == "reconnect_gave_up"),
        "{events:?}"
    );
    let msgs = util::read_mcap(&mcap_file(&s), false);
    assert_eq!(util::event_kinds(&msgs), events);
    let _ = std::fs::remove_dir_all(&hil.dir);
}

fn tcp_generator_holds_gamma() {
    let hil = start_with("tcp", &[(SCPI_TCP_ENV, "1".into())]);
    let cfg = daemon::config::Config::load(&hil.config).unwrap();
    let addr = cfg
        .devices
        .unwrap()
        .generator
        .tcp
        .expect("devices.generator.tcp");
    let (status, s, stderr) = summary(shakerd(&hil, 6.0));
    assert!(
        status.success(),
        "shakerd failed: {status}\n{stderr}\n{s:#}"
    );
    println!(
        "hil tcp ({addr}): generator {}, Γ {:.4} ± {:.3} % (setpoint {}), {} running cycles, dropped {}, host latency p50 {:?} p99 {:?} s",
        s["devices"]["generator_identity"],
        s["gamma_mean"].as_f64().unwrap(),
        s["gamma_std_percent"].as_f64().unwrap(),
        s["setpoint"],
        s["running_cycles"],
        s["dropped_samples"],
        s["host_latency_p50_s"].as_f64(),
        s["host_latency_p99_s"].as_f64(),
    );
    assert!(
        s["devices"]["generator_identity"]
            .as_str()
            .unwrap()
            .contains("virtual-33220A"),
        "{s:#}"
    );
    let setpoint = s["setpoint"].as_f64().unwrap();
    let mean = s["gamma_mean"].as_f64().unwrap();
    assert!(
        (mean - setpoint).abs() < 0.02 * setpoint,
        "Γ {mean} not held at {setpoint}: {s:#}"
    );
    assert!(s["running_cycles"].as_u64().unwrap() > 100, "{s:#}");
    assert_eq!(s["dropped_samples"], 0, "{s:#}");
    assert_eq!(s["devices"]["daq_lost_samples"], 0, "{s:#}");
    // The commands went over the socket.
    let log = std::fs::read_to_string(hil.dir.join("generator.log")).unwrap();
    assert!(log.lines().any(|l| l.trim() == "OUTP ON"), "{log:.200}");
    let _ = std::fs::remove_dir_all(&hil.dir);
}

fn daq_that_stays_away_is_given_up_cleanly() {
    // The DAQ never comes back; the daemon gives up 3 s after the loss.
    let give_up_s = 3.0;
    let hil = start_cfg(
        "reconnect-give-up",
        &[(UNPLUG_ENV, "6,1000".into())],
        reconnect_enabled(give_up_s),
    );
    let (status, s, stderr) = summary(shakerd(&hil, 60.0));
    assert_eq!(status.code(), Some(4), "{status}\n{stderr}");
    assert_eq!(s["ending"], "fault", "{s:#}");
    let msgs = util::read_mcap(&mcap_file(&s), false);
    let logged = util::json(&msgs, "/events");
    let kinds: Vec<&str> = logged.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    println!(
        "hil reconnect give-up: events {kinds:?}, device {:.2} s, wall {:.1} s",
        s["device_s"], s["wall_s"]
    );
    let lost = kinds
        .iter()
        .position(|k| *k == "sensor_lost")
        .expect("a loss");
    let tail: Vec<&str> = kinds[lost..]
        .iter()
        .copied()
        .filter(|k| *k != "reconnect_failed")
        .collect();
    assert_eq!(
        tail,
        [
            "sensor_lost",
            "safe",
            "reconnecting",
            "reconnect_gave_up",
            "drive_off"
        ],
        "{kinds:?}"
    );
    let attempts = kinds.iter().filter(|k| **k == "reconnect_failed").count();
    // 0.25, 0.5, 1, 1, … s apart: a few attempts fit in the give-up time.
    assert!(attempts >= 2, "{kinds:?}");
    let last = &logged[logged.len() - 2];
    let (t_lost, t_end) = (
        logged[lost]["t_s"].as_f64().unwrap(),
        last["t_s"].as_f64().unwrap(),
    );
    // Given up when the next attempt would have come after the limit: within one backoff.
    assert!(
        t_end - t_lost <= give_up_s + 0.5 && t_end - t_lost >= give_up_s - 1.5,
        "gave up {:.3} s after the loss",
        t_end - t_lost
    );
    assert!(logged[lost + 1]["message"]
        .as_str()
        .unwrap()
        .contains("safe"));
    assert_eq!(s["outages"], 1, "{s:#}");
    assert_eq!(s["reconnects"], 0, "{s:#}");
    assert_eq!(s["dropped_samples"], 0, "{s:#}");
    let _ = std::fs::remove_dir_all(&hil.dir);
}

/// The control path's latency with a generator that answers every command late (default
/// 40 ms, or `SHAKERD_HIL_GENERATOR_DELAY_MS`; an RS-232 instrument at 9600 baud takes
/// ≈ 15 ms per line each way): prints the summary's figures as JSON.
/// `cargo test -p system-tests --test hil -- measure_slow_generator`.
fn measure_slow_generator() {
    let delay_ms: f64 = std::env::var(GEN_DELAY_ENV)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40.0);
    let hil = start_with("slow-generator", &[(GEN_DELAY_ENV, delay_ms.to_string())]);
    let (status, s, _) = summary(shakerd(&hil, 10.0));
    let pick = |k: &str| s[k].clone();
    println!(
        "{}",
        serde_json::json!({
            "generator_reply_delay_ms": delay_ms,
            "exit": status.code(),
            "host_latency_p50_s": pick("host_latency_p50_s"),
            "host_latency_p99_s": pick("host_latency_p99_s"),
            "latency_p50_s": pick("latency_p50_s"),
            "latency_p99_s": pick("latency_p99_s"),
            "gamma_mean": pick("gamma_mean"),
            "gamma_std_percent": pick("gamma_std_percent"),
            "running_cycles": pick("running_cycles"),
            "pid_updates": pick("pid_updates"),
            "dropped_samples": pick("dropped_samples"),
            "events": pick("events"),
            "devices": pick("devices"),
        })
    );
    let _ = std::fs::remove_dir_all(&hil.dir);
}

fn generator_link_cut_and_back_is_reconnected() {
    // The generator's link is cut 6 s after the start for 3 s; the instrument keeps driving
    // the shaker meanwhile, the DAQ keeps streaming.
    let outage = 3.0;
    let dir =
        std::env::temp_dir().join(format!("shakerd-hil-{}-gen-reconnect", std::process::id()));
    let outage_log = dir.join("outage.json");
    let hil = start_cfg(
        "gen-reconnect",
        &[
            (UNPLUG_GEN_ENV, format!("6,{outage}")),
            (OUTAGE_LOG_ENV, outage_log.display().to_string()),
        ],
        reconnect_enabled(20.0),
    );
    let (status, s, stderr) = summary(shakerd(&hil, 18.0));
    assert!(
        status.success(),
        "shakerd failed: {status}\n{stderr}\n{s:#}"
    );
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&outage_log).unwrap()).unwrap();
    let msgs = util::read_mcap(&mcap_file(&s), false);
    let logged = util::json(&msgs, "/events");
    let kinds: Vec<&str> = logged.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    println!(
        "hil generator reconnect: events {kinds:?}, outages {}, reconnects {}, dropped {}, instruments saw {state}",
        s["outages"], s["reconnects"], s["dropped_samples"]
    );
    let pos = |k: &str, from: usize| event_after(&kinds, k, from);
    let running = pos("running", 0);
    let lost = pos("drive_error", running);
    let waiting = pos("reconnecting", lost);
    assert_eq!(waiting, lost + 1, "{kinds:?}");
    let back = pos("reconnected", waiting);
    assert!(
        kinds[waiting + 1..back]
            .iter()
            .all(|k| *k == "reconnect_failed")
            && back > waiting + 1,
        "{kinds:?}"
    );
    let soft = pos("soft_start", back);
    let again = pos("running", soft);
    assert_eq!(kinds[kinds.len() - 2..], ["safe", "drive_off"], "{kinds:?}");
    println!("hil generator reconnect: {}", logged[back]["message"]);
    assert_eq!(s["outages"], 1, "{s:#}");
    assert_eq!(s["reconnects"], 1, "{s:#}");
    // The DAQ never stopped: every sample is there, none lost.
    assert_eq!(s["dropped_samples"], 0, "{s:#}");
    assert_eq!(s["devices"]["daq_lost_samples"], 0, "{s:#}");
    let batches = util::samples(&msgs);
    for w in batches.windows(2) {
        assert_eq!(w[1].first_index, w[0].first_index + w[0].accel.len() as u64);
    }
    // The instrument was driving when its link was cut and still was when it came back (the
    // daemon could not reach it); the set-up after the reconnection reset it and switched
    // the output off before the soft start drove it again.
    assert_eq!(state["gen_output_on_at_unplug"], true, "{state}");
    assert_eq!(state["gen_output_on_at_replug"], true, "{state}");
    let log = std::fs::read_to_string(hil.dir.join("generator.log")).unwrap();
    let lines: Vec<&str> = log.lines().map(str::trim).collect();
    let resets: Vec<usize> = (0..lines.len()).filter(|&i| lines[i] == "*RST").collect();
    assert_eq!(
        resets.len(),
        2,
        "one set-up at the start, one after the reconnection"
    );
    let after = &lines[resets[1]..];
    let off = after
        .iter()
        .position(|l| *l == "OUTP OFF")
        .expect("OUTP OFF");
    let on = after.iter().position(|l| *l == "OUTP ON").expect("OUTP ON");
    assert!(off < on, "{after:?}");
    // The cycles during the outage are logged, in the `reconnecting` phase.
    let control = util::json(&msgs, "/control");
    let (t_lost, t_back, t_again) = (
        logged[lost]["t_s"].as_f64().unwrap(),
        logged[back]["t_s"].as_f64().unwrap(),
        logged[again]["t_s"].as_f64().unwrap(),
    );
    let during = control
        .iter()
        .filter(|c| c["phase"] == "reconnecting")
        .count();
    assert!(
        during as f64 > 0.5 * (t_back - t_lost) * 70.0,
        "{during} cycles logged in {:.2} s of outage",
        t_back - t_lost
    );
    // Γ held again after the recovery.
    assert_gamma_held_after(&control, t_again, "hil generator reconnect");
    let _ = std::fs::remove_dir_all(&hil.dir);
}

/// A `shakerd serve` in the background, killed if the test fails before it is stopped.
struct ServeDaemon(Option<Child>);

impl Drop for ServeDaemon {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// `shakerd serve` against the instruments: three runs queued at once, run one after the
/// other; the instruments' own record of the generator (not the daemon's) shows its output
/// off between the runs and on during each; SIGTERM ends the idle service with status 0.
fn serve_queue_keeps_the_generator_off_between_runs() {
    let t_test = Instant::now();
    // In the test's directory, which `start_with` makes afresh.
    let dir = std::env::temp_dir().join(format!("shakerd-hil-{}-serve-queue", std::process::id()));
    let truth_log = dir.join("output.log");
    let hil = start_with(
        "serve-queue",
        &[(OUTPUT_LOG_ENV, truth_log.display().to_string())],
    );
    let sock = hil.dir.join("s.sock");
    let serve_log = hil.dir.join("serve.log");
    let mut daemon = ServeDaemon(Some(
        Command::new(system_tests::shakerd())
            .arg("serve")
            .arg("--config")
            .arg(&hil.config)
            .arg("--socket")
            .arg(&sock)
            .arg("--out")
            .arg(hil.dir.join("runs"))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&serve_log).unwrap())
            .spawn()
            .unwrap(),
    ));
    let stderr = || std::fs::read_to_string(&serve_log).unwrap_or_default();
    let ask = |req: serde_json::Value| {
        let req: daemon::api::Request = serde_json::from_value(req).unwrap();
        daemon::api::client(&sock, &req)
    };
    // The instrument process serves for 60 s: everything below fits well within it.
    let deadline = t_test + Duration::from_secs(50);
    while ask(serde_json::json!({"cmd": "status"})).is_err() {
        if let Some(st) = daemon.0.as_mut().unwrap().try_wait().unwrap() {
            panic!("shakerd serve exited: {st}\n{}", stderr());
        }
        assert!(
            Instant::now() < deadline,
            "the socket never answered\n{}",
            stderr()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let st = ask(serde_json::json!({"cmd": "status"})).unwrap();
    assert_eq!(st["service"]["state"], "idle", "{st:#}");
    let names = ["a", "b", "c"];
    for (i, name) in names.iter().enumerate() {
        let protocol = format!("name = \"{name}\"\nduration_s = 4\n");
        let r = ask(serde_json::json!({"cmd": "queue", "protocol": protocol})).unwrap();
        assert_eq!(r["ok"], true, "{r}");
        assert_eq!(r["id"], i as u64 + 1, "{r}");
    }
    let list = loop {
        let l = ask(serde_json::json!({"cmd": "list"})).unwrap();
        if l["finished"].as_array().is_some_and(|f| f.len() == 3) {
            break l;
        }
        if let Some(st) = daemon.0.as_mut().unwrap().try_wait().unwrap() {
            panic!("shakerd serve exited: {st}\n{l:#}\n{}", stderr());
        }
        assert!(
            Instant::now() < deadline,
            "three runs not finished in time: {l:#}\n{}",
            stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let t_runs = t_test.elapsed();

    // SIGTERM to the idle service: exit 0.
    let mut child = daemon.0.take().unwrap();
    let sent = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if Instant::now() > deadline + Duration::from_secs(5) {
            let _ = child.kill();
            panic!("shakerd serve still up after SIGTERM\n{}", stderr());
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(status.code(), Some(0), "{status}\n{}", stderr());
    // The instruments go on recording the generator: wait until their record covers 0.2 s
    // after the service's exit, so that "off after the last run" is checked over a stretch
    // (the instruments' own record, not a count of samples that depends on timing).
    let exited = daemon::serve::service::unix_now();
    let last_logged = || {
        std::fs::read_to_string(&truth_log).ok().and_then(|t| {
            t.lines()
                .last()?
                .split_whitespace()
                .next()?
                .parse::<f64>()
                .ok()
        })
    };
    let wait_from = Instant::now();
    while last_logged().is_none_or(|t| t < exited + 0.2) {
        assert!(
            wait_from.elapsed() < Duration::from_secs(10),
            "the instruments' record stopped before the service's exit + 0.2 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }

    // Each run completed, with one MCAP file the crate's reader decodes to the end.
    let runs = list["finished"].as_array().unwrap();
    let mut spans = Vec::new();
    for (i, run) in runs.iter().enumerate() {
        assert_eq!(run["id"], i as u64 + 1, "{run:#}");
        assert_eq!(run["name"], format!("{}-{}", names[i], i + 1), "{run:#}");
        assert_eq!(run["ending"], "completed", "{run:#}");
        let files = run["files"].as_array().unwrap();
        assert_eq!(files.len(), 1, "{run:#}");
        let file = PathBuf::from(files[0].as_str().unwrap());
        assert!(file.starts_with(hil.dir.join("runs")), "{}", file.display());
        let msgs = util::read_mcap(&file, false);
        assert!(!util::json(&msgs, "/control").is_empty(), "{run:#}");
        let kinds = util::event_kinds(&msgs);
        assert_eq!(
            kinds.last().map(String::as_str),
            Some("drive_off"),
            "{kinds:?}"
        );
        spans.push((
            run["started_unix_s"].as_f64().unwrap(),
            run["ended_unix_s"].as_f64().unwrap(),
        ));
    }

    // The instruments' truth: `<unix s> <on> <amplitude V>`.
    let truth: Vec<(f64, bool, f64)> = std::fs::read_to_string(&truth_log)
        .unwrap()
        .lines()
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            let t = w.next()?.parse().ok()?;
            let on = w.next()? == "1";
            let v = w.next()?.parse().ok()?;
            Some((t, on, v))
        })
        .collect();
    let within = |a: f64, b: f64| truth.iter().filter(move |(t, _, _)| *t >= a && *t <= b);
    // Covered: the truth starts before the first run and goes on after the last.
    assert!(
        truth.first().unwrap().0 < spans[0].0 && truth.last().unwrap().0 > spans[2].1,
        "the truth does not cover the runs"
    );
    // On during each run, for most of it, driving the plant.
    let mut on_spans = Vec::new();
    for (i, &(t0, t1)) in spans.iter().enumerate() {
        let samples: Vec<_> = within(t0, t1).collect();
        let on = samples.iter().filter(|(_, on, _)| *on).count();
        let driven = samples.iter().filter(|(_, on, v)| *on && *v > 0.0).count();
        let frac = on as f64 / samples.len() as f64;
        let first_on = samples.iter().find(|(_, on, _)| *on).map(|s| s.0);
        let last_on = samples.iter().rev().find(|(_, on, _)| *on).map(|s| s.0);
        let (Some(first_on), Some(last_on)) = (first_on, last_on) else {
            panic!("run {}: the generator's output never on", names[i]);
        };
        println!(
            "hil serve: run {} {:.3} s long: {} truth samples, {:.1} % on ({driven} driving the \
             plant), on from +{:.3} s after its start to {:.3} s before its end",
            names[i],
            t1 - t0,
            samples.len(),
            100.0 * frac,
            first_on - t0,
            t1 - last_on,
        );
        assert!(
            frac > 0.5,
            "run {}: on {:.1} % of it",
            names[i],
            100.0 * frac
        );
        assert!(
            driven * 2 > on,
            "run {}: {driven} of {on} on samples drive",
            names[i]
        );
        on_spans.push((first_on, last_on));
    }
    // Never on outside the runs: before the first, between them, after the last (and after
    // the service's exit). No margin is needed: a sample reads the state the instrument had
    // before it, so an `on` sample comes after the `OUTP ON` the daemon sent in its run, and
    // before the `OUTP OFF` whose confirmation precedes the run's end.
    let stray: Vec<_> = truth
        .iter()
        .filter(|(t, on, _)| *on && !spans.iter().any(|&(t0, t1)| *t > t0 && *t < t1))
        .collect();
    assert!(stray.is_empty(), "output on outside the runs: {stray:?}");
    let idle_after: Vec<_> = within(spans[2].1, f64::INFINITY).collect();
    assert!(
        idle_after.len() > 3 && idle_after.iter().all(|(_, on, v)| !*on && *v == 0.0),
        "after the last run: {idle_after:?}"
    );
    // The service's gap between two runs (a run's end to the next one's start) is short: the
    // next run is taken at once. The drive is off over it, and more: from the output off at
    // the end of a run's soft stop to the next run's soft start, a stretch of several
    // samples, the plant undriven once the last half period has gone out (the amplitude
    // changes at a zero crossing: ≤ 7 ms at 70 Hz).
    for i in 0..2 {
        let (gap_a, gap_b) = (spans[i].1, spans[i + 1].0);
        assert!(gap_b >= gap_a, "runs overlap: {spans:?}");
        let (off_a, off_b) = (on_spans[i].1, on_spans[i + 1].0);
        let off: Vec<_> = truth
            .iter()
            .filter(|(t, _, _)| *t > off_a && *t < off_b)
            .collect();
        assert!(
            off.len() >= 3 && off_b - off_a > 0.03,
            "runs {} and {}: off for {:.3} s only ({} samples)",
            names[i],
            names[i + 1],
            off_b - off_a,
            off.len()
        );
        let undriven = off
            .iter()
            .filter(|(t, _, _)| *t > off_a + 0.02)
            .all(|(_, _, v)| *v == 0.0);
        assert!(undriven, "plant driven between runs: {off:?}");
        println!(
            "hil serve: gap {}→{} {:.1} ms; output off from {:.3} s before the end of {} to \
             {:.3} s after the start of {} ({:.3} s, {} truth samples, all off)",
            names[i],
            names[i + 1],
            1e3 * (gap_b - gap_a),
            gap_a - off_a,
            names[i],
            off_b - gap_b,
            names[i + 1],
            off_b - off_a,
            off.len(),
        );
    }
    println!(
        "hil serve: three runs in {:.1} s, {} truth samples, shakerd serve {status}, test {:.1} s",
        t_runs.as_secs_f64(),
        truth.len(),
        t_test.elapsed().as_secs_f64()
    );
    let _ = std::fs::remove_dir_all(&hil.dir);
}

/// The plant's true Γ of the drive periods that ended within `[t0, t1)` (unix time, s),
/// from the instrument process's truth log.
fn truth_between(truth: &[(f64, u64, f64)], t0: f64, t1: f64) -> Vec<f64> {
    truth
        .iter()
        .filter(|(t, _, _)| *t >= t0 && *t < t1)
        .map(|&(_, _, g)| g)
        .collect()
}

/// The mean period, in s, of `x` (one value per drive period of 1/70 s) from its upward
/// crossings of its mean with hysteresis `h`; `None` with fewer than two crossings.
fn mean_period_by_crossings(x: &[f64], h: f64) -> Option<f64> {
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    let (mut below, mut ups) = (false, Vec::new());
    for (i, &v) in x.iter().enumerate() {
        if v < mean - h {
            below = true;
        } else if below && v > mean + h {
            ups.push(i);
            below = false;
        }
    }
    match ups[..] {
        [first, .., last] => Some((last - first) as f64 / (ups.len() - 1) as f64 / 70.0),
        _ => None,
    }
}

/// The plant's true Γ over run-time stretches of the log `file` (from the instruments'
/// truth log): the drive periods' Γ, how many fall in the first stretch, their mean, their
/// standard deviation and the largest relative error to `setpoint`.
fn plant_gamma_held(
    truth_log: &Path,
    file: &Path,
    setpoint: f64,
    stretches: [(f64, f64); 2],
) -> (Vec<f64>, usize, f64, f64, f64) {
    let zero_s = util::run_metadata(file)["log_time_zero_ns"]
        .parse::<f64>()
        .unwrap()
        / 1e9;
    let truth = read_truth(truth_log);
    let [(a0, a1), (b0, b1)] = stretches;
    let mut held = truth_between(&truth, zero_s + a0, zero_s + a1);
    let before = held.len();
    held.extend(truth_between(&truth, zero_s + b0, zero_s + b1));
    let n = held.len() as f64;
    let mean = held.iter().sum::<f64>() / n;
    let std = (held.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / n).sqrt();
    let worst = held
        .iter()
        .map(|g| (g / setpoint - 1.0).abs())
        .fold(0.0, f64::max);
    (held, before, mean, std, worst)
}

/// The instruments' truth log: (unix time, drive period, true Γ) per period.
fn read_truth(truth_log: &Path) -> Vec<(f64, u64, f64)> {
    std::fs::read_to_string(truth_log)
        .unwrap()
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (
                f[0].parse().unwrap(),
                f[1].parse().unwrap(),
                f[2].parse().unwrap(),
            )
        })
        .collect()
}

fn tune_finds_the_shakers_limit_cycle_through_the_instruments() {
    // `shakerd tune` on the rig config: the relay's drive goes to the SCPI generator, Γ comes
    // back from the DAQ. What the shaker did is the instruments' truth log.
    let dir_probe = std::env::temp_dir().join(format!("shakerd-hil-{}-tune", std::process::id()));
    let truth_log = dir_probe.join("truth.log");
    let hil = start_with("tune", &[(TRUTH_LOG_ENV, truth_log.display().to_string())]);
    let out = Command::new(system_tests::shakerd())
        .arg("tune")
        .arg("--config")
        .arg(&hil.config)
        .arg("--json")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "shakerd tune failed: {}\n{stderr}",
        out.status
    );
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let c = &r["relay"]["cycle"];
    let (tu, ku) = (
        c["period_s"].as_f64().unwrap(),
        c["ultimate_gain_v"].as_f64().unwrap(),
    );
    println!(
        "hil tune: relay {:.4} ± {:.4} V, {} periods, Tu {tu:.4} ± {:.4} s, Γ ± {:.4}, Ku {ku:.3} V, phase {:.0}°, proposed kp {} ti_s {}",
        r["relay"]["bias_v"].as_f64().unwrap(),
        r["relay"]["amplitude_v"].as_f64().unwrap(),
        c["periods"],
        c["period_sd_s"].as_f64().unwrap(),
        c["amplitude"].as_f64().unwrap(),
        c["phase_deg"].as_f64().unwrap(),
        r["proposed"]["kp"],
        r["proposed"]["ti_s"],
    );
    assert!(c["periods"].as_u64().unwrap() >= 20, "{r:#}");
    // The shaker's true Γ oscillated at the period the daemon measured from the DAQ.
    let file = PathBuf::from(r["relay_log"][0].as_str().unwrap());
    let zero_s = util::run_metadata(&file)["log_time_zero_ns"]
        .parse::<f64>()
        .unwrap()
        / 1e9;
    let w = &r["relay"]["relay_window_s"];
    let (t0, t1) = (w[0].as_f64().unwrap(), w[1].as_f64().unwrap());
    let g = truth_between(&read_truth(&truth_log), zero_s + t0 + 0.2, zero_s + t1);
    // Over ptys the relay's periods are whole drive cycles that vary (5–7 here), so the
    // plant's period is its mean from its own crossings, not one spectral bin of a ~2 s window.
    let (rms, _) = util::band_near(&g, tu);
    let period_s = mean_period_by_crossings(&g, 0.25 * rms)
        .unwrap_or_else(|| panic!("the shaker's Γ did not oscillate (rms {rms} near Tu)"));
    println!("hil tune: the shaker's Γ: mean period {period_s:.4} s, rms {rms:.4} near Tu");
    assert!(
        (period_s / tu - 1.0).abs() < 0.1,
        "the shaker's Γ oscillated with mean period {period_s} s (rms {rms}), the relay reported {tu} s"
    );
    // And the run left the generator off.
    assert_generator_left_off(&hil);
    let _ = std::fs::remove_dir_all(&hil.dir);
}

fn lockin_holds_gamma_records_every_reading_and_survives_an_unplug() {
    // The lock-in unplugged 7 s after the instruments start (the loop runs by then: soft
    // start ≈ 3 s), for 2 s; the run lasts 17 s of device time, so it runs again for ≈ 4 s
    // after the recovery.
    let (at, outage) = (7.0, 2.0);
    let dir_probe = std::env::temp_dir().join(format!("shakerd-hil-{}-lockin", std::process::id()));
    let state_log = dir_probe.join("outage.json");
    let truth_log = dir_probe.join("truth.log");
    let hil = start_from(
        HIL_LOCKIN,
        "lockin",
        &[
            (UNPLUG_LOCKIN_ENV, format!("{at},{outage}")),
            (OUTAGE_LOG_ENV, state_log.display().to_string()),
            (TRUTH_LOG_ENV, truth_log.display().to_string()),
        ],
        reconnect_enabled(20.0),
    );
    let (status, s, stderr) = summary(shakerd(&hil, 17.0));
    assert!(
        status.success(),
        "shakerd failed: {status}\n{stderr}\n{s:#}"
    );
    let d = &s["devices"];
    assert_eq!(d["gamma_source"], "lockin", "{s:#}");
    assert_eq!(s["outages"], 1, "{s:#}");
    assert_eq!(s["reconnects"], 1, "{s:#}");
    assert_eq!(s["dropped_samples"], 0, "{s:#}");
    assert_eq!(s["dropped_records"], 0, "{s:#}");
    assert_eq!(d["lockin_missed_readings"], 0, "{s:#}");
    assert_eq!(s["ending"], "completed", "{s:#}");

    // The generator was off during the outage and still off when the lock-in came back.
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&state_log).unwrap()).unwrap();
    assert_eq!(state["output_on_at_lockin_replug"], false, "{state}");
    assert!(
        state["lockin_output_off_s"].as_f64().unwrap() < outage,
        "{state}"
    );

    // The story in the file, in order.
    let file = mcap_file(&s);
    let msgs = util::read_mcap(&file, false);
    let logged = util::json(&msgs, "/events");
    let kinds: Vec<&str> = logged.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    let pos = |k: &str, from: usize| event_after(&kinds, k, from);
    let first_soft = pos("soft_start", 0);
    let first_running = pos("running", first_soft);
    let lost = pos("sensor_lost", first_running);
    let safe = pos("safe", lost);
    let waiting = pos("reconnecting", safe);
    let back = pos("reconnected", waiting);
    let soft = pos("soft_start", back);
    let running = pos("running", soft);
    let end = pos("duration_reached", running);
    assert!(
        !logged[lost]["message"].as_str().unwrap().is_empty()
            && !logged[safe]["message"].as_str().unwrap().contains("FAILED"),
        "{:#}",
        logged[safe]
    );
    assert_eq!(kinds[kinds.len() - 2..], ["safe", "drive_off"], "{kinds:?}");
    let t = |i: usize| logged[i]["t_s"].as_f64().unwrap();

    // Every reading recorded: consecutive reading numbers within each connection, one jump
    // at the reconnection, none missed; each reading's outcome accounted for, one `/control`
    // row per reading used, unlocked readings only while the loop waits for the reference.
    let readings = util::json(&msgs, "/lockin");
    assert_eq!(
        Some(readings.len() as u64),
        s["recorder"]["messages"]["/lockin"].as_u64(),
        "{s:#}"
    );
    let mut jumps = Vec::new();
    for w in readings.windows(2) {
        let (i0, i1) = (
            w[0]["index"].as_u64().unwrap(),
            w[1]["index"].as_u64().unwrap(),
        );
        assert!(i1 > i0, "readings out of order: {} then {}", w[0], w[1]);
        if i1 != i0 + 1 {
            jumps.push((w[0]["t_s"].as_f64().unwrap(), w[1]["t_s"].as_f64().unwrap()));
        }
    }
    assert!(readings.iter().all(|r| r["lost_before"] == 0));
    assert_eq!(jumps.len(), 1, "{jumps:?}");
    assert!(
        jumps[0].0 <= t(lost) && jumps[0].1 >= t(back) - 1e-9,
        "the jump {jumps:?} is not the outage {} → {}",
        t(lost),
        t(back)
    );
    let outcome = |o: &str| readings.iter().filter(|r| r["outcome"] == o).count();
    let used = outcome("used");
    let unlocked = outcome("unlocked");
    assert_eq!(used + unlocked, readings.len(), "{s:#}");
    assert_eq!(used, util::json(&msgs, "/control").len());
    for r in readings.iter().filter(|r| r["outcome"] == "unlocked") {
        let tr = r["t_s"].as_f64().unwrap();
        assert!(
            tr <= t(first_soft) || (tr >= t(back) - 1e-9 && tr <= t(soft)),
            "an unlocked reading at {tr} s while the loop was locked: {r}"
        );
    }

    // Γ held, as the plant's truth has it: every drive period of the two running stretches
    // (after 0.5 s of settling each) within 1 % of the setpoint.
    let setpoint = s["setpoint"].as_f64().unwrap();
    let (held, before, mean, std, worst) = plant_gamma_held(
        &truth_log,
        &file,
        setpoint,
        [
            (t(first_running) + 0.5, t(lost)),
            (t(running) + 0.5, t(end)),
        ],
    );
    println!(
        "hil lockin: plant Γ {mean:.4} ± {:.3} % (setpoint {setpoint}), worst {:.3} % over {} \
         periods ({before} before the unplug); controller Γ {:.4} ± {:.3} %; {} readings \
         ({used} used, {unlocked} unlocked), {} lock-in faults, outage {:.2} s, latency p50 \
         {:?} p99 {:?} s, wall {:.1} s",
        100.0 * std / setpoint,
        100.0 * worst,
        held.len(),
        s["gamma_mean"].as_f64().unwrap(),
        s["gamma_std_percent"].as_f64().unwrap(),
        readings.len(),
        d["lockin_faults"],
        s["outage_s"].as_f64().unwrap(),
        s["latency_p50_s"].as_f64(),
        s["latency_p99_s"].as_f64(),
        s["wall_s"].as_f64().unwrap(),
    );
    assert!(
        before > 100 && held.len() - before > 100,
        "{before} / {}",
        held.len()
    );
    assert!(
        worst < 0.01,
        "the plant's Γ left ±1 % of {setpoint}: {:.3} %",
        100.0 * worst
    );
    let _ = std::fs::remove_dir_all(&hil.dir);
}

/// Two free loopback ports for the virtual T7 (bound, read and released: the instrument
/// process binds them next).
fn free_ports() -> (String, String) {
    let a = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let b = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    (
        a.local_addr().unwrap().to_string(),
        b.local_addr().unwrap().to_string(),
    )
}

fn t7_holds_gamma_loses_no_scan_and_survives_an_unplug() {
    // The T7 unplugged 7 s after the instruments start (the loop runs by then: soft start
    // ≈ 3 s), for 2 s; the run lasts 16 s of device time, so it runs again for ≈ 3 s after
    // the recovery.
    let (at, outage) = (7.0, 2.0);
    let dir_probe = std::env::temp_dir().join(format!("shakerd-hil-{}-t7", std::process::id()));
    let state_log = dir_probe.join("outage.json");
    let truth_log = dir_probe.join("truth.log");
    let edges_log = dir_probe.join("edges.json");
    let (command, stream) = free_ports();
    let hil = start_from(
        HIL_T7,
        "t7",
        &[
            (UNPLUG_T7_ENV, format!("{at},{outage}")),
            (OUTAGE_LOG_ENV, state_log.display().to_string()),
            (TRUTH_LOG_ENV, truth_log.display().to_string()),
            (T7_EDGES_ENV, edges_log.display().to_string()),
        ],
        |doc| {
            reconnect_enabled(20.0)(doc);
            let t = doc["devices"]["t7"].as_table_mut().unwrap();
            t.insert("command_addr".into(), command.into());
            t.insert("stream_addr".into(), stream.into());
        },
    );
    let (status, s, stderr) = summary(shakerd(&hil, 16.0));
    assert!(
        status.success(),
        "shakerd failed: {status}\n{stderr}\n{s:#}"
    );
    let d = &s["devices"];
    let t7 = &d["t7"];
    assert_eq!(d["gamma_source"], "t7", "{s:#}");
    assert_eq!(s["ending"], "completed", "{s:#}");
    assert_eq!(s["outages"], 1, "{s:#}");
    assert_eq!(s["reconnects"], 1, "{s:#}");
    // Nothing lost: by the controller, by the driver, by the device.
    assert_eq!(s["dropped_samples"], 0, "{s:#}");
    assert_eq!(s["dropped_records"], 0, "{s:#}");
    assert_eq!(t7["connections"], 2, "{s:#}");
    for key in [
        "lost_scans",
        "lost_packets",
        "stale_packets",
        "corrupt_packets",
        "skipped_bytes",
        "auto_recover_packets",
        "skipped_scans",
        "unknown_losses",
        "unknown_status_packets",
    ] {
        assert_eq!(t7[key], 0, "{key}: {s:#}");
    }
    let rate = s["sample_rate_hz"].as_f64().unwrap();
    assert_eq!(t7["scan_rate_hz"].as_f64().unwrap(), rate, "{s:#}");
    // 10240 Hz requested, on the device's 100 ns clock: 977 ticks a scan.
    assert!((rate - 1e7 / 977.0).abs() < 1e-2, "scan rate {rate}");

    // The generator was off during the outage and still off when the T7 came back; the
    // twins skipped no scan and dropped no packet.
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&state_log).unwrap()).unwrap();
    assert_eq!(state["output_on_at_t7_replug"], false, "{state}");
    assert!(
        state["t7_output_off_s"].as_f64().unwrap() < outage,
        "{state}"
    );
    for key in ["t7_scans_skipped", "t7_dropped_packets"] {
        assert!(state.get(key).is_none(), "{key}: {state}");
    }

    // The story in the file, in order.
    let file = mcap_file(&s);
    let msgs = util::read_mcap(&file, false);
    let logged = util::json(&msgs, "/events");
    let kinds: Vec<&str> = logged.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    let pos = |k: &str, from: usize| event_after(&kinds, k, from);
    let first_running = pos("running", 0);
    let lost = pos("sensor_lost", first_running);
    let safe = pos("safe", lost);
    let waiting = pos("reconnecting", safe);
    let back = pos("reconnected", waiting);
    let soft = pos("soft_start", back);
    let running = pos("running", soft);
    let end = pos("duration_reached", running);
    assert!(!kinds.contains(&"samples_lost"), "{kinds:?}");
    assert_eq!(kinds[kinds.len() - 2..], ["safe", "drive_off"], "{kinds:?}");
    let t = |i: usize| logged[i]["t_s"].as_f64().unwrap();

    // Every scan recorded: contiguous batches within each connection, one gap at the
    // reconnection, none lost; as many frames as the driver delivered.
    let batches = util::samples(&msgs);
    let mut gaps = Vec::new();
    for w in batches.windows(2) {
        let end = w[0].first_index + w[0].accel.len() as u64;
        assert!(w[1].first_index >= end, "samples out of order at {end}");
        if w[1].first_index != end {
            gaps.push((end, w[1].first_index));
        }
    }
    assert!(batches.iter().all(|b| b.lost_before == 0));
    assert!(batches.iter().all(|b| (b.dt_s - 1.0 / rate).abs() < 1e-12));
    assert_eq!(gaps.len(), 1, "{gaps:?}");
    let recorded: u64 = batches.iter().map(|b| b.accel.len() as u64).sum();
    let scans = t7["scans"].as_u64().unwrap();
    println!("hil t7: {recorded} frames recorded of {scans} scans delivered, gap {gaps:?}");
    assert!(recorded <= scans, "{recorded} recorded > {scans} delivered");
    // The driver may hand over one packet per connection that the control loop no longer
    // takes (the batch in flight at the loss, or at the end).
    // Three samples a scan: the two inputs and the trigger line.
    let per_packet = t7["samples_per_packet"].as_u64().unwrap() / 3;
    assert!(
        scans - recorded <= per_packet * t7["connections"].as_u64().unwrap(),
        "{recorded} recorded of {scans} delivered"
    );

    // Γ held, as the plant's truth has it: every drive period of the two running stretches
    // (after 0.5 s of settling each) within 1 % of the setpoint.
    let setpoint = s["setpoint"].as_f64().unwrap();
    let (held, before, mean, std, worst) = plant_gamma_held(
        &truth_log,
        &file,
        setpoint,
        [
            (t(first_running) + 0.5, t(lost)),
            (t(running) + 0.5, t(end)),
        ],
    );
    println!(
        "hil t7: plant Γ {mean:.4} ± {:.3} % (setpoint {setpoint}), worst {:.3} % over {} \
         periods ({before} before the unplug); controller Γ {:.4} ± {:.3} %; {} scans at \
         {rate:.3} Hz, {} packets, max backlog {} B, outage {:.2} s, latency p50 {:?} p99 \
         {:?} s, wall {:.1} s",
        100.0 * std / setpoint,
        100.0 * worst,
        held.len(),
        s["gamma_mean"].as_f64().unwrap(),
        s["gamma_std_percent"].as_f64().unwrap(),
        scans,
        t7["packets"],
        t7["max_backlog_bytes"],
        s["outage_s"].as_f64().unwrap(),
        s["latency_p50_s"].as_f64(),
        s["latency_p99_s"].as_f64(),
        s["wall_s"].as_f64().unwrap(),
    );
    assert!(
        before > 100 && held.len() - before > 100,
        "{before} / {}",
        held.len()
    );
    assert!(
        worst < 0.01,
        "the plant's Γ left ±1 % of {setpoint}: {:.3} %",
        100.0 * worst
    );
    assert!(s["wall_s"].as_f64().unwrap() < 30.0, "{s:#}");

    // The video, fired by the T7's FIO0 before the unplug: the pulses logged are the edges
    // the twin's line made, scan for scan, pairs δt apart every Δt on the scan clock, and the
    // line made no other.
    let cfg = daemon::config::Config::load(&hil.config).unwrap();
    let video = &cfg.protocol.video[0];
    let pulses = 2 * (video.duration_s / cfg.camera.period_s).round() as u64;
    let trig = &t7["trigger"];
    assert_eq!(s["videos"], 1, "{s:#}");
    assert_eq!(s["triggers"], pulses, "{s:#}");
    assert_eq!(d["triggers_fired"], pulses, "{s:#}");
    assert_eq!(
        (
            &trig["fio"],
            &trig["fired"],
            &trig["extra_pulses"],
            &trig["completed"]
        ),
        (&0.into(), &pulses.into(), &0.into(), &1.into()),
        "{s:#}"
    );
    let edges: Vec<[u64; 4]> =
        serde_json::from_str(&std::fs::read_to_string(&edges_log).unwrap()).unwrap();
    let line: Vec<u64> = edges
        .iter()
        .map(|&[device, stream, scan, fio]| {
            assert_eq!(
                (device, stream, fio),
                (1, 1, 0),
                "an edge off the video: {edges:?}"
            );
            scan
        })
        .collect();
    let logged: Vec<u64> = util::json(&msgs, "/triggers")
        .iter()
        .map(|r| (r["acknowledged_s"].as_f64().unwrap() * rate).round() as u64)
        .collect();
    assert_eq!(logged, line, "the logged firing times are the line's edges");
    let (spacing, period) = (
        (cfg.camera.pair_spacing_s * rate).round() as u64,
        (cfg.camera.period_s * rate).round() as u64,
    );
    for (k, s) in line.iter().enumerate() {
        let k = k as u64;
        assert_eq!(
            *s,
            line[0] + k / 2 * period + k % 2 * spacing,
            "pulse {k}: {line:?}"
        );
    }
    assert!(
        line[line.len() - 1] < (t(lost) * rate) as u64,
        "the video ends before the unplug"
    );
    println!(
        "hil t7: {pulses} pulses on FIO0 at scans {}…{} ({spacing} and {period} scans apart), \
         first pulse {} scans after its commanded start",
        line[0],
        line[line.len() - 1],
        trig["max_start_error_scans"]
    );
    let _ = std::fs::remove_dir_all(&hil.dir);
}
