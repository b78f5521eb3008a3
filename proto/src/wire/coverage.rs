//! A floor's coverage as the server computes it for the web map
//! (docs/PROTOCOL.md, "Coverage"): at each point of a grid over the floor,
//! how many of the map's markers the building's camera reads there at the
//! worst of the wearer's heights and tilts, as `retroloc coverage` reports
//! it.

use serde::{Deserialize, Serialize};

/// `GET /v1/buildings/{building}/floors/{floor}/coverage`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FloorCoverage {
    /// The building.
    pub building: String,
    /// The map version the coverage is of (the latest).
    pub map_version: u64,
    /// The floor.
    pub floor: String,
    /// Lowest and highest camera height above the floor, metres.
    pub heights_m: [f64; 2],
    /// Largest tilt of the camera from straight up, degrees (the worst of
    /// 8 directions, each with the image turned 0° and 45°, counts).
    pub tilt_deg: f64,
    /// The area looked at, `[x0, y0, x1, y1]` in the floor frame, metres:
    /// the floor's markers' extent grown by 1 m.
    pub area_m: [f64; 4],
    /// Grid step, metres.
    pub step_m: f64,
    /// Grid points along `x`.
    pub columns: usize,
    /// Grid points along `y`.
    pub rows: usize,
    /// The markers read at each point at the worst pose (capped at 255),
    /// row by row from `y0`, each row from `x0`: point `(c, r)` is
    /// `counts[r * columns + c]` at `(x0 + c·step_m, y0 + r·step_m)`.
    pub counts: Vec<u8>,
    /// The share (0 to 1) of the points where at least 1, 2 and 3
    /// markers are read.
    pub share_at_least: [f64; 3],
}

impl FloorCoverage {
    /// The most grid points one answer holds (a coarser `step_m` covers a
    /// larger floor).
    pub const MAX_POINTS: usize = 40_000;
    /// The default grid step, metres.
    pub const DEFAULT_STEP_M: f64 = 0.25;
    /// The default camera heights, metres (as `retroloc coverage`).
    pub const DEFAULT_HEIGHTS_M: [f64; 2] = [1.2, 1.9];
    /// The default largest tilt, degrees (as `retroloc coverage`).
    pub const DEFAULT_TILT_DEG: f64 = 25.0;
}
