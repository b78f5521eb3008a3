//! Fuzzes the text messages of a wearable session (docs/PROTOCOL.md,
//! "Wearable session"): `ClientMessage::parse` on UTF-8 text, then what the
//! session does next with a parsed message: the hello's camera through
//! `CameraFile::to_model`, the detections through
//! `retroloc_proto::detections::to_detections` (which the server's
//! `engine::to_detections` wraps). Errors are fine; panics, aborts,
//! timeouts and OOM are bugs.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retroloc_proto::detections::to_detections;
use retroloc_proto::wire::ClientMessage;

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
