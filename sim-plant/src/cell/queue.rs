//! Event queue: a binary min-heap with lazy invalidation.
//!
//! Each grain owns at most one live event (its earliest prediction). An entry is stale when
//! its owner has been rescheduled since (`own` no longer matches the owner's counter) or,
//! for a pair event, the partner's trajectory changed (`partner_ver` no longer matches).
//! Stale entries are dropped when they reach the top.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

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

/// One scheduled event. The time is kept as an order-preserving integer key: the heap's
/// comparisons are then plain integer compares.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Event {
    key: u64,
    pub i: u32,
    pub kind: u32,
    pub own: u32,
    pub partner_ver: u32,
}

impl Event {
    #[inline(always)]
    pub fn new(t: f64, i: u32, kind: u32, own: u32, partner_ver: u32) -> Self {
        Event {
            key: key_of(t),
            i,
            kind,
            own,
            partner_ver,
        }
    }

    /// Event time, √(σ/g).
    #[inline(always)]
    pub fn t(&self) -> f64 {
        time_of(self.key)
    }
}

impl PartialEq for Event {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for Event {}
impl PartialOrd for Event {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Event {
    /// Reversed (earliest first in a max-heap), ties broken by grain and kind so the order
    /// is deterministic.
    #[inline(always)]
    fn cmp(&self, o: &Self) -> Ordering {
        (o.key, o.i, o.kind).cmp(&(self.key, self.i, self.kind))
    }
}

/// The queue.
#[derive(Debug, Clone, Default)]
pub(crate) struct EventQueue {
    heap: BinaryHeap<Event>,
}

impl EventQueue {
    pub fn push(&mut self, e: Event) {
        self.heap.push(e);
    }
    pub fn peek_time(&self) -> Option<f64> {
        self.heap.peek().map(|e| e.t())
    }
    pub fn pop(&mut self) -> Option<Event> {
        self.heap.pop()
    }
    pub fn len(&self) -> usize {
        self.heap.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        }
    }
}
