//! The wire: every HTTP body and WebSocket message of docs/PROTOCOL.md, and
//! the binary frame-pair layout, typed once for both sides.
//!
//! The server reads what wearables and services write and writes what they
//! read with these same types, so a renamed field is a compile error on
//! both sides, not a wearable that breaks at run time. Every type derives
//! `Serialize` and `Deserialize`; with the `openapi` feature the HTTP
//! bodies also derive `utoipa::ToSchema` (the wearable builds without it).
//!
//! - [`http`]: the JSON bodies of the HTTP API and its error body;
//! - [`fix`]: a fix as every route and socket gives it, and the precision
//!   its numbers are written with;
//! - [`session`]: the messages of the session and feed sockets;
//! - [`pair`]: the binary frame-pair message (`RLP1`);
//! - [`thin`]: its thin encoding, a wearable's candidates and the pixels
//!   around them;
//! - [`replica`]: what the server's replicas tell each other over NATS;
//! - [`plan`]: a floor's plan image and its placement;
//! - [`inspect`]: the map inspector's diff and warnings;
//! - [`coverage`]: a floor's coverage by the map's markers;
//! - [`events`]: zone and floor events, and a zone's occupants;
//! - [`health`]: map health, per marker, and its changes;
//! - [`webhook`]: webhooks, their registration and their deliveries;
//! - [`recording`]: session recordings, what a session read pair by pair.

pub mod coverage;
pub mod events;
pub mod fix;
pub mod health;
pub mod http;
pub mod inspect;
pub mod pair;
pub mod plan;
pub mod recording;
pub mod replica;
pub mod session;
pub mod thin;
pub mod webhook;

pub use coverage::FloorCoverage;
pub use events::{FloorEvent, Occupant, Occupants, ZoneEvent};
pub use fix::{CoordsOut, DroppedOut, FixOut, FloorOut, MotionOut, ZoneOut};
pub use health::{MapHealth, MarkerHealthEvent, MarkerHealthOut, MarkerStatus};
pub use http::{
    Building, CreateBuilding, CreateToken, ErrorBody, ErrorKind, FixesOut, LocateRequest,
    MapPushed, MapVersion, Me, Role, TokenCreated, TokenInfo,
};
pub use inspect::{ClosePair, GridSummary, MapDiffOut, MapWarnings, MarkerSeen};
pub use pair::{DecodedPair, Encoding, PairError, PairFrames, PairMessage};
pub use plan::{PlanInfo, PlanMediaType, PlanPlacement};
pub use recording::{
    MAX_RECORDING_BYTES, MAX_RECORDINGS_PER_BUILDING, RecordingInfo, RecordingList, recording_frame,
};
pub use replica::{Control, SeenReport};
pub use session::{
    ClientMessage, Detections, DetectionsPreencoded, FixSummary, Hello, MessageError,
    ServerMessage, SkippedEvent, UserIdError, check_user,
};
pub use thin::ThinError;
pub use webhook::{
    CreateWebhook, Delivery, DeliveryOutcome, EventKind, WebhookCreated, WebhookDeliveries,
    WebhookInfo,
};

#[cfg(test)]
mod protocol_doc;
