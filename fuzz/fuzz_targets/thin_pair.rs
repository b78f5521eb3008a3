//! Fuzzes the thin frame pair as a server takes it from a wearable: the
//! thin section's decoding (`decode_thin`: its header, the Zstandard body,
//! the counts), and the detector's checks and reads of what decodes
//! (`Detector::detect_thin`, which places its spans: spans and runs in and out
//! of order and of the frame). The first byte chooses: even, the bytes are
//! a thin section; odd, they are read directly as candidates, runs and
//! spans (which a fuzzer reaches more easily than through Zstandard), as
//! both frames' pixels or as difference codes.
//! Frames are at most 96 x 72. Errors are fine; panics, aborts, timeouts
//! and OOM are bugs.
#![no_main]

use libfuzzer_sys::fuzz_target;
use retroloc_core::detect::{
    Detector, DetectorConfig, DiffQuantizer, Run, ThinCandidate, ThinFrames, ThinPair, ThinPixels,
    ThinSpan, ambient_blocks,
};
use retroloc_proto::wire::thin::decode_thin;

/// Reads little-endian u16s off the front, 0 once the bytes run out.
struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn u16(&mut self) -> u16 {
        let v = match self.0 {
            [a, b, ..] => u16::from_le_bytes([*a, *b]),
            [a] => u16::from(*a),
            [] => 0,
        };
        self.0 = self.0.get(2..).unwrap_or_default();
        v
    }
}

/// A thin pair read directly from the bytes.
fn direct(w: u16, h: u16, data: &[u8]) -> ThinPair {
    let mut b = Bytes(data);
    let flags = b.u16();
    let candidates = (0..b.u16() % 8)
        .map(|_| ThinCandidate {
            runs: (0..b.u16() % 64)
                .map(|_| Run {
                    y: b.u16() % 128,
                    x0: b.u16() % 128,
                    x1: b.u16() % 128,
                })
                .collect(),
            near_saturation: flags & 2 != 0,
        })
        .collect();
    let spans: Vec<ThinSpan> = (0..b.u16() % 256)
        .map(|_| ThinSpan {
            y: b.u16() % 128,
            x0: b.u16() % 128,
            len: b.u16() % 128,
        })
        .collect();
    let total: usize = spans.iter().map(|s| usize::from(s.len)).sum();
    let short = usize::from(flags & 4 != 0);
    let pixel = |k: usize| data.get(k % data.len().max(1)).copied().unwrap_or(0);
    ThinPair {
        width: w,
        height: h,
        half_resolution: flags & 1 != 0,
        saturated_px: u32::from(flags),
        candidates,
        spans,
        // Flag bit 3: the quantized difference, its step and floor from
        // the flags' high byte (steps under 13 are refused); bit 1 with
        // it, ambient levels from the data, 0-8, one short when the step
        // is odd, one over the scale when the floor is 15 (the detector
        // refuses those).
        pixels: if flags & 8 != 0 {
            let blocks = ambient_blocks(usize::from(w), usize::from(h));
            let short_levels = usize::from((flags >> 8) & 1 == 1);
            let over = (flags >> 4) & 15 == 15;
            ThinPixels::Difference {
                quantizer: DiffQuantizer {
                    step: (flags >> 8) as u8,
                    floor: (flags >> 4) as u8 & 15,
                },
                codes: (0..total.saturating_sub(short)).map(pixel).collect(),
                ambient: if flags & 2 != 0 {
                    (0..blocks.saturating_sub(short_levels))
                        .map(|k| if over && k == 0 { 9 } else { pixel(k + 3) % 9 })
                        .collect()
                } else {
                    Vec::new()
                },
            }
        } else {
            ThinPixels::Frames {
                on: (0..total.saturating_sub(short)).map(pixel).collect(),
                off: (0..total).map(|k| pixel(k + 7)).collect(),
            }
        },
    }
}

fuzz_target!(|data: &[u8]| {
    if data.len() < 3 {
        return;
    }
    let w = 1 + u16::from(data[1]) % 96;
    let h = 1 + u16::from(data[2]) % 72;
    let body = &data[3..];
    let thin = if data[0] % 2 == 0 {
        match decode_thin(u32::from(w), u32::from(h), body) {
            Ok(t) => t,
            Err(_) => return,
        }
    } else {
        direct(w, h, body)
    };
    let mut frames = ThinFrames::default();
    let mut d = Detector::new(DetectorConfig {
        debug: true,
        ..DetectorConfig::default()
    });
    let _ = d.detect_thin(&thin, &mut frames);
});
