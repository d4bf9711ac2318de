//! Initial states: homogeneous random fluid, and a fluid with a seeded fixed-point nucleus.

use rand::RngExt;
use rand_distr::{Distribution, Normal};

use super::state::GrainState;
use super::{Boundary, CellError, Parameters};

/// Smallest lattice spacing of the initial states, σ.
const LATTICE_GAP: f64 = 1.001;

/// Sites of a triangular lattice that fits the box with nearest-neighbour distance ≥ 1.001σ
/// (and, with periodic boundaries, matches across them).
pub fn lattice_sites(p: &Parameters) -> Vec<[f64; 2]> {
    let mut sites = Vec::new();
    match p.boundary {
        Boundary::Periodic => {
            // Spacing a little above 1σ: touching neighbours with equal velocities would
            // start with contacts of zero approach speed.
            let nx = (p.lx / LATTICE_GAP).floor() as usize;
            let a = p.lx / nx as f64;
            let mut ny = (p.ly / (a * 0.75f64.sqrt())).floor() as usize;
            ny -= ny % 2;
            if ny == 0 {
                return sites;
            }
            let b = p.ly / ny as f64;
            for k in 0..ny {
                let off = if k % 2 == 1 { 0.5 * a } else { 0.0 };
                for i in 0..nx {
                    sites.push([(i as f64 * a + off + 0.25 * a) % p.lx, (k as f64 + 0.5) * b]);
                }
            }
        }
        Boundary::Walls => {
            let (wx, wy) = (p.lx - 1.0, p.ly - 1.0);
            let nx = (wx / LATTICE_GAP).floor() as usize + 1;
            let a = if nx > 1 { wx / (nx - 1) as f64 } else { 1.0 };
            let ny = (wy / (a * 0.75f64.sqrt())).floor() as usize + 1;
            let b = if ny > 1 { wy / (ny - 1) as f64 } else { 0.0 };
            for k in 0..ny {
                let odd = k % 2 == 1;
                let m = if odd { nx.saturating_sub(1) } else { nx };
                for i in 0..m {
                    let x = 0.5 + i as f64 * a + if odd { 0.5 * a } else { 0.0 };
                    sites.push([x, 0.5 + k as f64 * b]);
                }
            }
        }
    }
    sites
}

/// `params.n` grains on a random subset of the lattice sites, at uniformly random heights in
/// the gap above a plate at `zw`, with Gaussian velocities (rms `initial_speed` per
/// component) and spins (rms `initial_spin`).
pub fn homogeneous(
    p: &Parameters,
    zw: f64,
    rng: &mut impl rand::Rng,
) -> Result<Vec<GrainState>, CellError> {
    let mut sites = lattice_sites(p);
    if sites.len() < p.n {
        return Err(CellError::InitialState(format!(
            "{} grains do not fit: the lattice has {} sites",
            p.n,
            sites.len()
        )));
    }
    // Partial Fisher–Yates: the first n sites are a uniform random subset.
    for k in 0..p.n {
        let j = rng.random_range(k..sites.len());
        sites.swap(k, j);
    }
    let vn = Normal::new(0.0, p.initial_speed).map_err(|e| CellError::Config(e.to_string()))?;
    let wn = Normal::new(0.0, p.initial_spin).map_err(|e| CellError::Config(e.to_string()))?;
    let gap = p.lz - 1.0;
    Ok(sites[..p.n]
        .iter()
        .map(|s| {
            let z = zw + 0.5 + gap * (0.01 + 0.98 * rng.random::<f64>());
            GrainState {
                r: [s[0], s[1], z],
                v: [vn.sample(rng), vn.sample(rng), vn.sample(rng)],
                w: [wn.sample(rng), wn.sample(rng), wn.sample(rng)],
            }
        })
        .collect())
}

/// A homogeneous state in which every grain within horizontal distance `radius` of a random
/// centre is put in the fixed point: centre height `zw + 0.5 + h_fp` (σ), vertical velocity
/// `vz_fp` (√(gσ)), no horizontal velocity, no spin. Returns the states and the number of grains in the nucleus.
pub fn with_nucleus(
    p: &Parameters,
    zw: f64,
    radius: f64,
    h_fp: f64,
    vz_fp: f64,
    rng: &mut impl rand::Rng,
) -> Result<(Vec<GrainState>, usize), CellError> {
    let mut states = homogeneous(p, zw, rng)?;
    let (cx, cy) = (rng.random::<f64>() * p.lx, rng.random::<f64>() * p.ly);
    let mut inside = 0;
    for s in &mut states {
        let (mut dx, mut dy) = (s.r[0] - cx, s.r[1] - cy);
        if p.boundary == Boundary::Periodic {
            dx -= p.lx * (dx / p.lx).round();
            dy -= p.ly * (dy / p.ly).round();
        }
        if dx * dx + dy * dy < radius * radius {
            s.r[2] = zw + 0.5 + h_fp;
            s.v = [0.0, 0.0, vz_fp];
            s.w = [0.0; 3];
            inside += 1;
        }
    }
    Ok((states, inside))
}
