//! End-to-end tests across crates, one binary.

mod detect_sim;
mod golden;
mod locate;
