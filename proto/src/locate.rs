//! One line of `retroloc locate` (FORMATS.md §6).

use serde::{Deserialize, Serialize};

/// The fix of one pair, or why there is none.
///
/// The contract's fields are always written, `null` when there is no fix,
/// as FORMATS.md says; the optional extensions follow them and are left out
/// when empty, so a reader of the contract alone sees exactly §6.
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
    /// Extension: radius in metres of the horizontal circle about
    /// `position_m` that holds the true position with 95 % probability.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accuracy_m: Option<f64>,
    /// Extension: IDs of the floor's zones that contain the position.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub zones: Vec<String>,
    /// Extension: detections not used, each with why.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dropped: Vec<DroppedLine>,
    /// Extension (`--track`): the pose is the track's, carried forward
    /// without a fix of this pair (none, or one the track rejected). With
    /// `--smooth`, between two fixes of the track it is interpolated from
    /// both sides instead.
    #[serde(default, skip_serializing_if = "is_false")]
    pub coasted: bool,
    /// Extension (`--track`): no fix accepted for a while; the position is
    /// held and its `accuracy_m` grows.
    #[serde(default, skip_serializing_if = "is_false")]
    pub stale: bool,
}

/// A detection the fix does not use (extension of §6).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DroppedLine {
    /// Marker ID.
    pub id: u64,
    /// Why it was not used.
    pub reason: String,
}

fn is_false(v: &bool) -> bool {
    !*v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_without_fix_writes_the_contract_fields_only() {
        let line = LocateLine {
            frame: "000001".into(),
            floor: None,
            position_m: None,
            rotation_wxyz: None,
            markers: vec![],
            rms_px: None,
            reason: Some("no markers detected".into()),
            accuracy_m: None,
            zones: vec![],
            dropped: vec![],
            coasted: false,
            stale: false,
        };
        assert_eq!(
            serde_json::to_string(&line).unwrap(),
            r#"{"frame":"000001","floor":null,"position_m":null,"rotation_wxyz":null,"markers":[],"reason":"no markers detected"}"#
        );
        let back: LocateLine = serde_json::from_str(
            r#"{"frame": "000001", "floor": "1F", "position_m": [0.60, 0.20, 1.50],
                "rotation_wxyz": [1.0, 0.0, 0.0, 0.0], "markers": [17, 42], "rms_px": 0.31}"#,
        )
        .unwrap();
        assert_eq!(back.markers, vec![17, 42]);
        assert!(!back.coasted && back.zones.is_empty());
    }
}
