//! The lone grain's attractors, checked against the bouncing-ball law and against the cell
//! itself; friction on resting grains; the amplitude conventions of the bi-parabolic drive.

use sim_plant::cell::protocols::{self, AttractorMap, Plate, Search};
use sim_plant::cell::{AmplitudeConvention, Cell, DriveKind, GrainState, Parameters};

fn search(starts: usize) -> Search {
    Search {
        starts,
        ..Search::default()
    }
}

/// A sinusoidal drive at the paper's ω with a gap so wide that a slow bounce never reaches
/// the lid.
fn open_gap(gamma: f64) -> Parameters {
    let omega = 8.56;
    Parameters {
        n: 1,
        lx: 8.0,
        ly: 8.0,
        lz: 1.99,
        drive: DriveKind::Sinusoid,
        amplitude: gamma / (omega * omega),
        omega,
        ..Parameters::paper_md()
    }
}

fn basins_add_up(m: &AttractorMap) {
    let found: usize = m.attractors.iter().map(|a| a.starts).sum();
    assert_eq!(found + m.unconverged, m.random_starts, "{m:?}");
    let total: f64 = m.attractors.iter().map(|a| a.basin).sum::<f64>()
        + m.unconverged as f64 / m.random_starts as f64;
    assert!((total - 1.0).abs() < 1e-12, "{m:?}");
    // The start at rest is reported apart, never in a basin.
    assert_eq!(
        m.rest_converged,
        m.attractors.iter().any(|a| a.from_rest),
        "{m:?}"
    );
}

#[test]
fn in_phase_bounce_hits_at_the_speed_restitution_allows() {
    // One bounce a period: the grain flies exactly T, so gravity changes its velocity by gT,
    // and restitution ties the relative speeds before and after: |v_in − u| = gT/(1 + α_n),
    // whatever the drive's phase of impact.
    let p = open_gap(0.7);
    let m = protocols::attractors(&p, &search(16)).expect("search");
    basins_add_up(&m);
    let at = m.in_phase().expect("an in-phase orbit at Γ = 0.7");
    assert_eq!(at.orbit.lid_impacts(), 0, "{at:?}");
    let want = p.period() / (1.0 + p.wall.alpha_n);
    let got = at.orbit.impacts[0].speed;
    assert!((got - want).abs() < 1e-6, "impact speed {got}, want {want}");
    // Other attractors coexist (period doubling, a grain at rest): several were found.
    assert!(m.attractors.len() >= 2, "{m:?}");
}

#[test]
fn the_orbit_found_repeats_in_a_fresh_cell() {
    // The experiment cell at Γ = 2.5: its in-phase orbit bounces off the lid and the
    // bottom once a period. Put a grain there in a new cell and let the MD decide.
    let mut p = Parameters::experiment();
    p.amplitude *= 2.5 / p.gamma();
    let m = protocols::attractors(&p, &search(8)).expect("search");
    basins_add_up(&m);
    let at = m.in_phase().expect("in-phase orbit at Γ = 2.5");
    let o = &at.orbit;
    assert_eq!((o.bottom_impacts(), o.lid_impacts()), (1, 1), "{o:?}");
    let lone = Parameters {
        n: 1,
        lx: 8.0,
        ly: 8.0,
        boundary: sim_plant::cell::Boundary::Periodic,
        ..p.clone()
    };
    let s = GrainState {
        r: [4.0, 4.0, 0.5 + o.height],
        v: [0.0, 0.0, o.vz],
        w: [0.0; 3],
    };
    let mut cell = Cell::from_states(lone.clone(), &[s], 0.0, 0).expect("cell");
    cell.log_impacts(true);
    cell.advance_to(10.0 * lone.period()).expect("run");
    let st = cell.snapshot()[0];
    let h = st.r[2] - cell.plate_position() - 0.5;
    assert!((h - o.height).abs() < 1e-6, "height {h} vs {}", o.height);
    assert!((st.v[2] - o.vz).abs() < 1e-6, "v_z {} vs {}", st.v[2], o.vz);
    // Ten periods, ten impacts on each plate, at the orbit's speeds.
    let lid: Vec<_> = cell.impacts().iter().filter(|i| i.lid).collect();
    let bottom: Vec<_> = cell.impacts().iter().filter(|i| !i.lid).collect();
    assert_eq!((lid.len(), bottom.len()), (10, 10));
    for (imp, plate) in [(lid[9], Plate::Lid), (bottom[9], Plate::Bottom)] {
        let want = o.impacts.iter().find(|i| i.plate == plate).expect("impact");
        assert!((imp.speed - want.speed).abs() < 1e-6, "{imp:?} vs {want:?}");
    }
}

#[test]
fn in_phase_orbit_below_its_random_basin_is_found_by_continuation() {
    // The experiment cell at Γ = 2.2: random starts do not settle on the in-phase orbit
    // within the budget, but it exists: started from the orbit at Γ = 2.4, the grain stays.
    let base = Parameters::experiment();
    let at = |g: f64| {
        let mut p = base.clone();
        p.amplitude *= g / p.gamma();
        p
    };
    let high = protocols::attractors(&at(2.4), &search(4)).expect("search");
    let o = &high.in_phase().expect("in-phase orbit at 2.4").orbit;
    let low = protocols::attractors(
        &at(2.2),
        &Search {
            near: Some((o.height, o.vz)),
            ..search(2)
        },
    )
    .expect("search");
    let found = low
        .in_phase()
        .expect("in-phase orbit at 2.2 by continuation");
    assert!(
        found.from_near && low.near_converged == Some(true),
        "{low:?}"
    );
    assert_eq!(found.orbit.lid_impacts(), 1, "{found:?}");
    // Lower Γ, slower plate: the impacts are slower.
    let speed = |o: &protocols::Orbit, plate| {
        o.impacts
            .iter()
            .find(|i| i.plate == plate)
            .map(|i| i.speed)
            .expect("impact")
    };
    assert!(speed(&found.orbit, Plate::Bottom) < speed(o, Plate::Bottom));
}

/// A grain set down on a plate that never lets go (Γ = 0.1), moving with it vertically
/// and sliding at 0.2 √(gσ).
fn resting(friction: bool) -> Cell {
    let p = Parameters {
        resting_friction: friction,
        ..open_gap(0.1)
    };
    let s = GrainState {
        r: [4.0, 4.0, 0.5],
        v: [0.2, 0.0, p.amplitude * p.omega],
        w: [0.0; 3],
    };
    let mut cell = Cell::from_states(p.clone(), &[s], 0.0, 0).expect("cell");
    cell.advance_to(20.0 * p.period()).expect("run");
    cell
}

#[test]
fn resting_friction_turns_sliding_into_rolling() {
    // A solid sphere whose slip is stopped by friction rolls at 5/7 of its sliding speed,
    // with spin ω_y = 2v_x/σ (its contact point at rest).
    let st = resting(true).snapshot()[0];
    assert!((st.v[0] - 0.2 * 5.0 / 7.0).abs() < 1e-12, "{st:?}");
    let slip = st.v[0] - 0.5 * st.w[1];
    assert!(slip.abs() < 1e-12, "slip {slip}: {st:?}");
    // Without it the collapse limit leaves the slip.
    let st = resting(false).snapshot()[0];
    assert!((st.v[0] - 0.2).abs() < 1e-9, "{st:?}");
}

#[test]
fn amplitude_conventions_move_the_plate_as_named() {
    let peak_displacement = |c: AmplitudeConvention| {
        let p = Parameters {
            n: 1,
            lx: 8.0,
            ly: 8.0,
            amplitude_convention: c,
            ..Parameters::paper_md()
        };
        let s = GrainState {
            r: [4.0, 4.0, 0.9],
            v: [0.0; 3],
            w: [0.0; 3],
        };
        let mut cell = Cell::from_states(p.clone(), &[s], 0.0, 0).expect("cell");
        let mut peak: f64 = 0.0;
        for k in 1..=400 {
            cell.advance_to(k as f64 * p.period() / 400.0).expect("run");
            peak = peak.max(cell.plate_position().abs());
        }
        (peak, p)
    };
    let a = 0.064;
    let (d, p) = peak_displacement(AmplitudeConvention::Displacement);
    assert!((d - a).abs() < 1e-6, "{d}");
    let (d, p_acc) = peak_displacement(AmplitudeConvention::PeakAcceleration);
    let pi = std::f64::consts::PI;
    assert!((d - a * pi * pi / 8.0).abs() < 1e-6, "{d}");
    // Same peak acceleration as the sine of amplitude A: Γ = Aω².
    assert!((p_acc.gamma() - a * p.omega * p.omega).abs() < 1e-9);
    let (d, _) = peak_displacement(AmplitudeConvention::PeakVelocity);
    assert!((d - a * pi / 4.0).abs() < 1e-6, "{d}");
}
