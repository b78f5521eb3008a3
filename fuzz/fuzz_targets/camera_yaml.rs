//! Fuzzes OpenCV calibration files (`retroloc_proto::opencv`):
//! `parse_opencv_yaml` (the `%YAML:1.0` / `!!opencv-matrix` and ROS forms)
//! and `parse_opencv_calibration` (which picks the JSON reader for text
//! starting with `{`, else YAML). Errors are fine; panics, aborts, timeouts
//! and OOM are bugs (the readers promise time and memory linear in the
//! text).
#![no_main]

use libfuzzer_sys::fuzz_target;
use retroloc_proto::opencv::{parse_opencv_calibration, parse_opencv_yaml};

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = parse_opencv_yaml(text);
        let _ = parse_opencv_calibration(text);
    }
});
