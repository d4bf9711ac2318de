//! Fluid and absorbing stages from per-period ground truth, and the Γ drop between them.
//!
//! The per-period normalised kinetic energy `K_n` is smoothed by a centred moving average of
//! `window_cycles` periods; the state switches to absorbing when the smoothed value falls
//! below `threshold` and back to fluid when it rises above `2·threshold` (hysteresis, so the
//! noise of a fluid near the threshold does not count as transitions). Γ statistics of a
//! stage skip its first `settle_cycles` periods (the amplifier's power loop and the grains
//! need them to settle). The drop of a transition is `1 − ⟨Γ⟩_absorbing/⟨Γ⟩_fluid` between a
//! fluid stage and the absorbing stage that follows it, both long enough to have settled.
//!
//! Durations: an absorbing stage that ends in a refluidization is a *residence*; a fluid
//! stage that ends in a transition is a fluidization time τ (the first one runs from the
//! start of the records). The last stage is cut by the end of the run (censored), so it is
//! left out of the duration lists but counted in the exponential (Poisson) estimates
//! `total time in the state / number of exits`, which use every stage.

use super::rig::GroundTruth;
use serde::Serialize;

/// Mean and standard deviation of a sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct MeanSd {
    /// Mean.
    pub mean: f64,
    /// Standard deviation (0 for fewer than two values).
    pub sd: f64,
    /// Number of values.
    pub n: usize,
}

impl MeanSd {
    /// Statistics of `values`.
    pub fn of(values: impl Iterator<Item = f64>) -> MeanSd {
        let (mut n, mut s, mut s2) = (0usize, 0.0, 0.0);
        for v in values {
            n += 1;
            s += v;
            s2 += v * v;
        }
        if n == 0 {
            return MeanSd::default();
        }
        let mean = s / n as f64;
        let var = if n > 1 {
            ((s2 - s * mean) / (n - 1) as f64).max(0.0)
        } else {
            0.0
        };
        MeanSd {
            mean,
            sd: var.sqrt(),
            n,
        }
    }
}

/// Order statistics of a list of stage durations, in drive periods.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct DurationStats {
    /// Number of durations.
    pub n: usize,
    /// Mean, in periods (0 without durations).
    pub mean: f64,
    /// Median, in periods (0 without durations).
    pub median: f64,
    /// Shortest, in periods (0 without durations).
    pub min: usize,
    /// Longest, in periods (0 without durations).
    pub max: usize,
}

impl DurationStats {
    /// Statistics of `periods`.
    pub fn of(periods: &[usize]) -> DurationStats {
        if periods.is_empty() {
            return DurationStats::default();
        }
        let mut v = periods.to_vec();
        v.sort_unstable();
        let n = v.len();
        let median = if n % 2 == 1 {
            v[n / 2] as f64
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2]) as f64
        };
        DurationStats {
            n,
            mean: v.iter().sum::<usize>() as f64 / n as f64,
            median,
            min: v[0],
            max: v[n - 1],
        }
    }
}

/// One stage.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stage {
    /// Absorbing (true) or fluid.
    pub absorbing: bool,
    /// First period index (into the records).
    pub start: usize,
    /// One past the last period index.
    pub end: usize,
    /// Γ over the stage after settling.
    pub gamma: MeanSd,
}

/// The stages of a run and what they say about the Γ drop.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageSummary {
    /// Periods analysed.
    pub cycles: usize,
    /// The stages in time order.
    pub stages: Vec<Stage>,
    /// Fluid → absorbing transitions.
    pub transitions_to_absorbing: usize,
    /// Absorbing → fluid refluidizations.
    pub refluidizations: usize,
    /// Γ over every settled fluid period.
    pub gamma_fluid: MeanSd,
    /// Γ over every settled absorbing period.
    pub gamma_absorbing: MeanSd,
    /// Relative Γ drop of each transition with settled stages on both sides, in %.
    pub drops_percent: Vec<f64>,
    /// Mean of `drops_percent`, in % (NaN-free: 0 when there is none).
    pub mean_drop_percent: f64,
    /// Mean power into the grains over fluid / absorbing periods, in W.
    pub power_into_grains_fluid_w: f64,
    /// See `power_into_grains_fluid_w`.
    pub power_into_grains_absorbing_w: f64,
    /// Mean added mass of the grains' reaction over fluid / absorbing periods, in kg.
    pub grain_added_mass_fluid_kg: f64,
    /// See `grain_added_mass_fluid_kg`.
    pub grain_added_mass_absorbing_kg: f64,
    /// Fraction of periods in absorbing stages.
    pub absorbing_fraction: f64,
    /// Durations of the absorbing stages that ended in a refluidization, in periods.
    pub residences_periods: Vec<usize>,
    /// Statistics of `residences_periods`.
    pub residence: DurationStats,
    /// Durations of the fluid stages that ended in a transition to absorbing, in periods.
    pub fluid_periods: Vec<usize>,
    /// Statistics of `fluid_periods`.
    pub fluid: DurationStats,
    /// Mean residence for exponentially distributed residences, with the censored last
    /// stage: periods in absorbing stages / refluidizations (None without refluidization).
    pub residence_mean_exp_periods: Option<f64>,
    /// Mean fluidization time ⟨τ⟩ estimated the same way: periods in fluid stages /
    /// transitions to absorbing (None without transition).
    pub tau_mean_exp_periods: Option<f64>,
}

/// Split `records` into stages (see the module doc).
pub fn stages(
    records: &[GroundTruth],
    threshold: f64,
    window_cycles: usize,
    settle_cycles: usize,
) -> StageSummary {
    let n = records.len();
    let half = window_cycles / 2;
    let mut prefix = vec![0.0; n + 1];
    for (i, r) in records.iter().enumerate() {
        prefix[i + 1] = prefix[i] + r.kinetic_energy_normalised;
    }
    let mut stages: Vec<Stage> = Vec::new();
    let mut absorbing = false;
    let mut start = 0;
    for i in 0..n {
        let (a, b) = (i.saturating_sub(half), (i + half + 1).min(n));
        let s = (prefix[b] - prefix[a]) / (b - a) as f64;
        let next = if i == 0 {
            s < threshold
        } else if absorbing {
            s <= 2.0 * threshold
        } else {
            s < threshold
        };
        if i > 0 && next != absorbing {
            stages.push(stage(
                records,
                absorbing,
                start,
                i,
                settle_cycles,
                window_cycles,
            ));
            start = i;
        }
        absorbing = next;
    }
    if n > 0 {
        stages.push(stage(records, absorbing, start, n, settle_cycles, 0));
    }
    let last = stages.len().saturating_sub(1);
    let settled = |want: bool| {
        stages
            .iter()
            .enumerate()
            .filter(move |(_, s)| s.absorbing == want)
            .flat_map(move |(k, s)| {
                let tail = if k == last { 0 } else { window_cycles };
                records[settled_range(s.start, s.end, settle_cycles, tail)].iter()
            })
    };
    let gamma_fluid = MeanSd::of(settled(false).map(|r| r.gamma));
    let gamma_absorbing = MeanSd::of(settled(true).map(|r| r.gamma));
    let power_fluid = MeanSd::of(settled(false).map(|r| r.power_into_grains_w)).mean;
    let power_abs = MeanSd::of(settled(true).map(|r| r.power_into_grains_w)).mean;
    let mass_fluid = MeanSd::of(settled(false).map(|r| r.grain_added_mass_kg)).mean;
    let mass_abs = MeanSd::of(settled(true).map(|r| r.grain_added_mass_kg)).mean;
    let mut drops = Vec::new();
    for w in stages.windows(2) {
        if !w[0].absorbing && w[1].absorbing && w[0].gamma.n > 0 && w[1].gamma.n > 0 {
            drops.push(100.0 * (1.0 - w[1].gamma.mean / w[0].gamma.mean));
        }
    }
    let abs_cycles: usize = stages
        .iter()
        .filter(|s| s.absorbing)
        .map(|s| s.end - s.start)
        .sum();
    let fluid_cycles: usize = stages
        .iter()
        .filter(|s| !s.absorbing)
        .map(|s| s.end - s.start)
        .sum();
    // A stage followed by another one ended by a switch of state (not by the run's end).
    let ended = |want: bool| -> Vec<usize> {
        stages
            .windows(2)
            .filter(|w| w[0].absorbing == want)
            .map(|w| w[0].end - w[0].start)
            .collect()
    };
    let residences = ended(true);
    let fluid_periods = ended(false);
    let exits = |cycles: usize, count: usize| (count > 0).then(|| cycles as f64 / count as f64);
    StageSummary {
        cycles: n,
        transitions_to_absorbing: stages
            .windows(2)
            .filter(|w| !w[0].absorbing && w[1].absorbing)
            .count(),
        refluidizations: stages
            .windows(2)
            .filter(|w| w[0].absorbing && !w[1].absorbing)
            .count(),
        gamma_fluid,
        gamma_absorbing,
        mean_drop_percent: if drops.is_empty() {
            0.0
        } else {
            drops.iter().sum::<f64>() / drops.len() as f64
        },
        drops_percent: drops,
        power_into_grains_fluid_w: power_fluid,
        power_into_grains_absorbing_w: power_abs,
        grain_added_mass_fluid_kg: mass_fluid,
        grain_added_mass_absorbing_kg: mass_abs,
        absorbing_fraction: if n > 0 {
            abs_cycles as f64 / n as f64
        } else {
            0.0
        },
        residence: DurationStats::of(&residences),
        fluid: DurationStats::of(&fluid_periods),
        residence_mean_exp_periods: exits(abs_cycles, residences.len()),
        tau_mean_exp_periods: exits(fluid_cycles, fluid_periods.len()),
        residences_periods: residences,
        fluid_periods,
        stages,
    }
}

fn settled_range(start: usize, end: usize, settle: usize, tail: usize) -> std::ops::Range<usize> {
    let a = (start + settle).min(end);
    let b = end.saturating_sub(tail).max(a);
    a..b
}

fn stage(
    records: &[GroundTruth],
    absorbing: bool,
    start: usize,
    end: usize,
    settle: usize,
    tail: usize,
) -> Stage {
    Stage {
        absorbing,
        start,
        end,
        gamma: MeanSd::of(
            records[settled_range(start, end, settle, tail)]
                .iter()
                .map(|r| r.gamma),
        ),
    }
}
