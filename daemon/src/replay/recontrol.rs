//! `--recontrol`: the recorded `/samples` through a fresh Γ estimator and another
//! configuration's PID and drive limits, following the recorded `/control`, as JSON lines or
//! CSV.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use pid::{Mode, Pid};
use serde::{Deserialize, Serialize};

use super::{filter_from, read_log, warn, LogEvent, ReplayArgs};
use crate::config::Config;
use crate::control::gamma::{CycleMeasurement, GammaEstimator};
use crate::record::records::SamplesRecord;

/// The recorded `/control` fields re-control needs.
#[derive(Debug, Clone, Deserialize)]
pub struct RecordedCycle {
    /// End of the cycle, s.
    pub t_s: f64,
    /// Cycle number.
    pub cycle: u64,
    /// Recorded Γ.
    pub gamma: f64,
    /// Setpoint in force.
    pub setpoint: f64,
    /// Drive applied after the cycle, V peak.
    pub drive_v: f64,
    /// PID output at its last update, V peak.
    pub pid_output_v: f64,
    /// Whether the PID ran.
    pub pid_update: bool,
    /// `manual` or `automatic`.
    pub mode: String,
    /// Supervisor phase.
    pub phase: String,
}

/// One cycle of a re-control: what the other controller would have done and what was done.
#[derive(Debug, Clone, Serialize)]
pub struct RecontrolRow {
    /// End of the cycle (replayed estimator), s.
    pub t_s: f64,
    /// Cycle number (replayed estimator).
    pub cycle: u64,
    /// Recorded supervisor phase (empty if the cycle has no `/control` record).
    pub phase: String,
    /// Γ of the replayed estimator.
    pub gamma: f64,
    /// Recorded Γ.
    pub recorded_gamma: Option<f64>,
    /// Setpoint used (recorded).
    pub setpoint: f64,
    /// Whether the other controller updated on this cycle.
    pub pid_update: bool,
    /// What it commanded (after amplitude and slew limits), V peak; its last command on
    /// cycles without an update.
    pub command_v: f64,
    /// Its PID output before the limits of the drive path, V.
    pub pid_output_v: f64,
    /// Its P, I, D terms, V.
    pub p: f64,
    /// I term, V.
    pub i: f64,
    /// D term, V.
    pub d: f64,
    /// Recorded drive, V peak.
    pub recorded_drive_v: Option<f64>,
    /// Whether the recorded PID ran.
    pub recorded_pid_update: Option<bool>,
}

/// Summary of a re-control.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RecontrolSummary {
    /// Cycles measured by the replayed estimator.
    pub cycles: u64,
    /// Cycles paired with a recorded `/control` record.
    pub paired: u64,
    /// Updates of the other controller.
    pub updates: u64,
    /// Largest |Γ replayed − Γ recorded|.
    pub max_gamma_diff: f64,
    /// Largest |command − recorded drive| over the updates, V.
    pub max_command_diff_v: f64,
    /// RMS of command − recorded drive over the updates, V.
    pub rms_command_diff_v: f64,
}

/// The recorded samples, batch by batch, through a fresh Γ estimator: the cycles it measures.
#[derive(Debug)]
pub struct SampleFeed {
    sensor: crate::config::SensorConfig,
    est: Option<GammaEstimator>,
    next: Option<u64>,
    /// The cycles measured so far, in order.
    pub cycles: Vec<CycleMeasurement>,
}

impl SampleFeed {
    /// A feed with `cfg`'s `[sensor]` settings.
    pub fn new(cfg: &Config) -> SampleFeed {
        SampleFeed {
            sensor: cfg.sensor.clone(),
            est: None,
            next: None,
            cycles: Vec::new(),
        }
    }

    /// Feed one `/samples` batch (in log order). A gap in the sample index or frames lost
    /// before the batch restart the estimator's cycle, as the control thread does.
    ///
    /// # Errors
    /// A batch with a non-positive or non-finite sample period.
    pub fn push(&mut self, s: &SamplesRecord) -> anyhow::Result<()> {
        if !(s.dt_s.is_finite() && s.dt_s > 0.0) {
            anyhow::bail!(
                "a /samples batch (first index {}) has a sample period of {} s",
                s.first_index,
                s.dt_s
            );
        }
        let est = self
            .est
            .get_or_insert_with(|| GammaEstimator::new(&self.sensor, 1.0 / s.dt_s));
        if self.next.is_some_and(|n| n != s.first_index) || s.lost_before > 0 {
            est.reset();
        }
        self.next = Some(s.first_index + s.accel.len() as u64);
        for (k, (&a, &r)) in s.accel.iter().zip(&s.reference).enumerate() {
            if let Some(m) = est.push(s.first_index + k as u64, a, r) {
                self.cycles.push(m);
            }
        }
        Ok(())
    }
}

/// Run the cycles measured from the recorded samples (`cycles`, from a [`SampleFeed`]) and
/// the recorded controller states (`recorded`: `/control`, in order) through the PID and
/// drive limits of `cfg`; `row` gets one [`RecontrolRow`] per measured cycle.
///
/// # Errors
/// A PID that refuses `cfg`'s gains or its input; `row`'s error.
pub fn recontrol(
    cfg: &Config,
    cycles: &[CycleMeasurement],
    recorded: &[RecordedCycle],
    mut row: impl FnMut(&RecontrolRow) -> anyhow::Result<()>,
) -> anyhow::Result<RecontrolSummary> {
    let mut out = RecontrolSummary::default();
    let gains = cfg.gains();
    let mut pid = Pid::new(gains).context("the PID refuses the configuration's gains")?;
    pid.set_mode(Mode::Manual);
    let initial = recorded
        .first()
        .map_or(cfg.supervisor.initial_amplitude_v, |r| r.drive_v);
    pid.reset(initial)?;
    let mut drive = initial;
    let mut last_cmd_t = 0.0;
    let mut prev_phase = String::from("starting");
    let mut setpoint = cfg.control.setpoint;
    let (mut acc_n, mut acc_g, mut acc_dt) = (0u32, 0.0f64, 0.0f64);
    let mut last = pid::Output {
        value: initial,
        terms: pid::Terms {
            p: 0.0,
            i: initial,
            d: 0.0,
        },
        limit: pid::Limit::None,
        unlimited: initial,
    };
    let mut sq = 0.0;
    let mut rec_iter = recorded.iter().peekable();
    for m in cycles {
        out.cycles += 1;
        // Pair with the recorded cycle ending within a quarter period.
        let tol = 0.25 / m.frequency_hz.max(1e-9);
        while rec_iter.peek().is_some_and(|r| r.t_s < m.end_s - tol) {
            rec_iter.next();
        }
        let rec = rec_iter
            .next_if(|r| (r.t_s - m.end_s).abs() <= tol)
            .cloned();
        let phase = rec.as_ref().map_or(prev_phase.clone(), |r| r.phase.clone());
        if let Some(r) = &rec {
            out.paired += 1;
            setpoint = r.setpoint;
            out.max_gamma_diff = out.max_gamma_diff.max((r.gamma - m.gamma).abs());
        }
        // An open-loop run's constant drive is a manual one for the PID.
        let manual = rec
            .as_ref()
            .is_some_and(|r| r.mode == "manual" || r.mode == "open_loop");
        let mut updated = false;
        match phase.as_str() {
            "soft_start" | "running" if prev_phase == "starting" => {
                // The cycle that closed the loop: bumpless from the drive in force.
                pid.reset(drive)?;
                pid.set_mode(Mode::Automatic);
                acc_n = 0;
                acc_g = 0.0;
                acc_dt = 0.0;
            }
            "soft_start" | "running" => {
                if manual && pid.mode() == Mode::Automatic {
                    pid.set_mode(Mode::Manual);
                } else if !manual && pid.mode() == Mode::Manual {
                    pid.set_mode(Mode::Automatic);
                }
                acc_n += 1;
                acc_g += m.gamma;
                acc_dt += m.end_s - m.start_s;
                if acc_n >= cfg.control.cycles_per_update {
                    let g = acc_g / f64::from(acc_n);
                    let dt = acc_dt;
                    acc_n = 0;
                    acc_g = 0.0;
                    acc_dt = 0.0;
                    let want = if manual {
                        rec.as_ref().map_or(drive, |r| r.drive_v)
                    } else {
                        match pid.update(setpoint, g, dt) {
                            Ok(o) => {
                                last = o;
                                o.value
                            }
                            Err(e) => anyhow::bail!("PID at t = {:.4} s: {e}", m.end_s),
                        }
                    };
                    // The drive path of `Controller::apply`: its limiter.
                    let v = crate::control::DriveLimiter::new(&cfg.limits).limit(
                        want,
                        drive,
                        m.end_s - last_cmd_t,
                    );
                    drive = v;
                    last_cmd_t = m.end_s;
                    if pid.mode() == Mode::Automatic {
                        pid.track(v)?;
                    } else {
                        pid.set_manual_output(v)?;
                    }
                    updated = true;
                    out.updates += 1;
                    if let Some(r) = &rec {
                        let d = v - r.drive_v;
                        sq += d * d;
                        out.max_command_diff_v = out.max_command_diff_v.max(d.abs());
                    }
                }
            }
            _ => {
                // Starting, stopping, safe: the supervisor drives, not the PID.
                pid.set_mode(Mode::Manual);
                if let Some(r) = &rec {
                    drive = r.drive_v;
                    if phase == "starting" {
                        last_cmd_t = 0.0;
                    }
                }
            }
        }
        prev_phase = phase.clone();
        row(&RecontrolRow {
            t_s: m.end_s,
            cycle: m.index,
            phase,
            gamma: m.gamma,
            recorded_gamma: rec.as_ref().map(|r| r.gamma),
            setpoint,
            pid_update: updated,
            command_v: drive,
            pid_output_v: last.unlimited,
            p: last.terms.p,
            i: last.terms.i,
            d: last.terms.d,
            recorded_drive_v: rec.as_ref().map(|r| r.drive_v),
            recorded_pid_update: rec.as_ref().map(|r| r.pid_update),
        })?;
    }
    if out.updates > 0 {
        out.rms_command_diff_v = (sq / out.updates as f64).sqrt();
    }
    Ok(out)
}

/// Columns of `--recontrol --csv`, in the order of [`RecontrolRow`]'s fields.
const CSV_HEADER: &str = "t_s,cycle,phase,gamma,recorded_gamma,setpoint,pid_update,command_v,\
pid_output_v,p,i,d,recorded_drive_v,recorded_pid_update";

fn write_csv_row(out: &mut impl Write, r: &RecontrolRow) -> std::io::Result<()> {
    let opt = |v: Option<f64>| v.map_or(String::new(), |x| x.to_string());
    writeln!(
        out,
        "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
        r.t_s,
        r.cycle,
        r.phase,
        r.gamma,
        opt(r.recorded_gamma),
        r.setpoint,
        r.pid_update,
        r.command_v,
        r.pid_output_v,
        r.p,
        r.i,
        r.d,
        opt(r.recorded_drive_v),
        r.recorded_pid_update
            .map_or(String::new(), |b| b.to_string()),
    )
}

/// `shakerd replay --recontrol CONFIG`: re-control `files` and print the rows and a summary.
pub(super) fn recontrol_main(
    args: &ReplayArgs,
    files: &[PathBuf],
    cfg_path: &Path,
) -> anyhow::Result<ExitCode> {
    let cfg = Config::load(cfg_path)?;
    let mut filter = filter_from(args)?;
    filter.topics = Some(vec!["/samples".into(), "/control".into()]);
    let mut feed = SampleFeed::new(&cfg);
    let mut batches = 0u64;
    let mut feed_error: Option<anyhow::Error> = None;
    let mut recorded = Vec::new();
    let mut bad = 0u64;
    read_log(files, &filter, |ev| {
        match ev {
            LogEvent::Warning(w) => warn(w),
            LogEvent::Message(ch, m) => {
                if ch.topic == "/samples" {
                    match SamplesRecord::decode(&m.data) {
                        Ok(s) => {
                            batches += 1;
                            if let Err(e) = feed.push(&s) {
                                feed_error.get_or_insert(e);
                            }
                        }
                        Err(_) => bad += 1,
                    }
                } else if ch.topic == "/control" {
                    match serde_json::from_slice::<RecordedCycle>(&m.data) {
                        Ok(r) => recorded.push(r),
                        Err(_) => bad += 1,
                    }
                }
            }
        }
        Ok(())
    })?;
    if bad > 0 {
        warn(&format!(
            "{bad} /samples or /control messages did not decode and were skipped"
        ));
    }
    if let Some(e) = feed_error {
        return Err(e);
    }
    if batches == 0 {
        anyhow::bail!("the log has no /samples messages in the window: nothing to re-control");
    }
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let summary = if args.csv {
        writeln!(out, "{}", CSV_HEADER)?;
        recontrol(&cfg, &feed.cycles, &recorded, |r| {
            write_csv_row(&mut out, r)?;
            Ok(())
        })?
    } else {
        recontrol(&cfg, &feed.cycles, &recorded, |r| {
            serde_json::to_writer(&mut out, r)?;
            out.write_all(b"\n")?;
            Ok(())
        })?
    };
    out.flush()?;
    eprintln!(
        "recontrol with {}: {} cycles ({} paired with /control), {} updates; command − recorded \
         drive: max {:.3e} V, rms {:.3e} V; Γ replayed − recorded: max {:.3e}",
        cfg_path.display(),
        summary.cycles,
        summary.paired,
        summary.updates,
        summary.max_command_diff_v,
        summary.rms_command_diff_v,
        summary.max_gamma_diff
    );
    Ok(ExitCode::SUCCESS)
}
