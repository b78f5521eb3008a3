//! Fuzzes every parser of outside input: frames (PNG/PGM), camera files
//! (camera.json and OpenCV YAML/JSON) and building maps. Errors are fine;
//! panics are not.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = retroloc_client::pairs::decode_frame(data);
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = retroloc_proto::camera::parse_any_camera(text);
        let _ = retroloc_proto::parse_map(text);
    }
});
