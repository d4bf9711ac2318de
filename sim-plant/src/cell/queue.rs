//! Event queue: a complete binary tournament tree over the grains (Marín, Risso & Cordero,
//! J. Comput. Phys. 109, 306 (1993)).
//!
//! Each grain owns exactly one slot, holding its earliest predicted event (or none). Every
//! internal node keeps the grain whose event is the earliest below it, so the next event is
//! at the root and re-predicting a grain updates the log₂ N nodes above its leaf in place:
//! no entry outlives its prediction, and the tree has a fixed N slots however often grains
//! are re-predicted. A pair event is stale when the partner's trajectory changed since it
//! was predicted (`partner_ver` no longer matches); the owner then predicts again.

use serde::{Deserialize, Serialize};

/// Event kinds above every grain index; a kind below them is the partner grain's index.
pub(crate) mod kind {
    /// Contact with the bottom plate.
    pub const BOTTOM: u32 = u32::MAX;
    /// Contact with the lid.
    pub const LID: u32 = u32::MAX - 1;
    /// Side wall at x = 0.
    pub const WALL_X_LO: u32 = u32::MAX - 2;
    /// Side wall at x = Lx.
    pub const WALL_X_HI: u32 = u32::MAX - 3;
    /// Side wall at y = 0.
    pub const WALL_Y_LO: u32 = u32::MAX - 4;
    /// Side wall at y = Ly.
    pub const WALL_Y_HI: u32 = u32::MAX - 5;
    /// Crossing into the next cell along x.
    pub const CROSS_X: u32 = u32::MAX - 6;
    /// Crossing into the next cell along y.
    pub const CROSS_Y: u32 = u32::MAX - 7;
    /// End of a sticking window: release or re-check.
    pub const RELEASE: u32 = u32::MAX - 8;
    /// Prediction horizon reached: predict again.
    pub const RECHECK: u32 = u32::MAX - 9;
    /// Smallest special kind.
    pub const FIRST_SPECIAL: u32 = u32::MAX - 9;
}

/// Order-preserving map of an f64 onto a u64 (total order, −0 < +0).
#[inline(always)]
fn key_of(t: f64) -> u64 {
    let b = t.to_bits();
    if b >> 63 == 0 {
        b | (1 << 63)
    } else {
        !b
    }
}

#[inline(always)]
fn time_of(k: u64) -> f64 {
    f64::from_bits(if k >> 63 == 1 { k & !(1 << 63) } else { !k })
}

/// Key of an empty slot: above the key of every time, +∞ and NaN included.
const EMPTY: u64 = u64::MAX;

/// One scheduled event.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub(crate) struct Event {
    /// Event time, √(σ/g).
    pub t: f64,
    /// Owner grain.
    pub i: u32,
    /// Partner grain, or one of [`kind`].
    pub kind: u32,
    /// The partner's trajectory version when predicted (0 for special kinds).
    pub partner_ver: u32,
}

/// The queue. Times are kept as order-preserving integer keys, so the tournament's
/// comparisons are plain integer compares; ties go to the lower grain index, which makes
/// the order deterministic.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct EventQueue {
    /// Leaves: a power of two ≥ the number of grains.
    leaves: usize,
    /// Per grain: (kind, partner_ver) of its event.
    what: Vec<(u32, u32)>,
    /// `(key, grain)` of the earliest event below each node 1 .. 2·leaves; the leaf of
    /// grain i is node leaves + i and holds its own event's key.
    tree: Vec<(u64, u32)>,
    /// A grain whose event was handed out by [`EventQueue::pop_until`] and not yet replaced:
    /// its slot is emptied lazily, since processing nearly always predicts it again.
    taken: Option<u32>,
}

impl EventQueue {
    /// A queue with an empty slot for each of `n` grains.
    pub fn new(n: usize) -> Self {
        let leaves = n.next_power_of_two().max(1);
        let mut tree = vec![(EMPTY, 0u32); 2 * leaves];
        for (i, w) in tree[leaves..].iter_mut().enumerate() {
            w.1 = i as u32;
        }
        for node in (1..leaves).rev() {
            tree[node] = tree[2 * node];
        }
        Self {
            leaves,
            what: vec![(0, 0); leaves],
            tree,
            taken: None,
        }
    }

    /// Give grain `i` the key `key` and replay the matches above its leaf, up to the first
    /// node whose winner (grain and key) does not change: nothing above it changes either.
    /// Each match is the path's winner so far against the sibling subtree's; a tie goes to
    /// the left (lower grains).
    #[inline(always)]
    fn update(&mut self, i: u32, key: u64) {
        let mut node = self.leaves + i as usize;
        let mut w = (key, i);
        self.tree[node] = w;
        while node > 1 {
            let sib = self.tree[node ^ 1];
            let left = node & 1 == 0;
            w = if left {
                if sib.0 < w.0 {
                    sib
                } else {
                    w
                }
            } else if w.0 < sib.0 {
                w
            } else {
                sib
            };
            node >>= 1;
            if self.tree[node] == w {
                break;
            }
            self.tree[node] = w;
        }
    }

    /// Make `(t, kind, partner_ver)` grain `i`'s event, replacing the one it had.
    #[inline]
    pub fn set(&mut self, i: u32, t: f64, kind: u32, partner_ver: u32) {
        if self.taken == Some(i) {
            self.taken = None;
        }
        self.what[i as usize] = (kind, partner_ver);
        self.update(i, key_of(t));
    }

    /// Leave grain `i` without an event.
    pub fn clear(&mut self, i: u32) {
        if self.taken == Some(i) {
            self.taken = None;
        }
        self.update(i, EMPTY);
    }

    /// Time of grain `i`'s event (∞ if it has none).
    #[inline]
    pub fn time(&self, i: u32) -> f64 {
        let k = self.tree[self.leaves + i as usize].0;
        if k == EMPTY || self.taken == Some(i) {
            f64::INFINITY
        } else {
            time_of(k)
        }
    }

    /// The earliest event if its time is at most `t_end`, taken out of the queue.
    #[inline]
    pub fn pop_until(&mut self, t_end: f64) -> Option<Event> {
        if let Some(i) = self.taken.take() {
            self.update(i, EMPTY);
        }
        let (k, i) = self.tree[1];
        if k == EMPTY {
            return None;
        }
        let t = time_of(k);
        if t > t_end {
            return None;
        }
        self.taken = Some(i);
        let (kind, partner_ver) = self.what[i as usize];
        Some(Event {
            t,
            i,
            kind,
            partner_ver,
        })
    }

    /// Check a decoded queue for `n` grains: its size, every leaf holding its own grain,
    /// no event beyond the grains, partners that exist, and every node the earlier of its
    /// children (the invariant [`EventQueue::update`] keeps), so that nothing it hands out
    /// indexes out of bounds or comes out of order.
    pub fn check(&self, n: usize) -> Result<(), String> {
        let leaves = n.next_power_of_two().max(1);
        if self.leaves != leaves || self.what.len() != leaves || self.tree.len() != 2 * leaves {
            return Err(format!(
                "event queue of {} leaves, {} kinds and {} nodes for {n} grains",
                self.leaves,
                self.what.len(),
                self.tree.len()
            ));
        }
        for (i, &(key, g)) in self.tree[leaves..].iter().enumerate() {
            if g as usize != i {
                return Err(format!("event queue leaf {i} holds grain {g}"));
            }
            if key == EMPTY {
                continue;
            }
            if i >= n {
                return Err(format!(
                    "event queue slot {i} beyond the {n} grains is taken"
                ));
            }
            if time_of(key).is_nan() {
                return Err(format!("grain {i}'s event time is NaN"));
            }
            let k = self.what[i].0;
            if k >= n as u32 && k < kind::FIRST_SPECIAL {
                return Err(format!("grain {i}'s event names a missing partner {k}"));
            }
        }
        for node in (1..leaves).rev() {
            let (l, r) = (self.tree[2 * node], self.tree[2 * node + 1]);
            let w = if r.0 < l.0 { r } else { l };
            if self.tree[node] != w {
                return Err(format!(
                    "event queue node {node} is not the earlier of its children"
                ));
            }
        }
        match self.taken {
            Some(i) if i as usize >= n => Err(format!("event queue hands out missing grain {i}")),
            _ => Ok(()),
        }
    }

    /// Give grain `i`'s event the partner `k` without any other change (tests of
    /// [`EventQueue::check`]).
    #[cfg(test)]
    pub fn spoil_partner(&mut self, i: u32, k: u32) {
        self.what[i as usize].0 = k;
        if self.tree[self.leaves + i as usize].0 == EMPTY {
            self.set(i, 1.0, k, 0);
        }
    }

    /// Change grain `i`'s leaf key without replaying the matches above it (tests of
    /// [`EventQueue::check`]).
    #[cfg(test)]
    pub fn spoil_key(&mut self, i: u32) {
        self.tree[self.leaves + i as usize].0 = key_of(-1.0);
    }

    /// Number of grains with an event.
    pub fn len(&self) -> usize {
        (0..self.leaves as u32)
            .filter(|&i| self.time(i) < f64::INFINITY)
            .count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn keys_preserve_order_and_round_trip() {
        let ts = [
            -3.5,
            -1e-300,
            -0.0,
            0.0,
            1e-300,
            0.5,
            1.0,
            7.25e9,
            f64::INFINITY,
        ];
        for w in ts.windows(2) {
            assert!(key_of(w[0]) < key_of(w[1]) || (w[0] == 0.0 && w[1] == 0.0));
        }
        for t in ts {
            assert_eq!(time_of(key_of(t)).to_bits(), t.to_bits());
            assert!(key_of(t) < EMPTY);
        }
    }

    /// Against a plain list of per-grain events under random sets, clears and pops.
    #[test]
    fn always_hands_out_the_earliest_event_lowest_grain_first() {
        for n in [1usize, 2, 3, 7, 8, 9, 100] {
            let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
            let mut q = EventQueue::new(n);
            let mut model: Vec<Option<(f64, u32)>> = vec![None; n];
            let mut now = 0.0f64;
            for step in 0..5000 {
                let i = rng.random_range(0..n);
                match rng.random_range(0..4) {
                    0 | 1 => {
                        // Coarse times so that ties happen.
                        let t = now + rng.random_range(0..20) as f64 * 0.25;
                        q.set(i as u32, t, step, 7);
                        model[i] = Some((t, step));
                    }
                    2 => {
                        q.clear(i as u32);
                        model[i] = None;
                    }
                    _ => {
                        let t_end = now + rng.random_range(0..8) as f64 * 0.25;
                        let want = model
                            .iter()
                            .enumerate()
                            .filter_map(|(g, e)| e.map(|(t, k)| (t, g, k)))
                            .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))
                            .filter(|e| e.0 <= t_end);
                        let got = q.pop_until(t_end);
                        assert_eq!(
                            got.map(|e| (e.t, e.i as usize, e.kind)),
                            want,
                            "n = {n}, step {step}"
                        );
                        if let Some(e) = got {
                            model[e.i as usize] = None;
                            now = e.t;
                            assert_eq!(q.time(e.i), f64::INFINITY);
                            assert_eq!(e.partner_ver, 7);
                        }
                    }
                }
                for (g, e) in model.iter().enumerate() {
                    assert_eq!(q.time(g as u32), e.map_or(f64::INFINITY, |e| e.0));
                }
            }
        }
    }
}
