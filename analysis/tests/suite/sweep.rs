//! Statistics and fits of MD sweeps (Sec. III): censored transition times, ⟨τ⟩(N) and λ(R)
//! on synthetic data with known answers, and the refusals of λ(R) fits that resolve nothing.

use analysis::sweep::{
    censored_times, fit_tanh, fit_tau_of_n, NoTransition, SweepError, TanhLaw, TanhPoint,
    TauOfNLaw, TauOfNPoint,
};
use analysis::CensoredTimes;
use rand::RngExt;
use rand_distr::{Distribution, Exp, Normal};

use super::util::rng;

fn close(got: f64, want: f64, rel: f64) -> bool {
    (got - want).abs() <= rel * want.abs()
}

/// Exponential τ of mean `mean` for `runs` realizations stopped at `t_max`: (absorbed τ,
/// censored stop times).
fn exponential_runs(
    r: &mut rand_chacha::ChaCha8Rng,
    mean: f64,
    runs: usize,
    t_max: f64,
) -> (Vec<f64>, Vec<f64>) {
    let e = Exp::new(1.0 / mean).unwrap();
    let (mut absorbed, mut censored) = (Vec::new(), Vec::new());
    for _ in 0..runs {
        let t = e.sample(r);
        if t < t_max {
            absorbed.push(t);
        } else {
            censored.push(t_max);
        }
    }
    (absorbed, censored)
}

#[test]
fn censored_statistics_of_a_small_sample_match_hand_values() {
    let s = censored_times(&[100.0, 200.0, 300.0], &[1000.0, 1000.0]).unwrap();
    assert_eq!((s.runs, s.absorbed), (5, 3));
    assert!(close(s.absorbed_fraction, 0.6, 1e-15));
    assert!(close(s.mean_absorbed.unwrap(), 200.0, 1e-15));
    assert!(close(s.std_absorbed.unwrap(), 100.0, 1e-15));
    assert!(close(
        s.std_error_absorbed.unwrap(),
        100.0 / 3f64.sqrt(),
        1e-15
    ));
    assert!(close(s.sigma_over_mean.unwrap(), 0.5, 1e-15));
    assert!(close(s.exposure, 2600.0, 1e-15));
    assert!(close(s.mle_mean.unwrap(), 2600.0 / 3.0, 1e-15));
    assert!(close(
        s.mle_std_error.unwrap(),
        2600.0 / 3.0 / 3f64.sqrt(),
        1e-15
    ));
    // 2Σt / χ²_8(0.975) and 2Σt / χ²_6(0.025), quantiles from tables: 17.534546, 1.237344.
    let ci = s.mle_ci95.unwrap();
    assert!(close(ci.lo, 5200.0 / 17.534546, 1e-6), "{ci:?}");
    assert!(close(ci.hi, 5200.0 / 1.237344, 1e-6), "{ci:?}");
    assert_eq!(s.lower_bound_95, None);
}

#[test]
fn without_any_transition_only_a_lower_bound_is_reported() {
    let s = censored_times(&[], &[1e6; 5]).unwrap();
    assert_eq!((s.runs, s.absorbed, s.absorbed_fraction), (5, 0, 0.0));
    assert_eq!(s.mle_mean, None);
    assert_eq!(s.mle_std_error, None);
    assert_eq!(s.mle_ci95, None);
    assert_eq!(s.mean_absorbed, None);
    let bound = s.lower_bound_95.unwrap();
    assert!(close(bound, 5e6 / -(0.05f64.ln()), 1e-9), "{bound}");
}

#[test]
fn one_transition_has_a_mean_but_no_spread() {
    let s = censored_times(&[50.0], &[100.0]).unwrap();
    assert!(close(s.mle_mean.unwrap(), 150.0, 1e-15));
    assert_eq!(s.std_absorbed, None);
    assert_eq!(s.sigma_over_mean, None);
    let ci = s.mle_ci95.unwrap();
    assert!(ci.lo < 150.0 && ci.hi > 150.0, "{ci:?}");
}

#[test]
fn the_censored_mle_recovers_the_mean_the_naive_one_misses() {
    let mut r = rng(71);
    let (absorbed, censored) = exponential_runs(&mut r, 1000.0, 2000, 1500.0);
    let s = censored_times(&absorbed, &censored).unwrap();
    let want_fraction = 1.0 - (-1.5f64).exp();
    assert!((s.absorbed_fraction - want_fraction).abs() < 0.03, "{s:?}");
    let (m, se) = (s.mle_mean.unwrap(), s.mle_std_error.unwrap());
    assert!(((m - 1000.0) / se).abs() < 3.0, "τ̂ = {m} ± {se}");
    let ci = s.mle_ci95.unwrap();
    assert!(ci.lo < 1000.0 && 1000.0 < ci.hi, "{ci:?}");
    // The absorbed τ alone are those below t_max: mean ≈ 1000 − 1500/(e^1.5 − 1) ≈ 565.
    assert!(s.mean_absorbed.unwrap() < 650.0, "{s:?}");
}

#[test]
fn the_95_percent_interval_covers_the_true_mean_95_percent_of_the_time() {
    let mut r = rng(72);
    let reps = 1000;
    let mut covered = 0;
    for _ in 0..reps {
        let (absorbed, censored) = exponential_runs(&mut r, 1000.0, 20, 1000.0);
        let s = censored_times(&absorbed, &censored).unwrap();
        let hit = match s.mle_ci95 {
            Some(ci) => ci.lo <= 1000.0 && 1000.0 <= ci.hi,
            None => s.lower_bound_95.unwrap() <= 1000.0,
        };
        covered += usize::from(hit);
    }
    let coverage = covered as f64 / reps as f64;
    // Conservative at the lower end for type-I censoring: at least 95 % up to sampling
    // (σ ≈ 0.7 % for 1000 repetitions).
    assert!((0.93..=0.99).contains(&coverage), "coverage {coverage}");
}

#[test]
fn bad_times_are_errors_that_name_them() {
    let e = censored_times(&[1.0, f64::NAN], &[]).unwrap_err();
    assert!(
        matches!(
            e,
            SweepError::InvalidTime {
                what: "absorbed",
                index: 1,
                ..
            }
        ),
        "{e:?}"
    );
    let e = censored_times(&[1.0], &[-3.0]).unwrap_err();
    assert!(e.to_string().contains("censored: value 0 is -3"), "{e}");
    assert!(matches!(censored_times(&[], &[]), Err(SweepError::NoRuns)));
}

#[test]
fn censored_statistics_round_trip_through_json() {
    for s in [
        censored_times(&[10.0, 30.0], &[100.0]).unwrap(),
        censored_times(&[], &[100.0]).unwrap(),
    ] {
        let json = serde_json::to_string(&s).unwrap();
        let back: CensoredTimes = serde_json::from_str(&json).unwrap();
        assert_eq!(back, s, "{json}");
    }
}

/// The paper's ⟨τ⟩(N) at N = 5000, 5010, …, 5170 with Gaussian noise of `noise` relative
/// standard deviation and that standard error.
fn paper_points(seed: u64, noise: f64) -> Vec<TauOfNPoint> {
    let mut r = rng(seed);
    let g = Normal::new(0.0, noise).unwrap();
    (0..18)
        .map(|i| {
            let n = 5000.0 + 10.0 * i as f64;
            let tau = TauOfNLaw::PAPER.tau(n);
            TauOfNPoint::from((n, tau * (1.0 + g.sample(&mut r)), noise * tau))
        })
        .collect()
}

#[test]
fn the_tau_of_n_fit_recovers_the_papers_parameters() {
    let truth = TauOfNLaw::PAPER;
    // ⟨τ⟩ at N0 is e^{a + 1}.
    assert!(close(truth.tau(5127.0), 7.13f64.exp(), 1e-12));
    for seed in 81..86 {
        let f = fit_tau_of_n(&paper_points(seed, 0.03)).unwrap();
        assert!(f.converged);
        assert_eq!((f.points.len(), f.dof), (18, 15));
        for (p, want) in [(&f.a, truth.a), (&f.c, truth.c), (&f.n0, truth.n0)] {
            let sigma = p.sigma.unwrap();
            assert!(
                ((p.value - want) / sigma).abs() < 3.0,
                "seed {seed}: {} = {} ± {sigma}, generated with {want}",
                p.name,
                p.value
            );
        }
        // As precise as the paper's (a ± 0.02, c ± 0.0007, N0 ± 1) from 3 % errors.
        assert!(f.a.sigma.unwrap() < 0.05, "{f:?}");
        assert!(f.c.sigma.unwrap() < 0.002, "{f:?}");
        assert!(f.n0.sigma.unwrap() < 3.0, "{f:?}");
        assert_eq!((f.a.name.as_str(), f.n0.name.as_str()), ("a", "N0"));
        assert!(close(f.law().tau(5100.0), f.points[10].mean_tau, 0.1));
    }
}

#[test]
fn censored_mle_means_of_exponential_runs_fit_the_papers_law() {
    // A whole campaign in miniature: 40 realizations per N, t_max = 10⁵ T, the
    // maximum-likelihood means with their Fisher standard errors.
    let mut r = rng(87);
    let points: Vec<TauOfNPoint> = (0..12)
        .map(|i| {
            let n = 5060.0 + 10.0 * i as f64;
            let (a, c) = exponential_runs(&mut r, TauOfNLaw::PAPER.tau(n), 40, 1e5);
            let s = censored_times(&a, &c).unwrap();
            TauOfNPoint::from((n, s.mle_mean.unwrap(), s.mle_std_error.unwrap()))
        })
        .collect();
    let f = fit_tau_of_n(&points).unwrap();
    let n0 = &f.n0;
    assert!(
        ((n0.value - 5127.0) / n0.sigma.unwrap()).abs() < 3.0,
        "{f:#?}"
    );
}

#[test]
fn fewer_than_four_tau_points_is_a_clear_error() {
    let mut pts = paper_points(88, 0.03);
    pts.truncate(3);
    pts.push(TauOfNPoint::from((5200.0, 1e9, 0.0)));
    let e = fit_tau_of_n(&pts).unwrap_err();
    assert!(e.to_string().contains("at least 4"), "{e}");
}

fn binomial_points(law: TanhLaw, radii: &[f64], runs: usize, seed: u64) -> Vec<TanhPoint> {
    let mut r = rng(seed);
    radii
        .iter()
        .map(|&radius| {
            let p = law.lambda(radius);
            let absorbed = (0..runs).filter(|_| r.random::<f64>() < p).count();
            TanhPoint {
                radius,
                absorbed,
                runs,
            }
        })
        .collect()
}

fn lambdas(radii: &[f64], lambdas: &[usize], runs: usize) -> Vec<TanhPoint> {
    radii
        .iter()
        .zip(lambdas)
        .map(|(&radius, &absorbed)| TanhPoint {
            radius,
            absorbed,
            runs,
        })
        .collect()
}

#[test]
fn the_tanh_fit_recovers_the_critical_radius_and_width() {
    let truth = TanhLaw {
        r_c: 42.0,
        delta: 5.0,
    };
    let radii: Vec<f64> = (0..12).map(|k| 20.0 + 4.0 * k as f64).collect();
    for seed in 91..96 {
        let pts = binomial_points(truth, &radii, 40, seed);
        let f = fit_tanh(&pts).unwrap();
        assert!(f.converged);
        assert_eq!(f.dof, 10);
        for (p, want) in [(&f.r_c, truth.r_c), (&f.delta, truth.delta)] {
            let sigma = p.sigma.unwrap();
            assert!(
                ((p.value - want) / sigma).abs() < 3.0,
                "seed {seed}: {} = {} ± {sigma}, generated with {want}",
                p.name,
                p.value
            );
            assert!(sigma < 1.5, "{f:?}");
        }
        let back: analysis::TanhFit =
            serde_json::from_str(&serde_json::to_string(&f).unwrap()).unwrap();
        assert_eq!(back, f);
    }
}

#[test]
fn the_uncertainty_of_r_c_is_calibrated_with_ten_runs_per_radius() {
    // 10 radii 3 σ apart, 10 runs each, Δ from 2 to 6 σ: the pulls (R̂_c − R_c)/σ_Rc of the
    // fits that are not refused have unit spread (1.2 without the reweighting).
    let radii: Vec<f64> = (0..10).map(|k| 28.0 + 3.0 * k as f64).collect();
    let mut pulls = Vec::new();
    for seed in 0..400 {
        let truth = TanhLaw {
            r_c: 42.0,
            delta: 2.0 + (seed % 5) as f64,
        };
        if let Ok(f) = fit_tanh(&binomial_points(truth, &radii, 10, 1000 + seed)) {
            pulls.push((f.r_c.value - truth.r_c) / f.r_c.sigma.unwrap());
        }
    }
    assert!(pulls.len() > 350, "{} of 400 fitted", pulls.len());
    let n = pulls.len() as f64;
    let mean = pulls.iter().sum::<f64>() / n;
    let sd = (pulls.iter().map(|p| (p - mean).powi(2)).sum::<f64>() / n).sqrt();
    let outliers = pulls.iter().filter(|p| p.abs() > 3.0).count();
    assert!(
        mean.abs() < 0.15 && (0.85..1.15).contains(&sd),
        "pulls {mean} ± {sd}"
    );
    assert!(outliers <= 4, "{outliers} pulls beyond 3");
}

#[test]
fn a_sharp_transition_seen_at_a_few_radii_is_fitted() {
    // Like the paper's N = 6000 curve: few radii, 10 runs each, points at 0 and 1 included.
    let pts = lambdas(
        &[50.0, 55.0, 58.0, 61.0, 64.0, 70.0],
        &[0, 1, 4, 7, 10, 10],
        10,
    );
    let f = fit_tanh(&pts).unwrap();
    let (rc, d) = (f.r_c.value, f.delta.value);
    assert!((57.0..62.0).contains(&rc), "{f:?}");
    assert!(d > 0.5 && d < 10.0, "{f:?}");
    assert!(f.r_c.sigma.unwrap() < 2.0, "{f:?}");
}

#[test]
fn the_tanh_fit_refuses_data_without_a_transition() {
    let r3 = [50.0, 55.0, 60.0];
    // The reported bug: λ = 0, 0, 0 "fitted" by R_c = 60.04 σ, Δ = 0.002 σ.
    let e = fit_tanh(&lambdas(&r3, &[0, 0, 0], 10)).unwrap_err();
    assert!(
        matches!(e, SweepError::NoTransition(NoTransition::AllFluidized { r_max }) if r_max == 60.0),
        "{e:?}"
    );
    assert!(e.to_string().contains("λ = 0 at every radius"), "{e}");
    let e = fit_tanh(&lambdas(&r3, &[10, 10, 10], 10)).unwrap_err();
    assert!(
        matches!(e, SweepError::NoTransition(NoTransition::AllAbsorbed { r_min }) if r_min == 50.0),
        "{e:?}"
    );
    // Only the foot of the transition: R_c would be an extrapolation beyond 60 σ.
    let e = fit_tanh(&lambdas(&r3, &[0, 0, 2], 10)).unwrap_err();
    assert!(
        matches!(e, SweepError::NoTransition(NoTransition::BelowHalf { .. })),
        "{e:?}"
    );
    let e = fit_tanh(&lambdas(&r3, &[8, 9, 10], 10)).unwrap_err();
    assert!(
        matches!(e, SweepError::NoTransition(NoTransition::AboveHalf { .. })),
        "{e:?}"
    );
    // A step between two radii, or through one point: Δ → 0, R_c anywhere in between.
    let r4 = [50.0, 55.0, 60.0, 65.0];
    for (absorbed, (lo, hi)) in [
        ([0, 0, 10, 10], (55.0, 60.0)),
        ([0, 0, 6, 10], (60.0, 60.0)),
    ] {
        let e = fit_tanh(&lambdas(&r4, &absorbed, 10)).unwrap_err();
        assert_eq!(
            format!("{e:?}"),
            format!(
                "{:?}",
                SweepError::NoTransition(NoTransition::Unresolved {
                    fluidized_up_to: lo,
                    absorbed_from: hi
                })
            )
        );
        assert!(e.to_string().contains("not resolved"), "{e}");
    }
    let e = fit_tanh(&lambdas(&r3, &[10, 5, 0], 10)).unwrap_err();
    assert!(
        matches!(e, SweepError::NoTransition(NoTransition::NotIncreasing)),
        "{e:?}"
    );
    let e = fit_tanh(&lambdas(&[50.0, 50.0], &[3, 7], 10)).unwrap_err();
    assert!(
        matches!(
            e,
            SweepError::NoTransition(NoTransition::TooFewRadii { radii: 1 })
        ),
        "{e:?}"
    );
}

#[test]
fn impossible_counts_are_errors_that_name_the_point() {
    let mut pts = lambdas(&[50.0, 55.0, 60.0], &[0, 5, 10], 10);
    pts[1].absorbed = 11;
    let e = fit_tanh(&pts).unwrap_err();
    assert!(
        e.to_string().contains("point 1: 11 absorbed out of 10"),
        "{e}"
    );
    pts[1].absorbed = 5;
    pts[2].runs = 0;
    assert!(matches!(
        fit_tanh(&pts),
        Err(SweepError::InvalidPoint { index: 2, .. })
    ));
}

#[test]
fn refusals_serialize_for_the_campaign_record() {
    let why = NoTransition::AllFluidized { r_max: 60.0 };
    let json = serde_json::to_string(&why).unwrap();
    assert_eq!(json, r#"{"all_fluidized":{"r_max":60.0}}"#);
    assert_eq!(serde_json::from_str::<NoTransition>(&json).unwrap(), why);
}

#[test]
fn covered_area_is_the_disc_then_the_clipped_disc_then_the_box() {
    use analysis::sweep::covered_area_fraction as f;
    let pi = std::f64::consts::PI;
    assert_eq!(f(0.0, 100.0, 100.0), 0.0);
    assert!((f(40.0, 100.0, 100.0) - pi * 0.16).abs() < 1e-12);
    // Continuous where the disc reaches the sides, monotone, full at the half-diagonal.
    assert!((f(50.0, 100.0, 100.0) - pi / 4.0).abs() < 1e-12);
    let mut last = 0.0;
    for k in 0..=80 {
        let a = f(k as f64, 100.0, 100.0);
        assert!(a >= last && a <= 1.0, "R = {k}: {a}");
        last = a;
    }
    assert_eq!(f(50.0 * 2f64.sqrt(), 100.0, 100.0), 1.0);
    // Between: πR² less the four segments beyond the sides (R = 60σ in a 100σ box).
    let seg = 3600.0 * (50.0f64 / 60.0).acos() - 50.0 * (3600.0f64 - 2500.0).sqrt();
    assert!((f(60.0, 100.0, 100.0) - (pi * 3600.0 - 4.0 * seg) / 1e4).abs() < 1e-12);
    // A 100σ × 50σ box: clipped by the long sides (at 25σ) first.
    let seg = 900.0 * (25.0f64 / 30.0).acos() - 25.0 * (900.0f64 - 625.0).sqrt();
    assert!((f(30.0, 100.0, 50.0) - (pi * 900.0 - 2.0 * seg) / 5e3).abs() < 1e-12);
}
