//! The continuous model's schemes: fixed points, linear decay rates, the Itô noise, the exact
//! sampler, positivity, determinism and the nucleus outcomes the paper describes.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim_plant::gl::protocol::nucleus::{probe, NucleusConfig};
use sim_plant::gl::protocol::run::Ending;
use sim_plant::gl::spectral::{
    crank_nicolson_factor, diffusion_multiplier, laplacian_eigenvalue, Spectral2d,
};
use sim_plant::gl::{Field, Laplacian, LinearNoiseSampler, Numerics, Params, Scheme, Solver};

const SCHEMES: [Scheme; 2] = [Scheme::Reference, Scheme::Dcm];

fn numerics(n: usize, dt: f64) -> Numerics {
    Numerics {
        n,
        dt,
        laplacian: None,
    }
}

fn solver(params: Params, num: Numerics, scheme: Scheme, init: Field, seed: u64) -> Solver {
    Solver::new(params, num, scheme, init, seed, 0).expect("valid test setup")
}

/// A plane wave cos(2π(mx x + my y)) of amplitude `amp` on `base`.
fn plane_wave(n: usize, base: f64, amp: f64, mx: usize, my: usize) -> Field {
    let mut v = vec![0.0; n * n];
    for j in 0..n {
        for i in 0..n {
            let phase = std::f64::consts::TAU * (mx * i + my * j) as f64 / n as f64;
            v[i + n * j] = base + amp * phase.cos();
        }
    }
    Field::from_vec(n, v).expect("n × n values")
}

/// The amplitude of mode (mx, my) of `f` around its mean.
fn mode_amplitude(f: &Field, mx: usize, my: usize) -> f64 {
    let n = f.n();
    let mut s = 0.0;
    for j in 0..n {
        for i in 0..n {
            let phase = std::f64::consts::TAU * (mx * i + my * j) as f64 / n as f64;
            s += f.values()[i + n * j] * phase.cos();
        }
    }
    2.0 * s / (n * n) as f64
}

#[test]
fn homogeneous_states_are_fixed_points_of_both_noiseless_schemes() {
    for eps in [0.05, 0.14, 0.22] {
        let params = Params {
            eps,
            diff: 0.05,
            noise: 0.0,
        };
        let st = params.states();
        let (k1, k2) = (st.k1.unwrap(), st.k2.unwrap());
        assert!((k1 + k2 - 1.0).abs() < 1e-15 && (k1 * k2 - eps).abs() < 1e-15);
        for scheme in SCHEMES {
            for k in [0.0, k1, k2] {
                let mut s = solver(params, numerics(32, 0.01), scheme, Field::uniform(32, k), 1);
                s.advance(200);
                let (lo, hi) = s.field().min_max();
                let err = (lo - k).abs().max((hi - k).abs());
                assert!(
                    err <= 1e-13,
                    "{scheme:?} eps {eps}: K = {k} drifted by {err:e} in 200 steps"
                );
                if k == 0.0 {
                    assert_eq!(s.field().zero_fraction(), 1.0, "{scheme:?}: K0 not exact");
                }
            }
        }
    }
}

#[test]
fn noiseless_schemes_relax_to_the_stable_states() {
    let params = Params {
        eps: 0.14,
        diff: 0.05,
        noise: 0.0,
    };
    let st = params.states();
    let (k1, k2) = (st.k1.unwrap(), st.k2.unwrap());
    for scheme in SCHEMES {
        for (start, target) in [(k2 + 0.02, k1), (k2 - 0.02, 0.0), (1.5, k1)] {
            let mut s = solver(
                params,
                numerics(16, 0.01),
                scheme,
                Field::uniform(16, start),
                1,
            );
            s.advance(20_000);
            let m = s.field().mean();
            assert!(
                (m - target).abs() < 1e-4,
                "{scheme:?}: from {start} reached {m}, expected {target}"
            );
        }
    }
}

#[test]
fn crank_nicolson_multiplies_a_fourier_mode_by_its_factor() {
    let n = 64;
    let (mx, my) = (3, 5);
    let mut f = plane_wave(n, 0.0, 1.0, mx, my);
    let diff_dt = 0.05 * 0.01;
    let mult = diffusion_multiplier(Laplacian::Spectral, n, diff_dt, crank_nicolson_factor);
    let mut sp = Spectral2d::new(n);
    let before = f.clone();
    sp.apply_multiplier(f.values_mut(), &mult);
    let k2 = (std::f64::consts::TAU).powi(2) * (mx * mx + my * my) as f64;
    let g = (1.0 - 0.5 * diff_dt * k2) / (1.0 + 0.5 * diff_dt * k2);
    assert!(g < 0.99, "the test mode must actually decay (g = {g})");
    for (a, b) in f.values().iter().zip(before.values()) {
        assert!((a - g * b).abs() < 1e-13, "{a} vs {}", g * b);
    }
}

#[test]
fn reference_step_multiplies_a_mode_by_the_crank_nicolson_factor() {
    // Linearised around K1, one IMEX step maps a mode's amplitude by g + h Δt R'(K1), with
    // g = (1 − z/2)/(1 + z/2), h = 1/(1 + z/2), z = DΔt|k|²: here z ≈ 2.9, far from e^{−z}.
    let (n, dt) = (32, 0.01);
    let params = Params {
        eps: 0.14,
        diff: 0.05,
        noise: 0.0,
    };
    let k1 = params.states().k1.unwrap();
    let rp = k1 * (1.0 - 2.0 * k1);
    let (mx, my) = (10, 7);
    let z = params.diff * dt * laplacian_eigenvalue(Laplacian::Spectral, n, mx, my);
    let (g, h) = (crank_nicolson_factor(z), 1.0 / (1.0 + 0.5 * z));
    let want = g + h * dt * rp;
    assert!(
        ((-z).exp() - want).abs() > 0.1,
        "the mode must tell CN from exact"
    );
    let amp = 1e-7;
    let mut s = solver(
        params,
        numerics(n, dt),
        Scheme::Reference,
        plane_wave(n, k1, amp, mx, my),
        1,
    );
    s.step();
    let got = mode_amplitude(s.field(), mx, my) / amp;
    assert!(
        (got - want).abs() < 1e-6,
        "factor {got}, Crank–Nicolson {want}"
    );
}

#[test]
fn plane_waves_decay_at_the_linearised_rate() {
    // Around K1 the linearised equation gives δK ∝ exp((R'(K1) − D|k|²) t), R'(K1) = K1(1 − 2K1).
    let (n, dt, steps) = (32, 0.001, 1000);
    let params = Params {
        eps: 0.14,
        diff: 0.01,
        noise: 0.0,
    };
    let k1 = params.states().k1.unwrap();
    let rp = k1 * (1.0 - 2.0 * k1);
    for scheme in SCHEMES {
        for (mx, my) in [(1, 0), (2, 1)] {
            let amp = 1e-6;
            let mut s = solver(
                params,
                numerics(n, dt),
                scheme,
                plane_wave(n, k1, amp, mx, my),
                1,
            );
            s.advance(steps);
            let got = mode_amplitude(s.field(), mx, my) / amp;
            let lap = match scheme {
                Scheme::Reference => Laplacian::Spectral,
                Scheme::Dcm => Laplacian::Lattice,
            };
            let lambda = laplacian_eigenvalue(lap, n, mx, my);
            let t = dt * steps as f64;
            let want = ((rp - params.diff * lambda) * t).exp();
            assert!(
                (got / want - 1.0).abs() < 2e-3,
                "{scheme:?} mode ({mx},{my}): decayed to {got}, linear theory {want}"
            );
        }
    }
}

#[test]
fn euler_maruyama_noise_has_the_ito_variance_per_step() {
    // One step from uniform K with D = 0: each site is K + Δt R(K) + √(Γ K Δt)/Δx ξ.
    let (n, dt, k) = (100, 0.01, 0.5);
    let params = Params {
        eps: 0.14,
        diff: 0.0,
        noise: 2.4e-4,
    };
    let mut s = solver(
        params,
        numerics(n, dt),
        Scheme::Reference,
        Field::uniform(n, k),
        7,
    );
    s.step();
    let f = s.field();
    let dx = 1.0 / n as f64;
    let var_want = params.noise * k * dt / (dx * dx);
    let mean_want = k + dt * params.reaction(k);
    let sites = (n * n) as f64;
    let var_err = var_want * (2.0 / sites).sqrt();
    assert!(
        (f.variance() - var_want).abs() < 5.0 * var_err,
        "variance {} vs Itô {var_want}",
        f.variance()
    );
    assert!(
        (f.mean() - mean_want).abs() < 5.0 * (var_want / sites).sqrt(),
        "mean {} vs {mean_want}",
        f.mean()
    );
    assert_eq!(
        s.stats().clamped_sites,
        0,
        "K = 0.5 is 3.2 σ from 0: no clamps expected"
    );
}

#[test]
fn exact_sampler_matches_its_analytic_mean_variance_and_extinction() {
    // dK = −βK dt + σ√K dW: E K = K0 e^{−βΔt}, Var K = K0 σ² e^{−βΔt}(1 − e^{−βΔt})/β,
    // P(K = 0) = exp(−λ K0 e^{−βΔt}), λ = 2β/(σ²(1 − e^{−βΔt})).
    let (beta, sigma2, dt) = (0.14, 2.4, 0.01);
    let sampler = LinearNoiseSampler::new(beta, sigma2, dt).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let samples = 200_000;
    for k0 in [0.8, 0.02] {
        let xs: Vec<f64> = (0..samples).map(|_| sampler.sample(k0, &mut rng)).collect();
        assert!(xs.iter().all(|&x| x >= 0.0));
        let m = xs.iter().sum::<f64>() / samples as f64;
        let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (samples - 1) as f64;
        let decay = (-beta * dt).exp();
        let m_want = k0 * decay;
        let v_want = k0 * sigma2 * decay * (1.0 - decay) / beta;
        assert!((sampler.mean(k0) - m_want).abs() < 1e-15);
        assert!((sampler.variance(k0) / v_want - 1.0).abs() < 1e-9);
        let se = (v_want / samples as f64).sqrt();
        assert!(
            (m - m_want).abs() < 5.0 * se,
            "K0 {k0}: mean {m} vs {m_want} ± {se}"
        );
        // The variance estimate's spread depends on the fourth moment; 5 % is > 5 σ here.
        assert!(
            (v / v_want - 1.0).abs() < 0.05,
            "K0 {k0}: var {v} vs {v_want}"
        );
        let zeros = xs.iter().filter(|&&x| x == 0.0).count() as f64 / samples as f64;
        let p0 = sampler.extinction_probability(k0);
        let p_se = (p0 * (1.0 - p0) / samples as f64).sqrt().max(1e-6);
        assert!(
            (zeros - p0).abs() < 5.0 * p_se,
            "K0 {k0}: P(0) {zeros} vs {p0}"
        );
    }
}

#[test]
fn dcm_never_goes_negative_and_keeps_zero_absorbing() {
    let params = Params {
        eps: 0.14,
        diff: 0.05,
        noise: 2e-3,
    };
    let k1 = params.states().k1.unwrap();
    let n = 64;
    let mut s = solver(
        params,
        numerics(n, 0.01),
        Scheme::Dcm,
        Field::nucleus(n, 0.3, 0.0, k1),
        3,
    );
    for _ in 0..300 {
        s.step();
        let (lo, _) = s.field().min_max();
        assert!(lo >= 0.0, "K = {lo} < 0 at t = {}", s.time());
    }
    // The absorbing state: K ≡ 0 stays exactly 0 under noise and diffusion.
    let mut z = solver(
        params,
        numerics(n, 0.01),
        Scheme::Dcm,
        Field::uniform(n, 0.0),
        3,
    );
    z.advance(100);
    assert_eq!(z.field().zero_fraction(), 1.0);
    // Without diffusion every site is on its own: the √K noise drives sites to exactly 0 and
    // none of them ever leaves it.
    let local = Params {
        diff: 0.0,
        ..params
    };
    let mut l = solver(
        local,
        numerics(n, 0.01),
        Scheme::Dcm,
        Field::uniform(n, 0.02),
        4,
    );
    l.advance(50);
    let zeros: Vec<usize> = (0..n * n)
        .filter(|&i| l.field().values()[i] == 0.0)
        .collect();
    assert!(
        zeros.len() > n * n / 10,
        "only {} sites went extinct",
        zeros.len()
    );
    l.advance(100);
    assert!(zeros.iter().all(|&i| l.field().values()[i] == 0.0));
    assert!(l.field().zero_fraction() * (n * n) as f64 > zeros.len() as f64);
    // The reference scheme on the same nucleus needs clamping (the defect DCM removes).
    let mut r = solver(
        params,
        numerics(n, 0.01),
        Scheme::Reference,
        Field::nucleus(n, 0.3, 0.0, k1),
        3,
    );
    r.advance(300);
    assert!(r.stats().clamped_sites > 0);
    assert_eq!(s.stats().clamped_sites, 0);
}

#[test]
fn both_schemes_agree_in_the_mean_at_small_dt() {
    // D = 0 makes every site an independent copy of the local SDE: 16 realizations of 32 × 32
    // give 16384 samples of K(t = 1) from K = 0.5 at σ² = Γ/Δx² ≈ 0.05, dt = 1e-3 (K = 0 is
    // 3 standard deviations away, so the reference scheme rarely clamps).
    let params = Params {
        eps: 0.14,
        diff: 0.0,
        noise: 5e-5,
    };
    let (n, dt, steps, reals) = (32, 1e-3, 1000, 16u64);
    let mut moments = Vec::new();
    for scheme in SCHEMES {
        let mut xs = Vec::new();
        for r in 0..reals {
            let mut s = Solver::new(
                params,
                numerics(n, dt),
                scheme,
                Field::uniform(n, 0.5),
                5,
                r,
            )
            .unwrap();
            s.advance(steps);
            xs.extend_from_slice(s.field().values());
        }
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (xs.len() - 1) as f64;
        moments.push((m, v, (v / xs.len() as f64).sqrt()));
    }
    let (a, b) = (moments[0], moments[1]);
    let se = (a.2 * a.2 + b.2 * b.2).sqrt();
    assert!(
        (a.0 - b.0).abs() < 4.0 * se,
        "means: reference {} vs dcm {} (± {se})",
        a.0,
        b.0
    );
    assert!(
        (a.1 / b.1 - 1.0).abs() < 0.06,
        "variances: reference {} vs dcm {}",
        a.1,
        b.1
    );
    // The noise matters here: the spread is far from the noiseless value 0.
    assert!(a.1 > 0.02 && b.1 > 0.02);
}

#[test]
fn same_seed_same_bits_other_stream_other_bits() {
    let params = Params {
        eps: 0.2,
        diff: 0.05,
        noise: 2.4e-4,
    };
    let k1 = params.states().k1.unwrap();
    for scheme in SCHEMES {
        let make = |stream| {
            let mut s = Solver::new(
                params,
                numerics(32, 0.01),
                scheme,
                Field::uniform(32, k1),
                42,
                stream,
            )
            .unwrap();
            s.advance(50);
            s.field()
                .values()
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<u64>>()
        };
        assert_eq!(make(0), make(0), "{scheme:?} is not reproducible");
        assert_ne!(make(0), make(1), "{scheme:?} streams are not independent");
    }
}

#[test]
fn a_large_nucleus_takes_over_and_a_small_one_heals() {
    // ε = 0.2, D = 0.05: the paper's Fig. nucleusEDP puts R_c well above 0.4 here.
    for scheme in SCHEMES {
        let config = NucleusConfig {
            diff: 0.05,
            noise: 0.0,
            numerics: numerics(50, 0.01),
            scheme,
            t_max: 1000.0,
            tol: 0.01,
            seed: 1,
        };
        let small = probe(&config, 0.2, 0.15, &[], 0.0, &|_| {}).unwrap();
        assert_eq!(
            small.ending,
            Ending::Fluid,
            "{scheme:?}: R = 0.15 should heal"
        );
        let large = probe(&config, 0.2, 0.68, &[], 0.0, &|_| {}).unwrap();
        assert_eq!(
            large.ending,
            Ending::Absorbing,
            "{scheme:?}: R = 0.68 should take over"
        );
    }
}

#[test]
fn covered_area_is_continuous_and_reaches_the_whole_box() {
    use sim_plant::gl::field::covered_area_fraction;
    let quarter_pi = std::f64::consts::FRAC_PI_4;
    assert!((covered_area_fraction(0.5) - quarter_pi).abs() < 1e-15);
    assert!((covered_area_fraction(0.5 + 1e-9) - quarter_pi).abs() < 1e-6);
    assert!((covered_area_fraction(std::f64::consts::FRAC_1_SQRT_2 - 1e-9) - 1.0).abs() < 1e-4);
    let mut last = 0.0;
    for i in 0..=100 {
        let a = covered_area_fraction(0.0075 * i as f64);
        assert!(
            a >= last && a <= 1.0,
            "not monotone at R = {}",
            0.0075 * i as f64
        );
        last = a;
    }
    // The grid nucleus covers that fraction of the sites, to the grid's resolution.
    let f = Field::nucleus(200, 0.6, 0.0, 1.0);
    assert!((f.zero_fraction() - covered_area_fraction(0.6)).abs() < 5e-3);
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    use sim_plant::gl::protocol::Range;
    let r: Range = "0.14:0.25:12".parse().unwrap();
    let v = r.values();
    assert_eq!(v.len(), 12);
    assert_eq!((v[0], v[11]), (0.14, 0.25));
    let l: Range = "0.001:0.1:3:log".parse().unwrap();
    let lv = l.values();
    assert!((lv[1] - 0.01).abs() < 1e-15 && lv[2] == 0.1);
    for bad in [
        "",
        "a:b:c",
        "0.1:0.2",
        "0.1:0.2:0",
        "0.1:inf:3",
        "0:1:3:log",
        "0.1:1:3:lin",
    ] {
        assert!(bad.parse::<Range>().is_err(), "{bad:?} parsed");
    }
    let p = Params {
        eps: 0.1,
        diff: 0.05,
        noise: 0.0,
    };
    let num = numerics(8, 0.01);
    assert!(Solver::new(p, num, Scheme::Dcm, Field::uniform(8, -1.0), 0, 0).is_err());
    assert!(Solver::new(p, num, Scheme::Dcm, Field::uniform(9, 1.0), 0, 0).is_err());
    assert!(Solver::new(
        Params { noise: -1.0, ..p },
        num,
        Scheme::Reference,
        Field::uniform(8, 1.0),
        0,
        0
    )
    .is_err());
    assert!(Solver::new(
        p,
        numerics(8, 0.0),
        Scheme::Reference,
        Field::uniform(8, 1.0),
        0,
        0
    )
    .is_err());
    assert!(Params { eps: 0.3, ..p }.states().fluid(0.3).is_err());
}
