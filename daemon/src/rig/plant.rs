//! The in-process simulated plant as the rig: built from `[plant]`, its drive and trigger
//! box commanded in process, its ground truth recorded on `/truth`, and after the run the
//! stage analysis of what the grains did.

use std::collections::VecDeque;

use anyhow::{bail, Context, Result};
use drivers::{DriveOutput, SampleSource};
use serde::Serialize;
use sim_plant::plant::stages::{MeanSd, StageSummary, StageTracker};
use sim_plant::plant::{CellState, GroundTruth, Plant, PlantDrive, PlantTrigger, SharedPlant};

use super::{Rig, RunningSoFar};
use crate::config::Config;
use crate::record::records::TruthRecord;
use crate::runtime::{run_with, RunOptions, Summary};

/// The in-process plant as the control thread's devices.
struct PlantRig {
    plant: SharedPlant,
    drive: PlantDrive,
    trigger: PlantTrigger,
    truth: Vec<GroundTruth>,
    /// Periods drained but simulated past the control thread's time, in order: not yet known
    /// to be in the `running` phase (see [`PlantRig::stage_periods`]).
    ahead: VecDeque<GroundTruth>,
    /// The stage analysis of the summary, fed with the `running` phase's periods as they
    /// come (bounded memory, whatever the run's length).
    stages: StageTracker,
}

impl Rig for PlantRig {
    type Drive = PlantDrive;
    type Trigger = PlantTrigger;
    fn drive(&mut self) -> &mut PlantDrive {
        &mut self.drive
    }
    fn trigger(&mut self) -> &mut PlantTrigger {
        &mut self.trigger
    }
    /// Drains nothing while a paced run's source thread steps the MD (the records wait in
    /// the plant for the next batch, or for the run's last call, which waits): the control
    /// thread never waits on the MD. In virtual time the plant is always free.
    fn drain_truth(&mut self, out: &mut Vec<TruthRecord>, running: RunningSoFar, wait: bool) {
        self.truth.clear();
        match (wait, self.plant.try_lock()) {
            (_, Some(mut p)) => p.drain_truth(&mut self.truth),
            (true, None) => self.plant.lock().drain_truth(&mut self.truth),
            (false, None) => return,
        }
        self.stage_periods(running);
        out.extend(self.truth.iter().map(|g| TruthRecord {
            t_s: g.end_time_s,
            cycle: g.cycle,
            gamma: g.gamma,
            drive_v: g.drive_amplitude_v,
            amplifier_gain: g.amplifier_gain,
            electrical_power_w: g.electrical_power_w,
            power_into_grains_w: g.power_into_grains_w,
            k_n: g.kinetic_energy_normalised,
            state: match g.state {
                CellState::NoGrains => "no-grains",
                CellState::Fluid => "fluid",
                CellState::Absorbing => "absorbing",
            },
            absorbing: g.state == CellState::Absorbing,
            has_grains: g.state != CellState::NoGrains,
        }));
    }
}

impl PlantRig {
    /// Feed the stage analysis the periods just drained that end in the `running` phase, in
    /// order. A paced plant simulates ahead of the control thread (by at most the batches in
    /// the source queue), so a period may end after the control thread's time, before the
    /// phase has started or in it: it waits (in `ahead`) until the control thread has got
    /// there, or the stop leaves it out.
    fn stage_periods(&mut self, r: RunningSoFar) {
        let in_phase = |g: &GroundTruth| {
            r.start_s.is_some_and(|t0| g.end_time_s >= t0) && g.state != CellState::NoGrains
        };
        self.ahead.extend(self.truth.iter().copied());
        while let Some(g) = self.ahead.pop_front() {
            if g.end_time_s > r.end_s {
                self.ahead.push_front(g);
                break;
            }
            if in_phase(&g) {
                self.stages.push(&g);
            }
        }
        if r.stopped {
            self.ahead.clear();
        }
    }
}

/// `shakerd run` on the plant of `[plant]`.
pub(crate) fn run_plant(cfg: &Config, config_text: &str, opts: &RunOptions) -> Result<Summary> {
    let Some(plant_cfg) = cfg.plant.clone() else {
        bail!("the config has no [plant] table");
    };
    let mut plant_cfg = plant_cfg;
    // The rig is at rest when the daemon starts: the generator at the daemon's first drive.
    plant_cfg.initial_amplitude_v = cfg.supervisor.initial_amplitude_v;
    if let Some(p) = opts.paced {
        plant_cfg.pacing = if p {
            sim_plant::plant::config::Pacing::WallClock
        } else {
            sim_plant::plant::config::Pacing::Virtual
        };
    }
    let paced = plant_cfg.pacing == sim_plant::plant::config::Pacing::WallClock;
    let plant =
        Plant::from_config(&plant_cfg, cfg.run.seed).context("building the simulated plant")?;
    let stream = plant.stream_info().clone();
    let shared_plant = plant.into_shared();
    let truth_threshold = plant_cfg.truth.absorbing_below_kn;
    let rig = PlantRig {
        drive: shared_plant.drive(),
        trigger: shared_plant.trigger(),
        plant: shared_plant.clone(),
        truth: Vec::with_capacity(1024),
        ahead: VecDeque::new(),
        stages: StageTracker::new(truth_threshold, STAGE_WINDOW, STAGE_SETTLE),
    };
    let mut wd_drive = shared_plant.drive();
    let (mut summary, ctl, rig, _) = run_with(
        cfg,
        config_text,
        opts,
        rig,
        shared_plant.samples(),
        stream,
        paced,
        Box::new(move || wd_drive.make_safe().map_err(|e| e.to_string())),
        None,
    )?;
    let stages = ctl
        .running_so_far()
        .start_s
        .map(|_| stage_report(rig.stages.finish()))
        .filter(|r| r.periods > 0);
    summary.transitions = stages.as_ref().map_or(0, |r| {
        (r.transitions_to_absorbing + r.refluidizations) as u64
    });
    summary.stages = stages;
    summary.plant_drive_after_exit_v = {
        let mut p = shared_plant.lock();
        let t = p.time_s() + 2.0 / cfg.sensor.drive_frequency_hz;
        match p.advance_to(t) {
            Ok(()) => Some(p.drive_amplitude_v()),
            Err(e) => {
                tracing::warn!("advancing the plant after the run failed: {e}");
                None
            }
        }
    };
    Ok(summary)
}

/// `shakerd serve`'s check at start: the plant of `[plant]` builds.
pub(crate) fn probe(cfg: &Config) -> Result<String> {
    let Some(plant_cfg) = &cfg.plant else {
        bail!("the config has no [plant] table");
    };
    let plant =
        Plant::from_config(plant_cfg, cfg.run.seed).context("building the simulated plant")?;
    let s = plant.stream_info();
    Ok(format!(
        "the in-process simulated plant ([plant]), {} channels at {} Hz",
        s.channels.len(),
        s.sample_rate_hz
    ))
}

/// What the grains did during the `running` phase, and what the drive did about it.
#[derive(Debug, Clone, Serialize)]
pub struct StageReport {
    /// Drive periods analysed.
    pub periods: usize,
    /// Fluid → absorbing transitions.
    pub transitions_to_absorbing: usize,
    /// Absorbing → fluid refluidizations.
    pub refluidizations: usize,
    /// True Γ over settled fluid periods.
    pub gamma_fluid: MeanSd,
    /// True Γ over settled absorbing periods.
    pub gamma_absorbing: MeanSd,
    /// Drive amplitude V_s over settled fluid periods, in V.
    pub drive_fluid_v: MeanSd,
    /// Drive amplitude V_s over settled absorbing periods, in V.
    pub drive_absorbing_v: MeanSd,
    /// `drive_absorbing_v / drive_fluid_v − 1`, in %: the PID's answer to the grains'
    /// extra dissipation (the paper's `fig.voltagePID`). `None` unless both states have
    /// settled periods.
    pub drive_rise_percent: Option<f64>,
    /// Fraction of periods in absorbing stages.
    pub absorbing_fraction: f64,
}

/// Smoothing window of the stage detection, in drive periods (as `cellsim plant`'s default).
const STAGE_WINDOW: usize = 35;
/// Periods at the start of each stage left out of the per-state statistics (as `cellsim
/// plant`'s default).
pub const STAGE_SETTLE: usize = 105;

fn stage_report(sum: StageSummary) -> StageReport {
    let (df, da) = (sum.drive_fluid_v, sum.drive_absorbing_v);
    StageReport {
        periods: sum.cycles,
        transitions_to_absorbing: sum.transitions_to_absorbing,
        refluidizations: sum.refluidizations,
        gamma_fluid: sum.gamma_fluid,
        gamma_absorbing: sum.gamma_absorbing,
        drive_rise_percent: (df.n > 0 && da.n > 0 && df.mean > 0.0)
            .then(|| 100.0 * (da.mean / df.mean - 1.0)),
        drive_fluid_v: df,
        drive_absorbing_v: da,
        absorbing_fraction: sum.absorbing_fraction,
    }
}
