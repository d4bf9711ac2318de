//! 2-D cell list (Lz < 2σ, so the horizontal projection is enough): square-ish cells of side
//! at least σ, doubly linked membership lists for O(1) moves.

use serde::{Deserialize, Serialize};

/// Grid of `nx × ny` cells over `[0, lx] × [0, ly]`.
#[derive(Debug, Clone, Serialize, Deserialize)]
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

/// Cells along x and y and their widths for a box `lx × ly`: `(nx, ny, wx, wy)`.
fn grid(lx: f64, ly: f64) -> (usize, usize, f64, f64) {
    let nx = (lx.floor() as usize).max(1);
    let ny = (ly.floor() as usize).max(1);
    (nx, ny, lx / nx as f64, ly / ny as f64)
}

impl CellList {
    pub fn new(lx: f64, ly: f64, n: usize) -> Self {
        let (nx, ny, wx, wy) = grid(lx, ly);
        Self {
            nx,
            ny,
            wx,
            wy,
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

    /// Check a decoded list for a box `lx × ly` whose grains record their cells in
    /// `cell_of`: the grid [`CellList::new`] makes, and every grain exactly once in the list
    /// of its own cell with consistent links (so that every walk ends).
    pub fn check(&self, lx: f64, ly: f64, cell_of: &[u32]) -> Result<(), String> {
        let n = cell_of.len();
        // Not through `new`: a decoded box may be huge, its head array is not allocated here.
        let (nx, ny, wx, wy) = grid(lx, ly);
        if (self.nx, self.ny, self.wx.to_bits(), self.wy.to_bits())
            != (nx, ny, wx.to_bits(), wy.to_bits())
        {
            return Err(format!(
                "cell grid {} × {} does not fit the {lx} × {ly} box",
                self.nx, self.ny
            ));
        }
        if self.head.len() != self.nx * self.ny || self.next.len() != n || self.prev.len() != n {
            return Err(format!(
                "cell list of {} heads and {}/{} links for {} cells and {n} grains",
                self.head.len(),
                self.next.len(),
                self.prev.len(),
                self.nx * self.ny
            ));
        }
        let mut seen = vec![false; n];
        for (c, &h) in self.head.iter().enumerate() {
            let (mut k, mut before) = (h, NONE);
            while k != NONE {
                let g = k as usize;
                if g >= n {
                    return Err(format!("cell {c} lists missing grain {k}"));
                }
                if std::mem::replace(&mut seen[g], true) {
                    return Err(format!("grain {k} is listed twice"));
                }
                if self.prev[g] != before {
                    return Err(format!("grain {k}'s back link in cell {c} is broken"));
                }
                if cell_of[g] as usize != c {
                    return Err(format!(
                        "grain {k} is listed in cell {c} but records cell {}",
                        cell_of[g]
                    ));
                }
                (before, k) = (k, self.next[g]);
            }
        }
        match seen.iter().position(|s| !s) {
            Some(i) => Err(format!("grain {i} is in no cell list")),
            None => Ok(()),
        }
    }

    /// Link grain `i` to itself, a cycle (tests of [`CellList::check`]).
    #[cfg(test)]
    pub fn spoil_link(&mut self, i: u32) {
        self.next[i as usize] = i;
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
