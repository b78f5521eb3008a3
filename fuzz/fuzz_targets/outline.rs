//! Fuzzes a floor's outline (FORMATS.md §4, `retroloc plan --outline`):
//! `retroloc_proto::outline::parse_outline` on UTF-8 text, i.e. the JSON
//! reader, the GeoJSON walk (collections, features, polygons, rings) and
//! the checks, then the outline's own geometry. Errors are fine; panics,
//! aborts, timeouts and OOM are bugs.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(outline) = retroloc_proto::outline::parse_outline(text) {
            let [x0, y0, x1, y1] = outline.extent();
            let _ = outline.contains((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        }
    }
});
