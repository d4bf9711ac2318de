//! K series helpers: K_V from the drive voltage and K_n from camera frame pairs.

use analysis::kinetic::{
    k_from_frame_pairs, k_series_from_frame_pairs, synthetic_k_from_voltage, DriveScale, FramePair,
    DEFAULT_A_V_PER_VOLT,
};
use analysis::AnalysisError;

#[test]
fn k_v_is_zero_at_the_highest_voltage_and_grows_as_the_voltage_drops() {
    let vs = [2.0, 2.1, 2.3, 2.2];
    let k = synthetic_k_from_voltage(&vs, DEFAULT_A_V_PER_VOLT).unwrap();
    let want = [1.5, 1.0, 0.0, 0.5];
    for (a, b) in k.iter().zip(want) {
        assert!((a - b).abs() < 1e-12, "{k:?}");
    }
    assert!(matches!(
        synthetic_k_from_voltage(&[1.0, f64::NAN], 5.0),
        Err(AnalysisError::NonFinite { index: 1, .. })
    ));
    assert!(synthetic_k_from_voltage(&[], 5.0).is_err());
    assert!(synthetic_k_from_voltage(&[1.0], 0.0).is_err());
}

#[test]
fn grains_moving_at_the_plate_speed_have_k_n_one_half() {
    // A ω = 1 mm × 2π·70 Hz; every grain moves by A ω δt along x (or y): ½ v²/(Aω)² = ½.
    let scale = DriveScale {
        amplitude: 1e-3,
        frequency_hz: 70.0,
    };
    let v = scale.amplitude * 2.0 * std::f64::consts::PI * scale.frequency_hz;
    let dt = 0.004;
    let first = vec![[0.0, 0.0], [0.01, 0.02], [0.03, 0.01]];
    let second = vec![[v * dt, 0.0], [0.01, 0.02 + v * dt], [0.03 - v * dt, 0.01]];
    let pairs = vec![
        FramePair {
            time_s: 0.0,
            dt_s: dt,
            first: first.clone(),
            second,
        },
        FramePair {
            time_s: 0.2,
            dt_s: dt,
            first: first.clone(),
            second: first.clone(),
        },
    ];
    let k = k_from_frame_pairs(&pairs, scale).unwrap();
    assert_eq!(k.len(), 2);
    assert_eq!(k[0].0, 0.0);
    assert!((k[0].1 - 0.5).abs() < 1e-9, "{k:?}");
    assert_eq!(k[1], (0.2, 0.0));
    let series = k_series_from_frame_pairs(&pairs, scale, 0.01).unwrap();
    assert!(
        (series.rate_hz - 5.0).abs() < 1e-9,
        "one pair every 200 ms is 5 Hz"
    );
    assert_eq!(series.len(), 2);
}

#[test]
fn lost_grains_are_skipped_and_bad_pairs_are_named() {
    let scale = DriveScale {
        amplitude: 1.0,
        frequency_hz: 1.0 / (2.0 * std::f64::consts::PI),
    };
    let lost = FramePair {
        time_s: 0.0,
        dt_s: 1.0,
        first: vec![[0.0, 0.0], [f64::NAN, 0.0]],
        second: vec![[1.0, 0.0], [5.0, 5.0]],
    };
    let k = k_from_frame_pairs(std::slice::from_ref(&lost), scale).unwrap();
    assert!(
        (k[0].1 - 0.5).abs() < 1e-12,
        "only the grain seen twice counts: {k:?}"
    );
    let mismatch = FramePair {
        second: vec![[1.0, 0.0]],
        ..lost.clone()
    };
    let e = k_from_frame_pairs(&[lost.clone(), mismatch], scale).unwrap_err();
    assert!(
        matches!(e, AnalysisError::FramePair { pair: 1, .. }),
        "{e:?}"
    );
    let bad_dt = FramePair { dt_s: 0.0, ..lost };
    assert!(matches!(
        k_from_frame_pairs(&[bad_dt], scale),
        Err(AnalysisError::FramePair { pair: 0, .. })
    ));
}
