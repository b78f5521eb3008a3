//! Integration tests of the wearable library against real I/O.

// All of this crate is test code; clippy's `allow-unwrap-in-tests` only
// covers `#[test]` functions, not their helpers.
#![allow(clippy::unwrap_used)]

#[cfg(target_os = "linux")]
mod hw_serial;
