//! The lumped voice-coil shaker carrying the cell, and its exact coupling step.
//!
//! Model (physics.md §6), SI units, `x` the table displacement from its static equilibrium
//! under the weight of the moving mass (up positive):
//!
//! ```text
//!   M ẍ = Bl·i − k·x − c·ẋ + F_load
//!   L di/dt = V(t) − R·i − Bl·ẋ
//! ```
//!
//! # The step
//! Over one plant step of length `h` the table moves on **one parabola**: position and
//! velocity are those at the end of the previous step, the acceleration `a` is constant. That
//! parabola is the wall piece handed to the MD, so the shaker and the grains see the very same
//! trajectory. The acceleration is not taken from the state at the step start (that would be
//! forward Euler, which pumps energy into the suspension); it is chosen so that the momentum
//! balance holds exactly over the step on that trajectory:
//!
//! ```text
//!   M·a·h = Bl·∫i dt − k·∫x dt − c·∫ẋ dt + F_load·h
//! ```
//!
//! where `x(τ)`, `ẋ(τ)` are the parabola and `i(τ)` is the coil current driven by `V(τ)` and by
//! the back-EMF of that same parabola. Because the current is linear in `a`
//! (`i = I₀(τ) + a·I₁(τ)`), this is one linear equation for `a`: no iteration. `I₀`, `I₁` and
//! the energy integrals are integrated with classical RK4 on sub-steps short against `L/R`
//! and the drive period; the voltage is evaluated exactly at the sub-step nodes. The scheme is
//! second order: the table acceleration equals the step mean of the continuous model's.
//!
//! `F_load` is constant over a step (the grains' impulse of the *previous* step divided by
//! `h`, see [`super::coupling`]).
//!
//! # Sinusoidal voltage: the same step, precomputed
//! The current equation is linear with constant coefficients, so over a step the current is
//! a superposition `I₀(τ) = i(0)·φ₁ + ẋ(0)·φ₂ + P·φ₃ + Q·φ₄` for a voltage
//! `V(τ) = P·cos ωτ + Q·sin ωτ`, with basis responses `φ_k` that depend only on `h`, `ω` and
//! the parameters; every integral above is then a linear or quadratic form in
//! `(i(0), ẋ(0), P, Q)`. [`Shaker::step_sine`] integrates the basis once with the same RK4
//! sub-steps as [`Shaker::step`] (RK4 applied to a linear system is itself linear in the
//! inputs, and the quadratic integrands are products of the same stage values) and then
//! steps with a few dozen multiplications and no voltage evaluation: the same scheme, equal
//! to [`Shaker::step`] with `V(τ) = A·sin(θ₀ + ωτ)` up to rounding.

use nalgebra::Complex;
use serde::{Deserialize, Serialize};

/// Parameters of the lumped shaker, SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShakerParams {
    /// Total rigidly moving mass `M` (armature, table, cell without grains), in kg.
    pub moving_mass_kg: f64,
    /// Axial suspension stiffness `k`, in N/m.
    pub stiffness_n_per_m: f64,
    /// Viscous suspension damping `c`, in N·s/m.
    pub damping_n_s_per_m: f64,
    /// Force factor `Bl`, in N/A (equal to the back-EMF constant in V·s/m).
    pub force_factor_n_per_a: f64,
    /// Coil resistance `R`, in Ω.
    pub resistance_ohm: f64,
    /// Coil inductance `L`, in H. Must be positive.
    pub inductance_h: f64,
}

impl ShakerParams {
    /// Undamped suspension resonance `√(k/M)/(2π)`, in Hz.
    pub fn suspension_resonance_hz(&self) -> f64 {
        (self.stiffness_n_per_m / self.moving_mass_kg).sqrt() / std::f64::consts::TAU
    }

    /// Static gain of the table displacement per coil voltage, `Bl/(R·k)`, in m/V.
    pub fn static_gain_m_per_v(&self) -> f64 {
        self.force_factor_n_per_a / (self.resistance_ohm * self.stiffness_n_per_m)
    }

    /// Steady-state complex displacement per voltage at `freq_hz` (phasor convention
    /// `e^{jωt}`), in m/V, with `extra_mass_kg` rigidly added to the moving mass:
    /// `X/V = Bl / [(R + jωL)(k − ω²M + jωc) + jω(Bl)²]`.
    pub fn displacement_per_volt(&self, freq_hz: f64, extra_mass_kg: f64) -> Complex<f64> {
        let w = std::f64::consts::TAU * freq_hz;
        let j = Complex::new(0.0, 1.0);
        let m = self.moving_mass_kg + extra_mass_kg;
        let ze = Complex::new(self.resistance_ohm, w * self.inductance_h);
        let zm = Complex::new(
            self.stiffness_n_per_m - w * w * m,
            w * self.damping_n_s_per_m,
        );
        let bl = self.force_factor_n_per_a;
        Complex::new(bl, 0.0) / (ze * zm + j * w * bl * bl)
    }

    /// Steady-state complex acceleration per voltage at `freq_hz`, in (m/s²)/V:
    /// `−ω²·X/V`.
    pub fn acceleration_per_volt(&self, freq_hz: f64, extra_mass_kg: f64) -> Complex<f64> {
        let w = std::f64::consts::TAU * freq_hz;
        -self.displacement_per_volt(freq_hz, extra_mass_kg) * (w * w)
    }

    /// Check that every parameter is finite and physical (masses, stiffness, `Bl`, `R`, `L`
    /// positive; damping non-negative). Returns the name of the first bad field.
    pub fn check(&self) -> Result<(), &'static str> {
        let positive = [
            (self.moving_mass_kg, "moving_mass_kg"),
            (self.stiffness_n_per_m, "stiffness_n_per_m"),
            (self.force_factor_n_per_a, "force_factor_n_per_a"),
            (self.resistance_ohm, "resistance_ohm"),
            (self.inductance_h, "inductance_h"),
        ];
        for (v, name) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(name);
            }
        }
        if !(self.damping_n_s_per_m.is_finite() && self.damping_n_s_per_m >= 0.0) {
            return Err("damping_n_s_per_m");
        }
        Ok(())
    }
}

/// The shaker's state, SI units.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ShakerState {
    /// Table displacement from static equilibrium, in m (up positive).
    pub x_m: f64,
    /// Table velocity, in m/s.
    pub v_m_per_s: f64,
    /// Coil current, in A.
    pub i_a: f64,
}

/// What one step did: the parabola and the energy flows over it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepOutcome {
    /// Table displacement at the step start, in m.
    pub x0_m: f64,
    /// Table velocity at the step start, in m/s.
    pub v0_m_per_s: f64,
    /// Constant table acceleration over the step, in m/s².
    pub a_m_per_s2: f64,
    /// Electrical energy delivered by the amplifier, `∫V·i dt`, in J.
    pub electrical_energy_j: f64,
    /// Energy dissipated in the coil resistance, `∫R·i² dt`, in J.
    pub joule_energy_j: f64,
    /// Work of the coil force on the table, `∫Bl·i·ẋ dt`, in J.
    pub coil_work_j: f64,
    /// Energy dissipated in the suspension damper, `∫c·ẋ² dt`, in J.
    pub damper_energy_j: f64,
    /// Work of the table on the load (grains), `−∫F_load·ẋ dt`, in J.
    pub work_on_load_j: f64,
}

/// The lumped shaker: parameters plus state.
#[derive(Debug, Clone, PartialEq)]
pub struct Shaker {
    params: ShakerParams,
    state: ShakerState,
    sine: Option<Box<SineTable>>,
}

/// The step's response to the four inputs `u = (i(0), ẋ(0), P, Q)` (module doc), for one
/// `(h, ω)`: `I₀ = u·φ`, and the integrals of the step as forms in `u`.
#[derive(Debug, Clone, PartialEq)]
struct SineTable {
    h: f64,
    omega: f64,
    /// `φ_k(h)`.
    end: [f64; 4],
    /// `∫φ_k`.
    int: [f64; 4],
    /// `∫φ_k·φ_l`.
    sq: [[f64; 4]; 4],
    /// `∫φ_k·I₁`.
    with_i1: [f64; 4],
    /// `∫φ_k·τ`.
    with_tau: [f64; 4],
    /// `∫cos ωτ·φ_k`.
    cos_phi: [f64; 4],
    /// `∫sin ωτ·φ_k`.
    sin_phi: [f64; 4],
    /// `I₁(h)`, `∫I₁`, `∫I₁²`, `∫I₁·τ`, `∫cos ωτ·I₁`, `∫sin ωτ·I₁`.
    i1: [f64; 6],
}

fn dot(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

/// RK4 sub-steps of a step of `h` s (λ·δ ≤ 0.25 with λ = R/L; at least 4).
fn sub_steps(p: &ShakerParams, h: f64) -> usize {
    let lambda = p.resistance_ohm * (1.0 / p.inductance_h);
    ((lambda * h / 0.25).ceil() as usize).clamp(4, 4096)
}

impl SineTable {
    /// Integrate the basis with the sub-steps of [`Shaker::step`].
    fn new(p: &ShakerParams, h: f64, omega: f64) -> SineTable {
        // State: φ₁..φ₄ (0..4), I₁ (4), then the integrands below (5..).
        const N: usize = 5 + 4 + 10 + 4 + 4 + 4 + 4 + 5;
        let bl = p.force_factor_n_per_a;
        let inv_l = 1.0 / p.inductance_h;
        let r = p.resistance_ohm;
        let pairs: Vec<(usize, usize)> = (0..4).flat_map(|k| (k..4).map(move |l| (k, l))).collect();
        let deriv = |tau: f64, y: &[f64; N]| -> [f64; N] {
            let (c, s) = ((omega * tau).cos(), (omega * tau).sin());
            let mut d = [0.0; N];
            d[0] = -r * y[0] * inv_l;
            d[1] = (-r * y[1] - bl) * inv_l;
            d[2] = (c - r * y[2]) * inv_l;
            d[3] = (s - r * y[3]) * inv_l;
            d[4] = (-r * y[4] - bl * tau) * inv_l;
            d[5..9].copy_from_slice(&y[0..4]);
            let mut j = 9;
            for &(k, l) in &pairs {
                d[j] = y[k] * y[l];
                j += 1;
            }
            for (k, &phi) in y[0..4].iter().enumerate() {
                d[j + k] = phi * y[4];
                d[j + 4 + k] = phi * tau;
                d[j + 8 + k] = c * phi;
                d[j + 12 + k] = s * phi;
            }
            j += 16;
            d[j] = y[4];
            d[j + 1] = y[4] * y[4];
            d[j + 2] = y[4] * tau;
            d[j + 3] = c * y[4];
            d[j + 4] = s * y[4];
            d
        };
        let n_sub = sub_steps(p, h);
        let dt = h / n_sub as f64;
        let mut y = [0.0; N];
        y[0] = 1.0;
        rk4(&mut y, dt, n_sub, deriv);
        let four = |at: usize| [y[at], y[at + 1], y[at + 2], y[at + 3]];
        let mut sq = [[0.0; 4]; 4];
        for (m, &(k, l)) in pairs.iter().enumerate() {
            sq[k][l] = y[9 + m];
            sq[l][k] = y[9 + m];
        }
        SineTable {
            h,
            omega,
            end: four(0),
            int: four(5),
            sq,
            with_i1: four(19),
            with_tau: four(23),
            cos_phi: four(27),
            sin_phi: four(31),
            i1: [y[4], y[35], y[36], y[37], y[38], y[39]],
        }
    }

    /// The integrals of [`Shaker::step`] for inputs `u = (i(0), ẋ(0), P, Q)`, the voltage
    /// being `P·cos ωτ + Q·sin ωτ`.
    fn integrals(&self, u: &[f64; 4]) -> Integrals {
        let (p, q) = (u[2], u[3]);
        let sq_u = [
            dot(&self.sq[0], u),
            dot(&self.sq[1], u),
            dot(&self.sq[2], u),
            dot(&self.sq[3], u),
        ];
        let [i1_end, i1_int, i1_sq, i1_tau, i1_cos, i1_sin] = self.i1;
        [
            dot(&self.end, u),
            i1_end,
            dot(&self.int, u),
            i1_int,
            dot(u, &sq_u),
            dot(&self.with_i1, u),
            i1_sq,
            p * dot(&self.cos_phi, u) + q * dot(&self.sin_phi, u),
            p * i1_cos + q * i1_sin,
            dot(&self.with_tau, u),
            i1_tau,
        ]
    }
}

/// The integrals of the current response accumulated by RK4 over one step.
/// Index: 0 I₀, 1 I₁, 2 ∫I₀, 3 ∫I₁, 4 ∫I₀², 5 ∫I₀I₁, 6 ∫I₁², 7 ∫V·I₀, 8 ∫V·I₁,
/// 9 ∫I₀·τ, 10 ∫I₁·τ.
type Integrals = [f64; 11];

impl Shaker {
    /// A shaker at rest (no displacement, velocity or current).
    pub fn new(params: ShakerParams) -> Self {
        Shaker {
            params,
            state: ShakerState::default(),
            sine: None,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &ShakerParams {
        &self.params
    }

    /// The current state.
    pub fn state(&self) -> ShakerState {
        self.state
    }

    /// Replace the state (for tests and restarts).
    pub fn set_state(&mut self, state: ShakerState) {
        self.state = state;
    }

    /// Stored energy: kinetic `½Mv²` + spring `½kx²` + magnetic `½Li²`, in J.
    pub fn stored_energy_j(&self) -> f64 {
        let p = &self.params;
        let s = &self.state;
        0.5 * p.moving_mass_kg * s.v_m_per_s * s.v_m_per_s
            + 0.5 * p.stiffness_n_per_m * s.x_m * s.x_m
            + 0.5 * p.inductance_h * s.i_a * s.i_a
    }

    /// Advance by `h` seconds on one parabola (see the module doc), with the coil voltage
    /// `voltage(τ)` for `τ ∈ [0, h]` (volts, τ from the step start) and a constant load force
    /// `load_force_n` (newtons, up positive) on the table.
    pub fn step(&mut self, h: f64, voltage: impl Fn(f64) -> f64, load_force_n: f64) -> StepOutcome {
        let p = self.params;
        let s = self.state;
        let bl = p.force_factor_n_per_a;
        let inv_l = 1.0 / p.inductance_h;
        // Sub-steps: RK4 is accurate to ~1e-6 with λ·δ ≤ 0.25; at least 4 per step keeps
        // ω·δ ≤ 0.08 at 70 Hz for the half-millisecond plant step.
        let n_sub = sub_steps(&p, h);
        let d = h / n_sub as f64;

        let deriv = |tau: f64, y: &Integrals| -> Integrals {
            let v = voltage(tau);
            let di0 = (v - p.resistance_ohm * y[0] - bl * s.v_m_per_s) * inv_l;
            let di1 = (-p.resistance_ohm * y[1] - bl * tau) * inv_l;
            [
                di0,
                di1,
                y[0],
                y[1],
                y[0] * y[0],
                y[0] * y[1],
                y[1] * y[1],
                v * y[0],
                v * y[1],
                y[0] * tau,
                y[1] * tau,
            ]
        };
        let mut y: Integrals = [0.0; 11];
        y[0] = s.i_a;
        rk4(&mut y, d, n_sub, deriv);
        self.finish(h, &y, load_force_n)
    }

    /// [`Shaker::step`] with the voltage `amplitude_v·sin(φ + omega·τ)` (volts, rad/s),
    /// given `(sin φ, cos φ)` of the phase φ at the step start (the caller has them), from a
    /// table of the step's response computed once per `(h, omega)` (module doc). Equal to
    /// [`Shaker::step`] with that voltage up to rounding.
    pub fn step_sine(
        &mut self,
        h: f64,
        amplitude_v: f64,
        (sn, cs): (f64, f64),
        omega: f64,
        load_force_n: f64,
    ) -> StepOutcome {
        if !matches!(&self.sine, Some(t) if t.h == h && t.omega == omega) {
            self.sine = None;
        }
        let params = self.params;
        let table = self
            .sine
            .get_or_insert_with(|| Box::new(SineTable::new(&params, h, omega)));
        let s = self.state;
        let u = [s.i_a, s.v_m_per_s, amplitude_v * sn, amplitude_v * cs];
        let y = table.integrals(&u);
        self.finish(h, &y, load_force_n)
    }

    /// The acceleration that balances momentum over the step, the energy flows and the new
    /// state, from the current integrals `y` of the step.
    fn finish(&mut self, h: f64, y: &Integrals, load_force_n: f64) -> StepOutcome {
        let p = self.params;
        let s = self.state;
        let bl = p.force_factor_n_per_a;
        // Momentum balance on the parabola: one linear equation for a.
        let h2 = h * h;
        let h3 = h2 * h;
        let coef = p.moving_mass_kg * h - bl * y[3]
            + p.stiffness_n_per_m * h3 / 6.0
            + p.damping_n_s_per_m * h2 / 2.0;
        let rhs = bl * y[2]
            - p.stiffness_n_per_m * (s.x_m * h + s.v_m_per_s * h2 / 2.0)
            - p.damping_n_s_per_m * s.v_m_per_s * h
            + load_force_n * h;
        let a = rhs / coef;

        let v0 = s.v_m_per_s;
        let i_end = y[0] + a * y[1];
        let int_i = y[2] + a * y[3];
        let int_i_tau = y[9] + a * y[10];
        let int_i2 = y[4] + 2.0 * a * y[5] + a * a * y[6];
        let electrical = y[7] + a * y[8];
        // ∫ẋ² over the parabola: ∫(v0 + aτ)² dτ.
        let int_v2 = v0 * v0 * h + v0 * a * h2 + a * a * h3 / 3.0;
        // ∫ẋ dτ = v0·h + a·h²/2.
        let int_v = v0 * h + 0.5 * a * h2;
        let outcome = StepOutcome {
            x0_m: s.x_m,
            v0_m_per_s: v0,
            a_m_per_s2: a,
            electrical_energy_j: electrical,
            joule_energy_j: p.resistance_ohm * int_i2,
            coil_work_j: bl * (v0 * int_i + a * int_i_tau),
            damper_energy_j: p.damping_n_s_per_m * int_v2,
            work_on_load_j: -load_force_n * int_v,
        };
        self.state = ShakerState {
            x_m: s.x_m + v0 * h + 0.5 * a * h2,
            v_m_per_s: v0 + a * h,
            i_a: i_end,
        };
        outcome
    }
}

/// `n` classical Runge–Kutta steps of `dt` of `y' = f(τ, y)` from τ = 0 (the sub-steps
/// of [`Shaker::step`] and of its steady-sine table).
fn rk4<const N: usize>(
    y: &mut [f64; N],
    dt: f64,
    n: usize,
    f: impl Fn(f64, &[f64; N]) -> [f64; N],
) {
    let axpy = |y: &[f64; N], k: &[f64; N], c: f64| {
        let mut o = *y;
        for (o, k) in o.iter_mut().zip(k) {
            *o += c * k;
        }
        o
    };
    for step in 0..n {
        let t0 = step as f64 * dt;
        let k1 = f(t0, y);
        let k2 = f(t0 + 0.5 * dt, &axpy(y, &k1, 0.5 * dt));
        let k3 = f(t0 + 0.5 * dt, &axpy(y, &k2, 0.5 * dt));
        let k4 = f(t0 + dt, &axpy(y, &k3, dt));
        for j in 0..N {
            y[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
        }
    }
}
