//! The messages of the session socket (`/v1/session`) and the feed sockets
//! (docs/PROTOCOL.md, "Sessions" and "Live feed").
//!
//! A client writes [`ClientMessage`]s (text frames) or pair messages
//! (binary frames, [`super::pair`]); the server writes [`ServerMessage`]s.
//! The server reads a client message with [`ClientMessage::parse`], whose
//! faults name the place (`message.detections[0].corners_px: ...`).

use std::fmt;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::events::{FloorEvent, ZoneEvent};
use super::fix::FixOut;
use super::health::MarkerHealthEvent;
use crate::{CameraFile, DetectionRecord};

/// The longest user ID, bytes.
pub const MAX_USER_BYTES: usize = 128;

/// A user ID that is empty or longer than [`MAX_USER_BYTES`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{place}: must be 1 to {MAX_USER_BYTES} bytes, not {len}")]
pub struct UserIdError {
    /// Where the ID was given (`hello.user`, `body.user`, `query.user`).
    pub place: String,
    /// Its length, bytes.
    pub len: usize,
}

/// Refuses a user ID that is empty or longer than [`MAX_USER_BYTES`],
/// naming the place (`hello.user`, `body.user`, `query.user`).
pub fn check_user(user: &str, place: &str) -> Result<(), UserIdError> {
    if user.is_empty() || user.len() > MAX_USER_BYTES {
        return Err(UserIdError {
            place: place.to_string(),
            len: user.len(),
        });
    }
    Ok(())
}

/// The first message of a session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hello {
    /// The building.
    pub building: String,
    /// The user (wearer) ID.
    pub user: String,
    /// The camera; the building's default camera if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraFile>,
    /// Extension: keep a recording of what this session reads, pair by
    /// pair, for `retroloc survey` (docs/PROTOCOL.md, "Recordings").
    /// Default false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub record: bool,
}

/// One observation as detections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Detections {
    /// Client sequence number, echoed in the fix.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seq: Option<u64>,
    /// Capture time, ms since the epoch (default: when received).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capture_ms: Option<u64>,
    /// The detections (docs/FORMATS.md §8).
    pub detections: Vec<DetectionRecord>,
}

/// A client message on the session socket (text frames), told apart by
/// its `"type"`: `"hello"` or `"detections"`.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ClientMessage {
    /// The first message.
    Hello(Hello),
    /// One observation as detections.
    Detections(Detections),
}

/// A detections message whose detections were serialized once beforehand
/// (`serde_json::to_string(&[DetectionRecord])`): what a replay or a load
/// generator sends many times. It writes the same text as
/// [`ClientMessage::Detections`] with those detections.
#[derive(Debug, Clone, Copy, Serialize)]
#[serde(tag = "type", rename = "detections")]
pub struct DetectionsPreencoded<'a> {
    /// Client sequence number, echoed in the fix.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seq: Option<u64>,
    /// Capture time, ms since the epoch.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub capture_ms: Option<u64>,
    /// The detections, as JSON text of an array of detection records.
    pub detections: &'a serde_json::value::RawValue,
}

/// A client message the server cannot take, naming the place.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MessageError {
    /// The field path inside the message (`detections[0].corners_px`, or
    /// empty for the message as a whole).
    pub place: String,
    /// What is wrong there.
    pub fault: String,
}

impl fmt::Display for MessageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.place.is_empty() {
            write!(f, "message: {}", self.fault)
        } else {
            write!(f, "message.{}: {}", self.place, self.fault)
        }
    }
}

impl std::error::Error for MessageError {}

impl MessageError {
    fn at(place: &str, fault: impl Into<String>) -> Self {
        MessageError {
            place: place.to_string(),
            fault: fault.into(),
        }
    }
}

/// Every field any client message may carry: parsed in one pass (the
/// detections are the bulk of the traffic), then checked per type.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AnyClientMessage {
    #[serde(rename = "type")]
    kind: Option<String>,
    building: Option<String>,
    user: Option<String>,
    camera: Option<CameraFile>,
    record: Option<bool>,
    seq: Option<u64>,
    capture_ms: Option<u64>,
    detections: Option<Vec<DetectionRecord>>,
}

impl ClientMessage {
    /// Parses a text message; the error names the offending place
    /// (`message.detections[0].corners_px: invalid length 1, ...`).
    pub fn parse(text: &str) -> Result<ClientMessage, MessageError> {
        // The plain parse is several times cheaper than the one that tracks
        // the path; only a message it refuses is parsed again, to name the
        // place (the same deserializer refuses it the same way).
        let m: AnyClientMessage = match serde_json::from_str(text) {
            Ok(m) => m,
            Err(_) => return Err(Self::fault_of(text)),
        };
        let missing = |field: &str| MessageError::at(field, "missing");
        let stray = |field: &str, kind: &str| {
            MessageError::at(field, format!("not a field of a {kind} message"))
        };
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
                Ok(ClientMessage::Hello(Hello {
                    building: m.building.ok_or_else(|| missing("building"))?,
                    user: m.user.ok_or_else(|| missing("user"))?,
                    camera: m.camera,
                    record: m.record.unwrap_or(false),
                }))
            }
            Some("detections") => {
                for (present, field) in [
                    (m.building.is_some(), "building"),
                    (m.user.is_some(), "user"),
                    (m.camera.is_some(), "camera"),
                    (m.record.is_some(), "record"),
                ] {
                    if present {
                        return Err(stray(field, "detections"));
                    }
                }
                Ok(ClientMessage::Detections(Detections {
                    seq: m.seq,
                    capture_ms: m.capture_ms,
                    detections: m.detections.ok_or_else(|| missing("detections"))?,
                }))
            }
            Some(other) => Err(MessageError::at(
                "type",
                format!("unknown type \"{other}\" (\"hello\" or \"detections\")"),
            )),
            None => Err(MessageError::at(
                "type",
                "missing (\"hello\" or \"detections\")",
            )),
        }
    }

    /// The fault of a text the plain parse refused, with its place.
    fn fault_of(text: &str) -> MessageError {
        let de = &mut serde_json::Deserializer::from_str(text);
        let e = match serde_path_to_error::deserialize::<_, AnyClientMessage>(de) {
            Ok(_) => return MessageError::at("", "malformed"),
            Err(e) => e,
        };
        let path = e.path().to_string();
        let inner = e.inner();
        // Where the text stopped being JSON, the line and column say; a
        // path would name a field that was never read.
        if inner.is_syntax() || inner.is_eof() {
            MessageError::at("", format!("not JSON: {inner}"))
        } else if path == "." {
            MessageError::at("", inner.to_string())
        } else {
            MessageError::at(&path, inner.to_string())
        }
    }

    /// The message as the text frame a client sends.
    pub fn to_text(&self) -> String {
        // A message of these types always serializes: no map with non-string
        // keys, no failing Serialize impl.
        serde_json::to_string(self).unwrap_or_default()
    }
}

impl DetectionsPreencoded<'_> {
    /// The message as the text frame a client sends.
    pub fn to_text(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// A server message on the session and feed sockets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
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
        /// Extension: the ID of the session's recording, when its hello
        /// asked for one.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        recording: Option<String>,
    },
    /// A fix.
    Fix(Arc<FixOut>),
    /// The building's map changed; later fixes use this version.
    Map {
        /// The new version.
        version: u64,
    },
    /// Feed only: a user entered a zone.
    ZoneEnter(Arc<ZoneEvent>),
    /// Feed only: a user left a zone.
    ZoneExit(Arc<ZoneEvent>),
    /// Feed only: a user's floor changed.
    FloorChange(Arc<FloorEvent>),
    /// Feed only: a marker of the map was flagged moved or missing, or is
    /// well again.
    MarkerHealth(Arc<MarkerHealthEvent>),
    /// Feed only, for a subscriber that asked for `?max_hz=…&batch=true`:
    /// the fixes of one tick in one message, at most one per user.
    Fixes {
        /// The fixes, each as a `fix` message would carry it.
        fixes: Vec<Arc<FixOut>>,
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

/// The data of an SSE `skipped` event (`/v1/buildings/{building}/events`):
/// this many fixes were skipped because the subscriber was too slow. The
/// event's name says what it is, so unlike [`ServerMessage::Skipped`] it
/// carries no `type`: `{"count":112}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkippedEvent {
    /// How many.
    pub count: u64,
}

/// The few fields of a server message that a load generator tallies, read
/// without building the whole fix: the message's `type`, the fix's `user`
/// and `seq`, whether it has a position, its `observations_dropped`, a
/// feed's `skipped` count, an error's `message`. The field names are [`ServerMessage`]'s (a test checks that
/// every variant reads the same through both).
#[derive(Debug, Deserialize)]
pub struct FixSummary<'a> {
    /// `welcome`, `fix`, `fixes`, `map`, `skipped`, `error`, or an event's
    /// (`zone_enter`, `zone_exit`, `floor_change`).
    #[serde(rename = "type", borrow)]
    pub kind: std::borrow::Cow<'a, str>,
    /// A fix's (or a welcome's) `user`.
    #[serde(default, borrow)]
    pub user: Option<std::borrow::Cow<'a, str>>,
    /// A fix's `seq`.
    #[serde(default)]
    pub seq: Option<u64>,
    /// A fix's position, not read (`Some` when present and not null).
    #[serde(default)]
    pub position_m: Option<serde::de::IgnoredAny>,
    /// A fix's `observations_dropped`.
    #[serde(default)]
    pub observations_dropped: Option<u64>,
    /// A `skipped` message's `count`.
    #[serde(default)]
    pub count: Option<u64>,
    /// An error's `message`.
    #[serde(default)]
    pub message: Option<String>,
}

impl ServerMessage {
    /// Reads a text frame of the server's.
    pub fn parse(text: &str) -> Result<ServerMessage, serde_json::Error> {
        serde_json::from_str(text)
    }

    /// The message as the text frame the server sends.
    pub fn to_text(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[track_caller]
    fn check_error(text: &str, expected: &str) {
        match ClientMessage::parse(text) {
            Err(e) => assert_eq!(e.to_string(), expected),
            Ok(m) => panic!("accepted {m:?}"),
        }
    }

    #[test]
    fn text_that_is_not_json_is_named_so() {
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
            check_user(&"x".repeat(129), "body.user")
                .unwrap_err()
                .to_string(),
            "body.user: must be 1 to 128 bytes, not 129"
        );
        assert!(check_user("", "query.user").is_err());
    }

    #[test]
    fn messages_parse_and_faults_name_the_place() {
        assert!(matches!(
            ClientMessage::parse(r#"{"type": "hello", "building": "b", "user": "u"}"#),
            Ok(ClientMessage::Hello(_))
        ));
        assert!(matches!(
            ClientMessage::parse(r#"{"type": "detections", "seq": 1, "detections": []}"#),
            Ok(ClientMessage::Detections(_))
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

    fn record(id: u64) -> DetectionRecord {
        DetectionRecord {
            id,
            grid: 4,
            corners_px: [[1.5, 2.0], [3.0, 2.0], [3.0, 4.0], [1.5, 4.0]],
            score: 0.9,
            corner_sigma_px: None,
            guided: false,
        }
    }

    #[test]
    fn client_messages_round_trip_through_the_servers_parse() {
        let messages = [
            ClientMessage::Hello(Hello {
                building: "hq".into(),
                user: "alice".into(),
                camera: None,
                record: false,
            }),
            ClientMessage::Detections(Detections {
                seq: Some(7),
                capture_ms: Some(1_700_000_000_000),
                detections: vec![record(5), record(9)],
            }),
            ClientMessage::Detections(Detections {
                seq: None,
                capture_ms: None,
                detections: vec![],
            }),
        ];
        for m in messages {
            let text = m.to_text();
            assert_eq!(ClientMessage::parse(&text).unwrap(), m, "{text}");
        }
    }

    #[test]
    fn preencoded_detections_write_the_same_text() {
        let records = vec![record(5), record(9)];
        let raw = serde_json::value::to_raw_value(&records).unwrap();
        let pre = DetectionsPreencoded {
            seq: Some(3),
            capture_ms: Some(10),
            detections: &raw,
        };
        let typed = ClientMessage::Detections(Detections {
            seq: Some(3),
            capture_ms: Some(10),
            detections: records,
        });
        assert_eq!(pre.to_text(), typed.to_text());
    }

    #[test]
    fn server_messages_round_trip_and_read_through_the_summary() {
        let mut fix = FixOut::without_fix("hq", 2, Some(11), 5);
        fix.user = Some("bob".into());
        fix.position_m = Some([1.0, 2.0, 3.0]);
        fix.observations_dropped = Some(4);
        let messages = [
            ServerMessage::Welcome {
                session: "s1".into(),
                building: "hq".into(),
                user: "alice".into(),
                map_version: Some(2),
                max_messages_per_s: Some(60.0),
                recording: None,
            },
            ServerMessage::Fix(Arc::new(fix)),
            ServerMessage::Fix(Arc::new(FixOut::without_fix("hq", 2, Some(12), 5))),
            ServerMessage::Map { version: 3 },
            ServerMessage::Fixes {
                fixes: vec![Arc::new(FixOut::without_fix("hq", 2, Some(13), 6))],
            },
            ServerMessage::ZoneEnter(Arc::new(ZoneEvent {
                building: "hq".into(),
                user: "ann".into(),
                floor: "1F".into(),
                zone: crate::wire::ZoneOut {
                    id: "r1".into(),
                    name: "Room 1".into(),
                },
                capture_ms: 7,
                seq: Some(3),
            })),
            ServerMessage::FloorChange(Arc::new(FloorEvent {
                building: "hq".into(),
                user: "ann".into(),
                from: None,
                to: "1F".into(),
                capture_ms: 7,
                seq: None,
            })),
            ServerMessage::Skipped { count: 2 },
            ServerMessage::Error {
                message: "bye".into(),
            },
        ];
        for m in messages {
            let text = m.to_text();
            assert_eq!(serde_json::from_str::<ServerMessage>(&text).unwrap(), m);
            let s: FixSummary = serde_json::from_str(&text).unwrap();
            let kind = serde_json::to_value(&m).unwrap()["type"].clone();
            assert_eq!(kind, s.kind.as_ref());
            match &m {
                ServerMessage::Fix(f) => {
                    assert_eq!(s.user.as_deref(), f.user.as_deref());
                    assert_eq!(s.seq, f.seq);
                    assert_eq!(s.position_m.is_some(), f.position_m.is_some());
                    assert_eq!(s.observations_dropped, f.observations_dropped);
                }
                ServerMessage::Error { message } => assert_eq!(s.message.as_ref(), Some(message)),
                ServerMessage::Skipped { count } => assert_eq!(s.count, Some(*count)),
                ServerMessage::Welcome { user, .. } => assert_eq!(s.user.as_deref(), Some(&**user)),
                ServerMessage::ZoneEnter(e) | ServerMessage::ZoneExit(e) => {
                    assert_eq!((s.user.as_deref(), s.seq), (Some(&*e.user), e.seq));
                }
                ServerMessage::FloorChange(e) => {
                    assert_eq!((s.user.as_deref(), s.seq), (Some(&*e.user), e.seq));
                }
                _ => assert!(s.seq.is_none() && s.message.is_none()),
            }
        }
    }
}
