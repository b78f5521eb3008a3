//! retroloc-client: the wearable. A camera looking up at the ceiling
//! ([`hw`]: V4L2 capture behind the `v4l` feature), its IR LEDs switched in
//! step with the frames over a serial port ([`hw::serial`]), LED-on /
//! LED-off pairing and the LED timing's calibration ([`capture`]), and the
//! session with the server ([`stream`]: the wearable's own detector or
//! compressed frame pairs, newest wins, reconnect). [`app`] is the
//! `retroloc-wearable` binary's command line and main loop.
//!
//! It depends on `retroloc-core` and `retroloc-proto` for the detector and
//! the wire types, and on nothing of the server or the simulator: a
//! wearable is a small board on a helmet.

pub mod app;
pub mod capture;
pub mod hw;
pub mod stream;
