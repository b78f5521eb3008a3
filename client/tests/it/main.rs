//! Integration tests of the wearable against real I/O: its binary's
//! command line, and the serial-port LED driver.

// All of this crate is test code; clippy's `allow-unwrap-in-tests` only
// covers `#[test]` functions, not their helpers.
#![allow(clippy::unwrap_used)]

mod cli;
#[cfg(target_os = "linux")]
mod hw_serial;
