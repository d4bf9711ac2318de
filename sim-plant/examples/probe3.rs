use sim_plant::cell::*;
fn main() {
    let mut p = Parameters::paper_md();
    p.n = 5160;
    let mut c = Cell::new(p.clone(), 1).unwrap();
    let mut prev = c.snapshot();
    for k in 1..=200000 {
        let t = k as f64 * 0.00002;
        if let Err(e) = c.advance_to(t) {
            println!("adv {e}");
            break;
        }
        if let Err(e) = c.check_invariants() {
            println!("{e}");
            if let CellError::Overlap { i, j, .. } = e {
                let s = c.snapshot();
                println!(
                    "now i {:?}\n now j {:?}\n prev i {:?}\n prev j {:?}",
                    s[i], s[j], prev[i], prev[j]
                );
            }
            if let CellError::OutOfCell { i, .. } = e {
                let s = c.snapshot();
                println!(
                    "now {:?}\nprev {:?} zw {} t {}",
                    s[i],
                    prev[i],
                    c.plate_position(),
                    c.time()
                );
            }
            println!("{:?}", c.counters());
            break;
        }
        prev = c.snapshot();
    }
}
