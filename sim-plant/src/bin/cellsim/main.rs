//! `cellsim`: the paper's simulation protocols from the command line.
//!
//! One file per command group: `md.rs` (the MD protocols, shared flags in `common.rs`),
//! `gl.rs` (the continuous model), `plant.rs` (the simulated rig in open loop), `serve.rs`
//! (the rig behind virtual instruments), `campaigns.rs` (sweeps of them through the campaign
//! engine, locally or on Slurm).

mod campaigns;
mod common;
mod gl;
mod md;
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
    /// One grain: find the periodic in-phase bouncing (the fixed point).
    FixedPoint(md::FixedPointArgs),
    /// Independent runs from homogeneous random states until absorbing or t-max.
    Homogeneous(md::HomogeneousArgs),
    /// Seeded-nucleus protocol: λ(R) and the tanh fit of R_c and Δ.
    Nucleus(md::NucleusArgs),
    /// Benchmark: paper-md at N = 5160 and the experiment cell.
    Bench(md::BenchArgs),
    /// The continuous Ginzburg–Landau model (Sec. V).
    Gl(gl::GlArgs),
    /// The whole simulated rig (generator, amplifier, shaker, cell, sensors) in open loop.
    Plant(plant::PlantArgs),
    /// The simulated rig behind virtual instruments on pseudo-terminals, for HIL runs.
    Serve(serve::ServeArgs),
    /// Sweeps of these protocols: plan, run (locally or as Slurm job arrays), status, collect.
    Campaign(campaign::cli::CampaignArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::FixedPoint(a) => md::fixed_point(a),
        Command::Homogeneous(a) => md::homogeneous(a),
        Command::Nucleus(a) => md::nucleus(a),
        Command::Bench(a) => md::bench(a),
        Command::Gl(a) => gl::main(a),
        Command::Plant(a) => plant::plant(a),
        Command::Serve(a) => serve::serve(a),
        Command::Campaign(a) => {
            return match campaign::cli::main(a, &campaigns::Cellsim) {
                Ok(code) => ExitCode::from(code),
                Err(e) => {
                    eprintln!("cellsim campaign: {e}");
                    ExitCode::FAILURE
                }
            };
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cellsim: {e:#}");
            ExitCode::FAILURE
        }
    }
}
