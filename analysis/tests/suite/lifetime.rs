//! Fits of ⟨τ⟩(Γ) recover the parameters of synthetic data and tell the two laws apart.

use analysis::lifetime::{double_exponential, fit_lifetime, single_exponential};
use analysis::stats::windows;
use analysis::{LifetimeLaw, LifetimePoint};
use rand_distr::{Distribution, Exp};

use super::util::rng;

/// Exponential τ drawn around `law(Γ)` on 30 Γ values, `per_window` each, averaged per window
/// with the crate's own window statistics.
fn synthetic(law: impl Fn(f64) -> f64, per_window: usize, seed: u64) -> Vec<LifetimePoint> {
    let mut r = rng(seed);
    let mut samples = Vec::new();
    for i in 0..30 {
        let g = 2.15 + 0.3 * i as f64 / 29.0;
        let e = Exp::new(1.0 / law(g)).unwrap();
        samples.extend((0..per_window).map(|_| (g, e.sample(&mut r))));
    }
    windows(&samples, 30)
        .into_iter()
        .map(|w| LifetimePoint {
            gamma: w.gamma_mean,
            mean_tau: w.mean_tau,
            std_error: w.std_error.unwrap(),
        })
        .collect()
}

#[test]
fn the_double_exponential_fit_recovers_the_papers_parameters_and_wins() {
    // The paper's experimental values (⟨τ⟩/T): a = 5.8, c = 12.1, Γ0 = 2.29.
    let truth = [5.8, 12.1, 2.29];
    let points = synthetic(|g| double_exponential(g, &truth), 60, 31);
    assert_eq!(points.len(), 30);
    let fits = fit_lifetime(&points).unwrap();
    let d = fits
        .double_exponential
        .as_ref()
        .expect("double exponential fit");
    assert!(d.converged, "{}", d.termination);
    for (name, want) in ["a", "c", "Gamma0"].iter().zip(truth) {
        let p = d.param(name).unwrap();
        let sigma = p.sigma.unwrap();
        assert!(
            ((p.value - want) / sigma).abs() < 3.0,
            "{name}: {} ± {sigma}, generated with {want}",
            p.value
        );
    }
    assert_eq!(
        fits.better,
        Some(LifetimeLaw::DoubleExponential),
        "{fits:#?}"
    );
}

#[test]
fn the_single_exponential_fit_recovers_its_parameters_and_wins_on_its_own_data() {
    // Like the paper's simulations at fixed N (fig. tauvsA), rescaled to this Γ range.
    let truth = [600.0, 25.0, 2.45];
    let points = synthetic(|g| single_exponential(g, &truth), 60, 32);
    let fits = fit_lifetime(&points).unwrap();
    let s = fits
        .single_exponential
        .as_ref()
        .expect("single exponential fit");
    for (name, want) in ["a", "c", "Gamma0"].iter().zip(truth) {
        let p = s.param(name).unwrap();
        let sigma = p.sigma.unwrap();
        assert!(
            ((p.value - want) / sigma).abs() < 3.0,
            "{name}: {} ± {sigma}, generated with {want}",
            p.value
        );
    }
    assert_eq!(
        fits.better,
        Some(LifetimeLaw::SingleExponential),
        "{fits:#?}"
    );
}

#[test]
fn too_few_windows_is_a_clear_error() {
    let p = LifetimePoint {
        gamma: 2.2,
        mean_tau: 100.0,
        std_error: 10.0,
    };
    let e = fit_lifetime(&[p; 3]).unwrap_err();
    assert!(e.to_string().contains("at least 4"), "{e}");
}
