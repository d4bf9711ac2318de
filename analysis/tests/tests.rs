//! The analysis crate's integration tests, one binary: synthetic signals with known answers.

mod suite;
