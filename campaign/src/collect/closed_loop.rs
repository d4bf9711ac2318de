//! Closed-loop campaigns: the simulated rig under the PID, per grid point summed over its
//! seeds, and ⟨τ⟩(Γ) per variant (a grid point without `control.setpoint`) fitted with the
//! experiment's laws, as `shakerd analyze` fits a rig's.
//!
//! Each run reports its running phase's stages (`stages` in `shakerd run --json`): drive
//! periods, transitions to the absorbing state, refluidizations and the fraction of periods
//! absorbing. A point's ⟨τ⟩ is the rate estimate of a Poisson process, the fluid periods of
//! all its runs over their transitions (each run's last, unfinished stage counts as
//! exposure: the censored maximum-likelihood mean of exponential stages), with the
//! standard error τ̂/√k. A point without a transition gets the one-sided 95 % lower bound
//! E/ln 20 instead and is left out of the fit.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use super::{bad_output, by_point, figures, fit_tau_of_gamma, label, num, variants};
use super::{Figure, Point, Tables};
use crate::store::TaskResult;
use crate::CampaignError;

/// The grid key of the held Γ.
const SETPOINT: &str = "control.setpoint";

/// The closed-loop runs of one grid point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClosedLoopPoint {
    /// The grid point.
    pub point: Point,
    /// Realizations.
    pub runs: usize,
    /// The setpoint the PID held.
    pub setpoint: f64,
    /// Γ measured over the running phase, mean over the runs.
    pub gamma: f64,
    /// Its scatter in % of the setpoint, mean over the runs.
    pub gamma_std_percent: f64,
    /// Drive periods of the running phases, all runs.
    pub periods: f64,
    /// Of them, periods in fluid stages.
    pub fluid_periods: f64,
    /// Transitions to the absorbing state, all runs.
    pub transitions: u64,
    /// Refluidizations, all runs.
    pub refluidizations: u64,
    /// ⟨τ⟩ in drive periods: fluid periods / transitions (`None` without a transition).
    pub tau: Option<f64>,
    /// Its standard error, τ̂/√k.
    pub tau_std_error: Option<f64>,
    /// One-sided 95 % lower bound on ⟨τ⟩ when no run made a transition: E / ln 20.
    pub tau_lower_bound_95: Option<f64>,
    /// Mean residence in the absorbing state, periods: absorbing periods / refluidizations.
    pub residence: Option<f64>,
    /// V_s in the absorbing state over V_s in the fluid, − 1, in %: mean over the runs that
    /// had both.
    pub drive_rise_percent: Option<f64>,
    /// Every numeric output, mean and standard deviation over the runs.
    pub figures: BTreeMap<String, Figure>,
}

fn number(r: &TaskResult, path: &[&str]) -> Result<f64, CampaignError> {
    let mut v = &r.output;
    for key in path {
        v = &v[*key];
    }
    v.as_f64()
        .ok_or_else(|| bad_output(r, &format!("summary without `{}`", path.join("."))))
}

/// The tables of a closed-loop campaign.
pub(super) fn closed_loop(results: &[TaskResult]) -> Result<Tables, CampaignError> {
    let mut points = Vec::new();
    for (point, rs) in by_point(results) {
        let (mut gamma, mut scatter, mut periods, mut fluid) = (0.0, 0.0, 0.0, 0.0);
        let (mut transitions, mut refluidizations) = (0.0, 0.0);
        let mut rises = Vec::new();
        for r in &rs {
            gamma += number(r, &["gamma_mean"])?;
            scatter += number(r, &["gamma_std_percent"])?;
            let p = number(r, &["stages", "periods"])?;
            let absorbing = number(r, &["stages", "absorbing_fraction"])?;
            periods += p;
            fluid += (p * (1.0 - absorbing)).round();
            transitions += number(r, &["stages", "transitions_to_absorbing"])?;
            refluidizations += number(r, &["stages", "refluidizations"])?;
            if let Some(x) = r.output["stages"]["drive_rise_percent"].as_f64() {
                rises.push(x);
            }
        }
        let n = rs.len() as f64;
        let tau = (transitions > 0.0).then(|| fluid / transitions);
        points.push(ClosedLoopPoint {
            setpoint: number(rs[0], &["setpoint"])?,
            runs: rs.len(),
            gamma: gamma / n,
            gamma_std_percent: scatter / n,
            periods,
            fluid_periods: fluid,
            transitions: transitions as u64,
            refluidizations: refluidizations as u64,
            tau,
            tau_std_error: tau.map(|t| t / transitions.sqrt()),
            tau_lower_bound_95: (transitions == 0.0).then(|| fluid / 20f64.ln()),
            residence: (refluidizations > 0.0).then(|| (periods - fluid) / refluidizations),
            drive_rise_percent: (!rises.is_empty())
                .then(|| rises.iter().sum::<f64>() / rises.len() as f64),
            figures: figures(&rs),
            point,
        });
    }
    let refs: Vec<&Point> = points.iter().map(|p| &p.point).collect();
    let tau_of_gamma = fit_tau_of_gamma(
        variants(&refs, SETPOINT),
        |i| points[i].gamma,
        |i| points[i].tau.zip(points[i].tau_std_error),
        |i| {
            let p = &points[i];
            format!(
                "no transition in {} fluid periods, ⟨τ⟩ > {} T",
                p.fluid_periods,
                num(p.tau_lower_bound_95, 0)
            )
        },
    );
    Ok(Tables::ClosedLoop {
        points,
        tau_of_gamma,
    })
}

/// The points' table, one line each.
pub(super) fn write_points(s: &mut String, points: &[ClosedLoopPoint]) {
    let _ = writeln!(
        s,
        "\n{:<34} {:>5} {:>8} {:>7} {:>8} {:>6} {:>10} {:>8} {:>10} {:>8}",
        "point", "runs", "Γ", "sd %", "periods", "trans.", "⟨τ⟩ T", "s.e.", "residence", "V_s %"
    );
    for p in points {
        let tau = match (p.tau, p.tau_lower_bound_95) {
            (Some(t), _) => format!("{t:.0}"),
            (None, b) => format!("> {}", num(b, 0)),
        };
        let _ = writeln!(
            s,
            "{:<34} {:>5} {:>8.4} {:>7.3} {:>8} {:>6} {:>10} {:>8} {:>10} {:>8}",
            label(&p.point),
            p.runs,
            p.gamma,
            p.gamma_std_percent,
            p.periods,
            p.transitions,
            tau,
            num(p.tau_std_error, 0),
            num(p.residence, 0),
            num(p.drive_rise_percent, 2)
        );
    }
}
