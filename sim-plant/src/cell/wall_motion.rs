//! Plate motion z_w(t): bi-parabolic, sinusoidal, or one externally supplied parabolic piece.

use serde::{Deserialize, Serialize};

use crate::wall::WallPiece;

/// The bottom plate's trajectory (the lid is `lz` above it), MD units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub(crate) enum WallMotion {
    /// physics.md §2: z_w = A[1 − (1 − 4τ/T)²] on the first half period, −A[…] on the second.
    Biparabolic { amplitude: f64, period: f64 },
    /// z_w = A sin ωt.
    Sinusoid { amplitude: f64, omega: f64 },
    /// The current caller-supplied piece, starting at MD time `start`.
    External { start: f64, piece: WallPiece },
}

/// sin x, out of line. `f64::sin` is an LLVM intrinsic that may be speculated: inlined into
/// a `match` on the drive, it was evaluated for every grain prediction of external and
/// bi-parabolic drives too, where its result is thrown away (6 % of a plant run's time).
#[inline(never)]
fn sin(x: f64) -> f64 {
    x.sin()
}

/// cos x, out of line (see [`sin`]).
#[inline(never)]
fn cos(x: f64) -> f64 {
    x.cos()
}

impl WallMotion {
    /// The parabolic piece containing `t`: `(start, end, piece)`, or `None` for the sinusoid.
    #[inline]
    pub fn piece_at(&self, t: f64) -> Option<(f64, f64, WallPiece)> {
        match *self {
            WallMotion::Biparabolic { amplitude, period } => {
                let h = 0.5 * period;
                // Start and end from the same products, so that `piece_at(end)` is the next
                // piece whatever the rounding of t / h.
                // Truncation (an instruction, where `floor` is a libm call on baseline
                // x86-64), off by at most one for negative t: the tests below correct it.
                let mut k = (t / h) as i64 as f64;
                if t >= (k + 1.0) * h {
                    k += 1.0;
                } else if t < k * h {
                    k -= 1.0;
                }
                let start = k * h;
                let end = (k + 1.0) * h;
                let v = 8.0 * amplitude / period;
                let a = 32.0 * amplitude / (period * period);
                let even = (k as i64).rem_euclid(2) == 0;
                let piece = if even {
                    WallPiece {
                        duration: h,
                        z0: 0.0,
                        v0: v,
                        a: -a,
                    }
                } else {
                    WallPiece {
                        duration: h,
                        z0: 0.0,
                        v0: -v,
                        a,
                    }
                };
                Some((start, end, piece))
            }
            WallMotion::Sinusoid { .. } => None,
            WallMotion::External { start, piece } => Some((start, start + piece.duration, piece)),
        }
    }

    /// Plate height at `t`, σ.
    #[inline]
    pub fn z(&self, t: f64) -> f64 {
        match *self {
            WallMotion::Sinusoid { amplitude, omega } => amplitude * sin(omega * t),
            _ => match self.piece_at(t) {
                Some((s, _, p)) => p.position(t - s),
                None => 0.0,
            },
        }
    }

    /// Plate velocity at `t`, √(gσ).
    #[inline]
    pub fn u(&self, t: f64) -> f64 {
        match *self {
            WallMotion::Sinusoid { amplitude, omega } => amplitude * omega * cos(omega * t),
            _ => match self.piece_at(t) {
                Some((s, _, p)) => p.velocity(t - s),
                None => 0.0,
            },
        }
    }

    /// Plate acceleration at `t`, g.
    #[inline]
    pub fn acc(&self, t: f64) -> f64 {
        match *self {
            WallMotion::Sinusoid { amplitude, omega } => {
                -amplitude * omega * omega * sin(omega * t)
            }
            _ => match self.piece_at(t) {
                Some((_, _, p)) => p.a,
                None => 0.0,
            },
        }
    }

    /// Bound on |acceleration| over all time (external: the current piece), g.
    pub fn acc_bound(&self) -> f64 {
        match *self {
            WallMotion::Biparabolic { amplitude, period } => 32.0 * amplitude / (period * period),
            WallMotion::Sinusoid { amplitude, omega } => amplitude * omega * omega,
            WallMotion::External { piece, .. } => piece.a.abs(),
        }
    }

    /// Whether motion beyond the current piece is known (false for external pieces).
    pub fn is_external(&self) -> bool {
        matches!(self, WallMotion::External { .. })
    }

    /// Impulse per unit mass, √(gσ), that the plate presses a grain resting on it with from
    /// `t` until it lets go: ∫(1 + a) dt on the bottom, ∫(−1 − a) dt on the lid. Known to
    /// the end of the current piece for parabolic drives (the bi-parabola's press lasts
    /// exactly one piece; an external drive's next piece is not known yet, so this is a
    /// lower bound there), to the release for the sinusoid, over one period if it never
    /// lets go (Γ ≤ 1). Zero where the plate does not press.
    pub fn press_impulse(&self, t: f64, lid: bool, period: f64) -> f64 {
        let end = match *self {
            WallMotion::Sinusoid { omega, .. } => self
                .sinusoid_release(t, lid)
                .unwrap_or(t + std::f64::consts::TAU / omega),
            _ => match self.piece_at(t) {
                Some((_, end, _)) => end,
                None => t + period,
            },
        };
        let du = match *self {
            WallMotion::Sinusoid { .. } => self.u(end) - self.u(t),
            // The piece's own velocity at its end (piece_at(end) is the next piece).
            _ => self.acc(t) * (end - t),
        };
        let p = (end - t) + du;
        (if lid { -p } else { p }).max(0.0)
    }

    /// Earliest time `≥ t` at which a grain stuck to the bottom (`lid = false`) or the lid
    /// is released, for the sinusoid (closed form); `None` if never (Γ ≤ 1).
    pub fn sinusoid_release(&self, t: f64, lid: bool) -> Option<f64> {
        let WallMotion::Sinusoid { amplitude, omega } = *self else {
            return None;
        };
        let gamma = amplitude * omega * omega;
        if gamma <= 1.0 {
            return None;
        }
        // Bottom: released where −Aω² sin ωt falls below −1, i.e. sin ωt rises through 1/Γ.
        // Lid: released where sin ωt falls back through 1/Γ.
        let phi0 = (1.0 / gamma).asin();
        let target = if lid {
            std::f64::consts::PI - phi0
        } else {
            phi0
        };
        let tau = std::f64::consts::TAU;
        let ph = omega * t;
        let k = ((ph - target) / tau).ceil();
        let mut tr = (target + k * tau) / omega;
        if tr < t {
            tr += tau / omega;
        }
        Some(tr)
    }
}
