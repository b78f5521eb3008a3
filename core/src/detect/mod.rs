//! Marker detection in an (LED-on, LED-off) frame pair.
//!
//! Stages, each timed: `difference` (on - off and tile extrema, one pass),
//! `threshold` (local thresholds, foreground runs), `components` (union-find
//! over runs), `quads` (ring test, hull, largest quad), `edges` (sub-pixel
//! lines in ideal coordinates, corners), `decode` (homography, cells, gaps,
//! ID).
//!
//! A [`Detector`] owns all scratch space, one struct per stage, and
//! reuses it across calls, so that after the first frames of a size no
//! stage's buffers grow again.
//!
//! [`Detector::detect`] is a short driver: the three segmentation stages
//! over the whole frame pair (`threshold/`, `components.rs`), then each
//! candidate through `Detector::candidate` (`candidate.rs`: the quad, the
//! edge fit with its two retries, the decode, and `Detector::reject`, the
//! one place a candidate is dropped with its reason). `read.rs` drives the
//! decode over the candidate shapes (`decode/` reads one grid); `edges/`
//! fits the sides, `quad.rs` the outline; `simd/` holds the SIMD kernels
//! and lists every `unsafe` of the crate. The map-guided search
//! ([`Detector::find_predicted`]) is `guided/`'s; the thin pair of a
//! wearable that runs no detector ([`Detector::thin_pair`],
//! [`Detector::detect_thin`]) is `thin/`'s.

mod bar;
mod candidate;
mod components;
mod config;
mod decode;
mod edges;
mod frame;
mod guided;
mod lens;
mod linear;
mod output;
mod quad;
mod read;
// SIMD kernels by instruction set; its docs list every `unsafe` in the crate.
mod simd;
mod thin;
mod threshold;

#[cfg(test)]
mod tests;

use std::collections::HashMap;
use std::time::Instant;

pub use config::{
    CandidateConfig, DecodeConfig, DetectorConfig, EdgeConfig, GuidedConfig, SegmentConfig,
    Segmentation,
};
pub use frame::GrayFrame;
pub use guided::{GuidedFailure, Prediction};
pub use lens::Lens;
pub use output::{DetectOutput, RejectReason, Rejection, StageTimes};
pub use thin::{
    AMBIENT_BLOCK_PX, DiffQuantizer, MAX_AMBIENT_LEVEL, MAX_THIN_CANDIDATES, ReconstructionTable,
    SATURATED_CODE, ThinCandidate, ThinConfig, ThinFrames, ThinPair, ThinPixels, ThinSpan,
    ambient_blocks, ambient_level, ambient_of,
};
pub use threshold::Run;

use crate::camera::CameraModel;
use crate::error::{Error, Result};
use crate::map::BuildingMap;
use components::ComponentScratch;
use decode::IdBook;
use edges::EdgeScratch;
use linear::{LinearDiff, linear_lut};
use quad::QuadScratch;
use read::{DecodeScratch, Reader};
use threshold::{ThresholdParams, ThresholdScratch};

/// The marker detector: configuration, camera, valid IDs, and each stage's
/// scratch buffers, reused across calls.
pub struct Detector {
    config: DetectorConfig,
    lens: Lens,
    lut: [f32; 256],
    /// ID -> shape index, when a map restricts the IDs.
    valid_ids: Option<HashMap<u64, usize>>,
    /// ID -> shape index of the markers whose type a map gives without
    /// restricting the IDs ([`Detector::set_known_shapes`]; after
    /// [`Detector::set_map`] they are `valid_ids`).
    known_shapes: Option<HashMap<u64, usize>>,
    /// The map's IDs per shape, for soft reads.
    books: Vec<IdBook>,
    /// The difference and threshold stages' images, tiles and runs.
    threshold: ThresholdScratch,
    /// The components stage's union-find and components.
    components: ComponentScratch,
    /// The quad stage's hull.
    quad: QuadScratch,
    /// The edge stage's scanlines and fits.
    edges: EdgeScratch,
    /// The decode stage's grid reads (boxed: it is large, and the detector
    /// is moved around whole).
    decode_scratch: Box<DecodeScratch>,
    /// The guided search's renders and fits.
    guided: guided::GuidedScratch,
    output: DetectOutput,
    /// Width and height of the last call's frames.
    full_size: (usize, usize),
    /// The thin encoder's rows of pixels to send.
    thin_rows: thin::RowSpans,
    /// The thin encoder's codes of the last difference quantizer used.
    thin_codes: Vec<thin::CodeTable>,
}

impl Detector {
    /// A detector without a camera model (edges fitted in pixel
    /// coordinates) and without an ID restriction.
    pub fn new(config: DetectorConfig) -> Self {
        let lut = linear_lut(config.gamma);
        Detector {
            config,
            lens: Lens::pinhole(),
            lut,
            valid_ids: None,
            known_shapes: None,
            books: Vec::new(),
            threshold: ThresholdScratch::default(),
            components: ComponentScratch::default(),
            quad: QuadScratch::default(),
            edges: EdgeScratch::default(),
            decode_scratch: Box::default(),
            guided: guided::GuidedScratch::default(),
            output: DetectOutput::default(),
            full_size: (0, 0),
            thin_rows: thin::RowSpans::default(),
            thin_codes: Vec::new(),
        }
    }

    /// Fits edges in the camera's undistorted coordinates (builds a table
    /// once; frames must then have the camera's size), and linearizes
    /// through the camera's gamma when it states one (else the
    /// configuration's).
    pub fn set_camera(&mut self, camera: Option<&CameraModel>) {
        self.lens = camera.map_or_else(Lens::pinhole, Lens::for_camera);
        let gamma = camera
            .and_then(|c| c.gamma)
            .map_or(self.config.gamma, |g| g as f32);
        self.lut = linear_lut(gamma);
    }

    /// Looks for the map's marker shapes only, and reports only its IDs.
    pub fn set_map(&mut self, map: &BuildingMap) {
        let ids = self.shapes_of(map);
        let mut books = vec![IdBook::default(); self.config.shapes.len()];
        for (&id, &si) in &ids {
            books[si].push(self.config.shapes[si].grid, id);
        }
        for b in &mut books {
            b.entries.sort_unstable_by_key(|e| e.0);
        }
        self.books = books;
        self.known_shapes = None;
        self.valid_ids = Some(ids);
    }

    /// Looks for the map's marker shapes only, reports any ID of them, and
    /// takes each map marker's type as known (a read of it in that type
    /// places a thin frame's sides from their bars: `bar.rs`). For a
    /// survey, whose walk reads markers the map does not hold yet.
    pub fn set_known_shapes(&mut self, map: &BuildingMap) {
        let ids = self.shapes_of(map);
        self.books = Vec::new();
        self.valid_ids = None;
        self.known_shapes = Some(ids);
    }

    /// Sets the map's shapes as the detector's and gives each map marker's
    /// ID its shape's index among them.
    fn shapes_of(&mut self, map: &BuildingMap) -> HashMap<u64, usize> {
        self.config.shapes = map.shapes();
        map.markers
            .iter()
            .filter_map(|m| {
                let shape = map.shape(m);
                self.config
                    .shapes
                    .iter()
                    .position(|s| s == shape)
                    .map(|i| (m.id, i))
            })
            .collect()
    }

    /// The configuration in use.
    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// What the last [`Detector::detect`] found, with the rejections of
    /// any [`Detector::find_predicted`] after it (debug mode).
    pub fn last_output(&self) -> &DetectOutput {
        &self.output
    }

    /// The difference image the last call segmented, row-major, packed, of
    /// [`Self::difference_size`]: the (smoothed) frame-size difference, or
    /// with [`Segmentation::HalfMean`] the half-resolution one (bin `(x, y)`
    /// covering pixels `2x ..= 2x + 1`, `2y ..= 2y + 1`).
    pub fn difference_image(&self) -> &[u8] {
        &self.threshold.diff
    }

    /// Width and height of [`Self::difference_image`].
    pub fn difference_size(&self) -> (usize, usize) {
        self.threshold.size
    }

    /// The foreground runs of the last call in frame pixels: `(row, first
    /// column, last column)`, for drawing what the threshold kept (at half
    /// resolution each bin run is drawn as its two rows of pixels).
    pub fn foreground_runs(&self) -> impl Iterator<Item = (u16, u16, u16)> + '_ {
        let half = self.threshold.half_resolution();
        let (w, h) = self.full_size;
        let last_x = w.saturating_sub(1) as u16;
        self.threshold.runs.iter().flat_map(move |r| {
            let rows = if half {
                let y = 2 * r.y;
                let n = if usize::from(y) + 1 < h { 2 } else { 1 };
                (y..y + n, 2 * r.x0, (2 * r.x1 + 1).min(last_x))
            } else {
                (r.y..r.y + 1, r.x0, r.x1)
            };
            let (ys, x0, x1) = rows;
            ys.map(move |y| (y, x0, x1))
        })
    }

    /// Detects markers in a frame pair. Fails only if the two frames (or the
    /// camera) disagree on the size.
    pub fn detect(&mut self, on: &GrayFrame<'_>, off: &GrayFrame<'_>) -> Result<&DetectOutput> {
        let (w, h) = pair_size(on, off)?;
        self.check_camera_size(w, h)?;
        let mut times = StageTimes::default();
        self.output.detections.clear();
        self.output.rejected.clear();
        self.full_size = (w, h);

        let t = Instant::now();
        self.output.saturated_px = self.difference_stage(on, off);
        times.difference = t.elapsed();
        let t = Instant::now();
        self.threshold_stage(on);
        times.threshold = t.elapsed();
        let t = Instant::now();
        self.components_stage();
        times.components = t.elapsed();

        let lut = self.lut;
        let img = LinearDiff::new(*on, *off, &lut);
        let components = std::mem::take(&mut self.components.components);
        for comp in &components {
            self.candidate(comp, on, &img, &mut times, None);
        }
        self.components.components = components;
        self.output.times = times;
        Ok(&self.output)
    }

    /// The `difference` stage: on - off (smoothed, or binned at half
    /// resolution) and its tile extrema. Returns the saturated pixels of
    /// the LED-on frame.
    fn difference_stage(&mut self, on: &GrayFrame<'_>, off: &GrayFrame<'_>) -> usize {
        match self.config.segment.segmentation {
            Segmentation::HalfMean => {
                let margin = self.config.segment.saturation_margin_px;
                self.threshold.difference_half(on, off, margin)
            }
            Segmentation::HalfMax => {
                let margin = self.config.segment.saturation_margin_px;
                self.threshold.difference_half_max(on, off, margin)
            }
            Segmentation::Full => self
                .threshold
                .difference(on, off, self.config.segment.smooth),
        }
    }

    /// The `threshold` stage: local thresholds and foreground runs.
    fn threshold_stage(&mut self, on: &GrayFrame<'_>) {
        let half = self.config.segment.segmentation != Segmentation::Full;
        let params = ThresholdParams {
            min_contrast: self.config.segment.min_contrast,
            min_value: self.config.segment.min_value,
            fraction_256: (self.config.segment.threshold_fraction.clamp(0.0, 1.0) * 256.0) as u16,
            // At half resolution the margin is in the marked bins already.
            saturation_margin: if half {
                0
            } else {
                self.config.segment.saturation_margin_px
            },
        };
        if half {
            self.threshold.binarize_half(params);
        } else {
            self.threshold.binarize(on, params);
        }
    }

    /// The `components` stage: the foreground runs' connected components,
    /// sizes in the segmentation's pixels.
    fn components_stage(&mut self) {
        let half = self.config.segment.segmentation != Segmentation::Full;
        let scaled = |v: u32| if half { v.div_ceil(2) } else { v };
        self.components.label(
            &self.threshold.runs,
            &self.threshold.row_start,
            scaled(self.config.candidate.min_side_px),
            scaled(u32::from(self.config.segment.join_gap_px)) as u16,
        );
    }

    /// The decode stage's inputs, borrowed beside its scratch.
    fn decode_stage(&mut self) -> (Reader<'_>, &mut DecodeScratch) {
        let reader = Reader {
            config: &self.config,
            lens: &self.lens,
            valid_ids: self.valid_ids.as_ref(),
            known_shapes: self.known_shapes.as_ref().or(self.valid_ids.as_ref()),
            books: &self.books,
        };
        (reader, &mut self.decode_scratch)
    }

    /// A bounding box of the segmentation's image in full-resolution
    /// pixels: at half resolution, bin x covers pixels 2x and 2x + 1.
    fn full_bbox(&self, bbox: [u16; 4]) -> [u16; 4] {
        if !self.threshold.half_resolution() {
            return bbox;
        }
        let [x0, y0, x1, y1] = bbox;
        let (w, h) = self.full_size;
        let last = |v: u16, n: usize| (2 * usize::from(v) + 1).min(n.saturating_sub(1)) as u16;
        [2 * x0, 2 * y0, last(x1, w), last(y1, h)]
    }
}

/// The size of a frame pair, if its two frames agree on it.
fn pair_size(on: &GrayFrame<'_>, off: &GrayFrame<'_>) -> Result<(usize, usize)> {
    let (w, h) = (on.width(), on.height());
    if (off.width(), off.height()) != (w, h) {
        return Err(Error::InvalidFrame(format!(
            "LED-on frame is {w}x{h} but LED-off frame is {}x{}",
            off.width(),
            off.height()
        )));
    }
    Ok((w, h))
}
