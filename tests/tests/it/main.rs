//! End-to-end tests across crates, one binary.

mod detect_sim;
mod e2e;
mod golden;
mod locate;
mod schemas;
mod web_map;
