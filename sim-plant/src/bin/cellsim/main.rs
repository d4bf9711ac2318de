//! `cellsim`: the paper's simulation protocols from the command line.
//!
//! The plant command lives in `plant.rs`.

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
    /// The whole simulated rig (generator, amplifier, shaker, cell, sensors) in open loop.
    Plant(plant::PlantArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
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
