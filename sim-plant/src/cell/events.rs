//! Phase 3, processing: take events in time order, predict again for stale ones, apply the rule.

use super::collision::{collide_grains, collide_wall};
use super::math::{gap_stays_open, Vec3};
use super::queue::{kind, Event};
use super::state::Stuck;
use super::sticking::plate_lets_go;
use super::{Cell, CellError, PlateImpact};
use crate::wall::WallPiece;

/// Gap below which an event counts as a contact (σ, or σ² for pairs); larger gaps at an
/// event mean a conservative re-check from the safeguarded solver.
const CONTACT_TOL: f64 = 1e-9;
/// Smallest normal separation speed after a grain–grain collision, √(gσ).
const MIN_SEPARATION: f64 = 1e-9;
/// Events between stall checks.
const STALL_CHECK: u64 = 1 << 18;

impl Cell {
    /// Whether a pair event's partner still flies on the trajectory it was predicted with.
    fn is_live(&self, e: &Event) -> bool {
        e.kind >= kind::FIRST_SPECIAL || self.g.traj_ver[e.kind as usize] == e.partner_ver
    }

    /// Process every event with time ≤ `t_end`, then set the clock to `t_end`.
    pub(super) fn run_until(&mut self, t_end: f64) -> Result<(), CellError> {
        while let Some(e) = self.queue.pop_until(t_end) {
            self.now = e.t.max(self.now);
            if !self.is_live(&e) {
                self.counters.stale += 1;
                // The owner's event was with a partner whose trajectory has changed:
                // everything else the owner predicted is still later, so predict again now.
                self.schedule(e.i as usize);
                continue;
            }
            self.process(e)?;
        }
        if t_end > self.now {
            self.now = t_end;
        }
        Ok(())
    }

    /// Move grain `i`'s stored state to now, booking the pressing impulse of a stuck grain.
    pub(super) fn advance(&mut self, i: usize) {
        let t = self.now;
        let (r, v) = self.g.at(i, t, &self.wall, self.params.lz);
        match self.g.k[i].stuck {
            Stuck::Free => {}
            st => {
                // Impulse of the plate on the grain over the interval: m(Δu + g Δt).
                let p = (v.z - self.g.k[i].v.z) + (t - self.g.k[i].t);
                self.g.stuck_impulse[i] += p;
                if st == Stuck::Bottom {
                    self.impulse.bottom -= p;
                } else {
                    self.impulse.lid -= p;
                }
            }
        }
        self.g.k[i].r = r;
        self.g.k[i].v = v;
        self.g.k[i].t = t;
    }

    /// Advance every stuck grain to now (books their impulses).
    pub(super) fn flush_stuck(&mut self) {
        debug_assert_eq!(
            self.stuck_count,
            self.g.k.iter().filter(|k| k.stuck != Stuck::Free).count()
        );
        if self.stuck_count == 0 {
            return;
        }
        for i in 0..self.g.len() {
            if self.g.k[i].stuck != Stuck::Free {
                self.advance(i);
            }
        }
    }

    fn process(&mut self, e: Event) -> Result<(), CellError> {
        let i = e.i as usize;
        self.counters.events += 1;
        if self.counters.events - self.stall_mark.0 >= STALL_CHECK {
            let (e0, t0) = self.stall_mark;
            let n = self.g.len().max(1) as f64;
            let dt = self.now - t0;
            let events = self.counters.events - e0;
            if dt * n * self.params.max_event_rate < events as f64 {
                return Err(CellError::Stalled { events, dt, t: t0 });
            }
            self.stall_mark = (self.counters.events, self.now);
        }
        match e.kind {
            j if j < kind::FIRST_SPECIAL => self.pair(i, j as usize)?,
            kind::BOTTOM | kind::LID => self.plate(i, e.kind == kind::LID)?,
            kind::WALL_X_LO => self.side_wall(i, Vec3::x(), 0)?,
            kind::WALL_X_HI => self.side_wall(i, -Vec3::x(), 0)?,
            kind::WALL_Y_LO => self.side_wall(i, Vec3::y(), 1)?,
            kind::WALL_Y_HI => self.side_wall(i, -Vec3::y(), 1)?,
            kind::CROSS_X => self.cross(i, 0),
            kind::CROSS_Y => self.cross(i, 1),
            kind::RELEASE => self.release(i),
            _ => {
                self.counters.rechecks += 1;
                self.schedule(i);
            }
        }
        #[cfg(debug_assertions)]
        self.check_grain(i)?;
        Ok(())
    }

    fn finite(&self, i: usize) -> Result<(), CellError> {
        let ok = self.g.k[i]
            .r
            .iter()
            .chain(self.g.k[i].v.iter())
            .chain(self.g.w[i].iter())
            .all(|x| x.is_finite());
        if ok {
            Ok(())
        } else {
            Err(CellError::NonFinite { i, t: self.now })
        }
    }

    fn pair(&mut self, i: usize, j: usize) -> Result<(), CellError> {
        self.advance(i);
        self.advance(j);
        let d = self.min_image(self.g.k[i].r - self.g.k[j].r);
        let d2 = d.norm_squared();
        if d2 > 1.0 + CONTACT_TOL {
            self.counters.rechecks += 1;
            self.schedule(i);
            return Ok(());
        }
        let n = d / d2.sqrt();
        let approaching = (self.g.k[i].v - self.g.k[j].v).dot(&n) < 0.0;
        if approaching {
            self.unstick(i);
            self.unstick(j);
            let mut c = self.params.grain;
            let tc = self.params.tc_time;
            let mut floor = MIN_SEPARATION;
            if self.now - self.last_pair[i] < tc || self.now - self.last_pair[j] < tc {
                c.alpha_n = 1.0;
                // A grain wedged on a stuck neighbour loses its energy through the
                // neighbour's plate bounces even with elastic pair collisions: leave the
                // pair at the sticking speed, enough to fall out of the TC regime.
                floor = self.params.stick_speed.max(MIN_SEPARATION);
                self.counters.tc_collisions += 1;
            }
            self.last_pair[i] = self.now;
            self.last_pair[j] = self.now;
            let (mut vi, mut wi, mut vj, mut wj) =
                (self.g.k[i].v, self.g.w[i], self.g.k[j].v, self.g.w[j]);
            collide_grains(&mut vi, &mut wi, &mut vj, &mut wj, &n, &c);
            // Floor on the separation speed: grains touching with (numerically) zero
            // approach, as in a synchronized patch, would otherwise trade 1e-16 velocities
            // at zero time without end.
            let sep = (vi - vj).dot(&n);
            if sep < floor {
                let dv = n * (0.5 * (floor - sep));
                vi += dv;
                vj -= dv;
            }
            self.g.k[i].v = vi;
            self.g.w[i] = wi;
            self.g.k[j].v = vj;
            self.g.w[j] = wj;
            self.counters.pair_collisions += 1;
        }
        self.g.traj_ver[i] = self.g.traj_ver[i].wrapping_add(1);
        self.g.traj_ver[j] = self.g.traj_ver[j].wrapping_add(1);
        self.finite(i)?;
        self.finite(j)?;
        self.schedule_pair(i, j);
        Ok(())
    }

    fn plate(&mut self, i: usize, lid: bool) -> Result<(), CellError> {
        self.advance(i);
        let zw = self.wall.z(self.now);
        let lz = self.params.lz;
        let (contact_z, n) = if lid {
            (zw + lz - 0.5, -Vec3::z())
        } else {
            (zw + 0.5, Vec3::z())
        };
        let gap = if lid {
            contact_z - self.g.k[i].r.z
        } else {
            self.g.k[i].r.z - contact_z
        };
        if gap > CONTACT_TOL {
            self.counters.rechecks += 1;
            self.invalidate_plate_cache(i);
            self.schedule(i);
            return Ok(());
        }
        self.g.k[i].r.z = contact_z;
        let u = self.wall.u(self.now);
        let uw = Vec3::new(0.0, 0.0, u);
        let c = self.params.wall;
        let (mut v, mut w) = (self.g.k[i].v, self.g.w[i]);
        let incoming = (v.z - u).abs();
        if let Some(j) = collide_wall(&mut v, &mut w, &uw, &n, &c) {
            self.g.k[i].v = v;
            self.g.w[i] = w;
            if lid {
                self.impulse.lid -= j.z;
            } else {
                self.impulse.bottom -= j.z;
            }
            if let Some(log) = self.impact_log.as_mut() {
                log.push(PlateImpact {
                    t: self.now,
                    speed: incoming,
                    lid,
                });
            }
            self.plate_kicks(i, j.z.abs());
            self.counters.plate_collisions += 1;
        }
        // After a bounce, or touching without approaching (a grain freed on the plate by a
        // horizontal collision): it rests on the plate if slow and pressed, else it leaves.
        self.maybe_stick(i, lid, u);
        self.g.traj_ver[i] = self.g.traj_ver[i].wrapping_add(1);
        self.finite(i)?;
        self.schedule(i);
        Ok(())
    }

    fn side_wall(&mut self, i: usize, n: Vec3, axis: usize) -> Result<(), CellError> {
        self.advance(i);
        let l = if axis == 0 {
            self.params.lx
        } else {
            self.params.ly
        };
        let contact = if n[axis] > 0.0 { 0.5 } else { l - 0.5 };
        if (self.g.k[i].r[axis] - contact).abs() > CONTACT_TOL {
            self.counters.rechecks += 1;
            self.schedule(i);
            return Ok(());
        }
        self.g.k[i].r[axis] = contact;
        if self.g.k[i].v.dot(&n) < 0.0 {
            self.unstick(i);
            let uw = Vec3::new(0.0, 0.0, self.wall.u(self.now));
            let c = self.params.wall;
            let (mut v, mut w) = (self.g.k[i].v, self.g.w[i]);
            if let Some(j) = collide_wall(&mut v, &mut w, &uw, &n, &c) {
                self.impulse.bottom -= j.z;
            }
            self.g.k[i].v = v;
            self.g.w[i] = w;
            self.counters.wall_collisions += 1;
        }
        self.g.traj_ver[i] = self.g.traj_ver[i].wrapping_add(1);
        self.finite(i)?;
        self.schedule(i);
        Ok(())
    }

    fn cross(&mut self, i: usize, axis: usize) {
        self.advance(i);
        let c = self.g.cell[i] as usize;
        let (nx, ny) = (self.cells.nx, self.cells.ny);
        let (mut cx, mut cy) = (c % nx, c / nx);
        let v = self.g.k[i].v[axis];
        if axis == 0 {
            if v > 0.0 {
                cx += 1;
                if cx == nx {
                    cx = 0;
                    self.g.k[i].r.x -= self.params.lx;
                }
            } else if cx == 0 {
                cx = nx - 1;
                self.g.k[i].r.x += self.params.lx;
            } else {
                cx -= 1;
            }
        } else if v > 0.0 {
            cy += 1;
            if cy == ny {
                cy = 0;
                self.g.k[i].r.y -= self.params.ly;
            }
        } else if cy == 0 {
            cy = ny - 1;
            self.g.k[i].r.y += self.params.ly;
        } else {
            cy -= 1;
        }
        let nc = cy * nx + cx;
        self.cells.remove(i as u32, c);
        self.cells.insert(i as u32, nc);
        self.g.cell[i] = nc as u32;
        self.counters.crossings += 1;
        self.schedule_crossed(i, axis, if v > 0.0 { 1 } else { -1 });
    }

    /// At the start of an external piece: stuck grains are released or re-predicted, free
    /// grains get the plate contacts the new piece brings (those that cannot reach a plate
    /// in the [`PlateBand`](super::plate_band::PlateBand) before the piece ends keep their
    /// "none").
    pub(super) fn new_piece_sweep(&mut self, piece: &WallPiece) {
        let acc = self.wall.acc(self.now);
        self.band.admit(piece);
        let end = self.now + piece.duration;
        // The piece as `plate_contact` sees it from now, for its cheap exclusion: a grain
        // whose gaps to both plates stay open over the piece has no contact in it.
        let lz = self.params.lz;
        let (zw, uw) = (piece.position(0.0), piece.velocity(0.0));
        let s_max = (end - self.now).max(0.0);
        let (q_bottom, q_lid) = (0.5 * (-1.0 - piece.a), 0.5 * (piece.a + 1.0));
        for i in 0..self.g.len() {
            match self.g.k[i].stuck {
                Stuck::Free => {
                    let c = self.plate_cache[i];
                    if c.traj == self.g.traj_ver[i]
                        && c.band == self.band.epoch
                        && c.reach > end
                        && c.t == f64::INFINITY
                    {
                        continue;
                    }
                    let (r, v) = self.g.at(i, self.now, &self.wall, lz);
                    let open = gap_stays_open(r.z - zw - 0.5, v.z - uw, q_bottom, s_max)
                        && gap_stays_open(zw + lz - 0.5 - r.z, uw - v.z, q_lid, s_max);
                    let pc = if open {
                        None
                    } else {
                        self.plate_contact(r.z, v.z)
                    };
                    self.set_plate_cache(i, r.z, v.z, pc);
                    // External pieces never give RECHECK: a contact or none in the piece.
                    if let Some((t, k)) = pc {
                        self.improve(i, t, k);
                    }
                }
                st => {
                    if plate_lets_go(st, acc) {
                        self.advance(i);
                        self.unstick(i);
                        self.g.traj_ver[i] = self.g.traj_ver[i].wrapping_add(1);
                    }
                    self.schedule(i);
                }
            }
        }
    }
}
