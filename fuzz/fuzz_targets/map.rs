//! Fuzzes `map.json` (FORMATS.md §4): `retroloc_proto::parse_map` on UTF-8
//! text, i.e. the JSON reader, every validation rule (identifiers, marker
//! types, unit quaternions, simple polygons) and the compilation to a
//! `BuildingMap`. The server runs it on every map push, the client on
//! `--map` files. Errors are fine; panics, aborts, timeouts and OOM are bugs.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = retroloc_proto::parse_map(text);
    }
});
