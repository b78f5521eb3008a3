//! The JSON bodies of the HTTP API and the WebSocket messages (documented
//! with examples in docs/PROTOCOL.md). Kept apart from the domain types of
//! `retroloc-core`; conversions live in `engine`.

use retroloc_proto::{CameraFile, DetectionRecord};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// `POST /v1/buildings`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateBuilding {
    /// Identifier, `[a-z0-9][a-z0-9_-]{0,63}` (the `building` of its maps).
    pub id: String,
    /// Human name.
    #[serde(default)]
    pub name: String,
}

/// `POST /v1/buildings/{building}/tokens`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateToken {
    /// `submit` (wearables) or `read` (services).
    #[schema(value_type = String, example = "submit")]
    pub role: crate::store::Role,
    /// Free label.
    #[serde(default)]
    pub label: String,
}

/// The answer to a token creation: the only time the secret is shown.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TokenCreated {
    /// Public ID (to revoke it).
    pub id: String,
    /// The secret, to send as `Authorization: Bearer <token>`.
    pub token: String,
    /// The building.
    pub building: String,
    /// Its role.
    #[schema(value_type = String)]
    pub role: crate::store::Role,
}

/// `POST /v1/buildings/{building}/locate`: one observation as detections.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LocateRequest {
    /// The camera (FORMATS.md §3); the building's default camera if absent.
    #[serde(default)]
    #[schema(value_type = Option<Object>)]
    pub camera: Option<CameraFile>,
    /// The detections of one frame pair (FORMATS.md §8).
    #[schema(value_type = Vec<Object>)]
    pub detections: Vec<DetectionRecord>,
    /// Capture time of the LED-on frame, ms since the epoch (default: now).
    #[serde(default)]
    pub capture_ms: Option<u64>,
    /// If given, the fix becomes this user's current fix and goes to the
    /// building's live feed.
    #[serde(default)]
    pub user: Option<String>,
}

/// The floor of a fix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ZoneOut {
    /// Zone ID.
    pub id: String,
    /// Human name.
    pub name: String,
}

/// A detection the fix does not use.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct DroppedOut {
    /// Marker ID.
    pub id: u64,
    /// Why.
    pub reason: String,
}

/// A fix (or why there is none) of one observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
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

/// `GET /v1/buildings/{building}/fixes`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct FixesOut {
    /// The building.
    pub building: String,
    /// The current fix of each user, by user.
    pub fixes: Vec<FixOut>,
}

/// The longest user ID, bytes.
pub const MAX_USER_BYTES: usize = 128;

/// Refuses a user ID that is empty or longer than [`MAX_USER_BYTES`],
/// naming the place (`hello.user`, `body.user`, `query.user`).
pub fn check_user(user: &str, place: &str) -> Result<(), String> {
    if user.is_empty() || user.len() > MAX_USER_BYTES {
        return Err(format!(
            "{place}: must be 1 to {MAX_USER_BYTES} bytes, not {}",
            user.len()
        ));
    }
    Ok(())
}

/// The first message of a session.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HelloIn {
    /// The building.
    pub building: String,
    /// The user (wearer) ID.
    pub user: String,
    /// The camera; the building's default camera if absent.
    #[serde(default)]
    pub camera: Option<CameraFile>,
}

/// One observation as detections.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectionsIn {
    /// Client sequence number, echoed in the fix.
    #[serde(default)]
    pub seq: Option<u64>,
    /// Capture time, ms since the epoch (default: when received).
    #[serde(default)]
    pub capture_ms: Option<u64>,
    /// The detections (FORMATS.md §8).
    pub detections: Vec<DetectionRecord>,
}

/// A client message on the session socket (text frames), told apart by
/// its `"type"`: `"hello"` or `"detections"`.
#[derive(Debug, Clone)]
pub enum SessionIn {
    /// The first message.
    Hello(HelloIn),
    /// One observation as detections.
    Detections(DetectionsIn),
}

/// Every field any client message may carry: parsed in one pass (the
/// detections are the bulk of the traffic), then checked per type.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AnyIn {
    #[serde(rename = "type")]
    kind: Option<String>,
    building: Option<String>,
    user: Option<String>,
    camera: Option<CameraFile>,
    seq: Option<u64>,
    capture_ms: Option<u64>,
    detections: Option<Vec<DetectionRecord>>,
}

impl SessionIn {
    /// Parses a text message; the error names the offending place
    /// (`message.detections[0].corners_px: invalid length 1, ...`).
    pub fn parse(text: &str) -> Result<SessionIn, String> {
        // The plain parse is several times cheaper than the one that tracks
        // the path; only a message it refuses is parsed again, to name the
        // place (the same deserializer refuses it the same way).
        let m: AnyIn = match serde_json::from_str(text) {
            Ok(m) => m,
            Err(_) => {
                let de = &mut serde_json::Deserializer::from_str(text);
                let e = match serde_path_to_error::deserialize::<_, AnyIn>(de) {
                    Ok(_) => return Err("message: malformed".into()),
                    Err(e) => e,
                };
                let path = e.path().to_string();
                let inner = e.inner();
                // Where the text stopped being JSON, the line and column
                // say; a path would name a field that was never read.
                return Err(if inner.is_syntax() || inner.is_eof() {
                    format!("message: not JSON: {inner}")
                } else if path == "." {
                    format!("message: {inner}")
                } else {
                    format!("message.{path}: {inner}")
                });
            }
        };
        let missing = |field: &str| format!("message.{field}: missing");
        let stray =
            |field: &str, kind: &str| format!("message.{field}: not a field of a {kind} message");
        match m.kind.as_deref() {
            Some("hello") => {
                for (present, field) in [
                    (m.seq.is_some(), "seq"),
                    (m.capture_ms.is_some(), "capture_ms"),
                    (m.detections.is_some(), "detections"),
                ] {
                    if present {
                        return Err(stray(field, "hello"));
                    }
                }
                Ok(SessionIn::Hello(HelloIn {
                    building: m.building.ok_or_else(|| missing("building"))?,
                    user: m.user.ok_or_else(|| missing("user"))?,
                    camera: m.camera,
                }))
            }
            Some("detections") => {
                for (present, field) in [
                    (m.building.is_some(), "building"),
                    (m.user.is_some(), "user"),
                    (m.camera.is_some(), "camera"),
                ] {
                    if present {
                        return Err(stray(field, "detections"));
                    }
                }
                Ok(SessionIn::Detections(DetectionsIn {
                    seq: m.seq,
                    capture_ms: m.capture_ms,
                    detections: m.detections.ok_or_else(|| missing("detections"))?,
                }))
            }
            Some(other) => Err(format!(
                "message.type: unknown type \"{other}\" (\"hello\" or \"detections\")"
            )),
            None => Err("message.type: missing (\"hello\" or \"detections\")".into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{SessionIn, check_user};

    #[track_caller]
    fn check_error(text: &str, expected: &str) {
        match SessionIn::parse(text) {
            Err(e) => assert_eq!(e, expected),
            Ok(m) => panic!("accepted {m:?}"),
        }
    }

    #[test]
    fn text_that_is_not_json_is_named_so() {
        // As docs/PROTOCOL.md gives it.
        check_error(
            "not json",
            "message: not JSON: expected ident at line 1 column 2",
        );
        check_error(
            "{",
            "message: not JSON: EOF while parsing an object at line 1 column 1",
        );
        assert!(check_user("alice", "hello.user").is_ok());
        assert_eq!(
            check_user(&"x".repeat(129), "body.user").unwrap_err(),
            "body.user: must be 1 to 128 bytes, not 129"
        );
        assert!(check_user("", "query.user").is_err());
    }

    #[test]
    fn messages_parse_and_faults_name_the_place() {
        assert!(matches!(
            SessionIn::parse(r#"{"type": "hello", "building": "b", "user": "u"}"#),
            Ok(SessionIn::Hello(_))
        ));
        assert!(matches!(
            SessionIn::parse(r#"{"type": "detections", "seq": 1, "detections": []}"#),
            Ok(SessionIn::Detections(_))
        ));
        check_error(
            r#"{"type": "hello", "user": "u"}"#,
            "message.building: missing",
        );
        check_error(
            r#"{"type": "hello", "building": "b", "user": "u", "detections": []}"#,
            "message.detections: not a field of a hello message",
        );
        check_error(
            r#"{"detections": []}"#,
            "message.type: missing (\"hello\" or \"detections\")",
        );
        check_error(
            r#"{"type": "detections", "detections": [{"id": 1, "grid": 4, "corners_px": [[0, 0]], "score": 1}]}"#,
            "message.detections[0].corners_px: invalid length 1, expected an array of length 4 at line 1 column 81",
        );
    }
}

/// A server message on the session and feed sockets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerOut {
    /// The session's answer to hello.
    Welcome {
        /// Session ID.
        session: String,
        /// The building.
        building: String,
        /// The user.
        user: String,
        /// The map version in use (`null`: no map yet).
        map_version: Option<u64>,
        /// Extension: the most observations a second this session takes;
        /// more closes it (1008). A client paces itself below it.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        max_messages_per_s: Option<f64>,
    },
    /// A fix.
    Fix(std::sync::Arc<FixOut>),
    /// The building's map changed; later fixes use this version.
    Map {
        /// The new version.
        version: u64,
    },
    /// Feed only: this many fixes were skipped because the subscriber was
    /// too slow.
    Skipped {
        /// How many.
        count: u64,
    },
    /// The fault that is about to close the connection, in full (the close
    /// frame's reason is cut at 123 bytes).
    Error {
        /// What is wrong.
        message: String,
    },
}
