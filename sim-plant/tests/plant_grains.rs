//! The plant with the MD cell: the plates the grains see are the shaker's, and the
//! synchronized (absorbing) state takes Γ down at constant amplifier power.

use drivers::TriggerOutput;
use sim_plant::plant::config::{LoadConfig, PlantConfig};
use sim_plant::plant::stages::stages;
use sim_plant::plant::{CellState, GroundTruth, Plant};

fn config() -> PlantConfig {
    PlantConfig::embedded_default().expect("embedded default parses")
}

#[test]
fn the_md_plates_follow_the_shaker_exactly() {
    let cfg = config();
    let mut plant = Plant::from_config(&cfg, 9).expect("plant");
    assert_eq!(plant.load().grains(), 400);
    plant
        .arm(&drivers::TriggerPattern {
            start_s: 0.05,
            pair_spacing_s: 0.004,
            period_s: 0.05,
            pairs: 10,
        })
        .expect("arm");
    let u = plant.units();
    for _ in 0..1500 {
        plant.step().expect("step");
        let (z, v) = plant.load().plate().expect("the MD tracks its plate");
        let s = plant.shaker_state();
        assert!(
            (z * u.sigma_m - s.x_m).abs() < 1e-12
                && (v * u.velocity_m_per_s() - s.v_m_per_s).abs() < 1e-10,
            "t = {} s: MD plate at {} m, {} m/s; shaker at {} m, {} m/s",
            plant.time_s(),
            z * u.sigma_m,
            v * u.velocity_m_per_s(),
            s.x_m,
            s.v_m_per_s
        );
    }
    // The grains' mean force on the table is their weight.
    let t = plant.latest_truth().expect("truth");
    let weight = 400.0 * cfg.cell.grain_mass_kg * cfg.cell.g_m_per_s2;
    let mut all = Vec::new();
    plant.drain_truth(&mut all);
    let mean_force =
        all[20..].iter().map(|t| t.grain_force_mean_n).sum::<f64>() / (all.len() - 20) as f64;
    assert!(
        (mean_force / -weight - 1.0).abs() < 0.05,
        "mean grain force {mean_force} N, weight {weight} N (last period {:?})",
        t
    );
}

#[test]
fn the_absorbing_state_lowers_gamma_at_constant_power() {
    // Perfect plates at the default drive: the fluid falls into the absorbing state within
    // seconds and stays there.
    let mut cfg = config();
    if let LoadConfig::Md { md } = &mut cfg.cell.load {
        md.plate_tilt = 0.0;
        md.roughness_kick = 0.0;
    }
    let mut plant = Plant::from_config(&cfg, 1).expect("plant");
    let mut records: Vec<GroundTruth> = Vec::new();
    // Up to 20 s; stop once 3 s of absorbing state have passed.
    let mut absorbing_run = 0;
    while plant.time_s() < 20.0 && absorbing_run < 210 {
        plant.advance_to(plant.time_s() + 0.25).expect("advance");
        plant.discard_buffered_samples();
        let from = records.len();
        plant.drain_truth(&mut records);
        for r in &records[from..] {
            absorbing_run = if r.state == CellState::Absorbing {
                absorbing_run + 1
            } else {
                0
            };
        }
    }
    let warm = 35;
    let s = stages(&records[warm..], cfg.truth.absorbing_below_kn, 35, 70);
    assert!(
        s.transitions_to_absorbing >= 1 && s.gamma_fluid.n > 50 && s.gamma_absorbing.n > 50,
        "no settled fluid → absorbing transition in {} s: {:?}",
        plant.time_s(),
        s.stages
    );
    let drop = 1.0 - s.gamma_absorbing.mean / s.gamma_fluid.mean;
    assert!(
        drop > 0.02,
        "Γ fluid {:?}, absorbing {:?}: drop {:.2} %",
        s.gamma_fluid,
        s.gamma_absorbing,
        100.0 * drop
    );
    // The power stayed put: the drop is not a change of drive.
    let power = |absorbing: bool| {
        let st: Vec<_> = s
            .stages
            .iter()
            .filter(|st| st.absorbing == absorbing)
            .collect();
        let last = st.last().expect("a stage");
        let sel = &records[warm + last.start + 70..warm + last.end];
        sel.iter().map(|r| r.electrical_power_w).sum::<f64>() / sel.len() as f64
    };
    let (pf, pa) = (power(false), power(true));
    assert!(
        (pa / pf - 1.0).abs() < 0.01,
        "electrical power {pf} W fluid, {pa} W absorbing"
    );
    // And the grains' reaction looks like extra moving mass in the absorbing state.
    assert!(
        s.grain_added_mass_absorbing_kg > s.grain_added_mass_fluid_kg + 0.04,
        "added mass fluid {} kg, absorbing {} kg",
        s.grain_added_mass_fluid_kg,
        s.grain_added_mass_absorbing_kg
    );
}
