//! Fuzzes the text messages of a wearable session (docs/PROTOCOL.md,
//! "Wearable session"): `ClientMessage::parse` on UTF-8 text, then what the
//! session does next with a parsed message: the hello's camera through
//! `CameraFile::to_model`, the detections through `engine::to_detections`.
//! Errors are fine; panics, aborts, timeouts and OOM are bugs.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retroloc_proto::wire::ClientMessage;
use retroloc_server::engine::to_detections;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match ClientMessage::parse(text) {
        Ok(ClientMessage::Hello(h)) => {
            if let Some(c) = h.camera {
                let _ = c.to_model();
            }
        }
        Ok(ClientMessage::Detections(d)) => {
            let _ = to_detections(&d.detections);
        }
        Err(_) => {}
    }
});
