//! Phase 1, prediction: a grain's earliest event from now.

use super::math::{earliest_gap_root, safeguarded_root, SafeRoot, Vec3};
use super::pair_search::{Search, ALL};
use super::queue::kind;
use super::state::Stuck;
use super::wall_motion::WallMotion;
use super::{Boundary, Cell, PairCand, PlateCache};

/// Number of parabolic pieces (half periods for the bi-parabolic drive) scanned for a plate
/// contact before a re-check is scheduled; a free grain in a 0.8σ gap meets a plate within
/// about two periods.
const PLATE_PIECES: usize = 4;

impl Cell {
    /// Predict grain `i`'s earliest event and push it as its live event.
    pub(super) fn schedule(&mut self, i: usize) {
        self.schedule_with(i, None);
    }

    /// Like [`Cell::schedule`] after a cell crossing along `axis` in direction `dir`: only
    /// the new neighbour cells are scanned if the kept candidate is still valid.
    pub(super) fn schedule_crossed(&mut self, i: usize, axis: usize, dir: isize) {
        let c = self.pair_cand[i];
        let valid = self.g.k[i].stuck == Stuck::Free
            && c.own_traj == self.g.traj_ver[i]
            && c.t >= self.now
            && (c.kind >= kind::FIRST_SPECIAL || self.g.traj_ver[c.kind as usize] == c.partner_ver);
        self.schedule_with(i, valid.then_some((axis, dir)));
    }

    fn schedule_with(&mut self, i: usize, crossed: Option<(usize, isize)>) {
        if self.g.k[i].stuck == Stuck::Free {
            self.refresh_plate_cache(i);
        }
        let prediction = self.predict(i, crossed);
        self.commit(i, prediction);
    }

    /// [`Cell::schedule`] for both partners of a pair event, `i` then `j`, with one pass
    /// over their neighbour cells when they are adjacent (the same predictions).
    pub(super) fn schedule_pair(&mut self, i: usize, j: usize) {
        for k in [i, j] {
            if self.g.k[k].stuck == Stuck::Free {
                self.refresh_plate_cache(k);
            }
        }
        let (mut a, mut b) = (self.search_start(i, None), self.search_start(j, None));
        if !self.search_pairs_joint(&mut a, &mut b) {
            self.search_pairs(&mut a, ALL, ALL);
            self.search_pairs(&mut b, ALL, ALL);
        }
        let (pa, pb) = (self.search_end(&a), self.search_end(&b));
        self.commit(i, pa);
        self.commit(j, pb);
    }

    /// Make grain `i`'s prediction `(best, rest)` its live event and kept candidate.
    fn commit(&mut self, i: usize, (best, rest): (Option<(f64, u32)>, (f64, u32))) {
        let ver = |k: u32| {
            if k < kind::FIRST_SPECIAL {
                self.g.traj_ver[k as usize]
            } else {
                0
            }
        };
        self.pair_cand[i] = PairCand {
            t: rest.0,
            kind: rest.1,
            partner_ver: ver(rest.1),
            own_traj: self.g.traj_ver[i],
        };
        match best {
            Some((t, k)) => {
                let partner_ver = ver(k);
                self.queue.set(i as u32, t, k, partner_ver);
            }
            None => self.queue.clear(i as u32),
        }
    }

    /// Make `(t, k)` (a plate contact) grain `i`'s event if it is earlier than its current
    /// one.
    pub(super) fn improve(&mut self, i: usize, t: f64, k: u32) {
        if t < self.queue.time(i as u32) {
            self.queue.set(i as u32, t, k, 0);
        }
    }

    /// Recompute grain `i`'s cached plate prediction unless it is still valid.
    fn refresh_plate_cache(&mut self, i: usize) {
        let c = self.plate_cache[i];
        let valid = c.traj == self.g.traj_ver[i] && (c.kind != kind::RECHECK || c.t > self.now);
        if !valid {
            let (r, v) = self.g.at(i, self.now, &self.wall, self.params.lz);
            self.set_plate_cache(i, r.z, v.z, self.plate_contact(r.z, v.z));
        }
    }

    /// Store a plate prediction for free grain `i`'s current trajectory (height `z` and
    /// vertical velocity `vz` now).
    pub(super) fn set_plate_cache(&mut self, i: usize, z: f64, vz: f64, p: Option<(f64, u32)>) {
        let (t, kind) = p.unwrap_or((f64::INFINITY, kind::RECHECK));
        let reach = if self.wall.is_external() {
            self.band.reach(self.now, z, vz, self.params.lz)
        } else {
            f64::NEG_INFINITY
        };
        self.plate_cache[i] = PlateCache {
            traj: self.g.traj_ver[i],
            t,
            kind,
            reach,
            band: self.band.epoch,
        };
    }

    /// Forget grain `i`'s plate prediction.
    pub(super) fn invalidate_plate_cache(&mut self, i: usize) {
        self.plate_cache[i] = PlateCache::INVALID;
    }

    /// End of the window over which a stuck grain's motion is known in closed form, and
    /// whether it is released there (`Some(true)`), re-checked (`Some(false)`), or handled by
    /// the next external piece (`None`).
    pub(super) fn stuck_window(&self, stuck: Stuck, t: f64) -> (f64, Option<bool>) {
        match self.wall {
            WallMotion::Biparabolic { .. } => match self.wall.piece_at(t) {
                Some((_, end, _)) => (end, Some(false)),
                None => (f64::INFINITY, None),
            },
            WallMotion::External { start, piece } => (start + piece.duration, None),
            WallMotion::Sinusoid { .. } => {
                let cap = t + 0.125 * self.params.period();
                match self.wall.sinusoid_release(t, stuck == Stuck::Lid) {
                    Some(r) if r <= cap => (r, Some(true)),
                    _ => (cap, Some(false)),
                }
            }
        }
    }

    /// Earliest plate contact of a free grain at height `z`, vertical velocity `vz` now:
    /// `(time, BOTTOM | LID | RECHECK)`, or `None` if there is none within the external piece.
    pub(super) fn plate_contact(&self, z: f64, vz: f64) -> Option<(f64, u32)> {
        let lz = self.params.lz;
        let now = self.now;
        if let WallMotion::Sinusoid { amplitude, omega } = self.wall {
            let m = 1.0 + amplitude * omega * omega;
            // Four periods: longer than any flight in the gap that does not reach the lid.
            let window = 4.0 * self.params.period();
            let bottom_f = |s: f64| {
                let (sn, cs) = (omega * (now + s)).sin_cos();
                (
                    z + s * (vz - 0.5 * s) - amplitude * sn - 0.5,
                    vz - s - amplitude * omega * cs,
                )
            };
            let lid_f = |s: f64| {
                let (sn, cs) = (omega * (now + s)).sin_cos();
                (
                    amplitude * sn + lz - 0.5 - z - s * (vz - 0.5 * s),
                    amplitude * omega * cs - vz + s,
                )
            };
            let pick = |r: SafeRoot, k: u32| match r {
                SafeRoot::Found(s) => (s, k),
                SafeRoot::Unfinished(s) => (s, kind::RECHECK),
                SafeRoot::None => (window, kind::RECHECK),
            };
            // Solve first for the plate the grain moves towards; the other search then
            // only needs to look as far as that contact.
            let bottom_first = vz < 0.0;
            let (s1, k1) = if bottom_first {
                pick(safeguarded_root(bottom_f, m, window), kind::BOTTOM)
            } else {
                pick(safeguarded_root(lid_f, m, window), kind::LID)
            };
            let (s2, k2) = if bottom_first {
                pick(safeguarded_root(lid_f, m, s1), kind::LID)
            } else {
                pick(safeguarded_root(bottom_f, m, s1), kind::BOTTOM)
            };
            let (s2, k2) = if k2 == kind::RECHECK && s2 >= s1 {
                (s1, k1)
            } else {
                (s2, k2)
            };
            return Some(if s1 <= s2 {
                (after(now, s1), k1)
            } else {
                (after(now, s2), k2)
            });
        }
        let external = self.wall.is_external();
        let (mut ts, mut z, mut vz) = (now, z, vz);
        for _ in 0..PLATE_PIECES {
            let (ps, pe, p) = self.wall.piece_at(ts)?;
            let s_max = (pe - ts).max(0.0);
            let zw = p.position(ts - ps);
            let uw = p.velocity(ts - ps);
            let b = earliest_gap_root(z - zw - 0.5, vz - uw, 0.5 * (-1.0 - p.a), s_max);
            let l = earliest_gap_root(zw + lz - 0.5 - z, uw - vz, 0.5 * (p.a + 1.0), s_max);
            match (b, l) {
                (Some(sb), Some(sl)) if sl < sb => return Some((after(ts, sl), kind::LID)),
                (Some(sb), _) => return Some((after(ts, sb), kind::BOTTOM)),
                (None, Some(sl)) => return Some((after(ts, sl), kind::LID)),
                (None, None) => {}
            }
            if external {
                return None;
            }
            z += s_max * (vz - 0.5 * s_max);
            vz -= s_max;
            ts = pe;
        }
        Some((ts, kind::RECHECK))
    }

    /// Earliest event of grain `i` from now, and its best event other than plate contacts
    /// and cell crossings (to keep for later crossings).
    ///
    /// With `crossed = Some((axis, dir))` the grain has just moved one cell along `axis`
    /// in direction `dir` and its stored candidate is still valid: only the newly adjacent
    /// row or column of cells is scanned.
    pub(super) fn predict(
        &self,
        i: usize,
        crossed: Option<(usize, isize)>,
    ) -> (Option<(f64, u32)>, (f64, u32)) {
        let mut s = self.search_start(i, crossed);
        let (xs, ys): (&[isize], &[isize]) = match crossed {
            Some((0, d)) => (if d > 0 { &[1] } else { &[-1] }, ALL),
            Some((_, d)) => (ALL, if d > 0 { &[1] } else { &[-1] }),
            None => (ALL, ALL),
        };
        // Pairs. Pruning by the plate event is safe (the plate contact re-predicts
        // everything); pruning by a crossing would not be, as crossings keep `rest`.
        self.search_pairs(&mut s, xs, ys);
        self.search_end(&s)
    }

    /// The events of grain `i` other than pairs and crossings, to start its prediction:
    /// its plate contact (from the cache) or the end of its sticking window, its side walls,
    /// or after a crossing (`crossed`) its kept candidate.
    pub(super) fn search_start(&self, i: usize, crossed: Option<(usize, isize)>) -> Search {
        let now = self.now;
        let lz = self.params.lz;
        let (ri, vi) = self.g.at(i, now, &self.wall, lz);
        let si = self.g.k[i].stuck;
        let take = |t: f64, k: u32, best: &mut (f64, u32)| {
            if t < best.0 {
                *best = (t, k);
            }
        };
        let mut plate = (f64::INFINITY, kind::RECHECK);
        let mut rest = (f64::INFINITY, kind::RECHECK);
        // Plates, or the end of the sticking window.
        let window_i = match si {
            Stuck::Free => {
                let c = self.plate_cache[i];
                if c.t.is_finite() {
                    plate = (c.t, c.kind);
                }
                f64::INFINITY
            }
            _ => {
                let (end, rel) = self.stuck_window(si, now);
                match rel {
                    Some(true) => take(end, kind::RELEASE, &mut rest),
                    Some(false) => {
                        let k = if matches!(self.wall, WallMotion::Biparabolic { .. }) {
                            kind::RELEASE
                        } else {
                            kind::RECHECK
                        };
                        take(end, k, &mut rest)
                    }
                    None => {}
                }
                end
            }
        };
        let c = self.g.cell[i] as usize;
        let nx = self.cells.nx;
        let (cx, cy) = (c % nx, c / nx);
        if crossed.is_some() {
            rest = (self.pair_cand[i].t, self.pair_cand[i].kind);
        } else if self.params.boundary == Boundary::Walls {
            // Side walls (grain centres stay in [0.5, L − 0.5]).
            let (lx, ly) = (self.params.lx, self.params.ly);
            if vi.x < 0.0 {
                take(
                    now + ((ri.x - 0.5) / -vi.x).max(0.0),
                    kind::WALL_X_LO,
                    &mut rest,
                );
            } else if vi.x > 0.0 {
                take(
                    now + ((lx - 0.5 - ri.x) / vi.x).max(0.0),
                    kind::WALL_X_HI,
                    &mut rest,
                );
            }
            if vi.y < 0.0 {
                take(
                    now + ((ri.y - 0.5) / -vi.y).max(0.0),
                    kind::WALL_Y_LO,
                    &mut rest,
                );
            } else if vi.y > 0.0 {
                take(
                    now + ((ly - 0.5 - ri.y) / vi.y).max(0.0),
                    kind::WALL_Y_HI,
                    &mut rest,
                );
            }
        }
        Search {
            i,
            r: ri,
            v: vi,
            stuck: si,
            window: window_i,
            plate,
            rest,
            limit: rest.0.min(plate.0),
            cx,
            cy,
        }
    }

    /// Finish a prediction after its pair search: the earliest of its events and its cell
    /// crossings, and its best event other than plates and crossings.
    pub(super) fn search_end(&self, s: &Search) -> (Option<(f64, u32)>, (f64, u32)) {
        let now = self.now;
        let (ri, vi, cx, cy) = (s.r, s.v, s.cx, s.cy);
        let (nx, ny) = (self.cells.nx, self.cells.ny);
        let walls = !self.periodic;
        let take = |t: f64, k: u32, best: &mut (f64, u32)| {
            if t < best.0 {
                *best = (t, k);
            }
        };
        let rest = s.rest;
        let mut best = rest;
        take(s.plate.0, s.plate.1, &mut best);
        // Cell crossings.
        if vi.x > 0.0 && !(walls && cx + 1 == nx) {
            take(
                now + (((cx + 1) as f64 * self.cells.wx - ri.x) / vi.x).max(0.0),
                kind::CROSS_X,
                &mut best,
            );
        } else if vi.x < 0.0 && !(walls && cx == 0) {
            take(
                now + ((cx as f64 * self.cells.wx - ri.x) / vi.x).max(0.0),
                kind::CROSS_X,
                &mut best,
            );
        }
        if vi.y > 0.0 && !(walls && cy + 1 == ny) {
            take(
                now + (((cy + 1) as f64 * self.cells.wy - ri.y) / vi.y).max(0.0),
                kind::CROSS_Y,
                &mut best,
            );
        } else if vi.y < 0.0 && !(walls && cy == 0) {
            take(
                now + ((cy as f64 * self.cells.wy - ri.y) / vi.y).max(0.0),
                kind::CROSS_Y,
                &mut best,
            );
        }
        (best.0.is_finite().then_some(best), rest)
    }

    /// Minimum-image displacement `b − a` in the plane.
    #[inline]
    pub(super) fn min_image(&self, mut d: Vec3) -> Vec3 {
        if self.periodic {
            let (lx, ly) = (self.params.lx, self.params.ly);
            if d.x > 0.5 * lx {
                d.x -= lx;
            } else if d.x < -0.5 * lx {
                d.x += lx;
            }
            if d.y > 0.5 * ly {
                d.y -= ly;
            } else if d.y < -0.5 * ly {
                d.y += ly;
            }
        }
        d
    }
}

/// The clock time `s > 0` after `now`, never `now` itself (`s = 0`, a contact now, stays
/// `now`). Late in a long run one ulp of the clock is larger than the smallest steps of the
/// root finders (1.5e-11 at t ≈ 1e5, after about 1400 s of device time), and a root found
/// 5e-12 ahead would be processed at `now`, before the gap has closed: the pair (or plate) is
/// found not approaching and predicted again at `now`, without end. The next representable
/// time is where the contact is.
pub(super) fn after(now: f64, s: f64) -> f64 {
    let t = now + s;
    if t <= now && s > 0.0 {
        now.next_up()
    } else {
        t
    }
}
