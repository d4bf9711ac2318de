//! `cellsim`: the paper's simulation protocols from the command line.
//!
//! MD commands live in `md.rs`; shared flags in `common.rs`; the plant in `plant.rs`.

mod common;
mod md;
mod plant;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Simulations of the vibrated quasi-2D granular cell.
#[derive(Parser)]
#[command(name = "cellsim", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// One grain: find the periodic in-phase bouncing (the fixed point).
    FixedPoint(md::FixedPointArgs),
    /// Independent runs from homogeneous random states until absorbing or t-max.
    Homogeneous(md::HomogeneousArgs),
    /// Seeded-nucleus protocol: λ(R) and the tanh fit of R_c and Δ.
    Nucleus(md::NucleusArgs),
    /// Benchmark: paper-md at N = 5160 and the experiment cell.
    Bench(md::BenchArgs),
    /// The whole simulated rig (generator, amplifier, shaker, cell, sensors) in open loop.
    Plant(plant::PlantArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::FixedPoint(a) => md::fixed_point(a),
        Command::Homogeneous(a) => md::homogeneous(a),
        Command::Nucleus(a) => md::nucleus(a),
        Command::Bench(a) => md::bench(a),
        Command::Plant(a) => plant::plant(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cellsim: {e:#}");
            ExitCode::FAILURE
        }
    }
}
