//! `cellsim`: the paper's simulation protocols from the command line.
//!
//! One file per command group: `gl.rs` (the continuous model), `plant.rs` (the simulated
//! rig in open loop), `serve.rs` (the rig behind virtual instruments).

mod gl;
mod plant;
mod serve;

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
    /// The continuous Ginzburg–Landau model (Sec. V).
    Gl(gl::GlArgs),
    /// The whole simulated rig (generator, amplifier, shaker, cell, sensors) in open loop.
    Plant(plant::PlantArgs),
    /// The simulated rig behind virtual instruments on pseudo-terminals, for HIL runs.
    Serve(serve::ServeArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Gl(a) => gl::main(a),
        Command::Plant(a) => plant::plant(a),
        Command::Serve(a) => serve::serve(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cellsim: {e:#}");
            ExitCode::FAILURE
        }
    }
}
