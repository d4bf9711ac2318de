//! The relay experiment of `shakerd tune` on the control path.
//!
//! Once the run is `running`, the PID first holds the setpoint for `settle_s`; over the
//! second half of that time the drive it needs (the relay's bias) and the scatter of Γ (the
//! noise the hysteresis must ride over) are measured. Then a [`pid::Relay`] replaces the PID:
//! the drive is `bias ± d` on the sign of `setpoint − Γ`, through the one drive limiter like
//! any command, for `skip + periods` complete periods (or `max_s`, whichever comes first).
//! The PID takes over again bumplessly and the run soft-stops with the limit cycle measured
//! ([`pid::LimitCycle`]) or the reason there was none.

use pid::{LimitCycle, Relay, RelaySample};
use serde::Serialize;

use crate::control::Stats;

/// What `shakerd tune` asks of the relay experiment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelaySettings {
    /// Time the PID holds the setpoint before the relay, in s of device time.
    pub settle_s: f64,
    /// Relay half swing `d`, in V; `None`: [`DEFAULT_SWING_FRACTION`] of the bias.
    pub amplitude_v: Option<f64>,
    /// Hysteresis `ε`, in Γ; `None`: [`HYSTERESIS_SIGMAS`] standard deviations of Γ while
    /// the PID held it.
    pub hysteresis: Option<f64>,
    /// Periods left out at the start of the relay (its transient).
    pub skip: usize,
    /// Periods measured after them.
    pub periods: usize,
    /// Longest relay stage, in s of device time.
    pub max_s: f64,
    /// Times the relay may start again after the load changed under it.
    pub restarts: u32,
}

/// A half period longer than this many times the mean half period so far means the relay
/// is stuck: the plant's static gain moved (the grains changed state) and the bias no
/// longer lies between the two outputs' equilibria.
pub const STUCK_HALF_PERIODS: f64 = 4.0;

/// Default relay half swing, as a fraction of the settled drive.
pub const DEFAULT_SWING_FRACTION: f64 = 0.02;
/// Default hysteresis, in standard deviations of the settled Γ.
pub const HYSTERESIS_SIGMAS: f64 = 2.0;

impl Default for RelaySettings {
    fn default() -> Self {
        RelaySettings {
            settle_s: 4.0,
            amplitude_v: None,
            hysteresis: None,
            skip: 3,
            periods: 20,
            max_s: 20.0,
            restarts: 3,
        }
    }
}

/// What the experiment found, for the run's summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RelayReport {
    /// The drive the PID settled at (the relay's bias), in V.
    pub bias_v: f64,
    /// The relay's half swing `d`, in V.
    pub amplitude_v: f64,
    /// The hysteresis `ε`, in Γ.
    pub hysteresis: f64,
    /// Standard deviation of Γ while the PID held it before the relay.
    pub settled_gamma_sd: f64,
    /// Device time the relay started and stopped, in s.
    pub relay_window_s: (f64, f64),
    /// Times the relay was stuck (the load changed) and started again after settling.
    pub restarts: u32,
    /// The limit cycle, if one was found.
    pub cycle: Option<CycleReport>,
    /// Why there is no limit cycle.
    pub error: Option<String>,
}

/// [`pid::LimitCycle`] as the summary reports it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleReport {
    /// Complete periods measured.
    pub periods: usize,
    /// Ultimate period `Tu`, in s.
    pub period_s: f64,
    /// Scatter of the periods, in s.
    pub period_sd_s: f64,
    /// Half swing of Γ.
    pub amplitude: f64,
    /// Fraction of a period at the high drive.
    pub duty_high: f64,
    /// Mean Γ during the cycle.
    pub mean_gamma: f64,
    /// Ultimate gain `Ku` from the fundamentals, in V per unit Γ.
    pub ultimate_gain_v: f64,
    /// The classic `4d/(πa)`, in V per unit Γ.
    pub ultimate_gain_peak_v: f64,
    /// Phase of Γ against the drive at `2π/Tu`, in degrees.
    pub phase_deg: f64,
}

impl From<LimitCycle> for CycleReport {
    fn from(c: LimitCycle) -> Self {
        CycleReport {
            periods: c.periods,
            period_s: c.period_s,
            period_sd_s: c.period_sd_s,
            amplitude: c.amplitude,
            duty_high: c.duty_high,
            mean_gamma: c.mean_y,
            ultimate_gain_v: c.ultimate_gain,
            ultimate_gain_peak_v: c.ultimate_gain_peak,
            phase_deg: c.phase_rad.to_degrees(),
        }
    }
}

enum Stage {
    /// The PID holds the setpoint; the second half is measured.
    Settling {
        /// The first update it saw.
        since_s: Option<f64>,
        drive: Stats,
        gamma: Stats,
    },
    /// The relay drives.
    Relaying {
        relay: Relay,
        since_s: f64,
        settled_sd: f64,
        series: Vec<RelaySample>,
        ups: usize,
        /// Switches so far and the time of the last one.
        switches: usize,
        last_switch_s: f64,
        pending: Option<(f64, f64, bool)>,
    },
    Done,
}

fn settling() -> Stage {
    Stage::Settling {
        since_s: None,
        drive: Stats::default(),
        gamma: Stats::default(),
    }
}

/// What the relay experiment asks of the control path at an update.
#[derive(Debug, Clone, PartialEq)]
pub enum RelayStep {
    /// The PID drives (settling, or the experiment is over).
    Pid,
    /// Drive this (V); report what was applied through [`RelayTest::applied`].
    Drive(f64),
    /// The relay began with this update (report the drive through [`RelayTest::applied`]).
    Started {
        /// The relay's first drive, in V.
        drive_v: f64,
        /// Its bias, in V.
        bias_v: f64,
        /// Its half swing, in V.
        amplitude_v: f64,
        /// Its hysteresis, in Γ.
        hysteresis: f64,
    },
    /// The relay was stuck on one side (the reason given): the PID drives and settles again
    /// before the relay restarts.
    Restarted(String),
    /// The relay stage ended at this update; the PID drives again.
    Finished,
}

/// The experiment's state on the control path.
pub struct RelayTest {
    settings: RelaySettings,
    stage: Stage,
    restarts: u32,
    report: Option<RelayReport>,
}

impl RelayTest {
    /// An experiment that starts with the running phase.
    pub fn new(settings: RelaySettings) -> RelayTest {
        RelayTest {
            settings,
            stage: settling(),
            restarts: 0,
            report: None,
        }
    }

    /// Whether the relay (not the PID) drives.
    pub fn relaying(&self) -> bool {
        matches!(self.stage, Stage::Relaying { .. })
    }

    /// The result, once the relay stage is over.
    pub fn report(&self) -> Option<&RelayReport> {
        self.report.as_ref()
    }

    /// One update of the running phase at device time `t_s`: Γ (mean over the update),
    /// the setpoint, and the drive now applied.
    pub fn step(&mut self, t_s: f64, gamma: f64, setpoint: f64, drive_v: f64) -> RelayStep {
        let s = self.settings;
        match &mut self.stage {
            Stage::Settling {
                since_s,
                drive,
                gamma: g,
            } => {
                let age = t_s - *since_s.get_or_insert(t_s);
                if age >= 0.5 * s.settle_s {
                    drive.push(drive_v);
                    g.push(gamma);
                }
                if age < s.settle_s || drive.n < 2 {
                    return RelayStep::Pid;
                }
                let bias_v = drive.mean;
                let settled_sd = g.std();
                let amplitude_v = s.amplitude_v.unwrap_or(DEFAULT_SWING_FRACTION * bias_v);
                let hysteresis = s.hysteresis.unwrap_or(HYSTERESIS_SIGMAS * settled_sd);
                let Ok(mut relay) = Relay::new(bias_v, amplitude_v, hysteresis) else {
                    self.finish(
                        (t_s, t_s),
                        (bias_v, amplitude_v, hysteresis, settled_sd),
                        Err(format!(
                            "no relay: bias {bias_v} V, half swing {amplitude_v} V, \
                             hysteresis {hysteresis}"
                        )),
                    );
                    return RelayStep::Finished;
                };
                let v = relay.output(setpoint - gamma);
                let high = relay.is_high();
                self.stage = Stage::Relaying {
                    relay,
                    since_s: t_s,
                    settled_sd,
                    series: Vec::with_capacity(4096),
                    ups: 0,
                    switches: 0,
                    last_switch_s: t_s,
                    pending: Some((t_s, gamma, high)),
                };
                RelayStep::Started {
                    drive_v: v,
                    bias_v,
                    amplitude_v,
                    hysteresis,
                }
            }
            Stage::Relaying {
                relay,
                since_s,
                settled_sd,
                series,
                ups,
                switches,
                last_switch_s,
                pending,
            } => {
                let was_high = relay.is_high();
                let v = relay.output(setpoint - gamma);
                if relay.is_high() != was_high {
                    *switches += 1;
                    *last_switch_s = t_s;
                    if relay.is_high() {
                        *ups += 1;
                    }
                }
                // The first switch can take a while (the first half swing from the bias).
                let half = (*last_switch_s - *since_s) / (*switches).max(1) as f64;
                let stuck = t_s - *last_switch_s;
                if *switches >= 2 && stuck > STUCK_HALF_PERIODS * half {
                    if self.restarts < s.restarts {
                        self.restarts += 1;
                        let why = format!(
                            "relay stuck {} for {stuck:.3} s (mean half period {half:.3} s): \
                             the load changed; the PID settles again (restart {} of {})",
                            if was_high { "high" } else { "low" },
                            self.restarts,
                            s.restarts
                        );
                        self.stage = settling();
                        return RelayStep::Restarted(why);
                    }
                    let why = format!(
                        "relay stuck for {stuck:.3} s (mean half period {half:.3} s) after \
                         {} restarts: the load keeps changing",
                        self.restarts
                    );
                    let params = (
                        relay.bias(),
                        relay.amplitude(),
                        relay.hysteresis(),
                        *settled_sd,
                    );
                    let window = (*since_s, t_s);
                    self.finish(window, params, Err(why));
                    return RelayStep::Finished;
                }
                let complete = ups.saturating_sub(1);
                if complete >= s.skip + s.periods || t_s - *since_s >= s.max_s {
                    // This update's measurement closes the last period.
                    series.push(RelaySample {
                        t_s,
                        y: gamma,
                        u: drive_v,
                        high: relay.is_high(),
                    });
                    let params = (
                        relay.bias(),
                        relay.amplitude(),
                        relay.hysteresis(),
                        *settled_sd,
                    );
                    let window = (*since_s, t_s);
                    let result = LimitCycle::from_series(
                        series,
                        relay.amplitude(),
                        relay.hysteresis(),
                        s.skip,
                        s.periods,
                    )
                    .map_err(|e| e.to_string());
                    self.finish(window, params, result);
                    return RelayStep::Finished;
                }
                *pending = Some((t_s, gamma, relay.is_high()));
                RelayStep::Drive(v)
            }
            Stage::Done => RelayStep::Pid,
        }
    }

    /// The drive the limiter let through for the relay's last command.
    pub fn applied(&mut self, drive_v: f64) {
        if let Stage::Relaying {
            series, pending, ..
        } = &mut self.stage
        {
            if let Some((t_s, y, high)) = pending.take() {
                series.push(RelaySample {
                    t_s,
                    y,
                    u: drive_v,
                    high,
                });
            }
        }
    }

    fn finish(
        &mut self,
        relay_window_s: (f64, f64),
        (bias_v, amplitude_v, hysteresis, settled_gamma_sd): (f64, f64, f64, f64),
        result: Result<LimitCycle, String>,
    ) {
        let (cycle, error) = match result {
            Ok(c) => (Some(c.into()), None),
            Err(e) => (None, Some(e)),
        };
        self.report = Some(RelayReport {
            bias_v,
            amplitude_v,
            hysteresis,
            settled_gamma_sd,
            relay_window_s,
            restarts: self.restarts,
            cycle,
            error,
        });
        self.stage = Stage::Done;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plant `y = k · u` one update late; while the PID should drive, the test drives the
    /// exact equilibrium `r / k`, as a settled PID would.
    fn run(settings: RelaySettings, k_at: impl Fn(f64) -> f64) -> (RelayTest, Vec<RelayStep>) {
        let (r, dt) = (2.75, 1.0 / 70.0);
        let mut test = RelayTest::new(settings);
        let (mut u, mut y) = (r / k_at(0.0), r);
        let mut steps = Vec::new();
        for i in 0..10_000 {
            let t = i as f64 * dt;
            let step = test.step(t, y, r, u);
            let next = match step {
                RelayStep::Drive(v) | RelayStep::Started { drive_v: v, .. } => {
                    test.applied(v);
                    v
                }
                _ => r / k_at(t),
            };
            let done = step == RelayStep::Finished;
            steps.push(step);
            if done {
                break;
            }
            y = k_at(t) * u;
            u = next;
        }
        (test, steps)
    }

    #[test]
    fn a_load_change_under_the_relay_restarts_it_after_settling_again() {
        let s = RelaySettings {
            settle_s: 1.0,
            hysteresis: Some(0.001),
            ..RelaySettings::default()
        };
        // The gain drops by 8 % (the grains synchronize) 0.3 s into the relay, which starts
        // at 1 s: with the old bias the relay can no longer bring Γ up to the setpoint.
        let (test, steps) = run(s, |t| if t < 1.3 { 0.84 } else { 0.84 / 1.08 });
        let restarts: Vec<_> = steps
            .iter()
            .filter_map(|s| match s {
                RelayStep::Restarted(why) => Some(why.clone()),
                _ => None,
            })
            .collect();
        assert_eq!(restarts.len(), 1, "{restarts:?}");
        assert!(restarts[0].contains("stuck"), "{}", restarts[0]);
        let r = test.report().unwrap();
        assert_eq!(r.restarts, 1);
        let c = r.cycle.expect("a limit cycle after the restart");
        // The pure one-update delay with a relay: a period of 4 updates, Γ ± k·d.
        assert!((c.period_s * 70.0 - 4.0).abs() < 1e-6, "{c:?}");
        assert!(
            (r.bias_v - 2.75 / (0.84 / 1.08)).abs() < 1e-9,
            "the new equilibrium"
        );
        assert_eq!(c.periods, 20);
    }

    #[test]
    fn a_load_that_keeps_changing_ends_the_experiment_with_the_reason() {
        let s = RelaySettings {
            settle_s: 0.5,
            hysteresis: Some(0.001),
            restarts: 2,
            ..RelaySettings::default()
        };
        // The gain steps every 0.9 s: every relay stage gets stuck.
        let (test, steps) = run(s, |t| {
            if ((t / 0.9) as u64).is_multiple_of(2) {
                0.84
            } else {
                0.74
            }
        });
        assert_eq!(
            steps
                .iter()
                .filter(|s| matches!(s, RelayStep::Restarted(_)))
                .count(),
            2
        );
        let r = test.report().unwrap();
        assert!(r.cycle.is_none());
        assert!(
            r.error.as_deref().unwrap().contains("after 2 restarts"),
            "{r:?}"
        );
    }
}
