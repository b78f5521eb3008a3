//! The thin frame pair on the wire: encoding 2 of the frame-pair message,
//! a wearable's candidates and the pixels around them
//! ([`retroloc_core::detect::ThinPair`]), in a few tens of kilobytes
//! where the whole pair takes six hundred.
//!
//! After the message's 28-byte header (all integers little-endian):
//!
//! | offset | size | field |
//! |-------:|-----:|-------|
//! | 0 | 1 | flags: bit 0 set when the runs are in bins of 2 x 2 pixels (the segmentation ran at half resolution); bit 1 set when the pixels are the quantized difference, one code a pixel; bit 2 (with bit 1 only) when the body holds ambient levels; the other bits 0 |
//! | 1 | 1 | the difference's step, hundredths (13 to 255); 0 without bit 1 |
//! | 2 | 1 | the difference's floor, linear light; 0 without bit 1 |
//! | 3 | 1 | reserved, 0 |
//! | 4 | 4 | `saturated_px`, u32: saturated pixels of the LED-on frame |
//! | 8 | 4 | `body_len`, u32: the body's length once decompressed |
//! | 12 | … | the body as Zstandard frames back to back (one decompresses them as one): the encoder gives the candidates and spans one, and each pixel section its own |
//!
//! The body:
//!
//! | size | field |
//! |-----:|-------|
//! | 4 | candidate count `C`, u32 |
//! | per candidate | u8 flags (bit 0: saturation within a tile of it), u32 run count `R`, then `R` runs of u16 row, u16 first column, u16 last column, in row then column order |
//! | 4 | span count `S`, u32 |
//! | `6 S` | spans: u16 row, u16 first column, u16 length, in row then column order, apart from each other |
//! | `B` | with flag bit 2, the ambient level of each block of 16 x 16 pixels, in row order (`B = ceil(width / 16) ceil(height / 16)`), each at most 8 ([`retroloc_core::detect::ambient_of`]) |
//! | `P` | with flag bit 1, the codes of the spans' pixels ([`retroloc_core::detect::DiffQuantizer`]), one span after the other (`P` is the spans' total length), each the difference (mod 256) from the median edge predictor of its neighbours (docs/PROTOCOL.md gives it); without it, the LED-on pixels, each the difference (mod 256) from the byte before it in its span, the span's first byte as it is |
//! | `P` | without flag bit 1, the LED-off pixels, like the LED-on ones |
//!
//! Differences from a neighbour make the smooth ceiling a few values that
//! Zstandard's entropy coder packs; what remains is the sensor noise,
//! which no lossless code removes: the quantized difference keeps a
//! fraction of it, in one byte a pixel instead of two.

use retroloc_core::detect::{
    DiffQuantizer, MAX_AMBIENT_LEVEL, MAX_THIN_CANDIDATES, Run, ThinCandidate, ThinPair,
    ThinPixels, ThinSpan, ambient_blocks,
};

/// Bytes of the thin section's own header.
pub const THIN_HEADER_BYTES: usize = 12;

/// Zstandard level of the wearable's encoder: the fastest of the normal
/// levels, which packs both frames' bytes as tightly as the slower ones
/// (and the compact pair's codes within 5 % of level 6, at a fraction of
/// its time).
const ZSTD_LEVEL: i32 = 1;

/// A thin pair that does not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ThinError {
    /// Shorter than its own header.
    #[error("{0} bytes after the header, fewer than the {THIN_HEADER_BYTES} of the thin header")]
    Short(usize),
    /// Flag bits this version does not know, or ambient levels without
    /// the difference.
    #[error(
        "unknown flags {0:#04x} (bit 0: half resolution, bit 1: difference, bit 2: ambient levels, with bit 1 only)"
    )]
    Flags(u8),
    /// Ambient levels that do not fit the frame or the scale.
    #[error("ambient levels: {0}")]
    Ambient(String),
    /// A quantizer that cannot be, one given without the difference, or a
    /// reserved byte set.
    #[error("{0}")]
    Quantizer(String),
    /// A body longer than a pair of this size can need.
    #[error("body of {says} bytes is over the {max} a {width}x{height} pair can need")]
    TooLong {
        /// The length given.
        says: usize,
        /// The most allowed.
        max: usize,
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
    },
    /// A frame size that does not fit the format's u16 fields.
    #[error("frame size {width}x{height} does not fit a thin pair (at most 65535 a side)")]
    Size {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// The compressed body does not decompress to its stated length.
    #[error("body does not decompress to its {says} bytes: {why}")]
    Body {
        /// The length given.
        says: usize,
        /// Why.
        why: String,
    },
    /// The body ends inside a field.
    #[error("body ends inside {0}")]
    Truncated(&'static str),
    /// Bytes after the pixels.
    #[error("{0} bytes after the pixels")]
    Trailing(usize),
    /// More candidates than a thin pair may hold.
    #[error("{0} candidates, more than the {MAX_THIN_CANDIDATES} a thin pair may hold")]
    Candidates(usize),
    /// A compact pair's span outside the frame or out of order (its codes
    /// are predicted from their neighbours, row by row).
    #[error("span {index} (row {y}, {len} pixels from column {x0}) {why}")]
    Span {
        /// Its index.
        index: usize,
        /// Row.
        y: u16,
        /// First column.
        x0: u16,
        /// Length.
        len: u16,
        /// What is wrong with it.
        why: &'static str,
    },
    /// A pair whose pixels are not its spans' (the encoder's input).
    #[error("the spans hold {total} pixels but the pair has {got}")]
    Pixels {
        /// The spans' total length.
        total: usize,
        /// Pixels held.
        got: usize,
    },
    /// The encoder's compression failed.
    #[error("compressing the body failed: {0}")]
    Compress(String),
}

/// The thin section of a pair message (what follows its header).
pub fn encode_thin(thin: &ThinPair) -> Result<Vec<u8>, ThinError> {
    let total: usize = thin.spans.iter().map(|s| usize::from(s.len)).sum();
    let lengths = match &thin.pixels {
        ThinPixels::Frames { on, off } => [on.len(), off.len()],
        ThinPixels::Difference { codes, .. } => [codes.len(); 2],
    };
    if let Some(&got) = lengths.iter().find(|&&n| n != total) {
        return Err(ThinError::Pixels { total, got });
    }
    let runs: usize = thin.candidates.iter().map(|c| 5 + 6 * c.runs.len()).sum();
    let mut body = Vec::with_capacity(8 + runs + 6 * thin.spans.len() + thin.pixels.bytes());
    put_u32(&mut body, thin.candidates.len());
    for c in &thin.candidates {
        body.push(u8::from(c.near_saturation));
        put_u32(&mut body, c.runs.len());
        for r in &c.runs {
            for v in [r.y, r.x0, r.x1] {
                body.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    put_u32(&mut body, thin.spans.len());
    for s in &thin.spans {
        for v in [s.y, s.x0, s.len] {
            body.extend_from_slice(&v.to_le_bytes());
        }
    }
    let (quantizer, ambient) = match &thin.pixels {
        ThinPixels::Frames { .. } => (None, &[][..]),
        ThinPixels::Difference {
            quantizer, ambient, ..
        } => (Some(*quantizer), &ambient[..]),
    };
    if let Some(q) = quantizer {
        q.check().map_err(ThinError::Quantizer)?;
    }
    if !ambient.is_empty() {
        check_ambient(ambient, thin.ambient_blocks())?;
        body.extend_from_slice(ambient);
    }
    // Each section is its own Zstandard frame (frames back to back
    // decompress to their contents back to back): the entropy coder's
    // tables then fit the runs and spans apart from the pixels' noise.
    let mut sections = vec![body.len()];
    match &thin.pixels {
        ThinPixels::Frames { on, off } => {
            for pixels in [on, off] {
                let mut at = 0;
                for s in &thin.spans {
                    let span = &pixels[at..at + usize::from(s.len)];
                    push_differences(span, &mut body);
                    at += usize::from(s.len);
                }
                sections.push(body.len());
            }
        }
        ThinPixels::Difference { codes, .. } => {
            let mut plane = CodePlane::new(thin.width, thin.height);
            plane.predict(&thin.spans, codes, &mut body)?;
            sections.push(body.len());
        }
    }
    let mut packed = Vec::new();
    let mut from = 0;
    for to in sections {
        let frame = zstd::bulk::compress(&body[from..to], ZSTD_LEVEL)
            .map_err(|e| ThinError::Compress(e.to_string()))?;
        packed.extend_from_slice(&frame);
        from = to;
    }
    let mut out = Vec::with_capacity(THIN_HEADER_BYTES + packed.len());
    out.push(
        u8::from(thin.half_resolution)
            | u8::from(quantizer.is_some()) << 1
            | u8::from(!ambient.is_empty()) << 2,
    );
    let q = quantizer.unwrap_or(DiffQuantizer { step: 0, floor: 0 });
    out.extend_from_slice(&[q.step, q.floor, 0]);
    out.extend_from_slice(&thin.saturated_px.to_le_bytes());
    put_u32(&mut out, body.len());
    out.extend_from_slice(&packed);
    Ok(out)
}

/// The most body bytes a `width` x `height` thin pair can need: every
/// pixel sent in one-pixel spans (six bytes each and two of pixels), and
/// as many runs.
pub fn max_body_bytes(width: u32, height: u32) -> usize {
    16 * width as usize * height as usize + 1024
}

/// Decodes the thin section of a `width` x `height` pair. The body is
/// decompressed into at most [`max_body_bytes`]; a compact pair's spans
/// are checked here (its codes are read row by row, keeping two rows of
/// the frame), the candidates' runs and a lossless pair's spans by the
/// detector ([`retroloc_core::detect::Detector::detect_thin`]).
pub fn decode_thin(width: u32, height: u32, bytes: &[u8]) -> Result<ThinPair, ThinError> {
    let (Ok(w), Ok(h)) = (u16::try_from(width), u16::try_from(height)) else {
        return Err(ThinError::Size { width, height });
    };
    if bytes.len() < THIN_HEADER_BYTES {
        return Err(ThinError::Short(bytes.len()));
    }
    let flags = bytes[0];
    if flags & !7 != 0 || flags & 6 == 4 {
        return Err(ThinError::Flags(flags));
    }
    let difference = flags & 2 != 0;
    let has_ambient = flags & 4 != 0;
    let quantizer = DiffQuantizer {
        step: bytes[1],
        floor: bytes[2],
    };
    if difference {
        quantizer.check().map_err(ThinError::Quantizer)?;
    } else if bytes[1..3] != [0, 0] {
        return Err(ThinError::Quantizer(format!(
            "a difference step ({}) or floor ({}) without the difference flag",
            bytes[1], bytes[2]
        )));
    }
    if bytes[3] != 0 {
        return Err(ThinError::Quantizer(format!(
            "reserved byte 3 is {}, not 0",
            bytes[3]
        )));
    }
    let saturated_px = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]);
    let says = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize;
    let max = max_body_bytes(width, height);
    if says > max {
        return Err(ThinError::TooLong {
            says,
            max,
            width,
            height,
        });
    }
    let body =
        zstd::bulk::decompress(&bytes[THIN_HEADER_BYTES..], says).map_err(|e| ThinError::Body {
            says,
            why: e.to_string(),
        })?;
    if body.len() != says {
        return Err(ThinError::Body {
            says,
            why: format!("it holds {}", body.len()),
        });
    }
    let mut r = Reader { b: &body };
    let count = r.u32("the candidate count")?;
    if count > MAX_THIN_CANDIDATES {
        return Err(ThinError::Candidates(count));
    }
    let mut candidates = Vec::with_capacity(count.min(r.b.len() / 5));
    for _ in 0..count {
        let near_saturation = r.u8("a candidate's flags")? & 1 == 1;
        let n = r.u32("a run count")?;
        let mut runs = Vec::with_capacity(n.min(r.b.len() / 6));
        for _ in 0..n {
            let [y, x0, x1] = r.u16s("a run")?;
            runs.push(Run { y, x0, x1 });
        }
        candidates.push(ThinCandidate {
            runs,
            near_saturation,
        });
    }
    let n = r.u32("the span count")?;
    let mut spans = Vec::with_capacity(n.min(r.b.len() / 6));
    let mut total = 0usize;
    for _ in 0..n {
        let [y, x0, len] = r.u16s("a span")?;
        spans.push(ThinSpan { y, x0, len });
        total += usize::from(len);
    }
    let pixels = if difference {
        let ambient = if has_ambient {
            let blocks = ambient_blocks(usize::from(w), usize::from(h));
            let levels = r.take(blocks, "the ambient levels")?.to_vec();
            check_ambient(&levels, blocks)?;
            levels
        } else {
            Vec::new()
        };
        let residuals = r.take(total, "the difference codes")?;
        let mut codes = Vec::with_capacity(total);
        CodePlane::new(w, h).unpredict(&spans, residuals, &mut codes)?;
        ThinPixels::Difference {
            quantizer,
            codes,
            ambient,
        }
    } else {
        ThinPixels::Frames {
            on: r.pixels(&spans, total, "the LED-on pixels")?,
            off: r.pixels(&spans, total, "the LED-off pixels")?,
        }
    };
    if !r.b.is_empty() {
        return Err(ThinError::Trailing(r.b.len()));
    }
    Ok(ThinPair {
        width: w,
        height: h,
        half_resolution: flags & 1 == 1,
        saturated_px,
        candidates,
        spans,
        pixels,
    })
}

/// Whether `levels` are `blocks` ambient levels, each on the scale.
fn check_ambient(levels: &[u8], blocks: usize) -> Result<(), ThinError> {
    if levels.len() != blocks {
        return Err(ThinError::Ambient(format!(
            "{} came for the frame's {blocks} blocks",
            levels.len()
        )));
    }
    if let Some(b) = levels.iter().position(|&l| l > MAX_AMBIENT_LEVEL) {
        return Err(ThinError::Ambient(format!(
            "block {b}'s level {} is over {MAX_AMBIENT_LEVEL}",
            levels[b]
        )));
    }
    Ok(())
}

fn put_u32(out: &mut Vec<u8>, v: usize) {
    out.extend_from_slice(&(v as u32).to_le_bytes());
}

/// Reads fields off the front of a body.
struct Reader<'a> {
    b: &'a [u8],
}

impl Reader<'_> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&[u8], ThinError> {
        if self.b.len() < n {
            return Err(ThinError::Truncated(what));
        }
        let (head, rest) = self.b.split_at(n);
        self.b = rest;
        Ok(head)
    }

    fn u8(&mut self, what: &'static str) -> Result<u8, ThinError> {
        Ok(self.take(1, what)?[0])
    }

    fn u32(&mut self, what: &'static str) -> Result<usize, ThinError> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    }

    fn u16s(&mut self, what: &'static str) -> Result<[u16; 3], ThinError> {
        let b = self.take(6, what)?;
        Ok([0, 2, 4].map(|i| u16::from_le_bytes([b[i], b[i + 1]])))
    }

    /// `total` pixels of `spans`, each span's differences summed back.
    fn pixels(
        &mut self,
        spans: &[ThinSpan],
        total: usize,
        what: &'static str,
    ) -> Result<Vec<u8>, ThinError> {
        let deltas = self.take(total, what)?;
        let mut out = vec![0u8; total];
        sum_spans(deltas, spans, &mut out);
        Ok(out)
    }
}

/// The difference codes of a frame as they are coded: each code is sent as
/// its difference (mod 256) from the median edge predictor of its left,
/// upper and upper-left neighbours (LOCO-I's, as in JPEG-LS), [`ZERO_CODE`]
/// where a neighbour was not sent or lies outside the frame. The spans come
/// in row and column order, apart from each other, so the row above and
/// the row at hand are all it keeps.
struct CodePlane {
    width: usize,
    height: usize,
    /// The row above the one at hand.
    up: Vec<u8>,
    /// The row at hand.
    here: Vec<u8>,
    /// The rows `up` and `here` hold, and the end of the last span.
    rows: Option<(usize, usize)>,
}

/// The code of a zero difference, which every pixel not sent holds.
const ZERO_CODE: u8 = 127;

impl CodePlane {
    fn new(width: u16, height: u16) -> Self {
        let width = usize::from(width);
        CodePlane {
            width,
            height: usize::from(height),
            up: vec![ZERO_CODE; width],
            here: vec![ZERO_CODE; width],
            rows: None,
        }
    }

    /// Moves to span `i`'s row, if the span lies inside the frame after
    /// the one before, apart from it.
    fn enter(&mut self, i: usize, s: &ThinSpan) -> Result<(), ThinError> {
        let refused = |why: &'static str| ThinError::Span {
            index: i,
            y: s.y,
            x0: s.x0,
            len: s.len,
            why,
        };
        let (y, x0) = (usize::from(s.y), usize::from(s.x0));
        if s.len == 0 || y >= self.height || s.end() > self.width {
            return Err(refused("does not lie inside the frame"));
        }
        match self.rows {
            Some((row, end)) if y == row => {
                if x0 <= end {
                    return Err(refused("is out of column order, or touches the one before"));
                }
            }
            Some((row, _)) if y < row => return Err(refused("is out of row order")),
            last => {
                if last.is_some_and(|(row, _)| row + 1 == y) {
                    std::mem::swap(&mut self.up, &mut self.here);
                } else {
                    self.up.fill(ZERO_CODE);
                }
                self.here.fill(ZERO_CODE);
            }
        }
        self.rows = Some((y, s.end()));
        Ok(())
    }

    /// Runs `step` over each pixel of each span in order with its
    /// prediction, the code placed being what `step` returns: the median
    /// of left, up and `left + up - up_left` is `left + up - up_left`
    /// clamped between the two, which needs no branch.
    fn walk(
        &mut self,
        spans: &[ThinSpan],
        mut step: impl FnMut(usize, u8) -> u8,
    ) -> Result<(), ThinError> {
        let mut from = 0;
        for (i, s) in spans.iter().enumerate() {
            self.enter(i, s)?;
            let (x0, n) = (usize::from(s.x0), usize::from(s.len));
            let (up, here) = (&self.up, &mut self.here);
            let mut left = if x0 > 0 { here[x0 - 1] } else { ZERO_CODE };
            let mut up_left = if x0 > 0 { up[x0 - 1] } else { ZERO_CODE };
            for x in x0..x0 + n {
                let above = up[x];
                let (lo, hi) = (i16::from(left.min(above)), i16::from(left.max(above)));
                let grad = i16::from(left) + i16::from(above) - i16::from(up_left);
                let prediction = grad.clamp(lo, hi) as u8;
                let code = step(from, prediction);
                here[x] = code;
                (left, up_left) = (code, above);
                from += 1;
            }
        }
        Ok(())
    }

    /// Appends the residuals of `codes` (the spans' codes in order).
    fn predict(
        &mut self,
        spans: &[ThinSpan],
        codes: &[u8],
        out: &mut Vec<u8>,
    ) -> Result<(), ThinError> {
        self.walk(spans, |k, prediction| {
            out.push(codes[k].wrapping_sub(prediction));
            codes[k]
        })
    }

    /// Appends the codes of `residuals` (the spans' residuals in order).
    fn unpredict(
        &mut self,
        spans: &[ThinSpan],
        residuals: &[u8],
        out: &mut Vec<u8>,
    ) -> Result<(), ThinError> {
        self.walk(spans, |k, prediction| {
            let code = residuals[k].wrapping_add(prediction);
            out.push(code);
            code
        })
    }
}

/// Appends `span` as differences from the byte before (mod 256), its first
/// byte as it is; one subtraction a byte with no chain between them, so
/// that it vectorizes.
fn push_differences(span: &[u8], out: &mut Vec<u8>) {
    let Some(&first) = span.first() else {
        return;
    };
    out.push(first);
    out.extend(
        span[1..]
            .iter()
            .zip(span)
            .map(|(&v, &before)| v.wrapping_sub(before)),
    );
}

/// The spans' pixels from their differences (`deltas` and `out` hold the
/// spans one after the other), each span's running sum from 0.
fn sum_spans(deltas: &[u8], spans: &[ThinSpan], out: &mut [u8]) {
    let mut at = 0;
    for s in spans {
        let n = usize::from(s.len);
        let mut v = 0u8;
        for (o, &d) in out[at..at + n].iter_mut().zip(&deltas[at..at + n]) {
            v = v.wrapping_add(d);
            *o = v;
        }
        at += n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> ThinPair {
        ThinPair {
            width: 64,
            height: 48,
            half_resolution: true,
            saturated_px: 17,
            candidates: vec![
                ThinCandidate {
                    runs: vec![Run { y: 3, x0: 4, x1: 9 }, Run { y: 4, x0: 4, x1: 5 }],
                    near_saturation: false,
                },
                ThinCandidate {
                    runs: vec![Run {
                        y: 20,
                        x0: 1,
                        x1: 2,
                    }],
                    near_saturation: true,
                },
            ],
            spans: vec![
                ThinSpan {
                    y: 5,
                    x0: 2,
                    len: 4,
                },
                ThinSpan {
                    y: 6,
                    x0: 60,
                    len: 4,
                },
            ],
            pixels: ThinPixels::Frames {
                on: vec![10, 200, 0, 255, 1, 2, 3, 4],
                off: vec![9, 8, 7, 6, 250, 5, 255, 0],
            },
        }
    }

    fn coded() -> ThinPair {
        ThinPair {
            pixels: ThinPixels::Difference {
                quantizer: DiffQuantizer::default(),
                codes: vec![127, 130, 0, 255, 254, 126, 127, 200],
                ambient: vec![],
            },
            ..sample()
        }
    }

    /// `coded` with ambient levels: 4 x 3 blocks of the 64 x 48 frame.
    fn leveled() -> ThinPair {
        let mut t = coded();
        if let ThinPixels::Difference { ambient, .. } = &mut t.pixels {
            *ambient = vec![0, 1, 2, 3, 4, 5, 6, 7, 8, 0, 0, 3];
        }
        t
    }

    #[test]
    fn a_thin_pair_round_trips() {
        for t in [sample(), coded(), leveled()] {
            assert_eq!(decode_thin(64, 48, &encode_thin(&t).unwrap()).unwrap(), t);
            let pixels = match &t.pixels {
                ThinPixels::Frames { .. } => ThinPixels::Frames {
                    on: vec![],
                    off: vec![],
                },
                ThinPixels::Difference {
                    quantizer, ambient, ..
                } => ThinPixels::Difference {
                    quantizer: *quantizer,
                    codes: vec![],
                    ambient: ambient.clone(),
                },
            };
            let empty = ThinPair {
                candidates: vec![],
                spans: vec![],
                pixels,
                ..t
            };
            assert_eq!(
                decode_thin(64, 48, &encode_thin(&empty).unwrap()).unwrap(),
                empty
            );
        }
    }

    #[test]
    fn the_body_reads_the_same_in_one_frame_or_in_its_sections_frames() {
        for t in [sample(), coded(), leveled()] {
            let sent = encode_thin(&t).unwrap();
            let body = zstd::bulk::decompress(&sent[THIN_HEADER_BYTES..], 1 << 20).unwrap();
            // Runs and spans, then each pixel section: three frames for
            // both frames' pixels, two for codes.
            let (mut rest, mut sections) = (&sent[THIN_HEADER_BYTES..], 0);
            while !rest.is_empty() {
                let n = zstd::zstd_safe::find_frame_compressed_size(rest).unwrap();
                (rest, sections) = (&rest[n..], sections + 1);
            }
            let want = match t.pixels {
                ThinPixels::Frames { .. } => 3,
                ThinPixels::Difference { .. } => 2,
            };
            assert_eq!(sections, want);
            let frames = zstd::bulk::compress(&body, ZSTD_LEVEL).unwrap();
            let one = [&sent[..THIN_HEADER_BYTES], &frames].concat();
            assert_eq!(decode_thin(64, 48, &one).unwrap(), t);
        }
    }

    #[test]
    fn spans_of_any_lengths_sum_back() {
        let lens = [1u16, 7, 3, 250, 2, 9, 1, 4, 33];
        let spans: Vec<ThinSpan> = lens
            .iter()
            .enumerate()
            .map(|(i, &len)| ThinSpan {
                y: i as u16,
                x0: 0,
                len,
            })
            .collect();
        let total: usize = lens.iter().map(|&n| usize::from(n)).sum();
        let pixels: Vec<u8> = (0..total).map(|i| (i * 37 % 251) as u8).collect();
        let mut deltas = Vec::new();
        let mut at = 0;
        for s in &spans {
            push_differences(&pixels[at..at + usize::from(s.len)], &mut deltas);
            at += usize::from(s.len);
        }
        let mut out = vec![0; total];
        sum_spans(&deltas, &spans, &mut out);
        assert_eq!(out, pixels);
    }

    #[test]
    fn difference_codes_round_trip_through_their_predictions() {
        let span = |y, x0, len| ThinSpan { y, x0, len };
        let spans = vec![
            span(0, 0, 64),
            span(1, 3, 20),
            span(1, 30, 34),
            span(3, 5, 9),
            span(47, 0, 1),
        ];
        let total: usize = spans.iter().map(|s| usize::from(s.len)).sum();
        let codes: Vec<u8> = (0..total).map(|i| (i * 73 % 256) as u8).collect();
        let t = ThinPair {
            spans,
            pixels: ThinPixels::Difference {
                quantizer: DiffQuantizer::default(),
                codes,
                ambient: vec![],
            },
            ..sample()
        };
        assert_eq!(decode_thin(64, 48, &encode_thin(&t).unwrap()).unwrap(), t);
        let refused = |edit: &dyn Fn(&mut ThinPair)| {
            let mut bad = t.clone();
            edit(&mut bad);
            encode_thin(&bad).unwrap_err().to_string()
        };
        let e = refused(&|b| b.spans[4].x0 = 64);
        assert!(
            e.contains("span 4 (row 47, 1 pixels from column 64) does not lie inside the frame"),
            "{e}"
        );
        let e = refused(&|b| b.spans[2].x0 = 23);
        assert!(
            e.contains("span 2 (row 1, 34 pixels from column 23) is out of column order"),
            "{e}"
        );
        let e = refused(&|b| b.spans.swap(3, 4));
        assert!(
            e.contains("span 4 (row 3, 9 pixels from column 5) is out of row order"),
            "{e}"
        );
        let e = refused(&|b| b.spans[0].len = 63);
        assert!(e.contains("but the pair has"), "{e}");
    }

    #[test]
    fn smooth_codes_cost_less_than_noise() {
        let spans: Vec<ThinSpan> = (0..48).map(|y| ThinSpan { y, x0: 0, len: 64 }).collect();
        let ramp: Vec<u8> = (0..48 * 64)
            .map(|i| (100 + i % 64 / 4 + i / 64 / 4) as u8)
            .collect();
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let noise: Vec<u8> = (0..48 * 64)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 56) as u8
            })
            .collect();
        let bytes = |codes: Vec<u8>| {
            encode_thin(&ThinPair {
                spans: spans.clone(),
                pixels: ThinPixels::Difference {
                    quantizer: DiffQuantizer::default(),
                    codes,
                    ambient: vec![],
                },
                ..sample()
            })
            .unwrap()
            .len()
        };
        let (smooth, rough) = (bytes(ramp), bytes(noise));
        assert!(smooth * 8 < rough, "{smooth} vs {rough}");
    }

    #[test]
    fn faults_are_named() {
        let b = encode_thin(&sample()).unwrap();
        let err = |bytes: &[u8]| decode_thin(64, 48, bytes).unwrap_err().to_string();
        assert!(err(&b[..5]).contains("fewer than the 12"));
        let mut flags = b.clone();
        flags[0] = 0x81;
        assert!(err(&flags).contains("unknown flags 0x81"));
        let mut stray = b.clone();
        stray[1] = 40;
        assert!(err(&stray).contains("without the difference flag"));
        let mut reserved = b.clone();
        reserved[3] = 1;
        assert!(err(&reserved).contains("reserved byte 3 is 1"));
        let mut coarse = encode_thin(&coded()).unwrap();
        coarse[1] = 12;
        assert!(err(&coarse).contains("difference step 12 is under 13"));
        // Ambient levels: only with the difference, one a block, on the
        // scale.
        let mut levels_alone = b.clone();
        levels_alone[0] |= 4;
        assert!(err(&levels_alone).contains("unknown flags 0x05"));
        let mut leveled = leveled();
        if let ThinPixels::Difference { ambient, .. } = &mut leveled.pixels {
            ambient[4] = 9;
        }
        let refused = encode_thin(&leveled).unwrap_err().to_string();
        assert!(refused.contains("block 4's level 9 is over 8"), "{refused}");
        if let ThinPixels::Difference { ambient, .. } = &mut leveled.pixels {
            ambient.pop();
        }
        let refused = encode_thin(&leveled).unwrap_err().to_string();
        assert!(
            refused.contains("11 came for the frame's 12 blocks"),
            "{refused}"
        );
        // The decoder checks them too: block 4 of the 12 before the 8 codes.
        let sent = encode_thin(&self::leveled()).unwrap();
        let mut body = zstd::bulk::decompress(&sent[THIN_HEADER_BYTES..], 1 << 20).unwrap();
        let at = body.len() - 8 - 12 + 4;
        body[at] = 9;
        let packed = zstd::bulk::compress(&body, ZSTD_LEVEL).unwrap();
        let forged = [&sent[..THIN_HEADER_BYTES], &packed].concat();
        assert!(
            err(&forged).contains("block 4's level 9 is over 8"),
            "{}",
            err(&forged)
        );
        let mut long = b.clone();
        long[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(err(&long).contains("is over the"));
        let mut wrong_len = b.clone();
        wrong_len[8] = wrong_len[8].wrapping_add(1);
        assert!(
            err(&wrong_len).contains("does not decompress to its"),
            "{}",
            err(&wrong_len)
        );
        assert!(err(&b[..b.len() - 3]).contains("does not decompress"));
        let mut junk = b[..12].to_vec();
        junk.extend_from_slice(b"not zstd at all");
        assert!(err(&junk).contains("does not decompress"));
        assert!(
            decode_thin(70_000, 1, &b)
                .unwrap_err()
                .to_string()
                .contains("70000x1")
        );
    }

    #[test]
    fn a_body_that_lies_about_its_counts_is_truncated_not_allocated() {
        // A body claiming four billion candidates in a few bytes, then one
        // claiming four billion runs.
        let body = [0xff, 0xff, 0xff, 0xff, 0, 1, 0];
        let packed = zstd::bulk::compress(&body, 1).unwrap();
        let mut b = vec![0, 0, 0, 0, 0, 0, 0, 0];
        b.extend_from_slice(&(body.len() as u32).to_le_bytes());
        b.extend_from_slice(&packed);
        assert_eq!(
            decode_thin(64, 48, &b).unwrap_err(),
            ThinError::Candidates(u32::MAX as usize)
        );
        let body = [2, 0, 0, 0, 0, 0xff, 0xff, 0xff, 0xff];
        let packed = zstd::bulk::compress(&body, 1).unwrap();
        let mut b = vec![0, 0, 0, 0, 0, 0, 0, 0];
        b.extend_from_slice(&(body.len() as u32).to_le_bytes());
        b.extend_from_slice(&packed);
        assert_eq!(
            decode_thin(64, 48, &b).unwrap_err(),
            ThinError::Truncated("a run")
        );
    }
}
