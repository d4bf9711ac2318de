//! `cellsim`: the paper's simulation protocols from the command line.

mod gl;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(about = "The paper's simulation protocols")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The continuous Ginzburg–Landau model (Sec. V).
    Gl(gl::GlArgs),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Gl(args) => gl::main(args),
    }
}
