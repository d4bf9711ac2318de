//! The band of heights the bottom plate has kept to, so that a new external piece only
//! needs a plate-contact solve for the grains that can reach a plate in that band.
//!
//! With an external drive every coupling step brings a new wall piece, and a free grain's
//! plate contact has to be looked for again in each (about 29 pieces per drive period in the
//! plant). A grain in mid-flight cannot touch either plate while its centre stays above
//! `hi + ½` and below `lo + Lz − ½`, where [lo, hi] contains every plate height of the
//! piece; the time its parabola first leaves that slab is computed once per trajectory
//! ([`PlateBand::reach`]) and lets the sweep skip it until then. The band only ever widens
//! while it is in use (each widening starts a new epoch, which voids the stored reach times);
//! it is narrowed again, in a new epoch, when it has become much wider than the plate's
//! recent excursion.

use serde::{Deserialize, Serialize};

use crate::wall::WallPiece;

/// Margin added around the observed plate heights, σ.
const MARGIN: f64 = 0.02;
/// Pieces over which the recent excursion is measured.
const WINDOW: u32 = 128;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct PlateBand {
    lo: f64,
    hi: f64,
    /// Bumped whenever [lo, hi] changes.
    pub epoch: u32,
    recent_lo: f64,
    recent_hi: f64,
    recent_pieces: u32,
}

/// Lowest and highest plate height over a piece, σ.
fn piece_range(p: &WallPiece) -> (f64, f64) {
    let (a, b) = (p.position(0.0), p.position(p.duration));
    let (mut lo, mut hi) = (a.min(b), a.max(b));
    if p.a != 0.0 {
        let s = -p.v0 / p.a;
        if s > 0.0 && s < p.duration {
            let z = p.position(s);
            lo = lo.min(z);
            hi = hi.max(z);
        }
    }
    (lo, hi)
}

impl PlateBand {
    pub fn new() -> Self {
        Self {
            lo: f64::INFINITY,
            hi: f64::NEG_INFINITY,
            epoch: 0,
            recent_lo: f64::INFINITY,
            recent_hi: f64::NEG_INFINITY,
            recent_pieces: 0,
        }
    }

    /// Make the band contain the plate heights of `piece`, the piece about to start.
    pub fn admit(&mut self, piece: &WallPiece) {
        let (lo, hi) = piece_range(piece);
        if !(lo.is_finite() && hi.is_finite()) {
            // No band: every grain is solved for (reach stays −∞ in a void epoch).
            self.lo = f64::NEG_INFINITY;
            self.hi = f64::INFINITY;
            self.epoch = self.epoch.wrapping_add(1);
            return;
        }
        self.recent_lo = self.recent_lo.min(lo);
        self.recent_hi = self.recent_hi.max(hi);
        self.recent_pieces += 1;
        if lo < self.lo || hi > self.hi {
            self.lo = self.lo.min(lo - MARGIN);
            self.hi = self.hi.max(hi + MARGIN);
            self.epoch = self.epoch.wrapping_add(1);
        }
        if self.recent_pieces >= WINDOW {
            // Narrow a band that the plate no longer fills (a drive turned down, a drift).
            let (rlo, rhi) = (self.recent_lo - MARGIN, self.recent_hi + MARGIN);
            if (rhi - rlo) < 0.5 * (self.hi - self.lo) {
                self.lo = rlo;
                self.hi = rhi;
                self.epoch = self.epoch.wrapping_add(1);
            }
            self.recent_lo = f64::INFINITY;
            self.recent_hi = f64::NEG_INFINITY;
            self.recent_pieces = 0;
        }
    }

    /// Whether the band contains the heights of `piece` (true after [`PlateBand::admit`]).
    #[cfg(test)]
    fn contains(&self, piece: &WallPiece) -> bool {
        let (lo, hi) = piece_range(piece);
        lo >= self.lo && hi <= self.hi
    }

    /// Earliest time at which a free grain with centre height `z` and vertical velocity `vz`
    /// at time `now` (gravity −1) can touch a bottom plate in the band or a lid `lz` above
    /// it: `now` if it already can, a little early rather than late.
    pub fn reach(&self, now: f64, z: f64, vz: f64, lz: f64) -> f64 {
        let bottom = self.hi + 0.5;
        let lid = self.lo + lz - 0.5;
        // An empty band (no piece yet) bounds nothing.
        if !(self.lo <= self.hi && z > bottom && z < lid) {
            return now;
        }
        // Rising into the lid slab: z + vz s − s²/2 = lid, first root.
        if vz > 0.0 {
            let d = vz * vz - 2.0 * (lid - z);
            if d >= 0.0 {
                let s = 2.0 * (lid - z) / (vz + d.sqrt());
                return now + s * (1.0 - 1e-9) - 1e-12;
            }
        }
        // Falling into the bottom slab: z + vz s − s²/2 = bottom, the positive root.
        let s = vz + (vz * vz + 2.0 * (z - bottom)).sqrt();
        now + s * (1.0 - 1e-9) - 1e-12
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grain_cannot_reach_a_plate_in_the_band_before_its_reach_time() {
        let mut band = PlateBand::new();
        let lz = 1.8;
        // A sine-like plate: pieces of a parabola approximation of 0.05 sin(7.7 t).
        let (amp, w, h) = (0.05, 7.7, 0.028);
        let mut t = 0.0f64;
        for _ in 0..400 {
            let (z0, v0, a) = (
                amp * (w * t).sin(),
                amp * w * (w * t).cos(),
                -amp * w * w * (w * t).sin(),
            );
            let p = WallPiece {
                duration: h,
                z0,
                v0,
                a,
            };
            band.admit(&p);
            assert!(band.contains(&p));
            t += h;
        }
        for (z, vz) in [(1.0, 0.0), (0.9, 1.5), (1.1, -2.0), (0.6, 0.3), (1.2, 0.01)] {
            let r = band.reach(0.0, z, vz, lz);
            assert!(r >= 0.0);
            // Until the reach time the centre stays strictly inside the free slab.
            let n = 1000;
            for k in 0..n {
                let s = r * k as f64 / n as f64;
                let zz = z + vz * s - 0.5 * s * s;
                assert!(
                    zz > band.hi + 0.5 && zz < band.lo + lz - 0.5,
                    "z {z} vz {vz} s {s}"
                );
            }
            // And just after it, it is in (or at the edge of) a plate's slab.
            let s = r * (1.0 + 1e-6) + 1e-9;
            let zz = z + vz * s - 0.5 * s * s;
            assert!(
                zz <= band.hi + 0.5 + 1e-6 || zz >= band.lo + lz - 0.5 - 1e-6,
                "z {z} vz {vz}: {zz} at the reach time"
            );
        }
        // Already in a slab: reach is now.
        assert_eq!(band.reach(3.0, band.hi + 0.5, 0.0, lz), 3.0);
    }

    #[test]
    fn the_band_narrows_after_the_plate_calms_down() {
        let mut band = PlateBand::new();
        let big = WallPiece {
            duration: 0.1,
            z0: -0.5,
            v0: 10.0,
            a: 0.0,
        };
        band.admit(&big);
        let e = band.epoch;
        let calm = WallPiece {
            duration: 0.1,
            z0: 0.0,
            v0: 0.0,
            a: 0.0,
        };
        // The first window still holds the big piece; the second narrows.
        for _ in 0..2 * WINDOW {
            band.admit(&calm);
            assert!(band.contains(&calm));
        }
        assert!(band.epoch != e);
        assert!(band.hi - band.lo <= 2.0 * MARGIN + 1e-12);
    }
}
