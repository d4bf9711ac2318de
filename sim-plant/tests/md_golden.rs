//! Golden trajectories: the same seed must give these exact bits, release after release,
//! until a change of physics says otherwise.
//!
//! What broke without it: speed-ups of the event loop (issue 18, item 3) are only
//! acceptable if they are numerical only, and a determinism test run twice with the new
//! code cannot tell a trajectory that changed at the rounding level from one that did
//! not. These hashes were taken from the code before those speed-ups and checked against
//! `cellsim plant --trace` and `cellsim homogeneous --trace` outputs of that build. A
//! change that moves them is a change of the model (update them in the same commit and
//! say why) or a bug.

mod common;

use sim_plant::cell::{Cell, Parameters};
use sim_plant::wall::WallPiece;

/// FNV-1a over 64-bit words.
fn fnv(words: impl IntoIterator<Item = u64>) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for w in words {
        for b in w.to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

/// Every grain's position, velocity and spin bits, then the event counters.
fn digest(c: &Cell) -> u64 {
    let k = c.counters();
    fnv(common::bits(c).into_iter().chain([
        k.events,
        k.stale,
        k.pair_collisions,
        k.plate_collisions,
        k.wall_collisions,
        k.crossings,
        k.sticks,
        k.releases,
    ]))
}

/// The experiment cell behind a plant-like drive: short parabolic pieces of a sinusoid
/// (29 per period, as the plant's coupling step gives) at the plant's Γ = 2.8 and plate
/// tilt, `pieces` of them.
fn external_run(pieces: usize) -> u64 {
    let mut p = Parameters::experiment();
    p.plate_tilt = 0.0015;
    let w = p.omega;
    let amp = 2.8 / (w * w);
    let h = std::f64::consts::TAU / w / 29.0;
    let mut cell = Cell::new_external(p, 1, 0.0, amp * w).expect("cell");
    let (mut z, mut v) = (0.0, amp * w);
    for k in 0..pieces {
        let t = k as f64 * h;
        let a = -amp * w * w * (w * t).sin();
        let piece = WallPiece {
            duration: h,
            z0: z,
            v0: v,
            a,
        };
        cell.advance_piece(&piece).expect("piece");
        z = piece.position(h);
        v = piece.velocity(h);
    }
    digest(&cell)
}

#[test]
fn external_drive_trajectory_is_unchanged() {
    let d = external_run(12_000);
    assert_eq!(d, 0x6c85_f01e_db9f_3c1d, "{d:#x}");
}

#[test]
fn paper_md_trajectory_is_unchanged() {
    let p = Parameters {
        n: 1200,
        lx: 40.0,
        ly: 40.0,
        ..Parameters::paper_md()
    };
    let mut cell = Cell::new(p.clone(), 3).expect("cell");
    cell.advance_to(60.0 * p.period()).expect("run");
    let d = digest(&cell);
    assert_eq!(d, 0x538b_80fe_75fc_50a1, "{d:#x}");
}
