//! Streaming to the server: [`observe`] turns pairs into session messages,
//! [`session`] runs the WebSocket session (newest wins, reconnect), and
//! [`wearable`] ties a capture loop to a session on a thread of its own;
//! [`local`] locates on the wearable itself, without a server.

pub mod local;
pub mod observe;
pub mod print;
pub mod session;
pub mod wearable;

pub use observe::{ObservationBuilder, Outgoing, OutgoingMessage, SendMode};
pub use session::{Outbox, SessionConfig, SessionError, SessionEvent, SessionSummary};
