//! A fix as every route and socket gives it (docs/PROTOCOL.md, "The fix").

use nalgebra::Matrix6;
use retroloc_core::BuildingMap;
use retroloc_core::locator::Located;
use retroloc_core::map::wxyz_from_rotation;
use retroloc_core::pose::{DroppedMarker, Fix, NoFix};
use retroloc_core::track::TrackState;
use serde::{Deserialize, Serialize};

use crate::figures::{
    COVARIANCE_DIGITS, METRE_DECIMALS, PIXEL_DECIMALS, QUATERNION_DECIMALS, round_decimals,
    round_significant,
};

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

/// The conversion of the core's fixes and tracks to their wire form, with
/// the precisions of `crate::figures`.
impl FixOut {
    /// Fills in what a locator gave for one observation: its own solve,
    /// and the pose: the track's when `tracking` (none once the track is
    /// lost), else the fix's.
    pub fn set_located(&mut self, map: &BuildingMap, located: &Located, tracking: bool) {
        self.set_solve(&located.fix);
        if tracking {
            if let Some(state) = &located.track {
                self.set_tracked(map, state, located.floor_confidence);
            }
        } else if let Ok(fix) = &located.fix {
            self.set_fix(map, fix);
        }
    }

    /// Fills in what the observation's own solve gave: its markers, its
    /// dropped detections and its RMS; or the reason there is no fix.
    pub fn set_solve(&mut self, solve: &Result<Fix, NoFix>) {
        match solve {
            Ok(fix) => {
                self.markers.clone_from(&fix.markers);
                self.dropped = fix.dropped.iter().map(DroppedOut::of).collect();
                self.rms_px = Some(round_decimals(fix.corner_rms_px, PIXEL_DECIMALS));
            }
            Err(no) => {
                self.reason = Some(no.to_string());
                self.dropped = match no {
                    NoFix::NoKnownMarkers { dropped } | NoFix::Inconsistent { dropped, .. } => {
                        dropped.iter().map(DroppedOut::of).collect()
                    }
                    _ => Vec::new(),
                };
            }
        }
    }

    /// Fills in the pose of an observation solved alone.
    pub fn set_fix(&mut self, map: &BuildingMap, fix: &Fix) {
        self.set_pose(
            map,
            fix.floor_index,
            &fix.floor_from_camera,
            fix.floor_confidence(),
            fix.accuracy_radius_m,
        );
        self.covariance = Some(flat(&fix.covariance));
    }

    /// Fills in the pose of the track, whose floor the last fix gave with
    /// `confidence` ([`Fix::floor_confidence`]).
    pub fn set_tracked(&mut self, map: &BuildingMap, state: &TrackState, confidence: f64) {
        self.set_pose(
            map,
            state.floor_index,
            &state.floor_from_camera,
            confidence,
            state.accuracy_radius_m,
        );
        let mut cov = Matrix6::zeros();
        cov.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&state.position_covariance);
        cov.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&state.rotation_covariance);
        self.covariance = Some(flat(&cov));
        self.stale = state.stale;
        self.tracked = true;
    }

    fn set_pose(
        &mut self,
        map: &BuildingMap,
        floor_index: usize,
        floor_from_camera: &nalgebra::Isometry3<f64>,
        confidence: f64,
        accuracy_radius_m: f64,
    ) {
        let t = floor_from_camera.translation.vector;
        let p = [t.x, t.y, t.z];
        self.floor = map.floors.get(floor_index).map(|f| FloorOut {
            id: f.id.clone(),
            name: f.name.clone(),
            ordinal: f.ordinal,
            elevation_m: f.elevation_m,
            confidence,
        });
        self.position_m = Some(p.map(|x| round_decimals(x, METRE_DECIMALS)));
        self.rotation_wxyz = Some(
            wxyz_from_rotation(&floor_from_camera.rotation)
                .map(|x| round_decimals(x, QUATERNION_DECIMALS)),
        );
        self.zones = map.floors.get(floor_index).map_or_else(Vec::new, |f| {
            f.zones
                .iter()
                .filter(|z| z.contains(p[0], p[1]))
                .map(|z| ZoneOut {
                    id: z.id.clone(),
                    name: z.name.clone(),
                })
                .collect()
        });
        self.accuracy_radius_m = Some(round_decimals(accuracy_radius_m, METRE_DECIMALS));
    }
}

impl DroppedOut {
    /// The wire form of a detection the solve did not use.
    pub fn of(d: &DroppedMarker) -> Self {
        DroppedOut {
            id: d.id,
            reason: d.reason.to_string(),
        }
    }
}

/// The covariance row-major, each entry to [`COVARIANCE_DIGITS`] (in one
/// allocation: a flat map's collect grew it five times).
fn flat(m: &Matrix6<f64>) -> Vec<f64> {
    let mut out = Vec::with_capacity(36);
    for r in 0..6 {
        out.extend((0..6).map(|c| round_significant(m[(r, c)], COVARIANCE_DIGITS)));
    }
    out
}
