//! Exact checkpoint/restart of MD runs: a run saved, dropped and restored any number of
//! times, at any period, ends in the same state bit for bit as the run never stopped (the
//! paper's homogeneous and nucleus protocols, and cells on the other drives); the resumable
//! run gives what the plain loop gave; truncated or corrupted checkpoints are errors, not
//! panics.

use std::time::Instant;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_plant::cell::protocols::{self, AbsorbingRun, FixedPoint, RunOutcome};
use sim_plant::cell::{init, Cell, CellError, DriveKind, Parameters};
use sim_plant::wall::WallPiece;

/// Paper-md in a small periodic box: N = 300 in 25σ × 25σ (area fraction 0.48, as N = 4800
/// in the paper's box) falls to the absorbing state in 100–200 periods, 0.1–0.2 s.
fn small(n: usize, l: f64) -> Parameters {
    Parameters {
        n,
        lx: l,
        ly: l,
        ..Parameters::paper_md()
    }
}

/// Every bit of a cell's observable state: time, plate, each grain's r, v, w, then the
/// counters.
fn cell_bits(c: &Cell) -> Vec<u64> {
    let mut b = vec![
        c.time().to_bits(),
        c.plate_position().to_bits(),
        c.plate_velocity().to_bits(),
        c.queue_len() as u64,
    ];
    for s in c.snapshot() {
        b.extend(s.r.iter().chain(&s.v).chain(&s.w).map(|x| x.to_bits()));
    }
    let k = c.counters();
    b.extend([
        k.events,
        k.stale,
        k.pair_collisions,
        k.tc_collisions,
        k.plate_collisions,
        k.wall_collisions,
        k.crossings,
        k.rechecks,
        k.sticks,
        k.releases,
    ]);
    b
}

/// An outcome with every f64 as its bits.
type OutcomeBits = (u64, Option<u64>, u64, usize, u64, u64, Vec<(u64, u64)>);

fn outcome_bits(o: &RunOutcome) -> OutcomeBits {
    (
        o.seed,
        o.tau.map(f64::to_bits),
        o.t_end.to_bits(),
        o.nucleus_grains,
        o.events,
        o.collisions,
        o.trace
            .iter()
            .map(|&(t, k)| (t.to_bits(), k.to_bits()))
            .collect(),
    )
}

/// Equal bit vectors, or a panic naming the first difference.
fn assert_same_bits(what: &str, a: &[u64], b: &[u64]) {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    if let Some(i) = (0..a.len()).find(|&i| a[i] != b[i]) {
        panic!(
            "{what}: word {i} of {} differs: {:e} ({:#x}) vs {:e} ({:#x})",
            a.len(),
            f64::from_bits(a[i]),
            a[i],
            f64::from_bits(b[i]),
            b[i]
        );
    }
}

/// Save, drop and restore; the restored run must save to the same bytes.
fn reload(run: AbsorbingRun) -> AbsorbingRun {
    let bytes = run.to_bytes();
    drop(run);
    let back = AbsorbingRun::from_bytes(&bytes).expect("restore the run");
    assert!(back.to_bytes() == bytes, "a restored run saves differently");
    back
}

/// Step `run` to its end, reloading it right away and after each period count in `stops`.
fn interrupted(run: AbsorbingRun, stops: &[u64]) -> AbsorbingRun {
    let mut run = reload(run);
    while !run.is_finished() {
        run.step().expect("step");
        if stops.contains(&run.periods_done()) {
            run = reload(run);
        }
    }
    run
}

fn uninterrupted(mut run: AbsorbingRun) -> AbsorbingRun {
    while !run.is_finished() {
        run.step().expect("step");
    }
    run
}

/// The protocol loop as it was before runs became resumable (the reference the wrappers
/// must still reproduce).
fn plain_loop(
    mut cell: Cell,
    seed: u64,
    t_max: f64,
    keep_trace: bool,
    nucleus_grains: usize,
) -> RunOutcome {
    let period = cell.params().period();
    let mut trace = Vec::new();
    let mut tau = None;
    let mut k = 0u64;
    while (k as f64) < t_max {
        k += 1;
        cell.advance_to(k as f64 * period).expect("advance");
        let kn = cell.normalised_kinetic_energy();
        if keep_trace {
            trace.push((k as f64, kn));
        }
        if kn < cell.params().absorbing_threshold {
            tau = Some(k as f64);
            break;
        }
    }
    let c = *cell.counters();
    RunOutcome {
        seed,
        tau,
        t_end: cell.time() / period,
        nucleus_grains,
        in_phase_grains: None,
        undecided: None,
        events: c.events,
        collisions: c.collisions(),
        trace,
    }
}

/// Run `make()` uninterrupted and interrupted at `stops`; both must end in the same bits.
fn check_resumes(make: impl Fn() -> AbsorbingRun, stops: &[u64]) -> RunOutcome {
    let t0 = Instant::now();
    let a = uninterrupted(make());
    let t1 = Instant::now();
    let b = interrupted(make(), stops);
    let t2 = Instant::now();
    assert_same_bits("final cell", &cell_bits(a.cell()), &cell_bits(b.cell()));
    assert_eq!(outcome_bits(&a.outcome()), outcome_bits(&b.outcome()));
    assert_eq!(a.periods_done(), b.periods_done());
    let out = b.outcome();
    eprintln!(
        "{} periods, τ = {:?}: {:.0?} straight, {:.0?} with {} restarts",
        b.periods_done(),
        out.tau,
        t1 - t0,
        t2 - t1,
        stops.iter().filter(|&&s| s <= b.periods_done()).count() + 1
    );
    out
}

#[test]
fn homogeneous_run_restarted_many_times_ends_bit_identical() {
    let p = small(300, 25.0);
    let (seed, t_max) = (2, 1000.0);
    let out = check_resumes(
        || AbsorbingRun::homogeneous(&p, seed, t_max, true).expect("run"),
        &[1, 2, 17, 64, 100, 124],
    );
    let tau = out
        .tau
        .expect("this realization reaches the absorbing state");
    assert_eq!(out.trace.len() as f64, tau);
    // The wrapper gives the same outcome, bit for bit, as the plain loop did.
    let wrapped = protocols::homogeneous_run(&p, seed, t_max, true, &|| {}).expect("run");
    let plain = plain_loop(
        Cell::new(p.clone(), seed).expect("cell"),
        seed,
        t_max,
        true,
        0,
    );
    assert_eq!(outcome_bits(&wrapped), outcome_bits(&plain));
    assert_eq!(outcome_bits(&wrapped), outcome_bits(&out));
}

fn fixed_point(p: &Parameters) -> FixedPoint {
    protocols::fixed_point(p, 5000, 1e-10).expect("fixed point")
}

#[test]
fn nucleus_run_restarted_many_times_ends_bit_identical() {
    // Absorbed: a nucleus of radius 6σ in the small paper-md box, τ ≈ 110 T.
    let p = small(300, 25.0);
    let fp = fixed_point(&p);
    let (seed, radius, t_nucl) = (2, 6.0, 400.0);
    let make = || AbsorbingRun::nucleus(&p, &fp, seed, radius, t_nucl, true).expect("run");
    let out = check_resumes(make, &[1, 3, 30, 77, 109]);
    assert!(out.tau.is_some() && out.nucleus_grains > 40, "{out:?}");
    let wrapped = protocols::nucleus_run(&p, &fp, seed, radius, t_nucl, true, &|| {}).expect("run");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (states, inside) =
        init::with_nucleus(&p, 0.0, radius, fp.height, fp.vz, &mut rng).expect("states");
    let cell =
        Cell::from_states(p.clone(), &states, 0.0, seed ^ 0x9e37_79b9_7f4a_7c15).expect("cell");
    let plain = plain_loop(cell, seed, t_nucl, true, inside);
    assert_eq!(outcome_bits(&wrapped), outcome_bits(&plain));
    assert_eq!(outcome_bits(&wrapped), outcome_bits(&out));
    // Absorbed: every grain in phase, and decided.
    assert_eq!(out.in_phase_grains, Some(300), "{out:?}");
    assert_eq!(out.undecided, Some(false));

    // Stopped by the time limit: a denser box that stays fluid, reloaded also once done.
    let p = small(500, 30.0);
    let fp = fixed_point(&p);
    let make = || AbsorbingRun::nucleus(&p, &fp, 1, 10.0, 40.0, false).expect("run");
    let out = check_resumes(make, &[5, 39, 40]);
    assert_eq!((out.tau, out.t_end.round()), (None, 40.0), "{out:?}");
    assert!(
        out.in_phase_grains.is_some() && out.undecided.is_some(),
        "{out:?}"
    );
}

/// Save, drop and restore a cell.
fn reload_cell(cell: Cell) -> Cell {
    let bytes = cell.to_bytes();
    drop(cell);
    let back = Cell::from_bytes(&bytes).expect("restore the cell");
    assert!(
        back.to_bytes() == bytes,
        "a restored cell saves differently"
    );
    back
}

/// The sinusoid with side walls (the experimental cell) and imperfect plates, whose
/// roughness kicks draw on the cell's random stream; and a cell driven piece by piece.
#[test]
fn cells_on_other_drives_resume_bit_identical() {
    let p = Parameters {
        roughness_kick: 0.05,
        plate_tilt: 0.01,
        ..Parameters::experiment()
    };
    let period = p.period();
    let run = |stops: &[u64]| {
        let mut cell = Cell::new(p.clone(), 11).expect("cell");
        for k in 1..=40u64 {
            cell.advance_to(k as f64 * period).expect("advance");
            if stops.contains(&k) {
                cell = reload_cell(cell);
            }
        }
        cell
    };
    let (a, b) = (run(&[]), run(&[1, 7, 8, 23, 39]));
    assert!(a.counters().plate_collisions > 0 && a.counters().wall_collisions > 0);
    assert_same_bits("sinusoid cell", &cell_bits(&a), &cell_bits(&b));

    // External pieces: a sampled sinusoid, as the plant hands them over.
    let q = Parameters {
        drive: DriveKind::External,
        ..small(200, 20.0)
    };
    let (amp, w, h) = (q.amplitude, q.omega, q.period() / 29.0);
    let piece = |k: u32| {
        let t = k as f64 * h;
        WallPiece {
            duration: h,
            z0: amp * (w * t).sin(),
            v0: amp * w * (w * t).cos(),
            a: -amp * w * w * (w * t).sin(),
        }
    };
    let drive = |stops: &[u32]| {
        let mut cell = Cell::new_external(q.clone(), 5, 0.0, amp * w).expect("cell");
        let mut impulses = Vec::new();
        let mut z = 0.0;
        let mut v = amp * w;
        for k in 0..600u32 {
            // Continue the plate exactly where the last piece left it.
            let mut pc = piece(k);
            pc.z0 = z;
            pc.v0 = v;
            let im = cell.advance_piece(&pc).expect("piece");
            impulses.extend([im.bottom.to_bits(), im.lid.to_bits()]);
            z = pc.position(pc.duration);
            v = pc.velocity(pc.duration);
            if stops.contains(&k) {
                cell = reload_cell(cell);
            }
        }
        (cell, impulses)
    };
    let ((a, ia), (b, ib)) = (drive(&[]), drive(&[0, 1, 28, 29, 300, 541]));
    assert_same_bits("external cell", &cell_bits(&a), &cell_bits(&b));
    assert_same_bits("plate impulses", &ia, &ib);
}

fn reseal(bytes: &mut [u8]) {
    let n = bytes.len() - 4;
    let crc = crc32fast::hash(&bytes[..n]);
    bytes[n..].copy_from_slice(&crc.to_le_bytes());
}

fn is_checkpoint_error<T>(r: &Result<T, CellError>) -> bool {
    matches!(r, Err(CellError::Checkpoint(_)))
}

#[test]
fn truncated_or_corrupted_checkpoints_are_errors_not_panics() {
    let p = small(300, 25.0);
    let mut run = AbsorbingRun::homogeneous(&p, 3, 1000.0, true).expect("run");
    for _ in 0..20 {
        run.step().expect("step");
    }
    let good = run.to_bytes();
    assert!(AbsorbingRun::from_bytes(&good).is_ok());
    let cell_bytes = run.cell().to_bytes();

    // Truncated anywhere: the checksum (or the frame) catches it.
    let mut cut: Vec<usize> = (0..good.len()).step_by(good.len() / 200 + 1).collect();
    cut.extend([1, 11, 12, 15, 16, 17, good.len() - 4, good.len() - 1]);
    for len in cut {
        let r = AbsorbingRun::from_bytes(&good[..len]);
        assert!(is_checkpoint_error(&r), "cut at {len}: {:?}", r.err());
    }
    // One byte changed anywhere.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..300 {
        let mut b = good.clone();
        let i = rng.random_range(0..b.len());
        b[i] ^= rng.random_range(1..=255u8);
        let r = AbsorbingRun::from_bytes(&b);
        assert!(is_checkpoint_error(&r), "byte {i}: {:?}", r.err());
    }
    // A cell is not a run, a run is not a cell, and nothing may follow the state.
    let r = AbsorbingRun::from_bytes(&cell_bytes);
    assert!(
        matches!(&r, Err(CellError::Checkpoint(m)) if m.contains("cell checkpoint")),
        "{:?}",
        r.err()
    );
    assert!(is_checkpoint_error(&Cell::from_bytes(&good)));
    let mut longer = good.clone();
    longer.insert(good.len() - 4, 0);
    reseal(&mut longer);
    let r = AbsorbingRun::from_bytes(&longer);
    assert!(
        matches!(&r, Err(CellError::Checkpoint(m)) if m.contains("trailing")),
        "{:?}",
        r.err()
    );

    // Past the checksum (bytes altered before it was computed): the decoder and the
    // consistency checks must still refuse or accept without panicking, and what they
    // accept must run.
    let (mut refused, mut accepted) = (0, 0);
    for trial in 0..400 {
        let mut b = good.clone();
        let hits = 1 + trial % 3;
        for _ in 0..hits {
            let i = rng.random_range(12..b.len() - 4);
            b[i] = rng.random();
        }
        reseal(&mut b);
        match AbsorbingRun::from_bytes(&b) {
            Err(e) => {
                assert!(matches!(e, CellError::Checkpoint(_)), "{e:?}");
                refused += 1;
            }
            Ok(mut r) => {
                accepted += 1;
                for _ in 0..2 {
                    if r.step().is_err() {
                        break;
                    }
                }
            }
        }
    }
    eprintln!("altered and resealed: {refused} refused, {accepted} accepted (and run)");
    assert!(refused > 200, "{refused} refused");
}

/// The size and speed of a paper-md checkpoint (N = 5000 in 100σ × 100σ), printed with
/// `--nocapture`; it must round-trip exactly.
#[test]
fn paper_md_checkpoint_size_and_speed() {
    let p = Parameters::paper_md();
    let mut cell = Cell::new(p.clone(), 1).expect("cell");
    cell.advance_to(5.0 * p.period()).expect("advance");
    let reps = 5;
    let t0 = Instant::now();
    let mut bytes = Vec::new();
    for _ in 0..reps {
        bytes = cell.to_bytes();
    }
    let t1 = Instant::now();
    let mut back = None;
    for _ in 0..reps {
        back = Some(Cell::from_bytes(&bytes).expect("restore"));
    }
    let t2 = Instant::now();
    let mut back = back.expect("restored");
    eprintln!(
        "paper-md N = {}: checkpoint {} bytes, save {:.2?}, restore (with checks) {:.2?}",
        cell.len(),
        bytes.len(),
        (t1 - t0) / reps,
        (t2 - t1) / reps
    );
    cell.advance_to(6.0 * p.period()).expect("advance");
    back.advance_to(6.0 * p.period()).expect("advance");
    assert_same_bits("paper-md cell", &cell_bits(&cell), &cell_bits(&back));
}
