//! Fuzzes the JSON request bodies of the HTTP API as the handlers read
//! them: `retroloc_proto::wire::http::parse_json` (serde_json with the
//! error path, which the server's `error::parse_json` answers with a
//! `400`) into each request type of `retroloc_proto::wire`:
//! `CreateBuilding` (`POST /v1/buildings`), `CreateToken` (`POST
//! .../tokens`) and `LocateRequest` (`POST .../locate`), then, for a
//! locate, its camera through `CameraFile::to_model` and its detections
//! through `retroloc_proto::detections::to_detections`, as the handler does.
//! Errors are fine; panics, aborts, timeouts and OOM are bugs.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retroloc_proto::detections::to_detections;
use retroloc_proto::wire::http::parse_json;
use retroloc_proto::wire::{CreateBuilding, CreateToken, LocateRequest};

fuzz_target!(|data: &[u8]| {
    let _ = parse_json::<CreateBuilding>("body", data);
    let _ = parse_json::<CreateToken>("body", data);
    if let Ok(req) = parse_json::<LocateRequest>("body", data) {
        if let Some(c) = &req.camera {
            let _ = c.to_model();
        }
        let _ = to_detections(&req.detections);
    }
});
