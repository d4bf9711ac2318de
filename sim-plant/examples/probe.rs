use sim_plant::cell::*;
fn main() {
    let which = std::env::args().nth(1).unwrap_or("paper-md".into());
    let mut p = Parameters::load(&which).unwrap();
    p.n = 1;
    p.lx = 8.0;
    p.ly = 8.0;
    p.boundary = Boundary::Periodic;
    let s = GrainState {
        r: [4.0, 4.0, 0.9],
        v: [0.1, 0.05, 0.0],
        w: [0.3, -0.2, 0.1],
    };
    let mut c = Cell::from_states(p.clone(), &[s], 0.0, 0).unwrap();
    c.log_impacts(true);
    let t = p.period();
    for k in 1..=3000 {
        if let Err(e) = c.advance_to(k as f64 * t) {
            println!("{e}");
            let st = c.snapshot()[0];
            println!("{:?} zw {} {:?}", st, c.plate_position(), c.counters());
            break;
        }
        let st = c.snapshot()[0];
        if k % 100 == 0 || k > 2990 {
            println!(
                "{k} h {:.6} vz {:.6} vh {:.2e} ev {:?}",
                st.r[2] - c.plate_position() - 0.5,
                st.v[2],
                st.v[0].hypot(st.v[1]),
                c.counters().plate_collisions
            );
        }
    }
}
