//! What the MD test binaries share.

use sim_plant::cell::Cell;

/// Every grain's position, velocity and spin, as bits (trajectories compared exactly).
pub fn bits(c: &Cell) -> Vec<u64> {
    c.snapshot()
        .iter()
        .flat_map(|s| {
            s.r.iter()
                .chain(&s.v)
                .chain(&s.w)
                .map(|x| x.to_bits())
                .collect::<Vec<_>>()
        })
        .collect()
}
