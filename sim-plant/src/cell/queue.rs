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

/// One scheduled event.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Event {
    pub t: f64,
    pub i: u32,
    pub kind: u32,
    pub own: u32,
    pub partner_ver: u32,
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
    fn cmp(&self, o: &Self) -> Ordering {
        o.t.total_cmp(&self.t)
            .then(o.i.cmp(&self.i))
            .then(o.kind.cmp(&self.kind))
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
        self.heap.peek().map(|e| e.t)
    }
    pub fn pop(&mut self) -> Option<Event> {
        self.heap.pop()
    }
    pub fn len(&self) -> usize {
        self.heap.len()
    }
}
