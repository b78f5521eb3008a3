//! What a pose solve returns: a [`Fix`] (place, orientation, floor, zones,
//! uncertainty, which markers were used and dropped) or why there is none
//! ([`NoFix`]).

use std::fmt;

use nalgebra::{Isometry3, Matrix6};

/// The camera's fix in one frame pair.
#[derive(Debug, Clone, PartialEq)]
pub struct Fix {
    /// Index of the floor into `BuildingMap::floors`.
    pub floor_index: usize,
    /// The camera's pose in the floor frame F: maps camera-frame points into
    /// F, so its translation is the camera centre in F (FORMATS.md §1).
    pub floor_from_camera: Isometry3<f64>,
    /// Covariance of the pose, order `[tx, ty, tz, rx, ry, rz]`: the camera
    /// centre in F (metres), then a small rotation vector in F (radians)
    /// with `R_true = exp([r]x) R_fix`.
    pub covariance: Matrix6<f64>,
    /// Radius in metres of the horizontal circle about the position that
    /// holds the true position with 95 % probability (at least).
    pub accuracy_radius_m: f64,
    /// IDs of the markers used, in detection order.
    pub markers: Vec<u64>,
    /// RMS reprojection error of each used marker's points (corners and
    /// cells) at the fix, pixels, in the order of `markers`: what the map
    /// health watches for a marker that moved.
    pub marker_rms_px: Vec<f64>,
    /// Detections not used, and why.
    pub dropped: Vec<DroppedMarker>,
    /// RMS reprojection error of all points used (corners and cells),
    /// pixels.
    pub rms_px: f64,
    /// RMS reprojection error of the used markers' corners only, pixels
    /// (the `rms_px` of FORMATS.md §6).
    pub corner_rms_px: f64,
    /// Number of image points used (corners and cell centres).
    pub points: usize,
    /// Factor by which the a-priori sigmas were scaled for the covariance
    /// (1 unless the residuals showed them too small).
    pub sigma_scale: f64,
    /// One-sigma image shift common to each marker's points, as the
    /// markers' mean residuals showed it, pixels (0 with fewer than four
    /// markers, or when they showed none); the covariance includes it.
    pub marker_shift_px: f64,
    /// IDs of the floor's zones that contain the position.
    pub zones: Vec<String>,
    /// How the pose ambiguity was settled.
    pub ambiguity: Ambiguity,
    /// The other local solution, when the data left one (every ambiguous
    /// solution is returned with its error).
    pub alternative: Option<PoseCandidate>,
}

impl Fix {
    /// The share of the observation's known markers that lie on the fix's
    /// floor (the floor's confidence, 0 to 1).
    pub fn floor_confidence(&self) -> f64 {
        let other = self
            .dropped
            .iter()
            .filter(|d| matches!(d.reason, DropReason::OtherFloor { .. }))
            .count();
        let used = self.markers.len();
        if used + other == 0 {
            0.0
        } else {
            used as f64 / (used + other) as f64
        }
    }

    /// The camera centre in the floor frame, metres.
    pub fn position_m(&self) -> [f64; 3] {
        let t = self.floor_from_camera.translation.vector;
        [t.x, t.y, t.z]
    }
}

/// A local solution of the pose, with its error.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseCandidate {
    /// The pose in the floor frame.
    pub floor_from_camera: Isometry3<f64>,
    /// RMS reprojection error of all points used, pixels.
    pub rms_px: f64,
    /// Weighted squared residual sum (chi-square with the a-priori sigmas).
    pub chi2: f64,
}

/// How the two-fold (flip) ambiguity of the pose was settled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ambiguity {
    /// Only one local solution was found.
    Unique,
    /// Two solutions; the data preferred one clearly.
    ByData,
    /// Two solutions the data could not tell apart; the prior pose chose.
    ByPrior,
    /// Two solutions the data could not tell apart and no prior: the lower
    /// error was taken; the other is [`Fix::alternative`].
    Unresolved,
}

/// A detection that the fix does not use.
#[derive(Debug, Clone, PartialEq)]
pub struct DroppedMarker {
    /// The detection's marker ID.
    pub id: u64,
    /// Why it was dropped.
    pub reason: DropReason,
}

/// Why a detection was not used.
#[derive(Debug, Clone, PartialEq)]
pub enum DropReason {
    /// The building's map holds no marker of this ID.
    NotInMap,
    /// The detection's grid size is not the map's for this ID.
    GridMismatch {
        /// Grid size N detected.
        detected: u32,
        /// Grid size N of the map's marker type.
        map: u32,
    },
    /// A corner lies where the lens model cannot be inverted.
    OutsideLens,
    /// The marker's points give no pose (degenerate corners).
    Degenerate,
    /// Its residuals against the consensus pose are far above its sigmas:
    /// a wrong ID or a marker moved since the map was made.
    Outlier {
        /// RMS reprojection error of its points, pixels.
        rms_px: f64,
        /// Its chi-square (a-priori sigmas, after the sigma scale).
        chi2: f64,
        /// The chi-square threshold it exceeded.
        threshold: f64,
    },
    /// The consensus pose puts the camera behind its reflective face.
    WrongSide,
    /// A marker of another floor than the fix's, inconsistent with the fix.
    OtherFloor {
        /// Its floor's index.
        floor_index: usize,
        /// RMS reprojection error against the fix, pixels.
        rms_px: f64,
    },
    /// Its ID is also read where the fix places that marker: this read,
    /// away from it, is another marker misread
    /// ([`drop_second_reads`](crate::locate::drop_second_reads)).
    ReadTwice {
        /// RMS reprojection error against the fix, pixels, when the solve
        /// measured it.
        rms_px: Option<f64>,
    },
}

impl fmt::Display for DropReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DropReason::NotInMap => write!(f, "not in map"),
            DropReason::GridMismatch { detected, map } => {
                write!(f, "grid {detected} detected, map has {map}")
            }
            DropReason::OutsideLens => write!(f, "corner outside the lens model"),
            DropReason::Degenerate => write!(f, "degenerate corners"),
            DropReason::Outlier {
                rms_px,
                chi2,
                threshold,
            } => write!(
                f,
                "outlier: rms {rms_px:.2} px, chi2 {chi2:.1} > {threshold:.1}"
            ),
            DropReason::WrongSide => write!(f, "camera behind the marker's face"),
            DropReason::OtherFloor {
                floor_index,
                rms_px,
            } => write!(
                f,
                "marker of floor #{floor_index}, inconsistent (rms {rms_px:.1} px)"
            ),
            DropReason::ReadTwice { rms_px } => {
                write!(
                    f,
                    "another marker misread: its ID reads where the fix places it"
                )?;
                match rms_px {
                    Some(rms) => write!(f, " (rms {rms:.1} px here)"),
                    None => Ok(()),
                }
            }
        }
    }
}

/// The markers of one floor in a conflict.
#[derive(Debug, Clone, PartialEq)]
pub struct FloorCount {
    /// Index into `BuildingMap::floors`.
    pub floor_index: usize,
    /// The floor's ID.
    pub floor_id: String,
    /// IDs of its detected markers.
    pub markers: Vec<u64>,
}

/// Why a frame pair has no fix.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoFix {
    /// No marker was detected.
    #[error("no markers detected")]
    NoDetections,
    /// No detection is usable (none in the map, or all unusable).
    #[error("no usable marker of the map ({} detections dropped)", dropped.len())]
    NoKnownMarkers {
        /// Every detection, with why it was dropped.
        dropped: Vec<DroppedMarker>,
    },
    /// Markers of several floors that the solver cannot tell apart: the
    /// floor with most markers has no clear majority, or the other floors'
    /// markers are consistent with its pose. Never averaged.
    #[error("markers of several floors: {}", describe_floors(floors))]
    FloorConflict {
        /// Each floor with its markers, most markers first.
        floors: Vec<FloorCount>,
    },
    /// The markers disagree and no majority (nor prior) says which are
    /// right.
    #[error("markers disagree: {} groups of equal support", groups.len())]
    Inconsistent {
        /// The IDs of each mutually consistent group.
        groups: Vec<Vec<u64>>,
        /// Detections dropped before the consensus.
        dropped: Vec<DroppedMarker>,
    },
    /// The numerical solve failed (degenerate geometry).
    #[error("pose solve failed: {reason}")]
    SolveFailed {
        /// What failed.
        reason: &'static str,
    },
}

fn describe_floors(floors: &[FloorCount]) -> String {
    floors
        .iter()
        .map(|f| format!("{} ({} markers)", f.floor_id, f.markers.len()))
        .collect::<Vec<_>>()
        .join(", ")
}
