//! The thin frame pair: what a wearable that runs no detector sends of a
//! pair so that a server reads its markers exactly as from the whole pair.
//!
//! The wearable runs the cheap, whole-frame stages
//! ([`Detector::thin_pair`]): the difference, the local thresholds, the
//! connected components and the quad stage's ring, hull and saturation
//! tests, which need no pixel beyond the foreground runs. Every component
//! that passes them is a [`ThinCandidate`] (its runs, and whether a lamp's
//! saturation lies near it). The pixels the later stages read — the edge
//! scanlines across its sides, past its corners where a side is searched
//! again along the line through its points, the decode's cells and the
//! band outside the frame — lie within [`ThinConfig`]'s reach of its quad;
//! those pixels travel as [`ThinSpan`]s, stretches of rows, of both frames
//! losslessly or, compact, as one code a pixel of their linear difference
//! ([`DiffQuantizer`]). Empty ceiling, most of a frame, is not sent.
//!
//! The server ([`Detector::detect_thin`]) places the spans in frames that
//! are dark elsewhere ([`ThinFrames`]) and runs each candidate through the
//! quad, edge and decode stages: the same code on the same pixels and runs
//! as from the whole pair (compact, on pixels whose linear difference is
//! the codes'). The map-guided search then fits only the
//! predicted markers whose region was sent ([`ThinPair::covers`]): a marker
//! too faint to leave a candidate of its own has no pixels here.
//!
//! [`Detector::thin_pair`]: super::Detector::thin_pair
//! [`Detector::detect_thin`]: super::Detector::detect_thin

mod decode;
mod encode;
mod quantize;
#[cfg(test)]
mod tests;

pub use decode::ThinFrames;
pub(super) use encode::RowSpans;
pub(super) use quantize::CodeTable;
pub use quantize::{
    AMBIENT_BLOCK_PX, DiffQuantizer, MAX_AMBIENT_LEVEL, ReconstructionTable, SATURATED_CODE,
    ambient_level, ambient_of,
};

use super::threshold::Run;

/// Most candidates a thin pair may hold: more than any frame of the
/// built-in scenes segments into (a few dozen), few enough that a hostile
/// pair cannot hold a server's worker for long.
pub const MAX_THIN_CANDIDATES: usize = 1024;

/// The wearable's settings of the thin encoding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThinConfig {
    /// Pixels sent around each candidate's quad (the hull's largest quad,
    /// and where a lamp cut a corner off, the quad with that corner put
    /// back): the edge scanlines reach the edge window (3 px) and the
    /// bilinear sample's pixel past the fitted edges, and on a ring that the
    /// threshold eroded (a head turning between the two exposures) the
    /// quad lies up to four pixels inside them. 8 is the least with which
    /// every pair of the built-in scenes, the brisk walk included, reads as
    /// from the whole pair; default 9. Larger markers take more where the
    /// decode's band outside the frame lies farther out.
    pub margin_px: u16,
    /// How far past the quad's corners each side's band reaches, as a
    /// fraction of the side: the edge stage searches a side again along
    /// the line through the points it found, which runs past a corner
    /// that the quad of a broken ring cut off. Default 0.15.
    pub side_reach: f64,
    /// How the pixels travel: `None` (the default), both frames as they
    /// are, so that the server reads them bit for bit as the whole pair;
    /// `Some`, one byte a pixel, the linear difference quantized
    /// ([`ThinPixels::Difference`]: about half the bytes).
    pub difference: Option<DiffQuantizer>,
    /// With `difference`, raise the quantizer's floor in each block of
    /// [`AMBIENT_BLOCK_PX`] pixels by its ambient light (the least LED-off
    /// light among its pixels sent), so that the steps stay the same
    /// fraction of the noise where lamps and sun light the ceiling
    /// ([`ThinPixels::Difference::ambient`]). Default on for
    /// [`ThinConfig::compact`].
    pub ambient_levels: bool,
}

impl Default for ThinConfig {
    fn default() -> Self {
        ThinConfig {
            margin_px: 9,
            side_reach: 0.15,
            difference: None,
            ambient_levels: false,
        }
    }
}

impl ThinConfig {
    /// The default settings with the pixels sent as the quantized
    /// difference under the default quantizer, with ambient levels.
    pub fn compact() -> Self {
        ThinConfig {
            difference: Some(DiffQuantizer::default()),
            ambient_levels: true,
            ..ThinConfig::default()
        }
    }
}

/// One candidate of the wearable's segmentation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ThinCandidate {
    /// Its foreground runs in the segmentation's pixels (bins of 2 x 2
    /// pixels when [`ThinPair::half_resolution`]), in row order, each
    /// row's in column order.
    pub runs: Vec<Run>,
    /// Whether a tile within one tile of its bounding box holds saturated
    /// pixels of the LED-on frame (the edge stage then tries a corner cut
    /// off by a lamp).
    pub near_saturation: bool,
}

/// A stretch of one row of both frames, sent whole.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ThinSpan {
    /// Row.
    pub y: u16,
    /// First column.
    pub x0: u16,
    /// Pixels, at least 1.
    pub len: u16,
}

impl ThinSpan {
    /// One past the last column.
    pub fn end(&self) -> usize {
        usize::from(self.x0) + usize::from(self.len)
    }

    /// The span cut at the edges of the blocks of [`AMBIENT_BLOCK_PX`]
    /// pixels, in a frame `cols` blocks wide: each piece's block index,
    /// its first pixel's offset in the span, and its length.
    pub(super) fn block_pieces(&self, cols: usize) -> impl Iterator<Item = (usize, usize, usize)> {
        let (x0, end) = (usize::from(self.x0), self.end());
        let row = usize::from(self.y) / AMBIENT_BLOCK_PX * cols;
        let mut x = x0;
        std::iter::from_fn(move || {
            if x >= end {
                return None;
            }
            let n = (AMBIENT_BLOCK_PX - x % AMBIENT_BLOCK_PX).min(end - x);
            let piece = (row + x / AMBIENT_BLOCK_PX, x - x0, n);
            x += n;
            Some(piece)
        })
    }
}

/// Blocks of [`AMBIENT_BLOCK_PX`] pixels of a `width` x `height` frame: the
/// ambient levels a compact pair of that size holds, if it holds them.
pub fn ambient_blocks(width: usize, height: usize) -> usize {
    width.div_ceil(AMBIENT_BLOCK_PX) * height.div_ceil(AMBIENT_BLOCK_PX)
}

/// What a thin wearable sends of one frame pair.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ThinPair {
    /// Frame width, pixels.
    pub width: u16,
    /// Frame height, pixels.
    pub height: u16,
    /// Whether the runs are in bins of 2 x 2 pixels (the segmentation ran
    /// at half resolution).
    pub half_resolution: bool,
    /// Saturated pixels of the LED-on frame.
    pub saturated_px: u32,
    /// The candidates, in the segmentation's order.
    pub candidates: Vec<ThinCandidate>,
    /// The pixels sent: stretches of rows in row and column order, apart
    /// from each other.
    pub spans: Vec<ThinSpan>,
    /// The spans' pixels, one span after the other.
    pub pixels: ThinPixels,
}

/// The pixels of a thin pair's spans.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ThinPixels {
    /// Both frames as they are: the server reads what it would read of the
    /// whole pair, bit for bit.
    Frames {
        /// The LED-on frame's pixels.
        on: Vec<u8>,
        /// The LED-off frame's.
        off: Vec<u8>,
    },
    /// One code a pixel: the linear difference under `quantizer`, or
    /// [`SATURATED_CODE`].
    Difference {
        /// The quantizer.
        quantizer: DiffQuantizer,
        /// The codes.
        codes: Vec<u8>,
        /// Empty, or the ambient level ([`DiffQuantizer::code_at`]) of each
        /// block of [`AMBIENT_BLOCK_PX`] pixels, in row order:
        /// `ceil(width / 16) * ceil(height / 16)` levels, each at most
        /// [`MAX_AMBIENT_LEVEL`] ([`ThinPair::ambient_blocks`]).
        ambient: Vec<u8>,
    },
}

impl ThinPixels {
    /// Pixels held (not bytes: a frame pair holds two bytes a pixel).
    pub fn len(&self) -> usize {
        match self {
            ThinPixels::Frames { on, .. } => on.len(),
            ThinPixels::Difference { codes, .. } => codes.len(),
        }
    }

    /// Whether no pixel is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        match self {
            ThinPixels::Frames { on, off } => on.len() + off.len(),
            ThinPixels::Difference { codes, .. } => codes.len(),
        }
    }
}

impl ThinPair {
    /// The ambient levels a compact pair of this size holds, if it holds
    /// them ([`ambient_blocks`]).
    pub fn ambient_blocks(&self) -> usize {
        ambient_blocks(usize::from(self.width), usize::from(self.height))
    }

    /// Whether every pixel of the rectangle `[x0, y0, x1, y1]` (inclusive)
    /// was sent.
    pub fn covers(&self, [x0, y0, x1, y1]: [i64; 4]) -> bool {
        if x0 < 0 || y0 < 0 || x1 < x0 || y1 < y0 || y1 >= i64::from(self.height) {
            return false;
        }
        let first = self.spans.partition_point(|s| i64::from(s.y) < y0);
        let mut spans = self.spans[first..].iter().peekable();
        for y in y0..=y1 {
            let mut found = false;
            while let Some(s) = spans.next_if(|s| i64::from(s.y) == y) {
                found |= i64::from(s.x0) <= x0 && x1 < s.end() as i64;
            }
            if !found {
                return false;
            }
        }
        true
    }

    /// Bytes of pixels sent (two a pixel for both frames, one for the
    /// difference).
    pub fn pixels_sent(&self) -> usize {
        self.pixels.bytes()
    }
}
