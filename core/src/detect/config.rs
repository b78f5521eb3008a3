//! [`DetectorConfig`], the detector's tunables, and [`Segmentation`], the
//! resolution its segmentation stages run at.

use crate::marker::MarkerType;

/// Tunables of the detector, one struct per stage. Every field documents
/// its trade-off.
#[derive(Debug, Clone)]
pub struct DetectorConfig {
    /// Marker shapes to look for. Default: the small and large types of
    /// FORMATS.md §2. Replaced by the map's shapes in [`Detector::set_map`](super::Detector::set_map).
    pub shapes: Vec<MarkerType>,
    /// The camera's output gamma (2.2 for most cameras, 1.0 for a linear
    /// sensor), unless the camera model given to [`Detector::set_camera`](super::Detector::set_camera)
    /// states its own. Sub-pixel work undoes it; a wrong value biases corners by a
    /// fraction of a pixel outwards (too low) or inwards (too high).
    pub gamma: f32,
    /// Segmentation ([`SegmentConfig`]).
    pub segment: SegmentConfig,
    /// Candidates ([`CandidateConfig`]).
    pub candidate: CandidateConfig,
    /// Sub-pixel edges ([`EdgeConfig`]).
    pub edges: EdgeConfig,
    /// Decoding ([`DecodeConfig`]).
    pub decode: DecodeConfig,
    /// The map-guided search ([`GuidedConfig`]).
    pub guided: GuidedConfig,
    /// Keep every dropped candidate with its reason in [`DetectOutput::rejected`](super::DetectOutput::rejected).
    pub debug: bool,
}

/// Segmentation: the difference image, its local threshold, and the foreground pieces joined into candidates.
#[derive(Debug, Clone)]
pub struct SegmentConfig {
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
    /// Foreground pieces up to this many pixels apart join into one
    /// candidate: a faint, thin ring that the threshold broke stays whole.
    /// More joins more noise to the rings. Default 0 (plain 8-connectivity).
    pub join_gap_px: u16,
}

/// Candidates: which foreground components are worth a quad.
#[derive(Debug, Clone)]
pub struct CandidateConfig {
    /// Least bounding box side of a candidate, pixels. Default 10: a small
    /// marker whose frame is about 2 px wide is about 30 px across.
    pub min_side_px: u32,
    /// Most foreground fraction of a candidate's hull: rings are hollow,
    /// lamps and sun patches are not. Default 0.6.
    pub max_fill: f64,
    /// Least fraction of a candidate's hull that its best quad covers.
    /// Default 0.7.
    pub min_quad_coverage: f64,
}

/// Sub-pixel edges: the scanlines across each side of a quad and the line fits to them.
#[derive(Debug, Clone)]
pub struct EdgeConfig {
    /// Half-width of the edge search, pixels. Default 3.
    pub window_px: f64,
    /// Edge search passes: 2 re-centres the scanlines on the first fit
    /// (slightly more robust on strongly curved edges, twice the cost).
    /// Default 1.
    pub passes: usize,
    /// Most scanlines (edge points) a side: more averages noise down,
    /// costs time. At most 64 are used. Default 32.
    pub samples: usize,
    /// Pixels averaged on each side of an edge scanline, along the edge:
    /// 1 averages three neighbouring scanlines (noise down by the root of
    /// 3, unbiased on straight edges, three times the reads); 0 reads the
    /// scanline alone. Default 1.
    pub along_half_taps: usize,
    /// Least fraction of each side's scanlines with a good edge point;
    /// guards against occluded and cut markers. Default 0.6.
    pub min_fraction: f64,
    /// With a map, a candidate whose sides fail `edges.min_fraction` is
    /// tried once more needing only this fraction (faint sides far off axis
    /// lose scanlines to the noise), kept if its corners stay within 3 px of
    /// the quad's and their sigmas within 0.5 px; its read is then checked
    /// against the map's IDs like any other. Default 0.45; at or above
    /// `edges.min_fraction` there is no retry.
    pub relaxed_fraction: f64,
    /// Once a marker is read and a map gives its type, the sides of a
    /// frame that images under 4 px wide are placed from the centre of the
    /// bar each images as, less half the frame's width (the steepest rise
    /// of a blurred bar lies outside its edge: 0.36 px at a 2 px frame
    /// under a blur of σ 1.2 px). It takes a call 2.3 times the
    /// instructions (docs/PERFORMANCE.md), so it is the survey's, not the
    /// live pipeline's: default false ([`DetectorConfig::survey_grade`]).
    pub bar_centres: bool,
}

/// Decoding: the cells read against the frame, hard and soft.
#[derive(Debug, Clone)]
pub struct DecodeConfig {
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
    /// Judge each cell and gap against the frame's brightness beside it (a
    /// plane fitted to the frame's samples, its tilt shrunk by twice its
    /// standard error) instead of the frame's median: LED fall-off and
    /// vignetting tilt a marker far off axis. Default on.
    pub frame_plane: bool,
    /// Least decision margin (0..1) of the weakest cell or gap. Default 0.25.
    pub min_margin: f64,
    /// Take the pull of the light's gradient across a marker (the frame
    /// plane's slope: LED fall-off, vignetting) out of each set cell's
    /// centroid, which it moves towards the brighter side. Default false
    /// ([`DetectorConfig::survey_grade`]).
    pub cell_light_gradient: bool,
    /// With a map, a quad whose cells do not read one by one (cells of 1-2
    /// px far off axis, blurred into their gaps) is read softly: each cell
    /// averaged over its footprint, then the best-fitting of the map's IDs
    /// and turns, if it stands clear of all others. Default on.
    pub soft: bool,
    /// Least gain in squared residual, in noise variances, of the soft
    /// read's best (ID, turn) over the runner-up. Higher refuses more faint
    /// markers; lower risks a wrong ID. Default 30.
    pub min_separation: f64,
    /// Least set-minus-blank level of a soft read, in noise sigmas.
    /// Default 4.
    pub soft_min_contrast: f64,
}

/// The map-guided search: the fit of a predicted marker's whole pattern.
#[derive(Debug, Clone)]
pub struct GuidedConfig {
    /// Least brightness of a guided fit ([`Detector::find_predicted`](super::Detector::find_predicted))
    /// over its standard error: a matched fit of the whole pattern, so a
    /// marker whose cells are too faint to read one by one still stands
    /// far out of the noise. Lower accepts fainter markers, and an occluded
    /// one sooner. Default 6 (a fit to pure Gaussian noise reaches it about
    /// once in 10^9; the evenness and parts checks refuse a covered
    /// marker).
    pub min_sigmas: f64,
    /// Farthest a guided fit's corner may lie from the fix's prediction,
    /// pixels: a small marker far off axis is predicted to a pixel or two
    /// by a fix from a few markers. Default 2.5.
    pub max_shift_px: f64,
    /// Largest mean squared residual of a guided fit over the marker, in
    /// noise variances: more is something else there (a lamp's rim, a
    /// glowing occluder). Default 3.
    pub max_chi2: f64,
    /// Largest predicted side for a guided fit, pixels (its cost grows with
    /// the area). A marker this large is usually read the usual way, but
    /// under weak light its thin frame's edges can drown in the noise
    /// while its whole pattern still stands out. Default 160.
    pub max_side_px: f64,
    /// Most predicted markers fitted in one call (each costs about a
    /// millisecond): a bound on a pair's time however dense the map. The
    /// nearest to the image centre go first. Default 32.
    pub max_markers: usize,
}

/// Resolution of the segmentation stages ([`SegmentConfig::segmentation`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Segmentation {
    /// Every pixel, the difference smoothed when
    /// [`SegmentConfig::smooth`].
    Full,
    /// Bins of 2 x 2 pixels, each the mean of its four differences (no
    /// further smoothing): a quarter of the pixels to threshold, run and
    /// label. Thresholds keep their tiles of 8 x 8 pixels, sizes
    /// (`candidate.min_side_px`, `segment.join_gap_px`) are halved rounding up, saturation
    /// is found at full resolution and its margin kept in pixels (a bin
    /// all of whose pixels lie within `segment.saturation_margin_px` of a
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
            segment: SegmentConfig::default(),
            candidate: CandidateConfig::default(),
            edges: EdgeConfig::default(),
            decode: DecodeConfig::default(),
            guided: GuidedConfig::default(),
            debug: false,
        }
    }
}

impl DetectorConfig {
    /// The survey's geometry on top of `self`: thin frames' sides from
    /// their bars ([`EdgeConfig::bar_centres`]) and the cells' centroids
    /// corrected for the light's gradient
    /// ([`DecodeConfig::cell_light_gradient`]), for markers whose type the
    /// map gives. Corners lose their outward bias (+0.21 to +0.01 px on
    /// `hostile-views`) for 2.3 times the instructions a call.
    pub fn survey_grade(mut self) -> Self {
        self.edges.bar_centres = true;
        self.decode.cell_light_gradient = true;
        self
    }
}

impl Default for SegmentConfig {
    fn default() -> Self {
        SegmentConfig {
            min_contrast: 6,
            min_value: 3,
            threshold_fraction: 0.4,
            smooth: true,
            segmentation: Segmentation::HalfMean,
            saturation_margin_px: 1,
            join_gap_px: 0,
        }
    }
}

impl Default for CandidateConfig {
    fn default() -> Self {
        CandidateConfig {
            min_side_px: 10,
            max_fill: 0.6,
            min_quad_coverage: 0.7,
        }
    }
}

impl Default for EdgeConfig {
    fn default() -> Self {
        EdgeConfig {
            window_px: 3.0,
            passes: 1,
            samples: 32,
            along_half_taps: 1,
            min_fraction: 0.6,
            relaxed_fraction: 0.45,
            bar_centres: false,
        }
    }
}

impl Default for DecodeConfig {
    fn default() -> Self {
        DecodeConfig {
            psf_sigma_px: 0.8,
            ring_broadening_px: 0.9,
            cell_model_sigma_px: 0.05,
            frame_plane: true,
            min_margin: 0.25,
            cell_light_gradient: false,
            soft: true,
            min_separation: 30.0,
            soft_min_contrast: 4.0,
        }
    }
}

impl Default for GuidedConfig {
    fn default() -> Self {
        GuidedConfig {
            min_sigmas: 6.0,
            max_shift_px: 2.5,
            max_chi2: 3.0,
            max_side_px: 160.0,
            max_markers: 32,
        }
    }
}
