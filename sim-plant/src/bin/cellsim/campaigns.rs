//! `cellsim campaign …`: the campaign engine (crate `campaign`) with cellsim's protocols.
//!
//! | protocol | params | output of a task |
//! |---|---|---|
//! | `homogeneous`, `nucleus` | a cell set (`paper-md`, `experiment`, a file) | seed, τ (or none), t_end, events, collisions (+ the fixed point and the nucleus' grains) |
//! | `fixed-point` | a cell set | the fixed point |
//! | `open-loop` | a plant config (`sim`: the embedded configs/sim.toml, or a file) | the `cellsim plant --json` report |
//! | `closed-loop` | a daemon config (`sim` or a file) | the `shakerd run --json` summary |
//! | `gl-run`, `gl-nucleus` | a GL table (`gl`: the defaults, or a file: eps, diff, noise, numerics, scheme) | the GL run report / the critical nucleus |
//!
//! The two absorbing-state protocols save their whole state (cell, random stream, counters,
//! period counter) every `checkpoint_every` periods and when asked to stop, and resume from
//! it bit for bit. The others are short and restart from the beginning.
//!
//! Closed-loop tasks run `shakerd` (found beside this program, or named by `$SHAKERD`) as a
//! child process with the task's config, so that cellsim does not link the daemon.
//! A stop (SIGTERM, SIGUSR1, SIGINT to cellsim) is passed on to that run as SIGTERM, its
//! soft stop; the task then ends as stopped, without a result, and starts over when run again.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use campaign::{Protocol, Runner, Task, TaskContext, TaskError};
use serde::{Deserialize, Serialize};
use serde_json::json;
use sim_plant::cell::protocols::{self, AbsorbingRun};
use sim_plant::cell::Parameters;
use sim_plant::gl::protocol::nucleus::{critical_radius, NucleusConfig};
use sim_plant::gl::protocol::run::{run as gl_run, RunConfig};
use sim_plant::gl::{Numerics, Params as GlParams, Scheme};
use sim_plant::plant::PlantConfig;

use crate::plant::{open_loop_report, OpenLoopOptions};

/// cellsim's side of a campaign.
pub struct Cellsim;

/// The base table of the GL protocols.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct GlBase {
    /// Bifurcation parameter ε (gl-nucleus takes it from its settings).
    eps: f64,
    /// Diffusion coefficient D.
    diff: f64,
    /// Noise intensity Γ_n.
    noise: f64,
    /// Discretisation.
    numerics: Numerics,
    /// Scheme.
    scheme: Scheme,
}

impl Default for GlBase {
    fn default() -> Self {
        // The paper's Fig. of a run in the coexistence region.
        Self {
            eps: 0.14,
            diff: 0.05,
            noise: 2.4e-4,
            numerics: Numerics::default(),
            scheme: Scheme::Reference,
        }
    }
}

fn read(path: &str) -> Result<String, String> {
    std::fs::read_to_string(path).map_err(|e| format!("reading {path}: {e}"))
}

fn to_table<T: Serialize>(v: &T) -> Result<toml::Table, String> {
    toml::Table::try_from(v).map_err(|e| format!("encoding the parameters: {e}"))
}

fn from_table<T: serde::de::DeserializeOwned>(t: &toml::Table) -> Result<T, String> {
    t.clone()
        .try_into()
        .map_err(|e: toml::de::Error| e.to_string())
}

fn cell_params(t: &toml::Table) -> Result<Parameters, String> {
    let p: Parameters = from_table(t)?;
    p.validate().map_err(|e| e.to_string())?;
    Ok(p)
}

fn config_text(base: &str) -> Result<String, String> {
    if base == "sim" {
        // The quick start's own length and video are not the campaign's.
        Ok(sim_plant::plant::config::embedded_without_quick_start().to_string())
    } else {
        read(base)
    }
}

/// `shakerd`: `$SHAKERD`, or beside this program, or on PATH.
fn shakerd() -> PathBuf {
    if let Some(p) = std::env::var_os("SHAKERD") {
        return PathBuf::from(p);
    }
    if let Some(p) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join("shakerd")))
        .filter(|p| p.exists())
    {
        return p;
    }
    PathBuf::from("shakerd")
}

fn write_config(dir: &Path, table: &toml::Table) -> Result<PathBuf, String> {
    let text = toml::to_string(table).map_err(|e| format!("encoding the config: {e}"))?;
    let path = dir.join("config.toml");
    std::fs::write(&path, text).map_err(|e| format!("writing {}: {e}", path.display()))?;
    Ok(path)
}

/// `shakerd check-config` on `table`; with `resolved`, the config as shakerd reads it.
fn shakerd_check(table: &toml::Table, resolved: bool) -> Result<String, String> {
    let dir = tempdir()?;
    let path = write_config(&dir, table)?;
    let exe = shakerd();
    let mut cmd = Command::new(&exe);
    cmd.arg("check-config").arg(&path);
    if resolved {
        cmd.arg("--resolved");
    }
    let out = cmd
        .output()
        .map_err(|e| format!("running {} check-config: {e} (set $SHAKERD)", exe.display()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = out?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).trim().to_string())
    }
}

fn tempdir() -> Result<PathBuf, String> {
    let d = std::env::temp_dir().join(format!(
        "cellsim-campaign-{}-{:?}",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::create_dir_all(&d).map_err(|e| format!("creating {}: {e}", d.display()))?;
    Ok(d)
}

impl Runner for Cellsim {
    fn program(&self) -> &'static str {
        "cellsim"
    }

    fn resolve_params(&self, protocol: Protocol, base: &str) -> Result<toml::Table, String> {
        match protocol {
            Protocol::Homogeneous | Protocol::Nucleus | Protocol::FixedPoint => {
                to_table(&Parameters::load(base).map_err(|e| e.to_string())?)
            }
            Protocol::OpenLoop => {
                toml::from_str(&config_text(base)?).map_err(|e| format!("{base}: {e}"))
            }
            // The daemon's own reading of its config, every default filled in.
            Protocol::ClosedLoop => {
                let table =
                    toml::from_str(&config_text(base)?).map_err(|e| format!("{base}: {e}"))?;
                let resolved = shakerd_check(&table, true)?;
                toml::from_str(&resolved).map_err(|e| format!("shakerd's resolved config: {e}"))
            }
            Protocol::GlRun | Protocol::GlNucleus => {
                let b: GlBase = if base == "gl" {
                    GlBase::default()
                } else {
                    toml::from_str(&read(base)?).map_err(|e| format!("{base}: {e}"))?
                };
                to_table(&b)
            }
        }
    }

    fn check_params(&self, protocol: Protocol, params: &toml::Table) -> Result<(), String> {
        match protocol {
            Protocol::Homogeneous | Protocol::Nucleus | Protocol::FixedPoint => {
                cell_params(params).map(|_| ())
            }
            Protocol::OpenLoop => {
                let text = toml::to_string(params).map_err(|e| e.to_string())?;
                PlantConfig::from_toml_str(&text)
                    .map(|_| ())
                    .map_err(|e| e.to_string())
            }
            Protocol::ClosedLoop => shakerd_check(params, false).map(|_| ()),
            Protocol::GlRun | Protocol::GlNucleus => {
                let b: GlBase = from_table(params)?;
                b.numerics.validate().map_err(|e| e.to_string())?;
                GlParams {
                    eps: b.eps,
                    diff: b.diff,
                    noise: b.noise,
                }
                .validate()
                .map_err(|e| e.to_string())
            }
        }
    }

    fn run(&self, task: &Task, ctx: &TaskContext<'_>) -> Result<serde_json::Value, TaskError> {
        match ctx.protocol() {
            Protocol::Homogeneous => {
                let p = cell_params(&task.params)?;
                let t_max = task.setting("t_max")?;
                absorbing(task, ctx, &p, || {
                    AbsorbingRun::homogeneous(&p, task.seed, t_max, false)
                })
            }
            Protocol::Nucleus => {
                let p = cell_params(&task.params)?;
                let (t_max, radius) = (task.setting("t_max")?, task.setting("radius")?);
                let fp = protocols::fixed_point(&p, 5000, 1e-10)?;
                if !fp.converged {
                    return Err(TaskError::Failed(format!(
                        "the fixed point did not converge (residual {:e} after {} periods)",
                        fp.residual, fp.periods
                    )));
                }
                let mut out = absorbing(task, ctx, &p, || {
                    AbsorbingRun::nucleus(&p, &fp, task.seed, radius, t_max, false)
                })?;
                out["fixed_point"] = json!(fp);
                Ok(out)
            }
            Protocol::FixedPoint => {
                let p = cell_params(&task.params)?;
                let max = task.setting("max_periods")?;
                if !(max >= 1.0 && max.fract() == 0.0) {
                    return Err(TaskError::Failed(format!(
                        "max_periods must be a positive integer, got {max}"
                    )));
                }
                let starts = task.setting("starts")?;
                if !(starts >= 1.0 && starts.fract() == 0.0) {
                    return Err(TaskError::Failed(format!(
                        "starts must be a positive integer, got {starts}"
                    )));
                }
                let tol = task.setting("tol")?;
                let fp = protocols::fixed_point(&p, max as usize, tol)?;
                let map = protocols::attractors(
                    &p,
                    &protocols::Search {
                        starts: starts as usize,
                        seed: task.seed,
                        max_periods: max as usize,
                        tol,
                        near: None,
                    },
                )?;
                let in_phase = map.in_phase();
                Ok(json!({
                    "gamma": map.gamma,
                    "attractors": map.attractors.len(),
                    "unconverged": map.unconverged,
                    "in_phase_basin": in_phase.map_or(0.0, |a| a.basin),
                    "in_phase": in_phase.map(|a| json!({
                        "height": a.orbit.height, "vz": a.orbit.vz,
                        "bottom_impacts": a.orbit.bottom_impacts(),
                        "lid_impacts": a.orbit.lid_impacts(),
                    })),
                    "fixed_point": fp,
                    "map": map,
                }))
            }
            Protocol::OpenLoop => {
                let text = toml::to_string(&task.params)?;
                let cfg = PlantConfig::from_toml_str(&text)?;
                let opts = OpenLoopOptions {
                    duration: task.setting("duration")?,
                    amplitude: task.settings.get("amplitude").copied(),
                    seed: task.seed,
                    ..OpenLoopOptions::default()
                };
                Ok(open_loop_report(&cfg, &opts, None)?)
            }
            Protocol::ClosedLoop => closed_loop(task, ctx),
            Protocol::GlRun => {
                let b: GlBase = from_table(&task.params)?;
                let config = RunConfig {
                    params: GlParams {
                        eps: b.eps,
                        diff: b.diff,
                        noise: b.noise,
                    },
                    numerics: b.numerics,
                    scheme: b.scheme,
                    t_max: task.setting("t_max")?,
                    realizations: 1,
                    seed: task.seed,
                    sample_every: task.setting("sample_every")?,
                    snapshot_times: Vec::new(),
                };
                Ok(json!(gl_run(&config, &|_| {})?))
            }
            Protocol::GlNucleus => {
                let b: GlBase = from_table(&task.params)?;
                let config = NucleusConfig {
                    diff: b.diff,
                    noise: b.noise,
                    numerics: b.numerics,
                    scheme: b.scheme,
                    t_max: task.setting("t_max")?,
                    tol: task.setting("tol")?,
                    seed: task.seed,
                };
                Ok(json!(critical_radius(
                    &config,
                    task.setting("eps")?,
                    &|_| {}
                )?))
            }
        }
    }
}

/// An absorbing-state realization with checkpoints.
fn absorbing(
    task: &Task,
    ctx: &TaskContext<'_>,
    params: &Parameters,
    start: impl FnOnce() -> Result<AbsorbingRun, sim_plant::cell::CellError>,
) -> Result<serde_json::Value, TaskError> {
    let mut run = match ctx.resume() {
        Some((_, bytes)) => {
            let run = AbsorbingRun::from_bytes(bytes)?;
            if run.cell().params() != params || run.seed() != task.seed {
                return Err(TaskError::Failed(
                    "the checkpoint is of other parameters or another seed than the task".into(),
                ));
            }
            run
        }
        None => start()?,
    };
    let every = ctx.checkpoint_every();
    while !run.is_finished() {
        if ctx.stop_requested() {
            let p = run.periods_done();
            ctx.save(p, &run.to_bytes())?;
            return Err(TaskError::Interrupted { progress: p });
        }
        run.step()?;
        let p = run.periods_done();
        if p % every == 0 && !run.is_finished() {
            ctx.save(p, &run.to_bytes())?;
        }
    }
    let o = run.outcome();
    Ok(json!({
        "seed": o.seed,
        "gamma": run.cell().params().gamma(),
        "tau": o.tau,
        "t_end": o.t_end,
        "nucleus_grains": o.nucleus_grains,
        "in_phase_grains": o.in_phase_grains,
        "undecided": o.undecided,
        "events": o.events,
        "collisions": o.collisions,
        "k_n_end": run.cell().normalised_kinetic_energy(),
    }))
}

/// Events after which shakerd made the drive safe and stopped controlling.
const UNSAFE_ENDINGS: [&str; 6] = [
    "watchdog_tripped",
    "abort_gamma",
    "drive_error",
    "operator_abort",
    "sensor_implausible",
    "reconnect_gave_up",
];

/// How often a running child is checked against the stop flag.
const STOP_POLL: Duration = Duration::from_millis(100);
/// How long a child has to end after SIGTERM before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(30);

/// Runs `cmd` to its end, its output captured, or until `ctx` says stop: then the child
/// gets SIGTERM (shakerd's soft stop: drive to zero, log closed), and SIGKILL if it has not
/// ended within [`STOP_GRACE`]. A signal to the campaign thus reaches the run it started
/// (Slurm's USR1 before a time limit, `kill`, preemption). Returns the output and whether a
/// stop ended the child.
fn run_stoppable(
    cmd: &mut Command,
    ctx: &TaskContext<'_>,
) -> std::io::Result<(std::process::Output, bool)> {
    use std::io::Read;
    use std::process::Stdio;
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    /// Reads a pipe to its end on a thread of its own (a read error keeps what was read).
    fn drain<R: Read + Send + 'static>(pipe: Option<R>) -> std::thread::JoinHandle<Vec<u8>> {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            if let Some(mut p) = pipe {
                let _ = p.read_to_end(&mut buf);
            }
            buf
        })
    }
    let stdout = drain(child.stdout.take());
    let stderr = drain(child.stderr.take());
    let mut term_sent: Option<Instant> = None;
    let status = loop {
        // The child is reaped only here, so its pid cannot have been reused when it is
        // signalled below.
        if let Some(status) = child.try_wait()? {
            break status;
        }
        match term_sent {
            None if ctx.stop_requested() => {
                let pid = nix::unistd::Pid::from_raw(child.id() as i32);
                // ESRCH: it has just ended; the next try_wait reaps it.
                let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
                term_sent = Some(Instant::now());
            }
            Some(t) if t.elapsed() > STOP_GRACE => {
                child.kill()?;
                break child.wait()?;
            }
            _ => {}
        }
        std::thread::sleep(STOP_POLL);
    };
    let join = |h: std::thread::JoinHandle<Vec<u8>>| h.join().unwrap_or_default();
    let out = std::process::Output {
        status,
        stdout: join(stdout),
        stderr: join(stderr),
    };
    Ok((out, term_sent.is_some()))
}

/// `shakerd run` on the task's config, in the task's run folder.
fn closed_loop(task: &Task, ctx: &TaskContext<'_>) -> Result<serde_json::Value, TaskError> {
    let dir = ctx.run_dir()?;
    let mut params = task.params.clone();
    let run = params
        .entry("run")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let Some(run) = run.as_table_mut() else {
        return Err(TaskError::Failed(
            "the config's `run` is not a table".into(),
        ));
    };
    // The realization's seed is the run's seed.
    run.insert("seed".into(), toml::Value::Integer(task.seed as i64));
    let config = write_config(&dir, &params)?;
    // Each attempt logs into a folder of its own: an earlier attempt's log is kept.
    let attempt = (0..)
        .map(|k| dir.join(format!("attempt-{k}")))
        .find(|p| !p.exists())
        .unwrap_or_else(|| dir.join("attempt"));
    std::fs::create_dir_all(&attempt)?;
    let exe = shakerd();
    let mut cmd = Command::new(&exe);
    cmd.arg("run")
        .arg("--config")
        .arg(&config)
        .arg("--duration")
        .arg(task.setting("duration")?.to_string())
        .arg("--out")
        .arg(&attempt)
        .arg("--name")
        .arg(format!("task-{:06}", task.id))
        .arg("--json");
    let (out, stopped) = run_stoppable(&mut cmd, ctx)
        .map_err(|e| format!("running {}: {e} (set $SHAKERD)", exe.display()))?;
    std::fs::write(attempt.join("stderr.txt"), &out.stderr)?;
    if stopped {
        // Stopped by a signal: shakerd made the drive safe and ended early. The run is no
        // data point, and a shakerd run cannot be resumed, so the next attempt starts over;
        // its summary stays beside its log.
        if !out.stdout.is_empty() {
            std::fs::write(attempt.join("summary-stopped.json"), &out.stdout)?;
        }
        return Err(TaskError::Stopped);
    }
    let summary: Result<serde_json::Value, _> = serde_json::from_slice(&out.stdout);
    match (out.status.success(), summary) {
        (true, Ok(s)) => {
            std::fs::write(attempt.join("summary.json"), &out.stdout)?;
            // A run the daemon cut short is no data point: the drive was made safe.
            let ended_by = s["events"].as_array().and_then(|ev| {
                ev.iter()
                    .filter_map(|e| e.as_str())
                    .find(|k| UNSAFE_ENDINGS.contains(k) || k.contains("abort"))
            });
            match ended_by {
                Some(kind) => Err(TaskError::Failed(format!(
                    "shakerd's run ended with `{kind}` after {} s of device time (summary in {})",
                    s["device_s"],
                    attempt.join("summary.json").display()
                ))),
                None => Ok(s),
            }
        }
        (ok, s) => Err(TaskError::Failed(format!(
            "shakerd run {} ({}){}: {}",
            if ok {
                "printed no JSON summary"
            } else {
                "failed"
            },
            out.status,
            s.err().map(|e| format!(", {e}")).unwrap_or_default(),
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ))),
    }
}
