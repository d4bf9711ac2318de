//! A telegraph process (exponential fluidized stages separated by quasi-absorbing ones, plus
//! noise) run through the whole analysis gives back the stages and ⟨τ⟩ within its error.

use analysis::{
    analyze, AnalysisConfig, Censoring, Gamma, Run, TauUnit, ThresholdConfig, ThresholdSource,
    UniformSeries,
};

use super::util::{mean_se, rng, telegraph};

fn seconds() -> AnalysisConfig {
    AnalysisConfig {
        tau_unit: TauUnit::Seconds,
        ..Default::default()
    }
}

#[test]
fn the_mean_fluidization_time_comes_back_within_its_standard_error() {
    let mean_fluid = 60.0;
    let rate = 5.0;
    let t = telegraph(&mut rng(21), rate, 200, mean_fluid, 20.0, 20.0, 0.25);
    let run = Run::new(
        "telegraph",
        UniformSeries::new(0.0, rate, t.values).unwrap(),
    )
    .with_gamma(Gamma::Constant(2.25));
    let report = analyze(&[run], &seconds()).unwrap();
    let r = &report.runs[0];
    assert_eq!(
        r.threshold_source,
        ThresholdSource::Histogram,
        "{:?}",
        r.notes
    );
    let k_c = r.k_c.unwrap();
    assert!(
        k_c > 0.05 && k_c < 1.0,
        "K_c = {k_c} must lie between the two levels"
    );
    assert!(
        r.censored.is_empty(),
        "the signal starts and ends absorbing: {:?}",
        r.censored
    );

    // Stages shorter than a few samples are smoothed away; no more than that is lost.
    let short = t.stages.iter().filter(|(a, b)| b - a < 3.0).count();
    assert!(
        r.stages.len() + short >= t.stages.len() && r.stages.len() <= t.stages.len(),
        "{} stages found, {} generated ({short} shorter than 3 s)",
        r.stages.len(),
        t.stages.len()
    );
    // Every stage found is a generated one, with both ends within a smoothing half-window.
    for s in &r.stages {
        let hit = t
            .stages
            .iter()
            .any(|&(a, b)| (s.start_s - a).abs() < 3.1 && (s.end_s - b).abs() < 3.1);
        assert!(hit, "stage {s:?} matches no generated stage");
    }

    assert_eq!(report.windows.len(), 1);
    let w = &report.windows[0];
    let se = w.std_error.unwrap();
    assert!(
        (w.mean_tau - mean_fluid).abs() < 3.0 * se,
        "⟨τ⟩ = {} ± {se} s, generated with {mean_fluid} s",
        w.mean_tau
    );
    // Exponential stage lengths: σ_τ ≈ ⟨τ⟩ (the error of σ/⟨τ⟩ is about √(2/N) ≈ 0.1 here).
    let ratio = w.sigma_over_mean.unwrap();
    assert!((ratio - 1.0).abs() < 0.3, "σ_τ/⟨τ⟩ = {ratio}");
    // The detected mean agrees with the mean of the generated stages themselves.
    let taus: Vec<f64> = t.stages.iter().map(|(a, b)| b - a).collect();
    let (m, m_se) = mean_se(&taus);
    assert!(
        (w.mean_tau - m).abs() < m_se,
        "detected {} vs generated sample mean {m}",
        w.mean_tau
    );
}

#[test]
fn stages_cut_by_the_ends_of_the_series_are_censored_and_reported_apart() {
    // Fluid, absorbing, fluid, absorbing, fluid: two censored stages and one measured.
    let rate = 5.0;
    let mut v = Vec::new();
    for (level, seconds) in [
        (1.0, 50.0),
        (0.05, 40.0),
        (1.0, 80.0),
        (0.05, 40.0),
        (1.0, 30.0),
    ] {
        v.extend(std::iter::repeat_n(level, (seconds * rate) as usize));
    }
    let run = Run::new("cut", UniformSeries::new(10.0, rate, v).unwrap())
        .with_gamma(Gamma::Constant(2.3));
    let cfg = AnalysisConfig {
        threshold: ThresholdConfig {
            fixed: Some(0.5),
            ..Default::default()
        },
        ..seconds()
    };
    let report = analyze(&[run], &cfg).unwrap();
    let r = &report.runs[0];
    assert_eq!(r.stages.len(), 1);
    let tau = r.stages[0].tau_s;
    assert!((tau - 80.0).abs() < 0.3, "τ = {tau}");
    assert!(
        (r.stages[0].start_s - 100.0).abs() < 0.3,
        "start {}",
        r.stages[0].start_s
    );
    assert_eq!(r.censored.len(), 2);
    assert_eq!(r.censored[0].censoring, Censoring::Start);
    assert_eq!(r.censored[1].censoring, Censoring::End);
    assert_eq!(report.measured_stages, 1);
    assert_eq!(report.censored_stages, 2);
    // Censored stages never enter the statistics.
    assert_eq!(report.windows[0].n, 1);
    assert!((report.windows[0].mean_tau - 80.0).abs() < 0.3);
}

#[test]
fn a_run_that_stays_fluidized_gets_no_threshold_and_no_stages() {
    use rand_distr::{Distribution, Normal};
    let mut r = rng(22);
    let g = Normal::new(1.0, 0.25).unwrap();
    let v: Vec<f64> = (0..15_000).map(|_| g.sample(&mut r)).collect();
    let run = Run::new("fluid", UniformSeries::new(0.0, 5.0, v).unwrap());
    let report = analyze(&[run], &seconds()).unwrap();
    let r = &report.runs[0];
    assert_eq!(r.threshold_source, ThresholdSource::None);
    assert!(r.stages.is_empty() && r.censored.is_empty());
    assert!(report.lifetime.is_none());
}

#[test]
fn a_gamma_series_gives_each_stage_the_mean_gamma_over_it() {
    // Γ steps from 2.2 to 2.4 half-way; stages of 30 s in the first half, 10 s in the second.
    let rate = 5.0;
    let mut v = Vec::new();
    let mut g = Vec::new();
    for (gamma, fluid_s) in [(2.2, 30.0), (2.4, 10.0)] {
        for _ in 0..5 {
            for (level, seconds) in [(0.05, 20.0), (1.0, fluid_s)] {
                let n = (seconds * rate) as usize;
                v.extend(std::iter::repeat_n(level, n));
                g.extend(std::iter::repeat_n(gamma, n));
            }
        }
    }
    v.extend(std::iter::repeat_n(0.05, 100));
    g.extend(std::iter::repeat_n(2.4, 100));
    let run =
        Run::new("step", UniformSeries::new(0.0, rate, v).unwrap()).with_gamma(Gamma::Series(g));
    let cfg = AnalysisConfig {
        threshold: ThresholdConfig {
            fixed: Some(0.5),
            ..Default::default()
        },
        gamma_windows: 2,
        ..seconds()
    };
    let report = analyze(&[run], &cfg).unwrap();
    assert_eq!(report.measured_stages, 10);
    assert_eq!(report.windows.len(), 2);
    let (lo, hi) = (&report.windows[0], &report.windows[1]);
    assert_eq!((lo.n, hi.n), (5, 5));
    assert!((lo.gamma_mean - 2.2).abs() < 1e-12 && (hi.gamma_mean - 2.4).abs() < 1e-12);
    assert!(
        (lo.mean_tau - 30.0).abs() < 0.3 && (hi.mean_tau - 10.0).abs() < 0.3,
        "{lo:?} {hi:?}"
    );
    assert!(
        report.lifetime.is_none(),
        "two windows cannot carry a 3-parameter fit"
    );
}
