//! 2-D cell list (Lz < 2σ, so the horizontal projection is enough): square-ish cells of side
//! at least σ, doubly linked membership lists for O(1) moves.

/// Grid of `nx × ny` cells over `[0, lx] × [0, ly]`.
#[derive(Debug, Clone)]
pub(crate) struct CellList {
    pub nx: usize,
    pub ny: usize,
    pub wx: f64,
    pub wy: f64,
    head: Vec<u32>,
    next: Vec<u32>,
    prev: Vec<u32>,
}

const NONE: u32 = u32::MAX;

impl CellList {
    pub fn new(lx: f64, ly: f64, n: usize) -> Self {
        let nx = (lx.floor() as usize).max(1);
        let ny = (ly.floor() as usize).max(1);
        Self {
            nx,
            ny,
            wx: lx / nx as f64,
            wy: ly / ny as f64,
            head: vec![NONE; nx * ny],
            next: vec![NONE; n],
            prev: vec![NONE; n],
        }
    }

    /// Cell coordinates of a point (clamped into the grid).
    pub fn coords_of(&self, x: f64, y: f64) -> (usize, usize) {
        let cx = ((x / self.wx).floor().max(0.0) as usize).min(self.nx - 1);
        let cy = ((y / self.wy).floor().max(0.0) as usize).min(self.ny - 1);
        (cx, cy)
    }

    pub fn insert(&mut self, i: u32, c: usize) {
        let h = self.head[c];
        self.next[i as usize] = h;
        self.prev[i as usize] = NONE;
        if h != NONE {
            self.prev[h as usize] = i;
        }
        self.head[c] = i;
    }

    pub fn remove(&mut self, i: u32, c: usize) {
        let (p, n) = (self.prev[i as usize], self.next[i as usize]);
        if p != NONE {
            self.next[p as usize] = n;
        } else {
            self.head[c] = n;
        }
        if n != NONE {
            self.prev[n as usize] = p;
        }
    }

    /// Grains in cell `c`, visited through `f`.
    #[inline]
    pub fn for_each_in(&self, c: usize, mut f: impl FnMut(u32)) {
        let mut k = self.head[c];
        while k != NONE {
            f(k);
            k = self.next[k as usize];
        }
    }
}
