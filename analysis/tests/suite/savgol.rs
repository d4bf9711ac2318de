//! The Savitzky–Golay filter: the standard coefficient tables, exactness on polynomials of its
//! order (edges included), and noise reduction.

use analysis::SavGol;

fn assert_weights(window: usize, order: usize, numerators: &[f64], norm: f64) {
    let w = SavGol { window, order }.weights(window / 2).unwrap();
    assert_eq!(w.len(), numerators.len());
    for (got, want) in w.iter().zip(numerators) {
        assert!(
            (got - want / norm).abs() < 1e-12,
            "window {window} order {order}: got {w:?}, want {numerators:?}/{norm}"
        );
    }
}

#[test]
fn centre_weights_match_the_standard_tables() {
    // Savitzky & Golay (1964), as corrected by Steinier et al. (1972).
    assert_weights(5, 2, &[-3.0, 12.0, 17.0, 12.0, -3.0], 35.0);
    assert_weights(7, 2, &[-2.0, 3.0, 6.0, 7.0, 6.0, 3.0, -2.0], 21.0);
    assert_weights(
        9,
        2,
        &[-21.0, 14.0, 39.0, 54.0, 59.0, 54.0, 39.0, 14.0, -21.0],
        231.0,
    );
    // Order 3 has the same centre weights as order 2.
    assert_weights(7, 3, &[-2.0, 3.0, 6.0, 7.0, 6.0, 3.0, -2.0], 21.0);
    assert_weights(7, 4, &[5.0, -30.0, 75.0, 131.0, 75.0, -30.0, 5.0], 231.0);
    assert_weights(
        9,
        4,
        &[15.0, -55.0, 30.0, 135.0, 179.0, 135.0, 30.0, -55.0, 15.0],
        429.0,
    );
}

#[test]
fn polynomials_of_the_filter_order_pass_unchanged_everywhere() {
    for (window, order) in [(5, 2), (31, 2), (31, 3), (11, 4), (435, 2)] {
        let f = SavGol { window, order };
        let n = 3 * window;
        let x: Vec<f64> = (0..n).map(|i| i as f64 / n as f64 * 4.0 - 1.3).collect();
        let coeffs = [0.7, -1.9, 0.4, 2.2, -0.8];
        let y: Vec<f64> = x
            .iter()
            .map(|&xi| (0..=order).map(|k| coeffs[k] * xi.powi(k as i32)).sum())
            .collect();
        let s = f.smooth(&y).unwrap();
        let worst = s
            .iter()
            .zip(&y)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            worst < 1e-9,
            "window {window} order {order}: max deviation {worst}"
        );
    }
}

#[test]
fn a_polynomial_of_higher_order_is_not_reproduced() {
    // The test above must be able to fail: a cubic through a quadratic filter is changed.
    let f = SavGol {
        window: 31,
        order: 2,
    };
    let y: Vec<f64> = (0..200).map(|i| (i as f64 / 20.0).powi(3)).collect();
    let s = f.smooth(&y).unwrap();
    let worst = s
        .iter()
        .zip(&y)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(worst > 1e-3);
}

#[test]
fn smoothing_cuts_white_noise_by_the_filter_gain() {
    use rand_distr::{Distribution, Normal};
    let mut rng = super::util::rng(1);
    let noise = Normal::new(0.0, 1.0).unwrap();
    let y: Vec<f64> = (0..20_000).map(|_| noise.sample(&mut rng)).collect();
    let f = SavGol {
        window: 31,
        order: 2,
    };
    let s = f.smooth(&y).unwrap();
    let w = f.weights(15).unwrap();
    let expected = w.iter().map(|v| v * v).sum::<f64>().sqrt();
    let inner = &s[15..s.len() - 15];
    let sd = (inner.iter().map(|v| v * v).sum::<f64>() / inner.len() as f64).sqrt();
    assert!(
        (sd / expected - 1.0).abs() < 0.05,
        "sd {sd}, expected {expected}"
    );
}

#[test]
fn bad_windows_are_errors() {
    assert!(SavGol {
        window: 4,
        order: 2
    }
    .validate()
    .is_err());
    assert!(SavGol {
        window: 5,
        order: 5
    }
    .validate()
    .is_err());
    assert!(SavGol {
        window: 5,
        order: 2
    }
    .smooth(&[1.0, 2.0, 3.0])
    .is_err());
}
