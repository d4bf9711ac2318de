//! Phase 1, pair contacts: the scan of a grain's neighbouring cells for its earliest
//! grain–grain contact, for one grain or for both partners of a pair event in one pass.
//!
//! Most predictions follow a pair event, after which both partners are predicted at the
//! same time; their 3 × 3 blocks of cells overlap, and [`Cell::search_pairs_joint`] visits
//! the union once, advancing each neighbour to now once for both. Each grain is still
//! offered its neighbours in exactly the order of its own scan (rows, then columns, then
//! the cell's list), so ties and the pruning bound see the same sequence and the result is
//! the same to the bit.

use super::math::{safeguarded_root, SafeRoot, Vec3};
use super::state::Stuck;
use super::Cell;

/// Column (or row) offsets of a full 3 × 3 scan.
pub(super) const ALL: &[isize] = &[-1, 0, 1];

/// One grain's prediction in progress: its state now and the best events found so far.
pub(super) struct Search {
    /// The grain.
    pub i: usize,
    /// Position and velocity now.
    pub r: Vec3,
    pub v: Vec3,
    pub stuck: Stuck,
    /// End of its sticking window, √(σ/g) (∞ when free).
    pub window: f64,
    /// Its plate contact `(t, kind)`, which bounds the pair search (t = ∞ for none).
    pub plate: (f64, u32),
    /// Its best event other than plate contacts and crossings `(t, kind)`.
    pub rest: (f64, u32),
    /// The earlier of `rest` and `plate`: a pair contact must come before it to count.
    pub limit: f64,
    /// Its cell's coordinates.
    pub cx: usize,
    pub cy: usize,
}

impl Cell {
    /// Offer search `s` the grains of the cells at offsets `xs` × `ys` from its own, rows
    /// outer.
    pub(super) fn search_pairs(&self, s: &mut Search, xs: &[isize], ys: &[isize]) {
        let (nx, ny) = (self.cells.nx as isize, self.cells.ny as isize);
        // The columns once for all rows (at most 3).
        let mut cols = [0usize; 3];
        let mut n_cols = 0;
        for &dx in xs {
            if let Some(ccx) = self.wrap(s.cx as isize + dx, nx) {
                cols[n_cols] = ccx;
                n_cols += 1;
            }
        }
        for &dy in ys {
            let Some(ccy) = self.wrap(s.cy as isize + dy, ny) else {
                continue;
            };
            let row = ccy * nx as usize;
            for &ccx in &cols[..n_cols] {
                self.cells.for_each_in(row + ccx, |k| {
                    let k = k as usize;
                    if k != s.i {
                        let (rk, vk, sk) = self.neighbour_now(k);
                        self.offer(s, k, &rk, &vk, sk);
                    }
                });
            }
        }
    }

    /// Both partners of a pair event at once: their full 3 × 3 scans over the union of
    /// their blocks. Returns false, with nothing done, when their cells are not adjacent
    /// (or the grid is too small for "adjacent" to be unambiguous): scan them one by one.
    pub(super) fn search_pairs_joint(&self, a: &mut Search, b: &mut Search) -> bool {
        let (nx, ny) = (self.cells.nx as isize, self.cells.ny as isize);
        let Some(ox) = self.cell_offset(a.cx, b.cx, nx) else {
            return false;
        };
        let Some(oy) = self.cell_offset(a.cy, b.cy, ny) else {
            return false;
        };
        // The union's columns once for all rows (at most 4): index, in a's block, in b's.
        let mut cols = [(0usize, false, false); 4];
        let mut n_cols = 0;
        for dx in ox.min(0) - 1..=ox.max(0) + 1 {
            if let Some(ccx) = self.wrap(a.cx as isize + dx, nx) {
                cols[n_cols] = (ccx, dx.abs() <= 1, (dx - ox).abs() <= 1);
                n_cols += 1;
            }
        }
        for dy in oy.min(0) - 1..=oy.max(0) + 1 {
            let Some(ccy) = self.wrap(a.cy as isize + dy, ny) else {
                continue;
            };
            let (ya, yb) = (dy.abs() <= 1, (dy - oy).abs() <= 1);
            let row = ccy * nx as usize;
            for &(ccx, xa, xb) in &cols[..n_cols] {
                let (in_a, in_b) = (ya && xa, yb && xb);
                self.cells.for_each_in(row + ccx, |k| {
                    let k = k as usize;
                    let (ta, tb) = (in_a && k != a.i, in_b && k != b.i);
                    if ta || tb {
                        let (rk, vk, sk) = self.neighbour_now(k);
                        if ta {
                            self.offer(a, k, &rk, &vk, sk);
                        }
                        if tb {
                            self.offer(b, k, &rk, &vk, sk);
                        }
                    }
                });
            }
        }
        true
    }

    /// Cell coordinate `c` along an axis of `n` cells, wrapped in a periodic box; `None`
    /// outside a box with walls.
    #[inline(always)]
    fn wrap(&self, c: isize, n: isize) -> Option<usize> {
        if c >= 0 && c < n {
            Some(c as usize)
        } else if self.periodic {
            Some(c.rem_euclid(n) as usize)
        } else {
            None
        }
    }

    /// Offset −1, 0 or 1 from cell coordinate `a` to `b` along an axis of `n` cells (through
    /// the periodic boundary if there is one), or `None` if they are further apart.
    fn cell_offset(&self, a: usize, b: usize, n: isize) -> Option<isize> {
        let d = b as isize - a as isize;
        let d = if self.periodic && n >= 3 {
            if d > 1 {
                d - n
            } else if d < -1 {
                d + n
            } else {
                d
            }
        } else if self.periodic {
            return None;
        } else {
            d
        };
        (d.abs() <= 1).then_some(d)
    }

    /// Position, velocity and contact state of grain `k` now.
    #[inline(always)]
    fn neighbour_now(&self, k: usize) -> (Vec3, Vec3, Stuck) {
        let kin = &self.g.k[k];
        if kin.stuck == Stuck::Free {
            let (r, v) = kin.free_at(self.now);
            (r, v, Stuck::Free)
        } else {
            let (r, v) = self.stuck_now(k);
            (r, v, kin.stuck)
        }
    }

    /// Position and velocity now of grain `k`, stuck to a plate (out of the scan's loop:
    /// rare, and it evaluates the plate's motion).
    #[inline(never)]
    fn stuck_now(&self, k: usize) -> (Vec3, Vec3) {
        self.g.at(k, self.now, &self.wall, self.params.lz)
    }

    /// Offer grain `k` (position `rk`, velocity `vk`, contact state `sk` now) to search `s`.
    #[inline(always)]
    fn offer(&self, s: &mut Search, k: usize, rk: &Vec3, vk: &Vec3, sk: Stuck) {
        if let Some(t) = self.pair_contact(s, rk, vk, sk, s.limit) {
            if t < s.rest.0 {
                s.rest = (t, k as u32);
                s.limit = t.min(s.plate.0);
            }
        }
    }

    /// Contact time of the searching grain and a neighbour (position `rj`, velocity `vj`,
    /// state `sj` now), if before `limit`.
    #[inline(always)]
    fn pair_contact(&self, s: &Search, rj: &Vec3, vj: &Vec3, sj: Stuck, limit: f64) -> Option<f64> {
        let now = self.now;
        let dr = self.min_image(rj - s.r);
        let dv = vj - s.v;
        if s.stuck != Stuck::Free || sj != Stuck::Free {
            return self.pair_contact_moving(s, &dr, &dv, rj.z, vj.z, sj, limit);
        }
        let b = dr.dot(&dv);
        let c = dr.norm_squared() - 1.0;
        // Apart (c > 0), the root c / (−b + √disc) is at least c / (−2b) (disc ≤ b²): a
        // contact that late cannot beat `limit`, and needs no square root. Receding or too
        // late is one test without branches between: its parts are unpredictable.
        let late = c >= (limit - now) * (-2.0 * b);
        if (b >= 0.0) | ((c > 0.0) & late) {
            return None;
        }
        if c <= 0.0 {
            // Touching (or overlapping by rounding) and approaching: contact now.
            return (now < limit).then_some(now);
        }
        let v2 = dv.norm_squared();
        let disc = b * b - v2 * c;
        if disc < 0.0 {
            return None;
        }
        let t = now + c / (-b + disc.sqrt());
        (t < limit).then_some(t)
    }

    /// [`Cell::pair_contact`] when at least one grain moves with a plate: the gap is not a
    /// quadratic; solve it with the safeguarded root finder over the common window.
    /// `dr`, `dv` are the neighbour's displacement and velocity relative to the searching
    /// grain, `zj`, `vzj` its own height and vertical velocity.
    #[allow(clippy::too_many_arguments)]
    #[inline(never)]
    fn pair_contact_moving(
        &self,
        s: &Search,
        dr: &Vec3,
        dv: &Vec3,
        zj0: f64,
        vzj: f64,
        sj: Stuck,
        limit: f64,
    ) -> Option<f64> {
        let now = self.now;
        let lz = self.params.lz;
        let si = s.stuck;
        let window_j = if sj == Stuck::Free {
            f64::INFINITY
        } else {
            self.stuck_window(sj, now).0
        };
        let end = s.window.min(window_j).min(limit);
        if end.is_nan() || end <= now {
            return None;
        }
        let s_end = end - now;
        let (hx, hy, vx, vy) = (dr.x, dr.y, dv.x, dv.y);
        let h2 = hx * hx + hy * hy;
        let hb = hx * vx + hy * vy;
        if h2 >= 1.0 && hb >= 0.0 {
            return None;
        }
        let vh2 = vx * vx + vy * vy;
        // Horizontal closest approach within the window must come within 1σ.
        let smin = if vh2 > 0.0 {
            (-hb / vh2).clamp(0.0, s_end)
        } else {
            0.0
        };
        if h2 + 2.0 * hb * smin + vh2 * smin * smin >= 1.0 {
            return None;
        }
        let wall = self.wall;
        let zi0 = s.r.z;
        let vzi = s.v.z;
        let zf = |st: Stuck, z0: f64, vz0: f64, s: f64| -> (f64, f64) {
            match st {
                Stuck::Free => (z0 + s * (vz0 - 0.5 * s), vz0 - s),
                Stuck::Bottom => (wall.z(now + s) + 0.5, wall.u(now + s)),
                Stuck::Lid => (wall.z(now + s) + lz - 0.5, wall.u(now + s)),
            }
        };
        let bacc = 1.0 + wall.acc_bound();
        let dzv0 = (vzj - vzi).abs();
        let m = 2.0 * (vh2 + (dzv0 + bacc * s_end).powi(2) + bacc);
        let f = |s: f64| {
            let (zi, wi) = zf(si, zi0, vzi, s);
            let (zj, wj) = zf(sj, zj0, vzj, s);
            let (x, y) = (hx + vx * s, hy + vy * s);
            let dz = zj - zi;
            let dzv = wj - wi;
            (
                x * x + y * y + dz * dz - 1.0,
                2.0 * (x * vx + y * vy + dz * dzv),
            )
        };
        match safeguarded_root(f, m, s_end) {
            SafeRoot::Found(s) => Some(super::predict::after(now, s)),
            // Grazing: look again from there (a conservative event with this partner).
            SafeRoot::Unfinished(s) => Some(super::predict::after(now, s)),
            SafeRoot::None => None,
        }
    }
}
