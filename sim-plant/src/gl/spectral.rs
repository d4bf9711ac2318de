//! Two-dimensional real FFTs on the N × N grid and the diffusion multipliers.
//!
//! The forward transform runs a real-to-complex FFT (`realfft`) along every row, then complex
//! FFTs (`rustfft`) along y for each of the N/2 + 1 non-negative k_x. The spectrum is stored
//! k_x-major: `spectrum[kx * N + ky]`.

use std::sync::Arc;

use realfft::num_complex::Complex;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::{Fft, FftPlanner};

use super::Laplacian;

/// Plans and buffers for forward and inverse 2-D real FFTs of one grid size.
pub struct Spectral2d {
    n: usize,
    r2c: Arc<dyn RealToComplex<f64>>,
    c2r: Arc<dyn ComplexToReal<f64>>,
    col_fwd: Arc<dyn Fft<f64>>,
    col_inv: Arc<dyn Fft<f64>>,
    row_real: Vec<f64>,
    row_spec: Vec<Complex<f64>>,
    spec: Vec<Complex<f64>>,
    scratch_row: Vec<Complex<f64>>,
    scratch_col: Vec<Complex<f64>>,
}

impl std::fmt::Debug for Spectral2d {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Spectral2d").field("n", &self.n).finish()
    }
}

impl Clone for Spectral2d {
    fn clone(&self) -> Self {
        Self::new(self.n)
    }
}

const PLAN_INVARIANT: &str = "FFT buffers are sized from the plans at construction";

impl Spectral2d {
    /// Plans the transforms for an `n` × `n` grid (`n` ≥ 1).
    pub fn new(n: usize) -> Self {
        let mut rp = RealFftPlanner::<f64>::new();
        let r2c = rp.plan_fft_forward(n);
        let c2r = rp.plan_fft_inverse(n);
        let mut cp = FftPlanner::<f64>::new();
        let col_fwd = cp.plan_fft_forward(n);
        let col_inv = cp.plan_fft_inverse(n);
        let nc = n / 2 + 1;
        let scratch_row =
            vec![Complex::default(); r2c.get_scratch_len().max(c2r.get_scratch_len())];
        let scratch_col = vec![
            Complex::default();
            col_fwd
                .get_inplace_scratch_len()
                .max(col_inv.get_inplace_scratch_len())
        ];
        Self {
            n,
            row_real: vec![0.0; n],
            row_spec: vec![Complex::default(); nc],
            spec: vec![Complex::default(); nc * n],
            r2c,
            c2r,
            col_fwd,
            col_inv,
            scratch_row,
            scratch_col,
        }
    }

    /// Grid points per side.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Number of stored k_x values, N/2 + 1.
    pub fn n_kx(&self) -> usize {
        self.n / 2 + 1
    }

    /// The spectrum of the last [`forward`](Self::forward), `spectrum[kx * N + ky]`,
    /// unnormalised (the DC value is N² times the mean).
    pub fn spectrum(&self) -> &[Complex<f64>] {
        &self.spec
    }

    /// The spectrum, mutable; [`inverse`](Self::inverse) transforms it back.
    pub fn spectrum_mut(&mut self) -> &mut [Complex<f64>] {
        &mut self.spec
    }

    /// Transforms `field` (N² values, layout of [`super::Field`]) into the spectrum.
    pub fn forward(&mut self, field: &[f64]) {
        let n = self.n;
        let nc = self.n_kx();
        for (y, row) in field.chunks_exact(n).enumerate() {
            self.row_real.copy_from_slice(row);
            self.r2c
                .process_with_scratch(
                    &mut self.row_real,
                    &mut self.row_spec,
                    &mut self.scratch_row,
                )
                .expect(PLAN_INVARIANT);
            for kx in 0..nc {
                self.spec[kx * n + y] = self.row_spec[kx];
            }
        }
        self.col_fwd
            .process_with_scratch(&mut self.spec, &mut self.scratch_col);
    }

    /// Transforms the spectrum back into `field`, normalised so that `inverse ∘ forward` is
    /// the identity. The spectrum is consumed (left as scratch).
    pub fn inverse(&mut self, field: &mut [f64]) {
        let n = self.n;
        let nc = self.n_kx();
        self.col_inv
            .process_with_scratch(&mut self.spec, &mut self.scratch_col);
        let norm = 1.0 / (n * n) as f64;
        for (y, row) in field.chunks_exact_mut(n).enumerate() {
            for kx in 0..nc {
                self.row_spec[kx] = self.spec[kx * n + y];
            }
            // A real field's row transforms are real at k_x = 0 and at the Nyquist k_x;
            // only round-off sits in these imaginary parts.
            self.row_spec[0].im = 0.0;
            if n.is_multiple_of(2) {
                self.row_spec[nc - 1].im = 0.0;
            }
            self.c2r
                .process_with_scratch(
                    &mut self.row_spec,
                    &mut self.row_real,
                    &mut self.scratch_row,
                )
                .expect(PLAN_INVARIANT);
            for (out, v) in row.iter_mut().zip(&self.row_real) {
                *out = v * norm;
            }
        }
    }

    /// Multiplies the Fourier coefficients of `field` by the real multiplier `mult`
    /// (layout of [`spectrum`](Self::spectrum)), in place.
    pub fn apply_multiplier(&mut self, field: &mut [f64], mult: &[f64]) {
        self.forward(field);
        for (c, m) in self.spec.iter_mut().zip(mult) {
            *c *= *m;
        }
        self.inverse(field);
    }
}

/// The signed integer wave number of FFT index `m` on an `n`-point axis (Nyquist counted
/// positive).
fn wave_index(m: usize, n: usize) -> f64 {
    if m <= n / 2 {
        m as f64
    } else {
        m as f64 - n as f64
    }
}

/// −(symbol of the Laplacian) for mode (`kx`, `ky`) on an `n` × `n` grid of the unit square:
/// |k|² for [`Laplacian::Spectral`], (4/Δx²)(sin²(πk_x/N) + sin²(πk_y/N)) for
/// [`Laplacian::Lattice`] (1/box side²).
pub fn laplacian_eigenvalue(kind: Laplacian, n: usize, kx: usize, ky: usize) -> f64 {
    let (mx, my) = (wave_index(kx, n), wave_index(ky, n));
    match kind {
        Laplacian::Spectral => {
            let tau = std::f64::consts::TAU;
            (tau * mx).powi(2) + (tau * my).powi(2)
        }
        Laplacian::Lattice => {
            let nn = n as f64;
            let (sx, sy) = (
                (std::f64::consts::PI * mx / nn).sin(),
                (std::f64::consts::PI * my / nn).sin(),
            );
            4.0 * nn * nn * (sx * sx + sy * sy)
        }
    }
}

/// The multiplier of one diffusion sub-step, layout of [`Spectral2d::spectrum`], from the
/// factor `g(D Δt λ)` applied to each mode with Laplacian eigenvalue λ.
pub fn diffusion_multiplier(
    kind: Laplacian,
    n: usize,
    diff_dt: f64,
    g: impl Fn(f64) -> f64,
) -> Vec<f64> {
    let nc = n / 2 + 1;
    let mut m = vec![0.0; nc * n];
    for kx in 0..nc {
        for ky in 0..n {
            m[kx * n + ky] = g(diff_dt * laplacian_eigenvalue(kind, n, kx, ky));
        }
    }
    m
}

/// The Crank–Nicolson factor (1 − z/2)/(1 + z/2) for z = D Δt λ.
pub fn crank_nicolson_factor(z: f64) -> f64 {
    (1.0 - 0.5 * z) / (1.0 + 0.5 * z)
}

/// The exact heat-semigroup factor e^{−z} for z = D Δt λ.
pub fn exact_heat_factor(z: f64) -> f64 {
    (-z).exp()
}
