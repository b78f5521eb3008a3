//! Fuzzes frame files (PNG or binary PGM, docs/FORMATS.md §5) through the
//! one frame decoder, `retroloc_proto::frame::decode_gray`, as both sides
//! call it: any size (frame folders) and an expected size of 64x48
//! (multipart `on`/`off` files and encoded pair messages). A PNG input
//! is decoded a second time with its chunk CRCs recomputed, so that
//! mutations of the header and pixel data reach the decoder instead of
//! stopping at the CRC check. Errors are fine; panics, aborts, timeouts and
//! OOM are bugs.
#![no_main]

use libfuzzer_sys::fuzz_target;

fn decode(data: &[u8]) {
    let _ = retroloc_proto::frame::decode_gray(data, None);
    let _ = retroloc_proto::frame::decode_gray(data, Some((64, 48)));
}

/// `data` with every PNG chunk's CRC recomputed, if it is a PNG whose CRCs
/// were not all right.
fn with_png_crcs(data: &[u8]) -> Option<Vec<u8>> {
    const SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";
    if !data.starts_with(SIGNATURE) {
        return None;
    }
    let mut out = data.to_vec();
    let mut at = SIGNATURE.len();
    while at + 12 <= out.len() {
        let len = u32::from_be_bytes([out[at], out[at + 1], out[at + 2], out[at + 3]]) as usize;
        let end = at + 8 + len; // end of type and body, start of the CRC
        if end + 4 > out.len() {
            break;
        }
        let crc = crc32fast::hash(&out[at + 4..end]);
        out[end..end + 4].copy_from_slice(&crc.to_be_bytes());
        at = end + 4;
    }
    (out != data).then_some(out)
}

fuzz_target!(|data: &[u8]| {
    decode(data);
    if let Some(fixed) = with_png_crcs(data) {
        decode(&fixed);
    }
});
