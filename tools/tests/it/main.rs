//! Integration tests of the `retroloc` binary: one test binary, one module
//! per subcommand, the SVG read back with roxmltree and measured.

// All of this crate is test code; clippy's `allow-unwrap-in-tests` only
// covers `#[test]` functions, not their helpers.
#![allow(clippy::unwrap_used)]

mod demo;
mod errors;
mod ids;
mod loadgen;
mod marker;
mod plan;
mod session;
mod sheet;
mod sim;
mod support;
mod survey;
mod thin;
