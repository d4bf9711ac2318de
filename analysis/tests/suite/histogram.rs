//! Histogram fits recover the parameters the samples were drawn with, within the reported
//! uncertainties, and the model choice follows the data.

use analysis::histogram::{f1, f2, fit_histogram};
use analysis::{ChosenModel, FitResult, HistogramConfig, ModelChoice};
use rand_distr::{Distribution, Normal};

use super::util::{f2_integral, rng, sample_f2};

fn assert_recovered(fit: &FitResult, truth: &[(&str, f64)], n_sigma: f64) {
    for &(name, want) in truth {
        let p = fit
            .param(name)
            .unwrap_or_else(|| panic!("no parameter {name}"));
        let sigma = p
            .sigma
            .unwrap_or_else(|| panic!("{name} has no uncertainty"));
        let pull = (p.value - want) / sigma;
        assert!(
            pull.abs() < n_sigma,
            "{name}: fitted {} ± {sigma}, generated with {want} (pull {pull:.2}); fit {fit:#?}",
            p.value
        );
    }
}

#[test]
fn a_gaussian_sample_gives_back_its_mean_and_width_and_no_threshold() {
    let mut r = rng(11);
    let g = Normal::new(1.0, 0.25).unwrap();
    let x: Vec<f64> = (0..20_000).map(|_| g.sample(&mut r)).collect();
    let h = fit_histogram(&x, &HistogramConfig::default()).unwrap();
    assert_eq!(h.chosen, ChosenModel::Gaussian, "{:?}", h.mixture_note);
    assert_eq!(h.k_int, None);
    let a1 = 1.0 / (0.25 * (2.0 * std::f64::consts::PI).sqrt());
    assert_recovered(
        h.gaussian.as_ref().unwrap(),
        &[("A1", a1), ("mu1", 1.0), ("sigma1", 0.25)],
        3.5,
    );
}

#[test]
fn a_gaussian_plus_generalized_gaussian_sample_gives_back_all_eight_parameters() {
    let (w1, mu1, s1) = (0.35, 0.05, 0.02);
    let (mu2, b, c, d) = (0.6, 0.15, 8.0, 2.0);
    let n = 40_000;
    let mut r = rng(12);
    let g = Normal::new(mu1, s1).unwrap();
    let x: Vec<f64> = (0..n)
        .map(|_| {
            if rand::RngExt::random::<f64>(&mut r) < w1 {
                g.sample(&mut r)
            } else {
                sample_f2(&mut r, mu2, b, c, d)
            }
        })
        .collect();
    let h = fit_histogram(&x, &HistogramConfig::default()).unwrap();
    assert_eq!(
        h.chosen,
        ChosenModel::GaussianPlusGeneralized,
        "{:?}",
        h.mixture_note
    );
    let a1 = w1 / (s1 * (2.0 * std::f64::consts::PI).sqrt());
    let a2 = (1.0 - w1) / f2_integral(b, c, d);
    let fit = h.mixture.as_ref().unwrap();
    assert_recovered(
        fit,
        &[
            ("A1", a1),
            ("mu1", mu1),
            ("sigma1", s1),
            ("A2", a2),
            ("mu2", mu2),
            ("b", b),
            ("c", c),
            ("d", d),
        ],
        3.5,
    );
    // K_int is where the generating F1 and F2 cross, within the fit's precision.
    let k_int = h.k_int.unwrap();
    let p1 = [a1, mu1, s1];
    let p2 = [a2, mu2, b, c, d];
    let truth = bisect(|k| f1(k, &p1) - f2(k, &p2), mu1, mu2);
    assert!(
        (k_int - truth).abs() < 0.01,
        "K_int {k_int}, generating curves cross at {truth}"
    );
    assert!(k_int > mu1 && k_int < mu2);
}

#[test]
fn forcing_the_gaussian_gives_no_threshold_even_for_two_states() {
    let mut r = rng(13);
    let lo = Normal::new(0.05, 0.02).unwrap();
    let hi = Normal::new(1.0, 0.2).unwrap();
    let x: Vec<f64> = (0..10_000)
        .map(|i| {
            if i % 2 == 0 {
                lo.sample(&mut r)
            } else {
                hi.sample(&mut r)
            }
        })
        .collect();
    let auto = fit_histogram(&x, &HistogramConfig::default()).unwrap();
    assert_eq!(auto.chosen, ChosenModel::GaussianPlusGeneralized);
    let forced = fit_histogram(
        &x,
        &HistogramConfig {
            model: ModelChoice::Gaussian,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(forced.chosen, ChosenModel::Gaussian);
    assert!(forced.k_int.is_none());
}

#[test]
fn a_constant_signal_is_a_clear_error() {
    let e = fit_histogram(&[0.3; 100], &HistogramConfig::default()).unwrap_err();
    assert!(e.to_string().contains("all values are equal"), "{e}");
}

fn bisect(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    for _ in 0..200 {
        let m = 0.5 * (a + b);
        if (f(m) > 0.0) == (f(a) > 0.0) {
            a = m;
        } else {
            b = m;
        }
    }
    0.5 * (a + b)
}

#[test]
fn the_reported_uncertainties_cover_the_scatter_over_seeds() {
    // If the uncertainties were too small (or the fits biased), the pulls would be large: over
    // 8 independent samples × 8 parameters their mean square must stay near 1.
    let (w1, mu1, s1) = (0.35, 0.05, 0.02);
    let (mu2, b, c, d) = (0.6, 0.15, 8.0, 2.0);
    let a1 = w1 / (s1 * (2.0 * std::f64::consts::PI).sqrt());
    let a2 = (1.0 - w1) / f2_integral(b, c, d);
    let truth = [a1, mu1, s1, a2, mu2, b, c, d];
    let mut pulls = Vec::new();
    for seed in 100..108 {
        let mut r = rng(seed);
        let g = Normal::new(mu1, s1).unwrap();
        let x: Vec<f64> = (0..15_000)
            .map(|_| {
                if rand::RngExt::random::<f64>(&mut r) < w1 {
                    g.sample(&mut r)
                } else {
                    sample_f2(&mut r, mu2, b, c, d)
                }
            })
            .collect();
        let h = fit_histogram(&x, &HistogramConfig::default()).unwrap();
        assert_eq!(
            h.chosen,
            ChosenModel::GaussianPlusGeneralized,
            "seed {seed}: {:?}",
            h.mixture_note
        );
        let f = h.mixture.as_ref().unwrap();
        for (p, t) in f.params.iter().zip(truth) {
            pulls.push((p.value - t) / p.sigma.unwrap());
        }
    }
    let worst = pulls.iter().fold(0.0f64, |m, p| m.max(p.abs()));
    let mean_square = pulls.iter().map(|p| p * p).sum::<f64>() / pulls.len() as f64;
    assert!(worst < 4.0, "largest pull {worst}: {pulls:?}");
    assert!(
        mean_square < 2.0,
        "mean square pull {mean_square}: {pulls:?}"
    );
}
