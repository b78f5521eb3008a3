//! Ground truth of a rendered pair, `<stem>.json` (FORMATS.md §7).

use serde::{Deserialize, Serialize};

/// One fully visible marker of a rendered pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthMarker {
    /// Marker ID.
    pub id: u64,
    /// Projected outer corners, FORMATS.md §2 order, pixels of the distorted
    /// image (integer coordinates are pixel centres).
    pub corners_px: [[f64; 2]; 4],
}

/// The truth of one rendered pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Floor of the camera.
    pub floor: String,
    /// Camera position at the LED-on exposure, in the floor frame.
    pub position_m: [f64; 3],
    /// Camera rotation at the LED-on exposure, `[w, x, y, z]`.
    pub rotation_wxyz: [f64; 4],
    /// Every marker whose four corners project inside the image and that is
    /// not occluded.
    pub markers: Vec<TruthMarker>,
    /// Camera position at the LED-off exposure (differs when the wearer moved).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub off_position_m: Option<[f64; 3]>,
    /// Camera rotation at the LED-off exposure.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub off_rotation_wxyz: Option<[f64; 4]>,
    /// Markers in view but partly occluded (not in `markers`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub occluded: Vec<u64>,
    /// Markers partly in the image (some corner outside it; not in
    /// `markers`): a detector may drop them, but must not misread them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub in_view: Vec<u64>,
}
