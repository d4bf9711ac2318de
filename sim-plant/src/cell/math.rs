//! Vector alias and the root finders behind event prediction.

/// 3-vector of f64 (positions σ, velocities √(gσ), spins √(g/σ)).
pub type Vec3 = nalgebra::Vector3<f64>;

/// Earliest `s ∈ [0, s_max]` at which `h(s) = c + b s + q s²` reaches zero while decreasing
/// (an approaching contact), or `None`.
///
/// `h` is a gap (positive apart). A touching or slightly overlapping pair collides at once
/// if it approaches (`c ≤ 0`, `b < 0`) or if the gap curves inwards and never opens
/// (`c ≤ 0`, `q < 0`, no real root: a grain set free on a plate that presses it, at zero
/// or rounding-small relative speed); a root where `h` increases (leaving a contact) is
/// ignored, which is what makes a bounce not re-collide at `s ≈ 0` through rounding.
#[inline]
pub fn earliest_gap_root(c: f64, b: f64, q: f64, s_max: f64) -> Option<f64> {
    if c <= 0.0 && (b < 0.0 || (q < 0.0 && b * b - 4.0 * q * c <= 0.0)) {
        return Some(0.0);
    }
    // Cheap exclusion before the roots: on [0, s_max], h ≥ c + min(b, 0) s_max +
    // min(q, 0) s_max², so a gap wider than that cannot close within the window (most
    // grains in flight at the start of a short external piece).
    if gap_stays_open(c, b, q, s_max) {
        return None;
    }
    let mut best: Option<f64> = None;
    let mut consider = |s: f64| {
        if s.is_finite() && s >= 0.0 && s <= s_max && b + 2.0 * q * s < 0.0 {
            best = Some(best.map_or(s, |x: f64| x.min(s)));
        }
    };
    if q == 0.0 {
        if b != 0.0 {
            consider(-c / b);
        }
    } else {
        let disc = b * b - 4.0 * q * c;
        if disc < 0.0 {
            return None;
        }
        let sq = disc.sqrt();
        let tmp = -0.5 * (b + if b >= 0.0 { sq } else { -sq });
        if tmp != 0.0 {
            consider(tmp / q);
            consider(c / tmp);
        } else {
            consider(0.0);
        }
    }
    best
}

/// The cheap exclusion of [`earliest_gap_root`]: whether the gap `c + b s + q s²`, open
/// now (`c > 0`), cannot close on `[0, s_max]` because even its lower bound
/// `c + min(b, 0) s_max + min(q, 0) s_max²` stays positive (`earliest_gap_root` is then
/// `None`).
#[inline(always)]
pub fn gap_stays_open(c: f64, b: f64, q: f64, s_max: f64) -> bool {
    c > 0.0 && c + b.min(0.0) * s_max + q.min(0.0) * s_max * s_max > 0.0
}

/// Outcome of [`safeguarded_root`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SafeRoot {
    /// Contact at this `s`.
    Found(f64),
    /// No contact in the window.
    None,
    /// Iteration budget spent at this `s` (a grazing approach): look again from there.
    Unfinished(f64),
}

/// Gap tolerance of [`safeguarded_root`], σ (or σ² for squared distances).
pub const SAFE_TOL: f64 = 1e-13;

/// Earliest approaching zero of a gap `h(s)` on `[0, s_end]` by conservative advancement:
/// `f(s)` returns `(h, h')` and `m` bounds `|h''|` on the window. From each point the step
/// goes to where the lower bound `h + h'd − ½ m d²` first reaches zero, so no root can be
/// stepped over; near a transversal root the steps converge quadratically.
pub fn safeguarded_root(f: impl Fn(f64) -> (f64, f64), m: f64, s_end: f64) -> SafeRoot {
    let m = m.max(1e-300);
    let mut s = 0.0;
    for _ in 0..200 {
        let (h, hp) = f(s);
        if !(h.is_finite() && hp.is_finite()) {
            return SafeRoot::Unfinished(s);
        }
        if h <= SAFE_TOL && hp < 0.0 {
            return SafeRoot::Found(s);
        }
        let d = (hp + (hp * hp + 2.0 * m * h.max(0.0)).sqrt()) / m;
        let d = if h <= SAFE_TOL { d.max(1e-12) } else { d };
        s += d;
        if s > s_end {
            return SafeRoot::None;
        }
    }
    SafeRoot::Unfinished(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quadratic_roots_pick_the_approaching_one() {
        // Leaving a contact upwards under gravity-like curvature: next contact at s = 2.
        assert_eq!(earliest_gap_root(0.0, 1.0, -0.5, 10.0), Some(2.0));
        // Slightly negative gap, leaving: not an immediate collision.
        let s = earliest_gap_root(-1e-17, 1.0, -0.5, 10.0).unwrap();
        assert!((s - 2.0).abs() < 1e-12);
        // Approaching linear gap.
        assert_eq!(earliest_gap_root(1.0, -0.5, 0.0, 10.0), Some(2.0));
        assert_eq!(earliest_gap_root(1.0, -0.5, 0.0, 1.0), None);
        assert_eq!(earliest_gap_root(1.0, 0.5, 0.1, 10.0), None);
        // Touching at zero relative speed, gap curving inwards (a grain freed on a plate
        // that presses it): contact now, not a fall through the plate.
        assert_eq!(earliest_gap_root(0.0, 0.0, -0.5, 10.0), Some(0.0));
        // Overlapping by rounding, leaving too slowly to ever open the gap: contact now.
        assert_eq!(earliest_gap_root(-1e-16, 1e-9, -0.5, 10.0), Some(0.0));
        // The same with the plate pulling away faster than g: no contact.
        assert_eq!(earliest_gap_root(0.0, 0.0, 0.5, 10.0), None);
        // A wide gap that cannot close within a short window, and the same gap with room.
        assert_eq!(earliest_gap_root(0.5, -1.0, -0.5, 0.1), None);
        let s = earliest_gap_root(0.5, -1.0, -0.5, 10.0).unwrap();
        assert!((0.5 - s - 0.5 * s * s).abs() < 1e-12);
    }

    #[test]
    fn safeguarded_root_finds_earliest_of_two_dips() {
        // h = 1 - sin(3s)*1.2: first zero where sin(3s) = 1/1.2.
        let f = |s: f64| (1.0 - 1.2 * (3.0 * s).sin(), -3.6 * (3.0 * s).cos());
        let want = (1.0f64 / 1.2).asin() / 3.0;
        match safeguarded_root(f, 1.2 * 9.0, 10.0) {
            SafeRoot::Found(s) => assert!((s - want).abs() < 1e-9, "{s} vs {want}"),
            other => panic!("{other:?}"),
        }
    }
}
