//! The survey: every marker's pose measured from walks under them, by
//! bundle adjustment over all camera poses and all marker poses, from a
//! few anchors whose poses are known.
//!
//! Three steps:
//! 1. `init`: the anchors (and any marker the start map holds) solve the
//!    cameras that see them; each camera places the markers it sees that
//!    are not known yet (the marker's own IPPE pose through the camera's).
//!    A marker is placed once three cameras agree on it, and it helps to
//!    solve the next cameras: the known region grows along the walk. Where
//!    the map has two types of one grid, the size is the one under which
//!    the cameras agree (a wrong size puts each camera's estimate at its
//!    own place along the ray). Estimates far from a marker's others are
//!    the same ID seen in two places.
//! 2. `adjust`: sparse Levenberg–Marquardt over every camera and every
//!    non-anchor marker, the reprojection error of each corner and set
//!    cell weighted by the detector's sigmas, with a Huber loss; the
//!    cameras are eliminated (Schur complement) and the markers' reduced
//!    system is solved by sparse Cholesky. Points far beyond the loss
//!    (a misread) are dropped and the adjustment run again.
//! 3. The report: each marker's pose with its covariance (the reduced
//!    system's inverse, scaled by the residuals' variance factor), what was
//!    seen too few times or is weakly constrained, the duplicates, and the
//!    markers of the start map the walk moved.

mod adjust;
mod init;

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Matrix6};

use crate::camera::CameraModel;
use crate::detection::Detection;
use crate::map::{BuildingMap, MarkerUncertainty, PlacedMarker};

/// One frame pair of a walk, as its detections.
#[derive(Debug, Clone, PartialEq)]
pub struct SurveyFrame {
    /// Name of the pair (its file stem), for the report.
    pub stem: String,
    /// What the detector read in it.
    pub detections: Vec<Detection>,
}

/// Settings of a survey.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurveyConfig {
    /// Most Levenberg–Marquardt iterations of one adjustment. Default 200:
    /// without a ceiling prior a floor's bowl is a weak mode that takes
    /// 60 or more.
    pub max_iterations: usize,
    /// Where the Huber loss turns linear, in sigmas of a point.
    pub huber_sigmas: f64,
    /// A point whose error exceeds this many sigmas at the adjustment's end
    /// is dropped as a misread and the adjustment run again.
    pub outlier_sigmas: f64,
    /// Smallest sigma of a point, pixels (the detector's may be smaller).
    pub min_sigma_px: f64,
    /// Cameras that must agree on a marker before it is placed.
    pub min_estimates: usize,
    /// A marker seen in fewer frames is reported as seen too few times.
    pub min_frames: usize,
    /// A marker whose position's one sigma exceeds this (any axis), metres,
    /// is reported as weakly constrained.
    pub weak_sigma_m: f64,
    /// A marker whose position's one sigma exceeds this (any axis),
    /// metres, is not placed at all: too weakly constrained to trust.
    pub reject_sigma_m: f64,
    /// An estimate this far from the others of its marker, metres, is the
    /// same ID in another place.
    pub duplicate_m: f64,
    /// A marker of the start map that the survey puts farther than this
    /// from where the start map had it, metres (and beyond five sigmas),
    /// is reported as moved.
    pub moved_m: f64,
    /// Estimate each marker type's corner bias (the detector's corners sit
    /// a fraction of a pixel out from or in from the true ones; unmodelled,
    /// that bias makes every marker look nearer than it is and shrinks and
    /// bends a large survey).
    pub estimate_corner_bias: bool,
    /// The detector's cell centres are points beside the corners, their
    /// sigmas this many times the detector's; `None`: the corners alone (a
    /// detection read from pairs has cells; a detection record, as a
    /// wearable sends it or a session recording keeps it, has none).
    /// Default 6: at their own sigmas the cells' bias, which the adjustment
    /// does not model, outweighs the corners; left out, nothing but the
    /// corners' bias model sets a marker's size, which corner anchors in
    /// hostile light leave loose (docs/ACCURACY.md, "Survey"). A marker's
    /// first placement, from single views, takes them either way.
    pub cell_sigma_factor: Option<f64>,
    /// Hold the markers near one horizontal ceiling plane per floor (the
    /// plane through the floor's anchors), facing down.
    pub ceiling_plane: Option<CeilingPrior>,
}

/// The prior that a floor's markers lie on one horizontal ceiling plane
/// and face straight down.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CeilingPrior {
    /// One sigma of a marker's height about the plane, metres.
    pub sigma_m: f64,
    /// One sigma of a marker's tilt from facing straight down, radians.
    pub sigma_rad: f64,
}

impl Default for SurveyConfig {
    fn default() -> Self {
        SurveyConfig {
            max_iterations: 200,
            huber_sigmas: 3.0,
            outlier_sigmas: 12.0,
            min_sigma_px: 0.02,
            min_estimates: 3,
            min_frames: 5,
            weak_sigma_m: 0.002,
            reject_sigma_m: 0.02,
            duplicate_m: 0.25,
            moved_m: 0.005,
            estimate_corner_bias: true,
            cell_sigma_factor: Some(6.0),
            ceiling_plane: None,
        }
    }
}

/// A marker as the survey measured it.
#[derive(Debug, Clone, PartialEq)]
pub struct SurveyedMarker {
    /// The marker, placed where the survey puts it (anchors where the
    /// start map has them).
    pub marker: PlacedMarker,
    /// Whether it was held fixed.
    pub anchor: bool,
    /// Frames whose detections of it the adjustment used.
    pub frames: usize,
    /// RMS of its points' errors at the end, in sigmas.
    pub rms_sigmas: f64,
    /// Covariance of its pose, order `[tx, ty, tz, rx, ry, rz]` (m²,
    /// rad²; rotation as a small rotation vector in the floor frame); zero
    /// for an anchor.
    pub covariance: Matrix6<f64>,
    /// Where the start map had it, if it did.
    pub start: Option<Isometry3<f64>>,
}

impl SurveyedMarker {
    /// One sigma of the position along the floor's x, y and z, metres.
    pub fn position_sigma_m(&self) -> [f64; 3] {
        Self::sigmas_of(&self.covariance).0
    }

    /// One sigma of the rotation about its worst axis, radians.
    pub fn rotation_sigma_rad(&self) -> f64 {
        Self::sigmas_of(&self.covariance).1
    }

    /// The position sigmas per axis and the worst rotation sigma of a
    /// covariance.
    fn sigmas_of(covariance: &Matrix6<f64>) -> ([f64; 3], f64) {
        let r = covariance.fixed_view::<3, 3>(3, 3).into_owned();
        (
            [0, 1, 2].map(|i| covariance[(i, i)].max(0.0).sqrt()),
            r.symmetric_eigenvalues().max().max(0.0).sqrt(),
        )
    }

    /// How far it is from where the start map had it, metres.
    pub fn moved_by_m(&self) -> Option<f64> {
        self.start.map(|s| {
            (s.translation.vector - self.marker.floor_from_marker.translation.vector).norm()
        })
    }
}

/// An ID read in two places.
#[derive(Debug, Clone, PartialEq)]
pub struct Duplicate {
    /// The ID.
    pub id: u64,
    /// Where the survey puts the marker (the place most cameras saw).
    pub kept_m: [f64; 3],
    /// Where the other reads put it.
    pub other_m: [f64; 3],
    /// Frames that read it at the other place (left out of the survey).
    pub frames: usize,
}

/// What a survey found.
#[derive(Debug, Clone, PartialEq)]
pub struct Survey {
    /// The start map with every marker surveyed placed where the survey
    /// puts it (anchors unchanged, markers not seen as they were).
    pub map: BuildingMap,
    /// Every marker surveyed (anchors included), by ID.
    pub markers: Vec<SurveyedMarker>,
    /// IDs read in two places.
    pub duplicates: Vec<Duplicate>,
    /// IDs read but never placed: no camera that saw them was solved, or
    /// the cameras never agreed on them.
    pub unplaced: Vec<u64>,
    /// IDs the adjustment could not pin down (a sigma beyond
    /// [`SurveyConfig::reject_sigma_m`]): left out of the map (or, if the
    /// start map had them, left as it had them).
    pub too_weak: Vec<u64>,
    /// Markers of the start map that no frame saw.
    pub not_seen: Vec<u64>,
    /// Frames with a camera pose, of all frames.
    pub frames_solved: usize,
    /// Frames given.
    pub frames_total: usize,
    /// Points in the final adjustment.
    pub points: usize,
    /// Points dropped as misreads.
    pub points_dropped: usize,
    /// Levenberg–Marquardt iterations, all adjustments together.
    pub iterations: usize,
    /// RMS of every point's error at the end, pixels.
    pub rms_px: f64,
    /// The residuals' variance factor (1 when the detector's sigmas are
    /// right); the covariances are scaled by it.
    pub variance_factor: f64,
    /// By marker type of the start map (the first three): the corners'
    /// outward bias the adjustment estimated, pixels, as `(at the image
    /// centre, growth to the end of the half diagonal)`: the bias at a
    /// corner is `centre + growth * (r / half diagonal)^2` (`None`: not
    /// estimated).
    pub corner_bias_px: Vec<Option<[f64; 3]>>,
}

impl Survey {
    /// Markers seen in fewer than `config.min_frames` frames.
    pub fn seen_too_few(&self, config: &SurveyConfig) -> Vec<u64> {
        self.markers
            .iter()
            .filter(|m| !m.anchor && m.frames < config.min_frames)
            .map(|m| m.marker.id)
            .collect()
    }

    /// Markers whose position's sigma exceeds `config.weak_sigma_m`.
    pub fn weakly_constrained(&self, config: &SurveyConfig) -> Vec<u64> {
        self.markers
            .iter()
            .filter(|m| {
                !m.anchor
                    && m.position_sigma_m()
                        .iter()
                        .any(|&s| s > config.weak_sigma_m)
            })
            .map(|m| m.marker.id)
            .collect()
    }

    /// Markers of the start map (not anchors) that the survey moved by
    /// more than `config.moved_m` and five sigmas, with the distance.
    pub fn moved(&self, config: &SurveyConfig) -> Vec<(u64, f64)> {
        self.markers
            .iter()
            .filter(|m| !m.anchor)
            .filter_map(|m| {
                let d = m.moved_by_m()?;
                let sigma = m
                    .position_sigma_m()
                    .iter()
                    .map(|s| s * s)
                    .sum::<f64>()
                    .sqrt();
                (d > config.moved_m && d > 5.0 * sigma).then_some((m.marker.id, d))
            })
            .collect()
    }
}

/// Why a survey cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SurveyError {
    /// Fewer than three anchors.
    #[error("a survey needs at least three anchors, got {0}")]
    TooFewAnchors(usize),
    /// An anchor the start map does not hold.
    #[error("anchor {0} is not in the start map (an anchor's pose must be known)")]
    AnchorNotInMap(u64),
    /// No frame sees an anchor well enough for a camera pose.
    #[error(
        "no frame pair sees the anchors well enough to place its camera; walk under the anchors"
    )]
    NoAnchoredFrame,
    /// The reduced system could not be solved.
    #[error("the adjustment failed: {0}")]
    Adjustment(String),
}

/// Checks that `anchors` are three or more markers of `start` (before
/// any walk is read).
pub fn check_anchors(start: &BuildingMap, anchors: &[u64]) -> Result<(), SurveyError> {
    if anchors.len() < 3 {
        return Err(SurveyError::TooFewAnchors(anchors.len()));
    }
    if let Some(&id) = anchors.iter().find(|&&id| start.marker(id).is_none()) {
        return Err(SurveyError::AnchorNotInMap(id));
    }
    Ok(())
}

/// Surveys the markers of `frames` (one or more walks, in order) seen
/// through `camera`, from `start` (marker types, floors, the anchors, and
/// any other marker roughly placed) with `anchors` held fixed.
pub fn survey(
    start: &BuildingMap,
    camera: &CameraModel,
    frames: &[SurveyFrame],
    anchors: &[u64],
    config: &SurveyConfig,
) -> Result<Survey, SurveyError> {
    check_anchors(start, anchors)?;
    let placed = init::place(start, camera, frames, anchors, config);
    if placed.cameras.iter().all(Option::is_none) {
        return Err(SurveyError::NoAnchoredFrame);
    }
    let adjusted = adjust::adjust(start, camera, frames, &placed, config)?;

    let mut markers: BTreeMap<u64, PlacedMarker> =
        start.markers.iter().map(|m| (m.id, m.clone())).collect();
    let mut surveyed = Vec::new();
    let mut too_weak = Vec::new();
    for (k, m) in placed.markers.iter().enumerate() {
        let sigma = &adjusted.covariances[k];
        if !m.anchor
            && (0..3).any(|i| {
                // A NaN sigma is as untrustworthy as a huge one.
                sigma[(i, i)].is_nan() || sigma[(i, i)] > config.reject_sigma_m.powi(2)
            })
        {
            too_weak.push(m.marker.id);
            continue;
        }
        let mut marker = m.marker.clone();
        marker.floor_from_marker = adjusted.poses[k];
        marker.uncertainty = (!m.anchor).then(|| {
            let s = SurveyedMarker::sigmas_of(sigma);
            MarkerUncertainty {
                position_sigma_m: s.0,
                rotation_sigma_rad: s.1,
                frames: adjusted.frames[k] as u64,
            }
        });
        markers.insert(marker.id, marker.clone());
        surveyed.push(SurveyedMarker {
            marker,
            anchor: m.anchor,
            frames: adjusted.frames[k],
            rms_sigmas: adjusted.rms_sigmas[k],
            covariance: adjusted.covariances[k],
            start: start.marker(m.marker.id).map(|s| s.floor_from_marker),
        });
    }
    let seen: std::collections::HashSet<u64> = frames
        .iter()
        .flat_map(|f| f.detections.iter().map(|d| d.id))
        .collect();
    let not_seen = start
        .markers
        .iter()
        .filter(|m| !seen.contains(&m.id))
        .map(|m| m.id)
        .collect();
    let mut map = BuildingMap::new(
        start.building.clone(),
        start.name.clone(),
        start.marker_types.clone(),
        start.floors.clone(),
        markers.into_values().collect(),
    );
    map.anchor = start.anchor;
    Ok(Survey {
        map,
        markers: surveyed,
        duplicates: placed.duplicates,
        unplaced: placed.unplaced,
        too_weak,
        not_seen,
        frames_solved: adjusted.cameras,
        frames_total: frames.len(),
        points: adjusted.points,
        points_dropped: adjusted.points_dropped,
        iterations: adjusted.iterations,
        rms_px: adjusted.rms_px,
        variance_factor: adjusted.variance_factor,
        corner_bias_px: adjusted.corner_bias_px,
    })
}

#[cfg(test)]
mod tests;
