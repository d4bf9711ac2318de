//! The frictional inelastic collision rule (physics.md §3), as pure functions.
//!
//! Grains are solid spheres of unit mass and diameter with I = m σ²/10, so a spin increment
//! is `(−σ/2 n̂) × J / I = −5 n̂ × J`.

use super::math::Vec3;
use super::params::Contact;

/// Tangential impulse from the sticking guess `jt_star` and the normal impulse magnitude:
/// Coulomb's law with static and dynamic coefficients.
#[inline]
fn coulomb(jt_star: Vec3, jn_abs: f64, c: &Contact) -> Vec3 {
    let jt_norm = jt_star.norm();
    if jt_norm <= c.mu_s * jn_abs {
        jt_star
    } else {
        // Sliding: the impulse opposes the slip, whose direction is that of −jt_star.
        jt_star * (c.mu_d * jn_abs / jt_norm)
    }
}

/// Impulse `J` on grain i (−J on j) for a grain–grain collision; `n` is the unit vector
/// from j to i. Returns `None` if the grains are not approaching (`g·n ≥ 0`).
#[inline]
pub fn grain_grain_impulse(
    vi: &Vec3,
    wi: &Vec3,
    vj: &Vec3,
    wj: &Vec3,
    n: &Vec3,
    c: &Contact,
) -> Option<Vec3> {
    let g = vi - vj - 0.5 * (wi + wj).cross(n);
    let gn = g.dot(n);
    if gn >= 0.0 {
        return None;
    }
    let gt = g - gn * n;
    let jn = -(1.0 + c.alpha_n) * 0.5 * gn;
    let jt_star = gt * (-(1.0 + c.alpha_t) / 7.0);
    Some(n * jn + coulomb(jt_star, jn.abs(), c))
}

/// Apply a grain–grain collision in place. Returns the impulse on i, or `None` (nothing
/// done) if the pair is not approaching.
#[inline]
pub fn collide_grains(
    vi: &mut Vec3,
    wi: &mut Vec3,
    vj: &mut Vec3,
    wj: &mut Vec3,
    n: &Vec3,
    c: &Contact,
) -> Option<Vec3> {
    let j = grain_grain_impulse(vi, wi, vj, wj, n, c)?;
    *vi += j;
    *vj -= j;
    let dw = -5.0 * n.cross(&j);
    *wi += dw;
    *wj += dw;
    Some(j)
}

/// Apply a collision with a wall of infinite mass moving with velocity `uw`; `n` is the
/// wall's unit normal pointing into the box. Returns the impulse on the grain, or `None` if
/// the grain is not approaching the wall.
#[inline]
pub fn collide_wall(v: &mut Vec3, w: &mut Vec3, uw: &Vec3, n: &Vec3, c: &Contact) -> Option<Vec3> {
    let g = *v - uw - 0.5 * w.cross(n);
    let gn = g.dot(n);
    if gn >= 0.0 {
        return None;
    }
    let gt = g - gn * n;
    let jn = -(1.0 + c.alpha_n) * gn;
    let jt_star = gt * (-(1.0 + c.alpha_t) * 2.0 / 7.0);
    let j = n * jn + coulomb(jt_star, jn.abs(), c);
    *v += j;
    *w += -5.0 * n.cross(&j);
    Some(j)
}

/// Friction on a grain coming to rest on a plate moving with velocity `uw` (unit normal `n`
/// into the box) that will press it with impulse `jn`: the tangential impulse that stops
/// its contact point's slip, capped by Coulomb at μ_d·`jn`. Returns the impulse.
#[inline]
pub fn resting_friction(
    v: &mut Vec3,
    w: &mut Vec3,
    uw: &Vec3,
    n: &Vec3,
    jn: f64,
    mu_d: f64,
) -> Vec3 {
    let g = *v - uw - 0.5 * w.cross(n);
    let gt = g - g.dot(n) * n;
    // g_t′ = 0 for a solid sphere on an immovable plate: J_t = −(2/7) m g_t.
    let mut jt = gt * (-2.0 / 7.0);
    let cap = mu_d * jn.max(0.0);
    let norm = jt.norm();
    if norm > cap {
        jt *= cap / norm;
    }
    *v += jt;
    *w += -5.0 * n.cross(&jt);
    jt
}

/// Kinetic energy of one grain, translational plus rotational, m g σ.
#[inline]
pub fn kinetic_energy(v: &Vec3, w: &Vec3) -> f64 {
    0.5 * v.norm_squared() + 0.05 * w.norm_squared()
}
