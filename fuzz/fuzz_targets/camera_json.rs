//! Fuzzes the camera readers of outside text: `CameraFile::parse`
//! (`camera.json`, FORMATS.md §3, with its validation into a `CameraModel`)
//! and `parse_any_camera` (the same, or OpenCV's calibration output when the
//! text names `camera_matrix`), as the server runs them on
//! `PUT .../camera` and multipart `camera` fields. Errors are fine; panics,
//! aborts, timeouts and OOM are bugs.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retroloc_proto::camera::{CameraFile, parse_any_camera};

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = CameraFile::parse(text);
        let _ = parse_any_camera(text);
    }
});
