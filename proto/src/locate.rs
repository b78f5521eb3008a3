//! One line of `retroloc locate` (FORMATS.md §6).

use serde::{Deserialize, Serialize};

/// The fix of one pair, or why there is none.
///
/// Fields are always written, `null` when there is no fix, as FORMATS.md
/// says; extensions follow the contract's fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocateLine {
    /// The pair's stem.
    pub frame: String,
    /// Floor id of the fix.
    pub floor: Option<String>,
    /// Camera position in the floor frame, metres.
    pub position_m: Option<[f64; 3]>,
    /// Camera rotation in the floor frame, `[w, x, y, z]`.
    pub rotation_wxyz: Option<[f64; 4]>,
    /// IDs used for the fix.
    pub markers: Vec<u64>,
    /// Reprojection RMS of the corners used, pixels (fixes only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_px: Option<f64>,
    /// Why there is no fix.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}
