//! Integration tests of retroloc-sim, one binary: geometry of the rendered
//! image against the truth, determinism, truth rules, files.

// All of this crate is test code; clippy's `allow-unwrap-in-tests` only
// covers `#[test]` functions, not their helpers.
#![allow(clippy::unwrap_used)]

mod determinism;
mod files;
mod geometry;
mod support;
mod truth;
