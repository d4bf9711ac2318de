//! Fluidized stages: the intervals where the smoothed signal is at or above the threshold
//! K_c, delimited by its up- and down-crossings.
//!
//! A crossing time is interpolated linearly between the two samples that straddle K_c. A stage
//! whose start or end lies outside the series (the series starts or ends fluidized) is
//! *censored*: its true duration is unknown (only a lower bound), so it is reported apart and
//! never enters the statistics of τ.
//!
//! Resolution: the smoothing (6.2 s by default) removes stages, fluidized or absorbing, much
//! shorter than its window. Lost short fluidized stages raise ⟨τ⟩ where ⟨τ⟩ is only a few
//! windows long, and a lost short absorbing stage merges two fluidized ones: ⟨τ⟩ saturates at
//! small values (the paper sees that saturation too, Sec. IV.C), which can make the single
//! exponential look better there.

use serde::{Deserialize, Serialize};

use crate::series::UniformSeries;

/// Which ends of a stage were not seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Censoring {
    /// Both ends seen: τ is a measured fluidization time.
    None,
    /// Already fluidized at the first sample.
    Start,
    /// Still fluidized at the last sample.
    End,
    /// Fluidized over the whole series.
    Both,
}

/// One fluidized stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stage {
    /// Start: the up-crossing of K_c (or the first sample if censored at the start), s.
    pub start_s: f64,
    /// End: the down-crossing of K_c (or the last sample if censored at the end), s.
    pub end_s: f64,
    /// Duration τ = end − start, s (a lower bound when censored).
    pub tau_s: f64,
    /// Γ of the stage (the mean of the run's Γ series over the stage, or the run's Γ).
    pub gamma: Option<f64>,
    /// Which ends were not seen.
    pub censoring: Censoring,
}

/// Finds the stages of `smoothed` (a series on the time grid of `series`) above `k_c`.
/// Returns the stages in time order; each has `gamma: None` (see [`assign_gamma`]).
pub fn find_stages(series: &UniformSeries, smoothed: &[f64], k_c: f64) -> Vec<Stage> {
    let n = smoothed.len();
    let mut stages = Vec::new();
    if n == 0 {
        return stages;
    }
    let t = |i: usize| series.time_s(i);
    let cross = |i: usize| {
        // Between samples i−1 and i.
        let (a, b) = (smoothed[i - 1], smoothed[i]);
        let f = if b != a {
            ((k_c - a) / (b - a)).clamp(0.0, 1.0)
        } else {
            0.5
        };
        t(i - 1) + f * series.dt_s()
    };
    let mut start: Option<(f64, bool)> = (smoothed[0] >= k_c).then(|| (t(0), true));
    for i in 1..n {
        let above = smoothed[i] >= k_c;
        let was = smoothed[i - 1] >= k_c;
        if above && !was {
            start = Some((cross(i), false));
        } else if !above && was {
            if let Some((s, censored_start)) = start.take() {
                let e = cross(i);
                stages.push(Stage {
                    start_s: s,
                    end_s: e,
                    tau_s: e - s,
                    gamma: None,
                    censoring: if censored_start {
                        Censoring::Start
                    } else {
                        Censoring::None
                    },
                });
            }
        }
    }
    if let Some((s, censored_start)) = start {
        let e = t(n - 1);
        stages.push(Stage {
            start_s: s,
            end_s: e,
            tau_s: e - s,
            gamma: None,
            censoring: if censored_start {
                Censoring::Both
            } else {
                Censoring::End
            },
        });
    }
    stages
}

/// Sets each stage's Γ: the mean of `gamma_series` (one value per sample of `series`) over the
/// samples inside the stage (the nearest sample if none is inside).
pub fn assign_gamma(stages: &mut [Stage], series: &UniformSeries, gamma_series: &[f64]) {
    let n = gamma_series.len();
    if n == 0 {
        return;
    }
    let index = |t: f64| ((t - series.t0_s) * series.rate_hz).max(0.0);
    for s in stages {
        let a = index(s.start_s).ceil() as usize;
        let b = (index(s.end_s).floor() as usize).min(n - 1);
        s.gamma = Some(if a <= b {
            gamma_series[a..=b].iter().sum::<f64>() / (b - a + 1) as f64
        } else {
            gamma_series[(index(0.5 * (s.start_s + s.end_s)).round() as usize).min(n - 1)]
        });
    }
}
