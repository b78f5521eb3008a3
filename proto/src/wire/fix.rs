//! A fix as every route and socket gives it (docs/PROTOCOL.md, "The fix").

use serde::{Deserialize, Serialize};

/// The floor of a fix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FloorOut {
    /// Floor ID (`"1F"`).
    pub id: String,
    /// Human name.
    pub name: String,
    /// IMDF ordinal (0 ground, negative below).
    pub ordinal: i32,
    /// Elevation of the floor frame, metres.
    pub elevation_m: f64,
    /// 0 to 1: the share of the observation's known markers that lie on
    /// this floor (the last one when the tracker holds the fix).
    pub confidence: f64,
}

/// A zone that contains the fix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ZoneOut {
    /// Zone ID.
    pub id: String,
    /// Human name.
    pub name: String,
}

/// A detection the fix does not use.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct DroppedOut {
    /// Marker ID.
    pub id: u64,
    /// Why.
    pub reason: String,
}

/// A fix (or why there is none) of one observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FixOut {
    /// The building.
    pub building: String,
    /// The user (sessions, or locate with `user`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub user: Option<String>,
    /// The observation's `seq`, echoed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seq: Option<u64>,
    /// The map version used.
    pub map_version: u64,
    /// The floor, `null` without a fix.
    pub floor: Option<FloorOut>,
    /// Camera position in the floor frame, metres (`null` without a fix).
    pub position_m: Option<[f64; 3]>,
    /// Camera rotation in the floor frame, `[w, x, y, z]`.
    pub rotation_wxyz: Option<[f64; 4]>,
    /// Zones of the floor that contain the position.
    pub zones: Vec<ZoneOut>,
    /// 95 % horizontal accuracy radius, metres.
    pub accuracy_radius_m: Option<f64>,
    /// 6 x 6 covariance, row-major, order `[tx, ty, tz, rx, ry, rz]` (m²,
    /// rad²; rotation as a small rotation vector in the floor frame).
    pub covariance: Option<Vec<f64>>,
    /// Marker IDs used by this observation's solve.
    pub markers: Vec<u64>,
    /// Detections not used, and why.
    pub dropped: Vec<DroppedOut>,
    /// Reprojection RMS of the used corners, pixels.
    pub rms_px: Option<f64>,
    /// The tracker holds the position without a recent accepted fix.
    pub stale: bool,
    /// The pose comes from the session's tracker (fused), not from this
    /// observation alone.
    pub tracked: bool,
    /// Why this observation gave no fix of its own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// Capture time of the observation, ms since the epoch.
    pub capture_ms: u64,
    /// When the server answered, ms since the epoch.
    pub answer_ms: u64,
    /// Observations of this session replaced by newer ones so far.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observations_dropped: Option<u64>,
}

impl FixOut {
    /// The fix as one JSON line (no `type`: the HTTP answers' form).
    pub fn to_json(&self) -> String {
        // A fix always serializes: plain fields, no maps.
        serde_json::to_string(self).unwrap_or_default()
    }

    /// An answer without a fix (fields to be filled by the caller).
    pub fn without_fix(
        building: &str,
        map_version: u64,
        seq: Option<u64>,
        capture_ms: u64,
    ) -> Self {
        FixOut {
            building: building.to_string(),
            user: None,
            seq,
            map_version,
            floor: None,
            position_m: None,
            rotation_wxyz: None,
            zones: Vec::new(),
            accuracy_radius_m: None,
            covariance: None,
            markers: Vec::new(),
            dropped: Vec::new(),
            rms_px: None,
            stale: false,
            tracked: false,
            reason: None,
            capture_ms,
            answer_ms: 0,
            observations_dropped: None,
        }
    }
}
