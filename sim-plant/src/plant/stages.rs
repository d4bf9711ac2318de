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

use std::collections::VecDeque;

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
        let mut a = Accum::default();
        for v in values {
            a.push(v);
        }
        a.get()
    }
}

/// The running sums behind a [`MeanSd`], added to in order.
#[derive(Debug, Clone, Copy, Default)]
struct Accum {
    n: usize,
    s: f64,
    s2: f64,
}

impl Accum {
    fn push(&mut self, v: f64) {
        self.n += 1;
        self.s += v;
        self.s2 += v * v;
    }

    fn get(&self) -> MeanSd {
        let (n, s, s2) = (self.n, self.s, self.s2);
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
    /// Drive amplitude at the amplifier input over every settled fluid period, in V.
    pub drive_fluid_v: MeanSd,
    /// The same over every settled absorbing period, in V.
    pub drive_absorbing_v: MeanSd,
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
    let mut t = StageTracker::new(threshold, window_cycles, settle_cycles);
    for r in records {
        t.push(r);
    }
    t.finish()
}

/// Sums over the settled periods of one state.
#[derive(Debug, Clone, Copy, Default)]
struct StateSums {
    gamma: Accum,
    power: Accum,
    mass: Accum,
    drive: Accum,
}

/// [`stages`] one record at a time, in memory bounded by the window: a run of any length
/// keeps its stage list and a few dozen records, not its history. A period's state is
/// decided once the centred window around it is complete (`window_cycles / 2` records
/// later), and a period's place in the statistics once it can no longer fall in the last
/// `window_cycles` periods of a stage that a switch ends (those are left out, as the
/// smoothing lags the switch). The same records give the same summary, bit for bit, as
/// the batch definition of the module doc.
#[derive(Debug, Clone)]
pub struct StageTracker {
    threshold: f64,
    window: usize,
    settle: usize,
    half: usize,
    /// Records pushed.
    n: usize,
    /// Prefix sums of K_n: `prefix[k - prefix_base]` is the sum over records `0..k`.
    prefix: VecDeque<f64>,
    prefix_base: usize,
    /// Records of the current stage whose place is not decided yet, with their index.
    pending: VecDeque<(usize, GroundTruth)>,
    /// Next period whose state is to be decided.
    decided: usize,
    absorbing: bool,
    start: usize,
    current: Accum,
    stages: Vec<Stage>,
    /// Fluid, absorbing.
    sums: [StateSums; 2],
}

impl StageTracker {
    /// A tracker with the parameters of [`stages`].
    pub fn new(threshold: f64, window_cycles: usize, settle_cycles: usize) -> StageTracker {
        StageTracker {
            threshold,
            window: window_cycles,
            settle: settle_cycles,
            half: window_cycles / 2,
            n: 0,
            prefix: VecDeque::from([0.0]),
            prefix_base: 0,
            pending: VecDeque::new(),
            decided: 0,
            absorbing: false,
            start: 0,
            current: Accum::default(),
            stages: Vec::new(),
            sums: [StateSums::default(); 2],
        }
    }

    /// Records pushed so far.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether no record was pushed.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The next period's record.
    pub fn push(&mut self, r: &GroundTruth) {
        let last = *self.prefix.back().expect("prefix holds prefix[n]");
        self.prefix.push_back(last + r.kinetic_energy_normalised);
        self.pending.push_back((self.n, *r));
        self.n += 1;
        while self.decided + self.half < self.n {
            self.decide(self.decided + self.half + 1);
        }
        // prefix[a] with a = i − half is the oldest the next decision reads.
        let keep = self.decided.saturating_sub(self.half);
        while self.prefix_base < keep {
            self.prefix.pop_front();
            self.prefix_base += 1;
        }
    }

    fn prefix_at(&self, k: usize) -> f64 {
        self.prefix[k - self.prefix_base]
    }

    /// Decide period `i = self.decided`, its window ending before record `b`.
    fn decide(&mut self, b: usize) {
        let i = self.decided;
        let a = i.saturating_sub(self.half);
        let s = (self.prefix_at(b) - self.prefix_at(a)) / (b - a) as f64;
        let next = if i == 0 {
            s < self.threshold
        } else if self.absorbing {
            s <= 2.0 * self.threshold
        } else {
            s < self.threshold
        };
        if i > 0 && next != self.absorbing {
            // The stage [start, i) ends: its last `window` periods are left out.
            self.commit_below(i.saturating_sub(self.window));
            while self.pending.front().is_some_and(|(k, _)| *k < i) {
                self.pending.pop_front();
            }
            self.stages.push(Stage {
                absorbing: self.absorbing,
                start: self.start,
                end: i,
                gamma: self.current.get(),
            });
            self.current = Accum::default();
            self.start = i;
        }
        self.absorbing = next;
        self.decided += 1;
        // The stage goes on past i: periods `window` or more before i + 1 are settled.
        self.commit_below((i + 1).saturating_sub(self.window));
    }

    /// Put the current stage's pending periods below `end` into the statistics (those
    /// within its first `settle` periods are dropped).
    fn commit_below(&mut self, end: usize) {
        while let Some(&(k, r)) = self.pending.front() {
            if k >= end {
                break;
            }
            self.pending.pop_front();
            if k < self.start + self.settle {
                continue;
            }
            self.current.push(r.gamma);
            let st = &mut self.sums[usize::from(self.absorbing)];
            st.gamma.push(r.gamma);
            st.power.push(r.power_into_grains_w);
            st.mass.push(r.grain_added_mass_kg);
            st.drive.push(r.drive_amplitude_v);
        }
    }

    /// The summary of every record pushed (the last stage is cut by the end of the
    /// records and keeps its last periods).
    pub fn finish(mut self) -> StageSummary {
        let n = self.n;
        while self.decided < n {
            self.decide(n);
        }
        if n > 0 {
            self.commit_below(n);
            self.stages.push(Stage {
                absorbing: self.absorbing,
                start: self.start,
                end: n,
                gamma: self.current.get(),
            });
        }
        summarise(n, self.stages, &self.sums)
    }
}

fn summarise(n: usize, stages: Vec<Stage>, sums: &[StateSums; 2]) -> StageSummary {
    let [fluid, abs] = sums;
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
        gamma_fluid: fluid.gamma.get(),
        gamma_absorbing: abs.gamma.get(),
        drive_fluid_v: fluid.drive.get(),
        drive_absorbing_v: abs.drive.get(),
        mean_drop_percent: if drops.is_empty() {
            0.0
        } else {
            drops.iter().sum::<f64>() / drops.len() as f64
        },
        drops_percent: drops,
        power_into_grains_fluid_w: fluid.power.get().mean,
        power_into_grains_absorbing_w: abs.power.get().mean,
        grain_added_mass_fluid_kg: fluid.mass.get().mean,
        grain_added_mass_absorbing_kg: abs.mass.get().mean,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::rig::CellState;
    use proptest::prelude::*;

    /// The batch definition of the module doc, as it was written before the tracker: the
    /// oracle the tracker must match bit for bit.
    fn reference(
        records: &[GroundTruth],
        threshold: f64,
        window: usize,
        settle: usize,
    ) -> StageSummary {
        let n = records.len();
        let half = window / 2;
        let mut prefix = vec![0.0; n + 1];
        for (i, r) in records.iter().enumerate() {
            prefix[i + 1] = prefix[i] + r.kinetic_energy_normalised;
        }
        let range = |start: usize, end: usize, tail: usize| {
            let a = (start + settle).min(end);
            a..end.saturating_sub(tail).max(a)
        };
        let mut stages: Vec<Stage> = Vec::new();
        let mut absorbing = false;
        let mut start = 0;
        let stage = |absorbing, start, end, tail| Stage {
            absorbing,
            start,
            end,
            gamma: MeanSd::of(records[range(start, end, tail)].iter().map(|r| r.gamma)),
        };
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
                stages.push(stage(absorbing, start, i, window));
                start = i;
            }
            absorbing = next;
        }
        if n > 0 {
            stages.push(stage(absorbing, start, n, 0));
        }
        let last = stages.len().saturating_sub(1);
        let settled = |want: bool| {
            stages
                .iter()
                .enumerate()
                .filter(move |(_, s)| s.absorbing == want)
                .flat_map(move |(k, s)| {
                    let tail = if k == last { 0 } else { window };
                    records[range(s.start, s.end, tail)].iter()
                })
        };
        let mut sums = [StateSums::default(); 2];
        for (k, st) in sums.iter_mut().enumerate() {
            let add = |f: fn(&GroundTruth) -> f64, acc: &mut Accum| {
                for r in settled(k == 1) {
                    acc.push(f(r));
                }
            };
            add(|r| r.gamma, &mut st.gamma);
            add(|r| r.power_into_grains_w, &mut st.power);
            add(|r| r.grain_added_mass_kg, &mut st.mass);
            add(|r| r.drive_amplitude_v, &mut st.drive);
        }
        summarise(n, stages, &sums)
    }

    fn record(k: usize, kn: f64, x: f64) -> GroundTruth {
        GroundTruth {
            cycle: k as u64,
            end_time_s: k as f64 / 70.0,
            gamma: 2.75 + 0.01 * x,
            acceleration_phase_rad: 0.0,
            drive_amplitude_v: 3.2 + 0.02 * x,
            amplifier_gain: 10.0,
            electrical_power_w: 12.0,
            power_into_grains_w: 0.12 + 0.001 * x,
            grain_force_mean_n: -1.0,
            grain_added_mass_kg: 0.1 * x,
            grain_damping_n_s_per_m: 0.0,
            kinetic_energy_j: kn,
            kinetic_energy_normalised: kn,
            state: CellState::Fluid,
        }
    }

    /// K_n in regimes: runs of fluid (around 1) and absorbing (around 0.01) of random
    /// lengths, with noise that crosses the thresholds near the switches.
    fn series() -> impl Strategy<Value = Vec<GroundTruth>> {
        prop::collection::vec((1usize..400, any::<bool>(), 0u64..1000), 0..12).prop_map(|runs| {
            let mut out = Vec::new();
            for (len, abs, seed) in runs {
                for j in 0..len {
                    let noise = (((seed + j as u64) * 2_654_435_761) % 1000) as f64 / 1000.0;
                    let kn = if abs {
                        0.005 + 0.02 * noise
                    } else {
                        0.03 + 2.0 * noise
                    };
                    out.push(record(out.len(), kn, noise - 0.5));
                }
            }
            out
        })
    }

    proptest! {
        #[test]
        fn the_tracker_gives_the_batch_definition_bit_for_bit(
            recs in series(),
            window in 1usize..60,
            settle in 0usize..150,
        ) {
            let want = reference(&recs, 0.05, window, settle);
            let got = stages(&recs, 0.05, window, settle);
            // Debug formatting shows every f64 to its last bit.
            prop_assert_eq!(format!("{got:?}"), format!("{want:?}"));
        }
    }

    /// The tracker holds a bounded number of records whatever the run's length.
    #[test]
    fn the_tracker_keeps_a_bounded_window() {
        let mut t = StageTracker::new(0.05, 35, 105);
        for k in 0..200_000 {
            let kn = if (k / 5000) % 2 == 0 { 1.0 } else { 0.01 };
            t.push(&record(k, kn, 0.0));
            assert!(
                t.pending.len() <= 35 + 17 + 1,
                "{} pending",
                t.pending.len()
            );
            assert!(
                t.prefix.len() <= 17 + 17 + 2,
                "{} prefix sums",
                t.prefix.len()
            );
        }
        let s = t.finish();
        assert_eq!(s.cycles, 200_000);
        assert_eq!(s.transitions_to_absorbing, 20);
        assert_eq!(s.refluidizations, 19);
    }
}
