//! Fuzzes the frame input path of the detector: arbitrary sizes, strides and
//! bytes for both frames, with and without a camera model. It must answer
//! (Ok or a clear Err), never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retroloc_core::CameraModel;
use retroloc_core::detect::{Detector, DetectorConfig, GrayFrame};

fuzz_target!(|data: &[u8]| {
    if data.len() < 4 {
        return;
    }
    let w = 1 + usize::from(data[0]) % 96;
    let h = 1 + usize::from(data[1]) % 72;
    let stride = w + usize::from(data[2] % 4);
    let with_camera = data[3] & 1 == 1;
    let body = &data[4..];
    let half = body.len() / 2;
    let (a, b) = body.split_at(half);
    let (Ok(on), Ok(off)) = (
        GrayFrame::new(a, w, h, stride),
        GrayFrame::new(b, w, h, stride),
    ) else {
        return;
    };
    let mut d = Detector::new(DetectorConfig {
        debug: true,
        ..DetectorConfig::default()
    });
    if with_camera {
        // A camera of another size must give an error, not a panic.
        d.set_camera(Some(&CameraModel::reference()));
    }
    let _ = d.detect(&on, &off);
});
