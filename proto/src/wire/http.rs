//! The JSON bodies of the HTTP API (docs/PROTOCOL.md, "HTTP").

use serde::{Deserialize, Serialize};

use super::fix::FixOut;
use crate::{CameraFile, DetectionRecord};

/// `POST /v1/buildings`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CreateBuilding {
    /// Identifier, `[a-z0-9][a-z0-9_-]{0,63}` (the `building` of its maps).
    #[cfg_attr(feature = "openapi", schema(pattern = "^[a-z0-9][a-z0-9_-]{0,63}$"))]
    pub id: String,
    /// Human name.
    #[serde(default)]
    pub name: String,
}

/// A building, as the building routes answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Building {
    /// Identifier, `[a-z0-9][a-z0-9_-]{0,63}`.
    pub id: String,
    /// Human name.
    pub name: String,
    /// Creation time, milliseconds since the epoch.
    pub created_ms: u64,
    /// The latest map version, if a map was pushed.
    pub map_version: Option<u64>,
}

/// One stored version of a building's map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MapVersion {
    /// The building.
    pub building: String,
    /// Version number: 1 for the first push, then one more per push.
    pub version: u64,
    /// When it was pushed, milliseconds since the epoch.
    pub created_ms: u64,
    /// Its size, bytes.
    pub size_bytes: u64,
}

/// The answer to a map push (`201`): the version stored, and what its
/// readers should know about it. A warning never refuses a map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MapPushed {
    /// The building.
    pub building: String,
    /// The version stored.
    pub version: u64,
    /// When it was pushed, milliseconds since the epoch.
    pub created_ms: u64,
    /// Its size, bytes.
    pub size_bytes: u64,
    /// The map's marker-ID pairs closer than
    /// [`MapPushed::CLOSE_DISTANCE`] cells in some rotation (`retroloc ids
    /// --check`'s distance), closest first, at most
    /// [`MapPushed::MAX_PAIRS`]: a misread of that many cells turns one
    /// into the other. `GET …/map/warnings` lists them all.
    pub close_pairs: Vec<super::ClosePair>,
    /// How many such pairs the map holds (more than listed when the list
    /// was cut).
    pub close_pairs_total: usize,
    /// Each warning in words; empty for a map without any.
    pub warnings: Vec<String>,
}

impl MapPushed {
    /// Pairs of IDs closer than this many cells are warned of (the
    /// distance `retroloc ids` keeps IDs apart by default).
    pub const CLOSE_DISTANCE: u32 = 3;
    /// Close pairs listed in a push's answer at most.
    pub const MAX_PAIRS: usize = 20;
}

/// Who a token is and what it can see (`GET /v1/me`): the web map's
/// sign-in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Me {
    /// The admin token.
    pub admin: bool,
    /// A building token's role (`null` for the admin).
    pub role: Option<Role>,
    /// The buildings it may read: all for the admin, its own for a
    /// building token.
    pub buildings: Vec<Building>,
}

/// The role of a building-scoped token.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Wearables: open sessions, locate.
    Submit,
    /// Services: read fixes and the live feed.
    Read,
}

impl Role {
    /// The role's name on the wire and in the store.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Submit => "submit",
            Role::Read => "read",
        }
    }

    /// The role of a name.
    pub fn parse(s: &str) -> Option<Role> {
        match s {
            "submit" => Some(Role::Submit),
            "read" => Some(Role::Read),
            _ => None,
        }
    }
}

/// `POST /v1/buildings/{building}/tokens`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CreateToken {
    /// `submit` (wearables) or `read` (services).
    pub role: Role,
    /// Free label.
    #[serde(default)]
    pub label: String,
}

/// The answer to a token creation: the only time the secret is shown.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TokenCreated {
    /// Public ID (to revoke it).
    pub id: String,
    /// The secret, to send as `Authorization: Bearer <token>`.
    pub token: String,
    /// The building.
    pub building: String,
    /// Its role.
    pub role: Role,
}

/// A building-scoped token as listed: never the secret.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TokenInfo {
    /// Public identifier of the token (for listing and revoking).
    pub id: String,
    /// The building it is valid for.
    pub building: String,
    /// What it may do.
    pub role: Role,
    /// Free label (`"wearable 12"`).
    pub label: String,
    /// Creation time, milliseconds since the epoch.
    pub created_ms: u64,
}

/// `POST /v1/buildings/{building}/locate`: one observation as detections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct LocateRequest {
    /// The camera (docs/FORMATS.md §3); the building's default camera if
    /// absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "openapi", schema(value_type = Option<Object>))]
    pub camera: Option<CameraFile>,
    /// The detections of one frame pair (docs/FORMATS.md §8).
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<Object>))]
    pub detections: Vec<DetectionRecord>,
    /// Capture time of the LED-on frame, ms since the epoch (default: now).
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "crate::whole::option"
    )]
    pub capture_ms: Option<u64>,
    /// If given, the fix becomes this user's current fix and goes to the
    /// building's live feed (1 to 128 bytes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "openapi", schema(min_length = 1, max_length = 128))]
    pub user: Option<String>,
}

/// `GET /v1/buildings/{building}/fixes`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FixesOut {
    /// The building.
    pub building: String,
    /// The current fix of each user, by user.
    pub fixes: Vec<FixOut>,
}

/// The machine-readable kind of an error answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum ErrorKind {
    /// 400: the request is malformed.
    BadRequest,
    /// 401: no or an unknown token.
    Unauthorized,
    /// 403: the token may not do this.
    Forbidden,
    /// 404: no such building, map, token or user.
    NotFound,
    /// 405: a route without that method.
    MethodNotAllowed,
    /// 408: the request took longer than the server allows.
    Timeout,
    /// 409: it exists already, or the building has no map yet.
    Conflict,
    /// 422: well-formed but breaks a rule (the message names the place).
    Unprocessable,
    /// 413: the body is larger than the server takes.
    PayloadTooLarge,
    /// 415: a body of a content type the route does not take.
    UnsupportedMediaType,
    /// 503: the store or the server is not available.
    Unavailable,
    /// 429: too many requests or connections for the token.
    TooManyRequests,
    /// 500: the server's own fault.
    Internal,
    /// Any other 4xx.
    ClientError,
}

impl ErrorKind {
    /// Every kind.
    pub const ALL: [ErrorKind; 14] = [
        ErrorKind::BadRequest,
        ErrorKind::Unauthorized,
        ErrorKind::Forbidden,
        ErrorKind::NotFound,
        ErrorKind::MethodNotAllowed,
        ErrorKind::Timeout,
        ErrorKind::Conflict,
        ErrorKind::Unprocessable,
        ErrorKind::PayloadTooLarge,
        ErrorKind::UnsupportedMediaType,
        ErrorKind::Unavailable,
        ErrorKind::TooManyRequests,
        ErrorKind::Internal,
        ErrorKind::ClientError,
    ];

    /// The kind's name on the wire (`"bad_request"`), also the metrics
    /// label of errors by kind.
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorKind::BadRequest => "bad_request",
            ErrorKind::Unauthorized => "unauthorized",
            ErrorKind::Forbidden => "forbidden",
            ErrorKind::NotFound => "not_found",
            ErrorKind::MethodNotAllowed => "method_not_allowed",
            ErrorKind::Timeout => "timeout",
            ErrorKind::Conflict => "conflict",
            ErrorKind::Unprocessable => "unprocessable",
            ErrorKind::PayloadTooLarge => "payload_too_large",
            ErrorKind::UnsupportedMediaType => "unsupported_media_type",
            ErrorKind::Unavailable => "unavailable",
            ErrorKind::TooManyRequests => "too_many_requests",
            ErrorKind::Internal => "internal",
            ErrorKind::ClientError => "client_error",
        }
    }

    /// The kind of an HTTP status code (4xx or 5xx).
    pub fn of_status(status: u16) -> ErrorKind {
        match status {
            400 => ErrorKind::BadRequest,
            401 => ErrorKind::Unauthorized,
            403 => ErrorKind::Forbidden,
            404 => ErrorKind::NotFound,
            405 => ErrorKind::MethodNotAllowed,
            408 => ErrorKind::Timeout,
            409 => ErrorKind::Conflict,
            413 => ErrorKind::PayloadTooLarge,
            415 => ErrorKind::UnsupportedMediaType,
            422 => ErrorKind::Unprocessable,
            429 => ErrorKind::TooManyRequests,
            s if s >= 500 => ErrorKind::Internal,
            _ => ErrorKind::ClientError,
        }
    }
}

/// The JSON body of every error answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ErrorBody {
    /// Machine-readable kind.
    pub error: ErrorKind,
    /// What is wrong, naming the place (for 4xx); a generic text for 5xx.
    pub message: String,
}

/// Parses a JSON request body into `T`, naming the offending place on
/// failure: `what.detections[2].corners_px: invalid length 3` (`what` alone
/// when the fault is at the top).
pub fn parse_json<T: serde::de::DeserializeOwned>(what: &str, body: &[u8]) -> Result<T, String> {
    let de = &mut serde_json::Deserializer::from_slice(body);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let place = if path == "." {
            what.to_string()
        } else {
            format!("{what}.{path}")
        };
        format!("{place}: {}", e.inner())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bodies_round_trip() {
        let created = TokenCreated {
            id: "t1".into(),
            token: "secret".into(),
            building: "b".into(),
            role: Role::Submit,
        };
        let text = serde_json::to_string(&created).unwrap();
        assert_eq!(
            text,
            r#"{"id":"t1","token":"secret","building":"b","role":"submit"}"#
        );
        assert_eq!(
            serde_json::from_str::<TokenCreated>(&text).unwrap(),
            created
        );
        let error = ErrorBody {
            error: ErrorKind::TooManyRequests,
            message: "slow down".into(),
        };
        let text = serde_json::to_string(&error).unwrap();
        assert_eq!(
            text,
            r#"{"error":"too_many_requests","message":"slow down"}"#
        );
        assert_eq!(serde_json::from_str::<ErrorBody>(&text).unwrap(), error);
        for kind in ErrorKind::ALL {
            let name = serde_json::to_value(kind).unwrap();
            assert_eq!(name, kind.as_str());
        }
        for role in [Role::Submit, Role::Read] {
            assert_eq!(Role::parse(role.as_str()), Some(role));
        }
        let e = serde_json::from_str::<CreateToken>(r#"{"role": "admin"}"#).unwrap_err();
        assert!(e.to_string().contains("unknown variant `admin`"), "{e}");
    }
}
