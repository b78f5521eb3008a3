//! The map inspector's answers (docs/PROTOCOL.md, "Map inspector"): what
//! changed between two stored versions ([`MapDiffOut`]), and what deserves
//! a look in the latest one ([`MapWarnings`]): marker IDs too alike to
//! tell apart, markers no wearable has seen since the version was pushed.

use serde::{Deserialize, Serialize};

use crate::map_diff::MapDiff;

/// `GET /v1/buildings/{building}/maps/{from}/diff/{to}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MapDiffOut {
    /// The building.
    pub building: String,
    /// The older version compared (as asked: it may be the newer number).
    pub from: u64,
    /// The newer version compared.
    pub to: u64,
    /// What changed from `from` to `to`.
    #[serde(flatten)]
    pub diff: MapDiff,
}

/// Two marker IDs of one grid size that differ in few cells in some
/// rotation: misreading those cells turns one into the other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ClosePair {
    /// Grid size N of both.
    pub grid: u32,
    /// The smaller ID.
    pub a: u64,
    /// The larger ID.
    pub b: u64,
    /// Cells in which their grids differ, in the rotation where they differ
    /// least.
    pub distance: u32,
}

/// The IDs of one grid size in the map and their closest pair, as
/// `retroloc ids --check --json` prints them.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct GridSummary {
    /// Grid size N.
    pub grid: u32,
    /// Markers of that grid.
    pub markers: usize,
    /// Distance of the closest pair (`null` with fewer than two markers).
    pub min_distance: Option<u32>,
    /// The closest pair's IDs.
    pub closest_pair: Option<[u64; 2]>,
}

/// How often the fixes of the feed used one marker since the map version
/// was pushed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MarkerSeen {
    /// Marker ID.
    pub id: u64,
    /// Fixes whose solve used it.
    pub fixes: u64,
    /// The latest of those fixes' `answer_ms`.
    pub last_ms: u64,
}

/// `GET /v1/buildings/{building}/map/warnings`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MapWarnings {
    /// The building.
    pub building: String,
    /// The latest map version, which the warnings are about.
    pub map_version: u64,
    /// The distance below which a pair is listed (`?min_distance=`).
    pub min_distance: u32,
    /// Per grid size, its markers and their closest pair.
    pub grids: Vec<GridSummary>,
    /// The pairs closer than `min_distance`, closest first (at most
    /// [`MapWarnings::MAX_PAIRS`]).
    pub close_pairs: Vec<ClosePair>,
    /// How many pairs are closer than `min_distance` (more than listed when
    /// the list was cut).
    pub close_pairs_total: usize,
    /// The map's markers that no fix used since `counted_since_ms`, in ID
    /// order.
    pub unseen: Vec<u64>,
    /// The map's markers that fixes used, in ID order.
    pub seen: Vec<MarkerSeen>,
    /// The fixes of this version counted.
    pub fixes_counted: u64,
    /// Since when the fixes are counted, milliseconds since the epoch: the
    /// version's push, or later if this server loaded the building after
    /// it (counts live in memory).
    pub counted_since_ms: u64,
}

impl MapWarnings {
    /// The most close pairs listed.
    pub const MAX_PAIRS: usize = 1000;
}
