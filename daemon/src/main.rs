//! `shakerd`: the shaker control daemon's command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use daemon::api::{self, Request};
use daemon::config::Config;
use daemon::control::Ending;
use daemon::runtime::{self, RunOptions, Summary};
#[cfg(feature = "sim")]
use sim_plant::plant::stages::MeanSd;

/// `println!` that never panics: a run's summary after its terminal hung up (SIGHUP) must
/// not turn the computed exit status into a panic's.
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

/// `shakerd run`: completed, but samples or records were lost.
const EXIT_DATA_LOST: u8 = 3;
/// `shakerd run`: ended by a fault (or an abort) with the drive confirmed off.
const EXIT_FAULT: u8 = 4;
/// `shakerd run`: the last attempt to turn the drive off failed.
const EXIT_DRIVE_UNKNOWN: u8 = 5;

#[derive(Parser)]
#[command(
    name = "shakerd",
    version,
    about = "Holds the shaker's Γ with a PID loop and records everything to MCAP"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run the daemon: soft start, hold Γ (or run the protocol), soft stop; print a summary.
    ///
    /// Signals: SIGINT, SIGTERM and SIGHUP soft-stop the run; a second SIGINT aborts it (drive
    /// safe at once). Every ending makes one last attempt to turn the drive output off, logged
    /// as the event `drive_off`.
    ///
    /// Exit status: 0 completed (duration, protocol end or an operator's stop), drive off;
    /// 3 completed, but samples or records were lost; 4 ended by a fault (or an abort), drive
    /// off; 5 the drive's state is unknown: the last attempt to turn it off failed, check the
    /// rig; 1 the run could not start (bad arguments, devices, output directory) or the
    /// daemon failed; the drive was never left driving by it; 2 the command line could not
    /// be parsed.
    #[command(verbatim_doc_comment)]
    Run {
        /// Configuration file (TOML); default: the embedded `configs/sim.toml`.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Run length on the device clock, in s (overrides `run.duration_s`; 0: until the
        /// protocol ends or a signal).
        #[arg(long, allow_negative_numbers = true)]
        duration: Option<f64>,
        /// Output directory for the MCAP files (overrides `run.out_dir`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Control socket path (overrides `api.socket`).
        #[arg(long)]
        socket: Option<PathBuf>,
        /// Pace the simulated plant to the wall clock.
        #[arg(long)]
        paced: bool,
        /// Open loop: hold this drive amplitude (V peak) after the soft start.
        #[arg(long, value_name = "VOLTS", allow_negative_numbers = true)]
        open_loop: Option<f64>,
        /// Run name, the prefix of the files (default `run-<unix seconds>`).
        #[arg(long)]
        name: Option<String>,
        /// Serve the live view: Foxglove WebSocket and the dashboard (overrides
        /// `live.enabled`; addresses and token in `[live]`).
        #[arg(long)]
        live: bool,
        /// Print the summary as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Serve as a lab service: the control socket up, idle with the drive off; runs queued
    /// through the socket (`shakerd ctl queue FILE`, `run`, `list`, `cancel`), each with its
    /// own log, one after the other.
    ///
    /// Under systemd (`Type=notify`, see `systemd/shakerd.service`): READY=1 once the socket
    /// answers, WATCHDOG=1 only while the control loop (or the idle service) makes progress,
    /// STATUS= lines, STOPPING=1.
    ///
    /// Signals: SIGTERM and SIGINT shut down (the run in progress soft-stops, the queue is
    /// dropped; a second SIGINT aborts the run); SIGHUP re-reads the config file for the
    /// next run and reports what changed or why it was refused.
    ///
    /// Exit status: 0 shut down, drive off; 5 a run ended with the drive's state unknown
    /// (check the rig); 2 the config or the command line is unusable; 1 the service could
    /// not start or failed.
    #[command(verbatim_doc_comment)]
    Serve(daemon::serve::ServeArgs),
    /// Check a configuration file and print what is wrong with it.
    CheckConfig {
        /// The file.
        file: PathBuf,
        /// Print the whole config as the daemon reads it (every default filled in), as TOML.
        #[arg(long)]
        resolved: bool,
    },
    /// Rewrite every complete chunk of a cut MCAP file (killed writer) into a valid file.
    Recover {
        /// The cut file.
        file: PathBuf,
        /// Output (default: FILE with `.recovered.mcap`).
        #[arg(long, short)]
        output: Option<PathBuf>,
    },
    /// Print a log's messages in log-time order as JSON lines, or re-control its samples.
    Replay(daemon::replay::ReplayArgs),
    /// Fluidization-time statistics of a log (or a CSV time series).
    Analyze(daemon::analyze::AnalyzeArgs),
    /// Relay autotuning of the Γ loop: a relay experiment around the setpoint (ultimate gain
    /// and period from its limit cycle), PI gains by a named rule as a `[control]` fragment,
    /// optionally verified against the config's gains in two closed-loop runs.
    Tune(daemon::tune::TuneArgs),
    /// The dashboard page on a finished log: scrub through a recorded run in a browser.
    View(daemon::live::view::ViewArgs),
    /// Talk to a running daemon through its control socket.
    Ctl {
        /// The socket.
        #[arg(long)]
        socket: PathBuf,
        #[command(subcommand)]
        request: Request,
    },
}

/// What the grains did and what the drive did about it (the simulated plant's ground truth).
#[cfg(feature = "sim")]
fn print_stages(st: &daemon::rig::plant::StageReport) {
    let state = |name: &str, g: &MeanSd, v: &MeanSd, seen: bool| {
        if !seen {
            out!("  {name:<10} never in this state");
        } else if g.n == 0 || v.n == 0 {
            out!(
                "  {name:<10} no settled period (every stage shorter than its first {} periods)",
                daemon::rig::plant::STAGE_SETTLE
            );
        } else {
            out!(
                "  {name:<10} Γ {:.4}, V_s {:.4} V over {} settled periods",
                g.mean,
                v.mean,
                v.n
            );
        }
    };
    let f = st.absorbing_fraction;
    state("fluid", &st.gamma_fluid, &st.drive_fluid_v, f < 1.0);
    state(
        "absorbing",
        &st.gamma_absorbing,
        &st.drive_absorbing_v,
        f > 0.0,
    );
    if let Some(r) = st.drive_rise_percent {
        out!(
            "  V_s absorbing / fluid {r:+.2} % ({:.1} % of the time absorbing)",
            100.0 * st.absorbing_fraction
        );
    }
}

fn print_summary(s: &Summary) {
    let fault = s.ending_fault.as_deref().unwrap_or("");
    match s.ending {
        Ending::Completed => out!("ending               completed, drive off"),
        Ending::Fault => out!("ending               fault ({fault}), drive off"),
        Ending::DriveUnknown => out!(
            "ending               DRIVE STATE UNKNOWN ({fault}): the last attempt to turn it off failed"
        ),
    }
    out!("setpoint             {:.4}", s.setpoint);
    out!(
        "Γ (running)          {:.4} ± {:.4} ({:.3} % of the setpoint) over {} cycles",
        s.gamma_mean,
        s.gamma_std,
        s.gamma_std_percent,
        s.running_cycles
    );
    out!("largest |error|      {:.4}", s.max_abs_error);
    let x = &s.excursions;
    let side = |name: &str, sd: &daemon::control::excursions::SideStats| {
        if sd.count == 0 {
            format!("{name} none")
        } else {
            format!(
                "{name} {} (largest {:.1} %, back within {} % in {:.3} s mean / {:.3} s max)",
                sd.count,
                sd.largest_percent,
                x.recovered_percent,
                sd.recovery_mean_s,
                sd.recovery_max_s
            )
        }
    };
    out!(
        "excursions > {} %     {}; {}",
        x.start_percent,
        side("above", &x.above),
        side("below", &x.below)
    );
    out!("transitions seen     {}", s.transitions);
    #[cfg(feature = "sim")]
    if let Some(st) = &s.stages {
        print_stages(st);
    }
    out!("dropped samples      {}", s.dropped_samples);
    out!("dropped records      {}", s.dropped_records);
    out!("cycles / PID updates {} / {}", s.cycles, s.pid_updates);
    out!("triggers / videos    {} / {}", s.triggers, s.videos);
    if let (Some(a), Some(b)) = (s.latency_p50_s, s.latency_p99_s) {
        out!("latency p50 / p99    {:.3} ms / {:.3} ms", a * 1e3, b * 1e3);
    }
    if let (Some(a), Some(b)) = (s.host_latency_p50_s, s.host_latency_p99_s) {
        out!("  host part p50/p99  {:.3} ms / {:.3} ms", a * 1e3, b * 1e3);
    }
    out!(
        "device / wall / CPU  {:.2} s / {:.2} s / {:.2} s",
        s.device_s,
        s.wall_s,
        s.cpu_s
    );
    if s.realtime.requested {
        let r = &s.realtime;
        out!(
            "realtime             {}",
            match (r.fifo, r.memory_locked, r.priority) {
                (true, true, Some(p)) => format!("SCHED_FIFO {p}, memory locked"),
                (true, false, Some(p)) => format!("SCHED_FIFO {p}, memory not locked"),
                (false, true, _) => "normal scheduler (refused), memory locked".into(),
                _ => "normal scheduler (refused)".into(),
            }
        );
    }
    out!("events               {}", s.events.join(", "));
    if let Some(e) = &s.recorder.error {
        out!(
            "RECORDER FAILED      {e} ({} records after it not in the log)",
            s.recorder.records_lost
        );
    }
    for f in &s.recorder.files {
        out!("file                 {}", f.display());
    }
}

fn real_main() -> Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Cmd::Run {
            config,
            duration,
            out,
            socket,
            paced,
            open_loop,
            name,
            live,
            json,
        } => {
            let (cfg, text) = Config::load_with_text(config.as_deref())?;
            let opts = RunOptions {
                duration_s: duration,
                out_dir: out,
                socket,
                open_loop_v: open_loop,
                relay: None,
                paced: paced.then_some(true),
                name,
                live: live.then_some(true),
                attach: None,
            };
            let summary = runtime::run(&cfg, &text, &opts)?;
            if json {
                out!("{}", serde_json::to_string_pretty(&summary)?);
            } else {
                print_summary(&summary);
            }
            let clean = summary.dropped_samples == 0
                && summary.dropped_records == 0
                && summary.recorder.error.is_none();
            Ok(match summary.ending {
                Ending::DriveUnknown => {
                    eprintln!(
                        "shakerd: the drive's state is unknown (the last attempt to turn it off \
                         failed): check the rig"
                    );
                    ExitCode::from(EXIT_DRIVE_UNKNOWN)
                }
                Ending::Fault => ExitCode::from(EXIT_FAULT),
                Ending::Completed if clean => ExitCode::SUCCESS,
                Ending::Completed => ExitCode::from(EXIT_DATA_LOST),
            })
        }
        Cmd::CheckConfig { file, resolved } => match Config::load(&file) {
            Ok(cfg) if resolved => {
                print!("{}", toml::to_string(&cfg)?);
                Ok(ExitCode::SUCCESS)
            }
            Ok(_) => {
                out!("{}: ok", file.display());
                Ok(ExitCode::SUCCESS)
            }
            Err(e) => {
                eprintln!("{e}");
                Ok(ExitCode::from(2))
            }
        },
        Cmd::Recover { file, output } => {
            let output = output.unwrap_or_else(|| file.with_extension("recovered.mcap"));
            let report = daemon::log::recover(&file, &output)?;
            out!("{}", serde_json::to_string_pretty(&report)?);
            out!("wrote {}", output.display());
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Replay(args) => daemon::replay::main(&args),
        Cmd::Analyze(args) => daemon::analyze::main(&args),
        Cmd::Tune(args) => daemon::tune::main(&args),
        Cmd::View(args) => daemon::live::view::main(&args),
        Cmd::Serve(args) => daemon::serve::main(&args),
        Cmd::Ctl { socket, request } => {
            let mut req = request;
            if let Request::Service(api::ServiceRequest::Queue(r) | api::ServiceRequest::Run(r)) =
                &mut req
            {
                r.load_file()?;
            }
            let resp = api::client(&socket, &req)?;
            out!("{resp}");
            let ok = resp.get("ok").and_then(|v| v.as_bool()).unwrap_or(false);
            Ok(if ok {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
    }
}

/// Whether stderr is the journal stream systemd set up for this service: `$JOURNAL_STREAM`
/// names its device and inode (systemd.exec(5)); a child that inherited the variable from a
/// service (a terminal's shell) has another stderr.
fn stderr_is_the_journal() -> bool {
    let Some(v) = std::env::var("JOURNAL_STREAM").ok() else {
        return false;
    };
    let Some((dev, ino)) = v.split_once(':') else {
        return false;
    };
    let (Ok(dev), Ok(ino)) = (dev.parse::<u64>(), ino.parse::<u64>()) else {
        return false;
    };
    rustix::fs::fstat(std::io::stderr()).is_ok_and(|st| st.st_dev == dev && st.st_ino == ino)
}

/// The log: to journald when systemd connected stderr to the journal (`$JOURNAL_STREAM`
/// names stderr) and its socket answers, else to stderr. `RUST_LOG` filters; by default warnings and up,
/// where the live view serves, and the service's events.
fn init_log() {
    use tracing_subscriber::layer::SubscriberExt as _;
    use tracing_subscriber::util::SubscriberInitExt as _;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new("warn,daemon::live=info,daemon::serve=info")
    });
    let journald = stderr_is_the_journal()
        .then(|| tracing_journald::layer().ok())
        .flatten()
        .map(|l| l.with_syslog_identifier("shakerd".into()));
    let registry = tracing_subscriber::registry().with(filter);
    match journald {
        Some(j) => registry.with(j).init(),
        None => registry
            .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr))
            .init(),
    }
}

fn main() -> ExitCode {
    init_log();
    match real_main() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("shakerd: {e:#}");
            ExitCode::FAILURE
        }
    }
}
