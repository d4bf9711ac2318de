//! The top-level report: several runs at different Γ give windows, ⟨τ⟩(Γ) fits, and JSON.

use analysis::lifetime::double_exponential;
use analysis::{
    analyze, AnalysisConfig, AnalysisError, Gamma, Report, Run, TauUnit, UniformSeries,
};

use super::util::{rng, telegraph};

#[test]
fn runs_at_several_gammas_give_windows_a_lifetime_fit_and_round_trip_through_json() {
    // ⟨τ⟩/T from the paper's double exponential, stages generated at 5 Hz, one run per Γ.
    let truth = [5.8, 12.1, 2.29];
    let rate = 5.0;
    let f = 70.0;
    let mut r = rng(41);
    let gammas: Vec<f64> = (0..8).map(|i| 2.20 + 0.04 * i as f64).collect();
    let runs: Vec<Run> = gammas
        .iter()
        .map(|&g| {
            let mean_s = double_exponential(g, &truth) / f;
            let t = telegraph(&mut r, rate, 40, mean_s, 20.0, 10.0, 0.25);
            Run::new(
                format!("Γ = {g:.2}"),
                UniformSeries::new(0.0, rate, t.values).unwrap(),
            )
            .with_gamma(Gamma::Constant(g))
        })
        .collect();
    let cfg = AnalysisConfig {
        gamma_windows: gammas.len(),
        ..Default::default()
    };
    let report = analyze(&runs, &cfg).unwrap();
    assert_eq!(report.tau_unit, TauUnit::DrivePeriods);
    assert_eq!(report.windows.len(), gammas.len());
    for (w, &g) in report.windows.iter().zip(&gammas) {
        assert!((w.gamma_mean - g).abs() < 1e-9);
        let want = double_exponential(g, &truth);
        let se = w.std_error.unwrap();
        assert!(
            (w.mean_tau - want).abs() < 4.0 * se,
            "Γ = {g}: ⟨τ⟩/T = {} ± {se}, want {want}",
            w.mean_tau
        );
    }
    let lifetime = report.lifetime.as_ref().expect("lifetime fits");
    let d = lifetime
        .double_exponential
        .as_ref()
        .expect("double exponential");
    let g0 = d.param("Gamma0").unwrap();
    assert!((g0.value - 2.29).abs() < 4.0 * g0.sigma.unwrap(), "{d:#?}");
    assert!(lifetime.better.is_some());
    let slope = report.poisson_slope.unwrap();
    assert!((slope - 1.0).abs() < 0.3, "σ_τ/⟨τ⟩ slope {slope}");

    let json = serde_json::to_string(&report).unwrap();
    let back: Report = serde_json::from_str(&json).unwrap();
    assert_eq!(back.measured_stages, report.measured_stages);
    assert_eq!(back.windows.len(), report.windows.len());
    assert!(json.contains("\"k_int\""));
}

#[test]
fn bad_input_is_an_error_naming_the_run_and_sample() {
    let mut v = vec![0.1; 100];
    v[42] = f64::NAN;
    let s = UniformSeries {
        t0_s: 0.0,
        rate_hz: 5.0,
        values: v,
    };
    let e = analyze(&[Run::new("run 7", s)], &AnalysisConfig::default()).unwrap_err();
    assert!(
        matches!(&e, AnalysisError::NonFinite { index: 42, .. }),
        "{e:?}"
    );
    assert!(e.to_string().contains("run 7"), "{e}");

    let short = Run::new(
        "short",
        UniformSeries::new(0.0, 5.0, vec![0.0; 10]).unwrap(),
    );
    let e = analyze(&[short], &AnalysisConfig::default()).unwrap_err();
    assert!(e.to_string().contains("short"), "{e}");

    let wrong = Run::new("g", UniformSeries::new(0.0, 5.0, vec![0.0; 100]).unwrap())
        .with_gamma(Gamma::Series(vec![2.0; 99]));
    assert!(matches!(
        analyze(&[wrong], &AnalysisConfig::default()),
        Err(AnalysisError::LengthMismatch { .. })
    ));
}

#[test]
fn uneven_sample_times_are_rejected_with_the_index() {
    let times = [0.0, 0.2, 0.4, 0.7, 0.8];
    let e = UniformSeries::from_times(&times, vec![0.0; 5], 0.01).unwrap_err();
    assert!(
        matches!(e, AnalysisError::NonUniformSampling { index: 3, .. }),
        "{e:?}"
    );
    let ok = UniformSeries::from_times(&[1.0, 1.2, 1.4, 1.6], vec![0.0; 4], 0.01).unwrap();
    assert!((ok.rate_hz - 5.0).abs() < 1e-9 && ok.t0_s == 1.0);
}

#[test]
fn a_partial_config_takes_defaults_and_a_misspelt_field_is_refused() {
    use analysis::SmoothingWindow;
    let cfg: AnalysisConfig =
        serde_json::from_str(r#"{"gamma_windows": 10, "smoothing": {"window": {"seconds": 6.2}}}"#)
            .unwrap();
    assert_eq!(cfg.gamma_windows, 10);
    assert_eq!(cfg.smoothing.window, SmoothingWindow::Seconds(6.2));
    assert_eq!(cfg.smoothing.order, 2);
    assert_eq!(cfg.threshold.factor, 2.0);
    assert_eq!(cfg.smoothing.filter_for(70.0).unwrap().window, 435);
    assert_eq!(cfg.smoothing.filter_for(5.0).unwrap().window, 31);
    let e = serde_json::from_str::<AnalysisConfig>(r#"{"gamma_window": 10}"#).unwrap_err();
    assert!(e.to_string().contains("gamma_window"), "{e}");
}
