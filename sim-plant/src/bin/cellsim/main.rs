//! `cellsim`: the paper's simulation protocols from the command line.

fn main() {}
