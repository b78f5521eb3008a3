//! Fuzzes the binary frame-pair message (`RLP1`, docs/PROTOCOL.md and
//! server/src/frames.rs), a binary WebSocket message or a `locate/pair`
//! body: `PairMessage::parse` (header and lengths), then `decode` (raw, the
//! PNG / PGM files checked against the declared size, or the thin section:
//! `thin_pair` fuzzes that one further). Decoding is
//! skipped for declared sizes above 2^20 pixels, so that the header alone
//! cannot make a run slow. Errors are fine; panics, aborts, timeouts and
//! OOM are bugs.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retroloc_proto::wire::PairMessage;

fuzz_target!(|data: &[u8]| {
    if let Ok(msg) = PairMessage::parse(data) {
        if u64::from(msg.width) * u64::from(msg.height) <= 1 << 20 {
            let _ = msg.decode();
        }
    }
});
