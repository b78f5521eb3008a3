//! A fix as every route and socket gives it (docs/PROTOCOL.md, "The fix").

use nalgebra::Matrix6;
use retroloc_core::BuildingMap;
use retroloc_core::locator::Located;
use retroloc_core::map::wxyz_from_rotation;
use retroloc_core::motion::Motion;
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

/// A fix on the Earth, in the shape of the W3C Geolocation API's
/// `GeolocationCoordinates` (its field names, camelCase).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "camelCase")]
pub struct CoordsOut {
    /// WGS84 latitude, degrees.
    pub latitude: f64,
    /// WGS84 longitude, degrees.
    pub longitude: f64,
    /// Height above the WGS84 ellipsoid of the camera, metres.
    pub altitude: f64,
    /// 95 % horizontal radius, metres (the fix's `accuracy_radius_m`).
    pub accuracy: f64,
    /// 95 % bound of the altitude, metres.
    pub altitude_accuracy: Option<f64>,
    /// Direction of travel, degrees clockwise from true north; `null`
    /// without a course (standing still, or an untracked fix).
    pub heading: Option<f64>,
    /// Horizontal speed, m/s; `null` on an untracked fix.
    pub speed: Option<f64>,
}

/// Decimals of latitude and longitude on the wire (1e-9 degrees: 0.1 mm).
const DEGREE_DECIMALS: i32 = 9;

/// How a tracked user moves, each figure with its one-sigma uncertainty.
/// Angles are degrees counter-clockwise from the floor's `x` axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MotionOut {
    /// Horizontal speed of the camera, m/s.
    pub speed_m_s: f64,
    /// Its uncertainty, m/s.
    pub speed_sigma_m_s: f64,
    /// Direction of travel; `null` while the speed is within two sigmas of
    /// zero (standing still has no direction).
    pub course_deg: Option<f64>,
    /// Its uncertainty.
    pub course_sigma_deg: Option<f64>,
    /// Where the camera's image `x` axis points (as `retroloc run` prints
    /// the heading).
    pub heading_deg: f64,
    /// Its uncertainty.
    pub heading_sigma_deg: f64,
}

impl MotionOut {
    /// The wire form of a track's motion.
    pub fn of(m: &Motion) -> MotionOut {
        let deg = |r: f64| round_decimals(r.to_degrees(), ANGLE_DECIMALS);
        MotionOut {
            speed_m_s: round_decimals(m.speed_mps, METRE_DECIMALS),
            speed_sigma_m_s: round_decimals(m.speed_sigma_mps, METRE_DECIMALS),
            course_deg: m.course_rad.map(deg),
            course_sigma_deg: m.course_sigma_rad.map(deg),
            heading_deg: deg(m.heading_rad),
            heading_sigma_deg: deg(m.heading_sigma_rad),
        }
    }
}

/// Decimals of the motion's angles, degrees (a hundredth).
const ANGLE_DECIMALS: i32 = 2;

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
    /// RMS reprojection error of each used marker's points at the fix,
    /// pixels, in the order of `markers` (absent without a fix).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub marker_rms_px: Vec<f64>,
    /// Markers of the fix's floor that it puts wholly in the image, facing
    /// the camera with cells of 2.5 px or more, and that the observation
    /// did not show (absent when none): what the map health counts as
    /// unseen.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub unseen: Vec<u64>,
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
    /// The fix on the Earth, when the building's map is anchored.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coords: Option<CoordsOut>,
    /// How the tracked user moves (speed, course, heading), on tracked
    /// fixes only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion: Option<MotionOut>,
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
            marker_rms_px: Vec::new(),
            unseen: Vec::new(),
            dropped: Vec::new(),
            rms_px: None,
            stale: false,
            tracked: false,
            reason: None,
            capture_ms,
            answer_ms: 0,
            coords: None,
            motion: None,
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
                self.marker_rms_px = fix
                    .marker_rms_px
                    .iter()
                    .map(|&r| round_decimals(r, PIXEL_DECIMALS))
                    .collect();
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
        self.set_coords(map, fix.floor_index, fix.covariance[(2, 2)], None);
    }

    /// Fills in `coords` from the pose already set, when the map is
    /// anchored: `var_z` is the height's variance (m²), `motion` the
    /// track's.
    fn set_coords(
        &mut self,
        map: &BuildingMap,
        floor_index: usize,
        var_z: f64,
        motion: Option<&Motion>,
    ) {
        let (Some(anchor), Some([x, y, z]), Some(floor)) =
            (map.anchor, self.position_m, map.floors.get(floor_index))
        else {
            return;
        };
        let g = anchor.geodetic(x, y, floor.elevation_m + z);
        self.coords = Some(CoordsOut {
            latitude: round_decimals(g.latitude_deg, DEGREE_DECIMALS),
            longitude: round_decimals(g.longitude_deg, DEGREE_DECIMALS),
            altitude: round_decimals(g.height_m, METRE_DECIMALS),
            accuracy: self.accuracy_radius_m.unwrap_or(0.0),
            altitude_accuracy: (var_z >= 0.0)
                .then(|| round_decimals(1.96 * var_z.sqrt(), METRE_DECIMALS)),
            heading: motion
                .and_then(|m| m.course_rad)
                .map(|c| round_decimals(anchor.bearing_of(c), ANGLE_DECIMALS)),
            speed: motion.map(|m| round_decimals(m.speed_mps, METRE_DECIMALS)),
        });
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
        let motion = Motion::of(state);
        self.motion = Some(MotionOut::of(&motion));
        self.set_coords(
            map,
            state.floor_index,
            state.position_covariance[(2, 2)],
            Some(&motion),
        );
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
    /// Whether the solve dropped it as an outlier (its residuals far above
    /// its sigmas against the other markers' pose).
    pub fn is_outlier(&self) -> bool {
        self.reason.starts_with("outlier")
    }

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
