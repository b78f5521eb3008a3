//! Map health (docs/PROTOCOL.md, Map health): for each marker of a
//! building's map, what the fixes said of it, and whether it is flagged as
//! moved or missing; the feed's `marker_health` event when that changes.

use serde::{Deserialize, Serialize};

/// A marker's state, as the fixes tell it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum MarkerStatus {
    /// As the map says, as far as the fixes tell.
    Ok,
    /// Detected, but not where the map puts it: dropped as an outlier by
    /// most of its last fixes, or fitting them badly.
    Moved,
    /// Not detected where the fixes put it, fix after fix.
    Missing,
}

/// One marker's health (`GET …/map/health`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MarkerHealthOut {
    /// Marker ID.
    pub id: u64,
    /// Its floor.
    pub floor: String,
    /// Its state.
    pub status: MarkerStatus,
    /// Fixes that used it.
    pub used: u64,
    /// Its detections that fixes dropped as outliers.
    pub outliers: u64,
    /// Fixes that predicted it readable without a detection of it.
    pub unseen: u64,
    /// Of those, the ones in a row since its last detection.
    pub unseen_streak: u32,
    /// Mean RMS of its points over the fixes that used it, pixels.
    pub mean_rms_px: Option<f64>,
    /// When a fix last detected it (used or dropped), ms since the epoch.
    pub last_seen_ms: Option<u64>,
}

/// `GET /v1/buildings/{building}/map/health`: every marker of the current
/// map, flagged ones first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MapHealth {
    /// The building.
    pub building: String,
    /// The map version the counts are of.
    pub map_version: u64,
    /// Fixes of that version counted.
    pub fixes: u64,
    /// Markers flagged moved.
    pub moved: u64,
    /// Markers flagged missing.
    pub missing: u64,
    /// Every marker of the map: moved, then missing, then the others, by ID.
    pub markers: Vec<MarkerHealthOut>,
}

/// A marker's state changed (the feed's `marker_health` message).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MarkerHealthEvent {
    /// The building.
    pub building: String,
    /// The map version.
    pub map_version: u64,
    /// Marker ID.
    pub marker: u64,
    /// Its floor.
    pub floor: String,
    /// Its state now.
    pub status: MarkerStatus,
    /// Its state before.
    pub previous: MarkerStatus,
    /// Capture time of the fix that made the change, ms since the epoch.
    pub capture_ms: u64,
    /// That fix's user, if it had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub user: Option<String>,
}
