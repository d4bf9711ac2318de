//! Sticking to and release from the plates, and the imperfect-plate extensions.
//!
//! A grain that leaves a plate slower than `stick_speed` while the plate presses it (bottom:
//! plate acceleration above −g; lid: below −g) sticks and moves with the plate: this is the
//! limit of the inelastic-collapse sequence, which would otherwise need infinitely many
//! bounces in finite time. It keeps its horizontal velocity and spin while stuck (no
//! tangential force acts in the collapse limit once the slip has been removed by the
//! bounces). It is released when the plate stops pressing, or freed by any collision. With
//! `resting_friction` its slip is instead removed by Coulomb friction under the pressing
//! load as it comes to rest.

use rand_distr::{Distribution, StandardNormal};

use super::collision::resting_friction;
use super::math::Vec3;
use super::state::Stuck;
use super::wall_motion::WallMotion;
use super::Cell;

/// Whether a plate accelerating at `acc` (g) stops pressing a grain stuck to it as `st`:
/// the bottom once it falls faster than g, the lid once it does not.
pub(super) fn plate_lets_go(st: Stuck, acc: f64) -> bool {
    (st == Stuck::Bottom && acc < -1.0) || (st == Stuck::Lid && acc > -1.0)
}

impl Cell {
    /// After a plate collision of grain `i` (plate velocity `u`): stick if slow and pressed.
    pub(super) fn maybe_stick(&mut self, i: usize, lid: bool, u: f64) {
        let acc = self.wall.acc(self.now);
        let w = self.g.k[i].v.z - u;
        let (stick, st) = if lid {
            (-w < self.params.stick_speed && acc < -1.0, Stuck::Lid)
        } else {
            (w < self.params.stick_speed && acc > -1.0, Stuck::Bottom)
        };
        if stick {
            if self.g.k[i].stuck == Stuck::Free {
                self.stuck_count += 1;
            }
            self.g.k[i].v.z = u;
            self.g.k[i].stuck = st;
            self.g.stuck_impulse[i] = 0.0;
            self.counters.sticks += 1;
            if self.params.resting_friction {
                let jn = self.wall.press_impulse(self.now, lid, self.params.period());
                let n = if lid { -Vec3::z() } else { Vec3::z() };
                let uw = Vec3::new(0.0, 0.0, u);
                let (mut v, mut w) = (self.g.k[i].v, self.g.w[i]);
                resting_friction(&mut v, &mut w, &uw, &n, jn, self.params.wall.mu_d);
                self.g.k[i].v = v;
                self.g.w[i] = w;
            }
        }
    }

    /// Free a stuck grain, giving it the tilt kick of its pressing impulse.
    pub(super) fn unstick(&mut self, i: usize) {
        if self.g.k[i].stuck == Stuck::Free {
            return;
        }
        self.g.k[i].stuck = Stuck::Free;
        self.stuck_count -= 1;
        let p = self.g.stuck_impulse[i].abs();
        self.g.stuck_impulse[i] = 0.0;
        if self.params.plate_tilt > 0.0 {
            self.tilt_kick(i, p);
        }
    }

    /// Horizontal impulse θ·`jn` towards the cell centre.
    fn tilt_kick(&mut self, i: usize, jn: f64) {
        let c = Vec3::new(0.5 * self.params.lx, 0.5 * self.params.ly, 0.0);
        let mut d = c - self.g.k[i].r;
        d.z = 0.0;
        let dn = d.norm();
        if dn > 1e-9 {
            self.g.k[i].v += d * (self.params.plate_tilt * jn / dn);
        }
    }

    /// Tilt and roughness kicks after a plate collision with normal impulse `jn`.
    pub(super) fn plate_kicks(&mut self, i: usize, jn: f64) {
        if self.params.plate_tilt > 0.0 {
            self.tilt_kick(i, jn);
        }
        let k = self.params.roughness_kick;
        if k > 0.0 {
            let s = k * std::f64::consts::FRAC_1_SQRT_2;
            let ax: f64 = StandardNormal.sample(&mut self.rng);
            let ay: f64 = StandardNormal.sample(&mut self.rng);
            self.g.k[i].v.x += s * ax;
            self.g.k[i].v.y += s * ay;
        }
    }

    /// End of a sticking window.
    pub(super) fn release(&mut self, i: usize) {
        self.advance(i);
        let acc = self.wall.acc(self.now);
        let st = self.g.k[i].stuck;
        let release = match self.wall {
            WallMotion::Sinusoid { .. } => true,
            _ => plate_lets_go(st, acc),
        };
        if release && st != Stuck::Free {
            self.unstick(i);
            self.g.traj_ver[i] = self.g.traj_ver[i].wrapping_add(1);
            self.counters.releases += 1;
        }
        self.schedule(i);
    }
}
