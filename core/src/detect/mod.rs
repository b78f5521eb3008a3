//! Marker detection in an (LED-on, LED-off) frame pair.
//!
//! Stages, each timed: `difference` (on - off and tile extrema, one pass),
//! `threshold` (local thresholds, foreground runs), `components` (union-find
//! over runs), `quads` (ring test, hull, largest quad), `edges` (sub-pixel
//! lines in ideal coordinates, corners), `decode` (homography, cells, gaps,
//! ID). A [`Detector`] owns all scratch space and reuses it across calls.

mod components;
mod decode;
mod edges;
mod frame;
mod guided;
mod lens;
mod linear;
mod quad;
// The only module that allows `unsafe`: SSE2 and AVX2 intrinsics, each load
// bounded by its slice or by sizes checked first (see its docs).
#[allow(unsafe_code)]
mod simd;
mod threshold;

#[cfg(test)]
mod tests;

use std::cell::RefCell;
use std::collections::HashMap;
use std::time::{Duration, Instant};

use nalgebra::Point2;

pub use frame::GrayFrame;
pub use guided::{GuidedFailure, Prediction};
pub use lens::Lens;

use crate::camera::CameraModel;
use crate::detection::{CellObservation, Detection};
use crate::error::{Error, Result};
use crate::map::BuildingMap;
use crate::marker::MarkerType;
use components::ComponentScratch;
use decode::{DecodeFailure, DecodeParams, GridSampler, IdBook, SoftParams, SquareHomography};
use edges::{EdgeFailure, EdgeParams, EdgeScratch};
use linear::{LinearDiff, linear_lut};
use threshold::{ThresholdParams, ThresholdScratch};

/// Tunables of the detector. Every field documents its trade-off.
#[derive(Debug, Clone)]
pub struct DetectorConfig {
    /// Marker shapes to look for. Default: the small and large types of
    /// FORMATS.md §2. Replaced by the map's shapes in [`Detector::set_map`].
    pub shapes: Vec<MarkerType>,
    /// The camera's output gamma (2.2 for most cameras, 1.0 for a linear
    /// sensor), unless the camera model given to [`Detector::set_camera`]
    /// states its own. Sub-pixel work undoes it; a wrong value biases corners by a
    /// fraction of a pixel outwards (too low) or inwards (too high).
    pub gamma: f32,
    /// Least rise of the brightest pixel of a 24 x 24 px neighbourhood of
    /// the (smoothed) difference image above the neighbourhood's background
    /// (the least mean of its nine 8 x 8 tiles) for its pixels to be
    /// foreground. Lower finds dimmer markers far off axis and lets more
    /// noise through. Default 6 gray levels.
    pub min_contrast: u8,
    /// Least rise above that background of any foreground pixel. Default 3.
    pub min_value: u8,
    /// Where the local threshold sits between the neighbourhood's darkest
    /// and brightest difference (0..1). Lower keeps thin, faint frames in
    /// one piece; higher keeps cells apart from the frame. Default 0.4.
    pub threshold_fraction: f64,
    /// Blur of optics plus pixel aperture, pixels (one sigma); sets the
    /// expected level of small cells. Default 0.8.
    pub psf_sigma_px: f64,
    /// How much wider than its frame a marker's thresholded ring looks,
    /// pixels (the blur spreads it, and the threshold sits below half its
    /// height). With several shapes, the one whose frame at the quad's size
    /// plus this is nearest the ring's apparent width is read first, and a
    /// read whose ID the map gives that shape ends the search: a wrong
    /// value mostly costs a second read. Default 0.9: on `sim` renders of
    /// the paper, two-floor and hostile scenes it picks the map's shape
    /// first for 100, 97 and 99 % of markers (0.8 to 1.1 for at least
    /// 96 %; the old key, the ratio of width to side in logarithm, for 73,
    /// 57 and 70 %, with the same detections).
    pub ring_broadening_px: f64,
    /// Error of a cell centre beyond its pixels' noise, pixels per axis (one
    /// sigma), added in quadrature to each cell's noise sigma. A
    /// brightness-weighted centroid of a blurred cell is not exactly the
    /// image of the cell's centre (brightness falling off across it, the
    /// window, the floor under it). Default 0.05: on the paper scene, where
    /// the pixel noise moves a centroid by about 0.01 px, the cell centres
    /// are off by 0.058 px (median, 2-D) against the truth
    /// (`tests/examples/cells.rs`), 0.049 px per axis; a smaller sigma gave
    /// them weight they do not have and pulled the pose off.
    pub cell_model_sigma_px: f64,
    /// Smooth the difference (3 x 3 box) before thresholding: finds faint
    /// frames far off axis; costs one more pass. Sub-pixel work always reads
    /// the unsmoothed frames. Default on.
    pub smooth: bool,
    /// Where the segmentation (difference, thresholds, runs, components,
    /// hull, ring and fill tests, frame thickness) runs. The edge stage and
    /// the decode always read the full-resolution frames. Default
    /// [`Segmentation::HalfMean`].
    pub segmentation: Segmentation,
    /// Pixels within this distance of a saturated pixel of the LED-on frame
    /// are never foreground, so a lamp's rim and its flicker and motion
    /// residue do not merge with a marker beside it (the marker is then
    /// judged on its own, its saturated part unread). Larger separates more
    /// surely and eats more of a marker touching a lamp. Default 1.
    pub saturation_margin_px: u8,
    /// Least fraction of a candidate's hull that its best quad covers.
    /// Default 0.7.
    pub min_quad_coverage: f64,
    /// Foreground pieces up to this many pixels apart join into one
    /// candidate: a faint, thin ring that the threshold broke stays whole.
    /// More joins more noise to the rings. Default 0 (plain 8-connectivity).
    pub join_gap_px: u16,
    /// Least bounding box side of a candidate, pixels. Default 10: a small
    /// marker whose frame is about 2 px wide is about 30 px across.
    pub min_side_px: u32,
    /// Most foreground fraction of a candidate's hull: rings are hollow,
    /// lamps and sun patches are not. Default 0.6.
    pub max_fill: f64,
    /// Half-width of the edge search, pixels. Default 3.
    pub edge_window_px: f64,
    /// Edge search passes: 2 re-centres the scanlines on the first fit
    /// (slightly more robust on strongly curved edges, twice the cost).
    /// Default 1.
    pub edge_passes: usize,
    /// Most scanlines (edge points) a side: more averages noise down,
    /// costs time. At most 64 are used. Default 32.
    pub edge_samples: usize,
    /// Pixels averaged on each side of an edge scanline, along the edge:
    /// 1 averages three neighbouring scanlines (noise down by the root of
    /// 3, unbiased on straight edges, three times the reads); 0 reads the
    /// scanline alone. Default 1.
    pub edge_along_half_taps: usize,
    /// Least fraction of each side's scanlines with a good edge point;
    /// guards against occluded and cut markers. Default 0.6.
    pub min_edge_fraction: f64,
    /// With a map, a candidate whose sides fail `min_edge_fraction` is
    /// tried once more needing only this fraction (faint sides far off axis
    /// lose scanlines to the noise), kept if its corners stay within 3 px of
    /// the quad's and their sigmas within 0.5 px; its read is then checked
    /// against the map's IDs like any other. Default 0.45; at or above
    /// `min_edge_fraction` there is no retry.
    pub relaxed_edge_fraction: f64,
    /// Judge each cell and gap against the frame's brightness beside it (a
    /// plane fitted to the frame's samples, its tilt shrunk by twice its
    /// standard error) instead of the frame's median: LED fall-off and
    /// vignetting tilt a marker far off axis. Default on.
    pub frame_plane: bool,
    /// Least decision margin (0..1) of the weakest cell or gap. Default 0.25.
    pub min_margin: f64,
    /// With a map, a quad whose cells do not read one by one (cells of 1-2
    /// px far off axis, blurred into their gaps) is read softly: each cell
    /// averaged over its footprint, then the best-fitting of the map's IDs
    /// and turns, if it stands clear of all others. Default on.
    pub soft_decode: bool,
    /// Least gain in squared residual, in noise variances, of the soft
    /// read's best (ID, turn) over the runner-up. Higher refuses more faint
    /// markers; lower risks a wrong ID. Default 30.
    pub min_separation: f64,
    /// Least set-minus-blank level of a soft read, in noise sigmas.
    /// Default 4.
    pub soft_min_contrast: f64,
    /// Least brightness of a guided fit ([`Detector::find_predicted`])
    /// over its standard error: a matched fit of the whole pattern, so a
    /// marker whose cells are too faint to read one by one still stands
    /// far out of the noise. Lower accepts fainter markers, and an occluded
    /// one sooner. Default 8.
    pub guided_min_sigmas: f64,
    /// Farthest a guided fit's corner may lie from the fix's prediction,
    /// pixels. Default 1.5.
    pub guided_max_shift_px: f64,
    /// Largest mean squared residual of a guided fit over the marker, in
    /// noise variances: more is something else there (a lamp's rim, a
    /// glowing occluder). Default 3.
    pub guided_max_chi2: f64,
    /// Largest predicted side for a guided fit, pixels (its cost grows with
    /// the area; larger markers read the usual way). Default 64.
    pub guided_max_side_px: f64,
    /// Most predicted markers fitted in one call (each costs about a
    /// millisecond): a bound on a pair's time however dense the map. The
    /// nearest to the image centre go first. Default 32.
    pub guided_max_markers: usize,
    /// Keep every dropped candidate with its reason in [`DetectOutput::rejected`].
    pub debug: bool,
}

/// Resolution of the segmentation stages ([`DetectorConfig::segmentation`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Segmentation {
    /// Every pixel, the difference smoothed when
    /// [`DetectorConfig::smooth`].
    Full,
    /// Bins of 2 x 2 pixels, each the mean of its four differences (no
    /// further smoothing): a quarter of the pixels to threshold, run and
    /// label. Thresholds keep their tiles of 8 x 8 pixels, sizes
    /// (`min_side_px`, `join_gap_px`) are halved rounding up, saturation
    /// is found at full resolution and its margin kept in pixels (a bin
    /// all of whose pixels lie within `saturation_margin_px` of a
    /// saturated one is never foreground, a bin partly within it is the
    /// mean of its other pixels), and the quad and the frame thickness are
    /// handed on in full-resolution pixels.
    HalfMean,
    /// As [`Segmentation::HalfMean`], but each bin the greatest of its four
    /// pixels of the full-resolution difference smoothed by the 3 x 3 box
    /// (variant 2: a thin frame keeps its peak; the smoothing is paid); a
    /// bin with any pixel within the saturation margin is masked.
    HalfMax,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        DetectorConfig {
            shapes: vec![MarkerType::SMALL, MarkerType::LARGE],
            gamma: crate::camera::DEFAULT_GAMMA as f32,
            min_contrast: 6,
            min_value: 3,
            threshold_fraction: 0.4,
            psf_sigma_px: 0.8,
            ring_broadening_px: 0.9,
            cell_model_sigma_px: 0.05,
            min_quad_coverage: 0.7,
            saturation_margin_px: 1,
            smooth: true,
            segmentation: Segmentation::HalfMean,
            min_side_px: 10,
            join_gap_px: 0,
            max_fill: 0.6,
            edge_window_px: 3.0,
            min_edge_fraction: 0.6,
            edge_passes: 1,
            edge_samples: 32,
            edge_along_half_taps: 1,
            relaxed_edge_fraction: 0.45,
            frame_plane: true,
            min_margin: 0.25,
            soft_decode: true,
            min_separation: 30.0,
            soft_min_contrast: 4.0,
            guided_min_sigmas: 8.0,
            guided_max_shift_px: 1.5,
            guided_max_chi2: 3.0,
            guided_max_side_px: 64.0,
            guided_max_markers: 32,
            debug: false,
        }
    }
}

/// Wall time of each stage of the last call.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// on - off and tile extrema.
    pub difference: Duration,
    /// Local thresholds and runs.
    pub threshold: Duration,
    /// Connected components.
    pub components: Duration,
    /// Ring test, hull and quad.
    pub quads: Duration,
    /// Sub-pixel edges and corners.
    pub edges: Duration,
    /// Sampling, decoding and cell centres.
    pub decode: Duration,
}

impl StageTimes {
    /// Sum of all stages.
    pub fn total(&self) -> Duration {
        self.difference + self.threshold + self.components + self.quads + self.edges + self.decode
    }
}

/// Why a candidate was dropped.
#[derive(Debug, Clone, PartialEq)]
pub enum RejectReason {
    /// A corner lies outside the image: the marker is cut by the border.
    TouchesBorder,
    /// It holds saturated pixels of the LED-on frame.
    Saturated,
    /// It is filled, not a ring (a lamp, the sun, a cell).
    NotARing {
        /// Foreground fraction of its hull.
        fill: f64,
    },
    /// No quadrilateral fits its outline.
    NoQuad,
    /// The quad is far from its hull: not a square seen in perspective.
    PoorQuad {
        /// Fraction of the hull's area the quad covers.
        coverage: f64,
    },
    /// The sub-pixel edge fit failed.
    Edge(EdgeFailure),
    /// The grid did not read.
    Decode(DecodeFailure),
    /// It decoded to an ID the map does not hold.
    UnknownId(u64),
    /// A map marker predicted here by a fix was not found by the guided fit.
    Guided {
        /// The predicted marker.
        id: u64,
        /// Why.
        why: GuidedFailure,
    },
}

impl std::fmt::Display for RejectReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RejectReason::TouchesBorder => write!(f, "cut by the image border"),
            RejectReason::Saturated => write!(f, "saturated pixels"),
            RejectReason::NotARing { fill } => write!(f, "not a ring (fill {fill:.2})"),
            RejectReason::NoQuad => write!(f, "no quadrilateral"),
            RejectReason::PoorQuad { coverage } => {
                write!(f, "quad covers {coverage:.2} of the outline")
            }
            RejectReason::Edge(EdgeFailure::OutsideLens) => write!(f, "outside the lens model"),
            RejectReason::Edge(EdgeFailure::TooFewPoints { side }) => {
                write!(f, "too few edge points on side {side} (occluded or cut)")
            }
            RejectReason::Edge(EdgeFailure::Degenerate) => write!(f, "degenerate edges"),
            RejectReason::Decode(d) => write!(
                f,
                "{}",
                match d {
                    DecodeFailure::OutOfImage => "cells outside the image or saturated",
                    DecodeFailure::LowContrast => "frame hardly brighter than its gaps",
                    DecodeFailure::GapNotDark => "a gap between cells is bright",
                    DecodeFailure::CornerRule => "corner cells break the rule",
                    DecodeFailure::LowMargin => "a cell is too close to the threshold",
                    DecodeFailure::Ambiguous => "no map ID fits clearly better than the others",
                }
            ),
            RejectReason::UnknownId(id) => write!(f, "id {id} is not in the map"),
            RejectReason::Guided { id, why } => write!(f, "predicted id {id}: {why}"),
        }
    }
}

/// A dropped candidate and why (debug mode).
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    /// Bounding box: min x, min y, max x, max y.
    pub bbox: [u16; 4],
    /// Its quad, if it got that far.
    pub quad_px: Option<[Point2<f64>; 4]>,
    /// Why it was dropped.
    pub reason: RejectReason,
}

/// Everything one call found.
#[derive(Debug, Clone, Default)]
pub struct DetectOutput {
    /// Decoded markers, in the order found (top to bottom).
    pub detections: Vec<Detection>,
    /// Dropped candidates with reasons (only with `debug`).
    pub rejected: Vec<Rejection>,
    /// Pixels saturated in the LED-on frame (where nothing can be measured).
    pub saturated_px: usize,
    /// Stage timings of the call.
    pub times: StageTimes,
}

/// The marker detector: configuration, camera, valid IDs, and all scratch
/// buffers, reused across calls.
pub struct Detector {
    config: DetectorConfig,
    lens: Lens,
    lut: [f32; 256],
    /// ID -> shape index, when a map restricts the IDs.
    valid_ids: Option<HashMap<u64, usize>>,
    /// The map's IDs per shape, for soft reads.
    books: Vec<IdBook>,
    threshold: ThresholdScratch,
    components: ComponentScratch,
    edges: EdgeScratch,
    guided: guided::GuidedScratch,
    hull_scratch: quad::HullScratch,
    hull_out: Vec<Point2<f64>>,
    /// The decode's working arrays, reused across quads (a `RefCell`: the
    /// decode runs while the frames borrow the detector).
    decode_scratch: RefCell<Box<DecodeScratch>>,
    output: DetectOutput,
    /// Width and height of the last call's frames.
    full_size: (usize, usize),
}

/// What [`Detector::decode`] fills for each quad: the grid read's arrays,
/// and the pixel positions of the current read and of the best one so far
/// (two slots, swapped when the best changes).
#[derive(Default)]
struct DecodeScratch {
    read: decode::ReadScratch,
    points: [decode::ReadPoints; 2],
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
            books: Vec::new(),
            threshold: ThresholdScratch::default(),
            components: ComponentScratch::default(),
            edges: EdgeScratch::default(),
            guided: guided::GuidedScratch::default(),
            hull_scratch: quad::HullScratch::default(),
            hull_out: Vec::new(),
            decode_scratch: RefCell::default(),
            output: DetectOutput::default(),
            full_size: (0, 0),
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
        self.config.shapes = map.shapes();
        let ids: HashMap<u64, usize> = map
            .markers
            .iter()
            .filter_map(|m| {
                let shape = map.shape(m);
                self.config
                    .shapes
                    .iter()
                    .position(|s| s == shape)
                    .map(|i| (m.id, i))
            })
            .collect();
        let mut books = vec![IdBook::default(); self.config.shapes.len()];
        for (&id, &si) in &ids {
            books[si].push(self.config.shapes[si].grid, id);
        }
        for b in &mut books {
            b.entries.sort_unstable_by_key(|e| e.0);
        }
        self.books = books;
        self.valid_ids = Some(ids);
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
        let (w, h) = (on.width(), on.height());
        if (off.width(), off.height()) != (w, h) {
            return Err(Error::InvalidFrame(format!(
                "LED-on frame is {w}x{h} but LED-off frame is {}x{}",
                off.width(),
                off.height()
            )));
        }
        if let Some(cam) = self.lens.camera() {
            if (cam.width as usize, cam.height as usize) != (w, h) {
                return Err(Error::InvalidFrame(format!(
                    "frame is {w}x{h} but the camera is {}x{}",
                    cam.width, cam.height
                )));
            }
        }
        let mut times = StageTimes::default();
        let debug = self.config.debug;
        self.output.detections.clear();
        self.output.rejected.clear();

        self.full_size = (w, h);
        let half = self.config.segmentation != Segmentation::Full;
        // Sizes in pixels of the segmentation's image.
        let scaled = |v: u32| if half { v.div_ceil(2) } else { v };
        let t = Instant::now();
        self.output.saturated_px = match self.config.segmentation {
            Segmentation::HalfMean => {
                let margin = self.config.saturation_margin_px;
                self.threshold.difference_half(on, off, margin)
            }
            Segmentation::HalfMax => {
                let margin = self.config.saturation_margin_px;
                self.threshold.difference_half_max(on, off, margin)
            }
            Segmentation::Full => self.threshold.difference(on, off, self.config.smooth),
        };
        times.difference = t.elapsed();

        let t = Instant::now();
        let params = ThresholdParams {
            min_contrast: self.config.min_contrast,
            min_value: self.config.min_value,
            fraction_256: (self.config.threshold_fraction.clamp(0.0, 1.0) * 256.0) as u16,
            // At half resolution the margin is in the marked bins already.
            saturation_margin: if half {
                0
            } else {
                self.config.saturation_margin_px
            },
        };
        if half {
            self.threshold.binarize_half(params);
        } else {
            self.threshold.binarize(on, params);
        }
        times.threshold = t.elapsed();

        let t = Instant::now();
        self.components.label(
            &self.threshold.runs,
            &self.threshold.row_start,
            scaled(self.config.min_side_px),
            scaled(u32::from(self.config.join_gap_px)) as u16,
        );
        times.components = t.elapsed();

        let lut = self.lut;
        let img = LinearDiff::new(*on, *off, &lut);
        let components = std::mem::take(&mut self.components.components);
        for comp in &components {
            // One clock read a stage boundary: each stage ends where the
            // next begins.
            let t = Instant::now();
            let quad = self.quad_of(comp, on);
            let edges_from = Instant::now();
            times.quads += edges_from - t;
            let (quad, thickness) = match quad {
                Ok(q) => q,
                Err(reason) => {
                    if debug {
                        self.output.rejected.push(Rejection {
                            bbox: self.full_bbox(comp.bbox),
                            quad_px: None,
                            reason,
                        });
                    }
                    continue;
                }
            };
            let t = edges_from;
            let params = self.edge_params();
            let mut fit = self
                .edges
                .refine(&quad, thickness, &img, &self.lens, &params);
            // A lamp over a corner cuts it off the ring (its pixels are no
            // foreground): the quad then misses the hidden corner, and the
            // two sides through it fail, or (when enough of their
            // scanlines still find the edge) fit lines pulled towards the
            // cut. Try once more with the corner where those sides,
            // extended, meet, and keep that fit if the first failed or is
            // less sharp at its worst corner.
            let may_retry = matches!(fit, Ok(_) | Err(EdgeFailure::TooFewPoints { .. }));
            if may_retry && self.near_saturation(comp.bbox) {
                if let Some(q) = quad::uncut_corner(&quad, &self.hull_out, 2.5) {
                    let q = quad::order_quad(q);
                    if let Ok(f) = self.edges.refine(&q, thickness, &img, &self.lens, &params) {
                        let worst =
                            |f: &edges::EdgeFit| f.sigma_px.iter().fold(0.0f64, |m, &s| m.max(s));
                        let sharper = match &fit {
                            Ok(first) => worst(&f) < worst(first),
                            Err(_) => true,
                        };
                        if sharper {
                            fit = Ok(f);
                        }
                    }
                }
            }
            // A faint side far off axis loses scanlines to the noise: with a
            // map (every read then checked against its IDs), once more with
            // fewer points needed, if the corners stay near the quad's and
            // come out sharp.
            if matches!(fit, Err(EdgeFailure::TooFewPoints { .. }))
                && self.valid_ids.is_some()
                && self.config.relaxed_edge_fraction < self.config.min_edge_fraction
            {
                let relaxed = EdgeParams {
                    min_inlier_fraction: self.config.relaxed_edge_fraction,
                    ..params
                };
                if let Ok(f) = self
                    .edges
                    .refine(&quad, thickness, &img, &self.lens, &relaxed)
                {
                    let near = f
                        .corners_px
                        .iter()
                        .zip(&quad)
                        .all(|(a, b)| (a - b).norm() <= 3.0);
                    if near && f.sigma_px.iter().all(|&s| s <= 0.5) {
                        fit = Ok(f);
                    }
                }
            }
            let decode_from = Instant::now();
            times.edges += decode_from - t;
            let fit = match fit {
                Ok(f) if !f.corners_px.iter().all(|p| inside(p, w, h)) => {
                    if debug {
                        self.output.rejected.push(Rejection {
                            bbox: self.full_bbox(comp.bbox),
                            quad_px: Some(f.corners_px),
                            reason: RejectReason::TouchesBorder,
                        });
                    }
                    continue;
                }
                Ok(f) => f,
                Err(e) => {
                    if debug {
                        self.output.rejected.push(Rejection {
                            bbox: self.full_bbox(comp.bbox),
                            quad_px: Some(quad),
                            reason: RejectReason::Edge(e),
                        });
                    }
                    continue;
                }
            };
            let t = decode_from;
            let result = self.decode(&fit, thickness, &img);
            times.decode += t.elapsed();
            match result {
                Ok(d) => self.output.detections.push(d),
                Err(reason) => {
                    if debug {
                        self.output.rejected.push(Rejection {
                            bbox: self.full_bbox(comp.bbox),
                            quad_px: Some(fit.corners_px),
                            reason,
                        });
                    }
                }
            }
        }
        self.components.components = components;
        self.output.times = times;
        Ok(&self.output)
    }

    /// Ring test, hull and largest quad of one component; also the frame's
    /// apparent thickness in pixels.
    fn quad_of(
        &mut self,
        comp: &components::Component,
        on: &GrayFrame<'_>,
    ) -> std::result::Result<([Point2<f64>; 4], f64), RejectReason> {
        let [x0, y0, x1, y1] = comp.bbox;
        // A candidate at the border may be a marker cut by it: it must then
        // pass every edge and decode check, and its corners must lie inside
        // the image (checked after the edge fit).
        quad::hull(
            comp,
            &self.threshold.runs,
            &mut self.hull_scratch,
            &mut self.hull_out,
        );
        // At half resolution, bin x spans pixels 2x and 2x + 1, so its
        // centre is pixel 2x + 0.5 and its boundary x - 0.5 pixel 2x - 0.5:
        // the hull, and all from it, in full-resolution pixels.
        // A last bin of an odd width or height holds one pixel column or
        // row: the hull stops at the frame's edge.
        let bin_px = if !self.threshold.half_resolution() {
            1.0
        } else {
            let (w, h) = self.full_size;
            let (right, bottom) = (w as f64 - 0.5, h as f64 - 0.5);
            for p in &mut self.hull_out {
                *p = Point2::new((2.0 * p.x + 0.5).min(right), (2.0 * p.y + 0.5).min(bottom));
            }
            4.0
        };
        let pixels = f64::from(comp.pixels) * bin_px;
        let Some((q, area)) = quad::quad_corners(&self.hull_out) else {
            return Err(RejectReason::NoQuad);
        };
        let hull_area = polygon_area(&self.hull_out);
        let fill = pixels / hull_area.max(1.0);
        if fill > self.config.max_fill {
            return Err(RejectReason::NotARing { fill });
        }
        let coverage = area / hull_area.max(1.0);
        if coverage < self.config.min_quad_coverage {
            return Err(RejectReason::PoorQuad { coverage });
        }
        // Saturation anywhere on the ring makes its edges unreliable.
        let tiles = &self.threshold;
        let tile = tiles.tile;
        let tx0 = usize::from(x0) / tile;
        let tx1 = usize::from(x1) / tile;
        let ty0 = usize::from(y0) / tile;
        let ty1 = usize::from(y1) / tile;
        let any_sat_tile =
            (ty0..=ty1).any(|j| (tx0..=tx1).any(|i| tiles.tile_saturated[j * tiles.tiles_x + i]));
        if any_sat_tile {
            let runs = &self.threshold.runs;
            let sat = comp.runs.iter().any(|&r| {
                let r = runs[r as usize];
                (r.x0..=r.x1).any(|x| tiles.saturated_at(on, usize::from(x), usize::from(r.y)))
            });
            if sat {
                return Err(RejectReason::Saturated);
            }
        }
        let q = quad::order_quad(q);
        let perimeter: f64 = (0..4).map(|k| (q[(k + 1) % 4] - q[k]).norm()).sum();
        let thickness = (pixels / perimeter.max(1.0)).clamp(1.0, 20.0);
        Ok((q, thickness))
    }

    /// The edge stage's parameters from the configuration.
    fn edge_params(&self) -> EdgeParams {
        let c = &self.config;
        EdgeParams {
            window_px: c.edge_window_px,
            corner_margin_px: 1.5,
            min_inlier_fraction: c.min_edge_fraction,
            min_step: 2.0,
            passes: c.edge_passes,
            max_samples: c.edge_samples,
            along_half_taps: c.edge_along_half_taps,
        }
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

    /// Whether a tile within one tile of the bounding box holds saturated
    /// pixels of the LED-on frame.
    fn near_saturation(&self, bbox: [u16; 4]) -> bool {
        let t = &self.threshold;
        let [x0, y0, x1, y1] = bbox.map(|v| usize::from(v) / t.tile);
        let (tx1, ty1) = ((x1 + 1).min(t.tiles_x - 1), (y1 + 1).min(t.tiles_y - 1));
        (y0.saturating_sub(1)..=ty1)
            .any(|j| (x0.saturating_sub(1)..=tx1).any(|i| t.tile_saturated[j * t.tiles_x + i]))
    }

    /// Decodes a refined quad against the candidate shapes, the one whose
    /// frame width best explains the quad's first; with a map, a read
    /// whose ID the map gives the shape just read ends the search (the
    /// other shapes could only rank by margin beside it).
    fn decode(
        &self,
        fit: &edges::EdgeFit,
        thickness_px: f64,
        img: &LinearDiff<'_>,
    ) -> std::result::Result<Detection, RejectReason> {
        let h = SquareHomography::from_corners(&fit.corners_ideal)
            .ok_or(RejectReason::Edge(EdgeFailure::Degenerate))?;
        let params = DecodeParams {
            min_contrast: 4.0,
            min_margin: self.config.min_margin,
            psf_sigma_px: self.config.psf_sigma_px,
            frame_plane: self.config.frame_plane,
        };
        let mut last_err = RejectReason::Decode(DecodeFailure::CornerRule);
        // A clean read of an ID the map lacks is some other marker: it is
        // not read softly into the nearest map ID.
        let mut confident_unknown = false;
        let mut best: Option<((bool, f64), usize, decode::GridRead, crate::marker::Decoded)> = None;
        // The shape whose frame width best explains the quad's is read
        // first; a read whose ID the map gives that very shape settles it.
        let mut order = [0usize; MAX_SHAPES];
        let mut guard = self.decode_scratch.borrow_mut();
        let DecodeScratch {
            read: scratch,
            points,
        } = &mut **guard;
        let (mut slot, mut best_slot) = (0usize, None);
        let shapes = self.shape_order(fit, thickness_px, &mut order);
        let rest = MAX_SHAPES..self.config.shapes.len().max(MAX_SHAPES);
        for si in order[..shapes].iter().copied().chain(rest) {
            let shape = &self.config.shapes[si];
            let sampler = GridSampler {
                h,
                shape,
                img,
                lens: &self.lens,
            };
            let read = match sampler.read(&params, &mut points[slot], scratch) {
                Ok(r) => r,
                Err(e) => {
                    last_err = RejectReason::Decode(e);
                    continue;
                }
            };
            let Some(decoded) = read.sampled.decode() else {
                last_err = RejectReason::Decode(DecodeFailure::CornerRule);
                continue;
            };
            // With a map, the ID must be in it. Its type in the map should be
            // the shape read; the two types' cells sit at nearly the same
            // fractions of the edge, so a read with the other shape still
            // counts, ranked below a read with the map's own shape.
            let shape_matches = match &self.valid_ids {
                Some(valid) => match valid.get(&decoded.id) {
                    Some(&s) => s == si,
                    None => {
                        last_err = RejectReason::UnknownId(decoded.id);
                        confident_unknown = true;
                        continue;
                    }
                },
                None => true,
            };
            let rank = (shape_matches, read.margin);
            if best
                .as_ref()
                .is_none_or(|(r, ..)| (rank.0 && !r.0) || (rank.0 == r.0 && rank.1 > r.1))
            {
                best = Some((rank, si, read, decoded));
                best_slot = Some(slot);
                slot = 1 - slot;
            }
            if rank.0 && self.valid_ids.is_some() {
                break;
            }
        }
        let (si, read, decoded) = match best {
            Some((_, si, read, decoded)) => (si, read, decoded),
            // A soft read leaves no points: best_slot stays None.
            None if self.config.soft_decode && !confident_unknown && !self.books.is_empty() => {
                self.decode_soft(h, img).map_err(|e| match e {
                    // Nothing read better than the hard read's failure.
                    RejectReason::Decode(DecodeFailure::Ambiguous) => e,
                    _ => last_err.clone(),
                })?
            }
            None => return Err(last_err),
        };
        // Cell centres are measured for the chosen reading only.
        let shape = &self.config.shapes[si];
        let sampler = GridSampler {
            h,
            shape,
            img,
            lens: &self.lens,
        };
        let read_points = best_slot.map(|i| &points[i]);
        let k = decoded.rotation;
        let n = shape.grid;
        // Corner i of the upright marker is quad corner (i - k) mod 4.
        let corner = |i: usize| (i + 4 - usize::from(k)) % 4;
        let corners_px = [0, 1, 2, 3].map(|i| fit.corners_px[corner(i)]);
        let corner_sigma_px = [0, 1, 2, 3].map(|i| fit.sigma_px[corner(i)]);
        let mut cells_px = Vec::with_capacity(read.sampled.bits().count_ones() as usize);
        for r in 0..n {
            for c in 0..n {
                if !read.sampled.get(r, c) {
                    continue;
                }
                if let Some((centre_px, noise_px)) = sampler.cell_centroid(r, c, &read, read_points)
                {
                    let sigma_px = noise_px.hypot(self.config.cell_model_sigma_px);
                    // Sampled (r, c) turned clockwise k times.
                    let (mut ur, mut uc) = (r, c);
                    for _ in 0..k {
                        (ur, uc) = (uc, n - 1 - ur);
                    }
                    cells_px.push(CellObservation {
                        row: ur,
                        col: uc,
                        centre_px,
                        sigma_px,
                    });
                }
            }
        }
        Ok(Detection {
            id: decoded.id,
            grid: n,
            cells: read.sampled.rotated_cw(k),
            corners_px,
            corner_sigma_px,
            cells_px,
            score: read.margin,
            guided: false,
        })
    }
}

/// Most shapes ordered by [`Detector::shape_order`]; any beyond are tried
/// last, in the configuration's order.
const MAX_SHAPES: usize = 8;

impl Detector {
    /// The configured shapes' indices into `order`, nearest first in the
    /// width of the frame: the quad's apparent frame thickness against each
    /// shape's frame at the quad's mean side (`frame_m / edge_m` of it),
    /// widened by [`DetectorConfig::ring_broadening_px`]. Returns how many
    /// were written.
    fn shape_order(
        &self,
        fit: &edges::EdgeFit,
        thickness_px: f64,
        order: &mut [usize; MAX_SHAPES],
    ) -> usize {
        let n = self.config.shapes.len().min(MAX_SHAPES);
        let c = &fit.corners_px;
        let side = (0..4).map(|k| (c[(k + 1) % 4] - c[k]).norm()).sum::<f64>() / 4.0;
        let mut key = [0f64; MAX_SHAPES];
        for (k, shape) in self.config.shapes.iter().take(n).enumerate() {
            order[k] = k;
            let expected = shape.frame_m / shape.edge_m * side + self.config.ring_broadening_px;
            key[k] = (thickness_px - expected).abs();
        }
        order[..n].sort_by(|&a, &b| key[a].total_cmp(&key[b]));
        n
    }

    /// Soft read of a quad against each shape's map IDs; the one clear
    /// reading, or why there is none.
    fn decode_soft(
        &self,
        h: SquareHomography,
        img: &LinearDiff<'_>,
    ) -> std::result::Result<(usize, decode::GridRead, crate::marker::Decoded), RejectReason> {
        let params = SoftParams {
            min_separation: self.config.min_separation,
            min_contrast_sigmas: self.config.soft_min_contrast,
        };
        let mut err = RejectReason::Decode(DecodeFailure::Ambiguous);
        let mut found: Option<(usize, decode::SoftRead)> = None;
        for (si, shape) in self.config.shapes.iter().enumerate() {
            let Some(book) = self.books.get(si) else {
                continue;
            };
            let sampler = GridSampler {
                h,
                shape,
                img,
                lens: &self.lens,
            };
            match sampler.read_soft(&params, book) {
                Ok(r) => match &found {
                    // Two shapes reading two different IDs: neither is sure.
                    Some((_, f)) if f.decoded.id != r.decoded.id => {
                        return Err(RejectReason::Decode(DecodeFailure::Ambiguous));
                    }
                    Some((_, f)) if f.separation >= r.separation => {}
                    _ => found = Some((si, r)),
                },
                Err(e) => err = RejectReason::Decode(e),
            }
        }
        let (si, r) = found.ok_or(err)?;
        Ok((si, r.read, r.decoded))
    }
}

/// Whether a pixel position lies inside a `w` x `h` image (pixel centres
/// are integers, so the image spans -0.5 .. size - 0.5).
fn inside(p: &Point2<f64>, w: usize, h: usize) -> bool {
    p.x >= -0.5 && p.y >= -0.5 && p.x < w as f64 - 0.5 && p.y < h as f64 - 0.5
}

fn polygon_area(p: &[Point2<f64>]) -> f64 {
    let n = p.len();
    let mut s = 0.0;
    for i in 0..n {
        let (a, b) = (p[i], p[(i + 1) % n]);
        s += a.x * b.y - b.x * a.y;
    }
    s.abs() * 0.5
}
