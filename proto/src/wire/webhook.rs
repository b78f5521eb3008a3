//! Webhooks: an admin registers, per building, a URL and the kinds of
//! events it wants; the server POSTs each such event to it, signed
//! (docs/PROTOCOL.md, Webhooks). Fixes themselves are not offered: at
//! 15 a second per user they would swamp a hook.

use serde::{Deserialize, Serialize};

/// The kinds of events a webhook may ask for (the `type` of the feed's
/// message).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// A user entered a zone.
    ZoneEnter,
    /// A user left a zone.
    ZoneExit,
    /// A user's floor changed.
    FloorChange,
}

impl EventKind {
    /// Every kind, in the order of the documentation.
    pub const ALL: [EventKind; 3] = [
        EventKind::ZoneEnter,
        EventKind::ZoneExit,
        EventKind::FloorChange,
    ];

    /// The kind as written on the wire (`zone_enter`).
    pub fn as_str(self) -> &'static str {
        match self {
            EventKind::ZoneEnter => "zone_enter",
            EventKind::ZoneExit => "zone_exit",
            EventKind::FloorChange => "floor_change",
        }
    }

    /// The kind of a stored name, if it is one.
    pub fn parse(s: &str) -> Option<EventKind> {
        EventKind::ALL.into_iter().find(|k| k.as_str() == s)
    }
}

/// Registers a webhook (`POST /v1/buildings/{building}/webhooks`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CreateWebhook {
    /// Where to POST: `http` or `https`, with a host, no user info, at most
    /// 2048 bytes.
    #[cfg_attr(
        feature = "openapi",
        schema(
            max_length = 2048,
            pattern = "^[Hh][Tt][Tt][Pp][Ss]?://[^/?#@\\s]+([/?#]\\S*)?$"
        )
    )]
    pub url: String,
    /// The kinds of events wanted (at least one).
    #[cfg_attr(feature = "openapi", schema(min_items = 1))]
    pub events: Vec<EventKind>,
}

/// A webhook just registered: the only answer that holds its secret.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct WebhookCreated {
    /// The webhook's ID (`whk_…`).
    pub id: String,
    /// The building.
    pub building: String,
    /// Where deliveries go.
    pub url: String,
    /// The kinds of events delivered.
    pub events: Vec<EventKind>,
    /// The key of the deliveries' signatures (`whs_` and 64 hex digits),
    /// shown only here.
    pub secret: String,
    /// Creation time, ms since the epoch.
    pub created_ms: u64,
}

/// A registered webhook, without its secret.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct WebhookInfo {
    /// The webhook's ID.
    pub id: String,
    /// The building.
    pub building: String,
    /// Where deliveries go.
    pub url: String,
    /// The kinds of events delivered.
    pub events: Vec<EventKind>,
    /// Creation time, ms since the epoch.
    pub created_ms: u64,
}

/// What became of one event handed to a webhook.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum DeliveryOutcome {
    /// The endpoint answered 2xx.
    Delivered,
    /// Every attempt failed: the event was given up.
    Dropped,
    /// The queue was full: the event was never sent.
    QueueFull,
}

/// One event's delivery.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Delivery {
    /// The event's kind.
    pub event: EventKind,
    /// The `seq` of the fix that made the event, if it had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seq: Option<u64>,
    /// The event's user.
    pub user: String,
    /// The HTTP status of the last attempt (`null`: no answer, or never
    /// sent).
    #[cfg_attr(feature = "openapi", schema(maximum = 999))]
    pub status: Option<u16>,
    /// Attempts made.
    pub attempts: u32,
    /// What became of it.
    pub outcome: DeliveryOutcome,
    /// When it was settled, ms since the epoch.
    pub at_ms: u64,
}

/// A webhook's deliveries on the replica that answers: its counters since
/// the replica loaded the hook, and the last [`WebhookDeliveries::RECENT`]
/// events (`GET …/webhooks/{id}/deliveries`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct WebhookDeliveries {
    /// The webhook's ID.
    pub id: String,
    /// Events waiting in its queue now.
    pub queued: u64,
    /// Events delivered (answered 2xx).
    pub delivered: u64,
    /// Attempts that failed (an error status, a timeout, no connection),
    /// retried or not.
    pub attempts_failed: u64,
    /// Events dropped because the queue was full.
    pub dropped_queue_full: u64,
    /// Events dropped after every attempt failed.
    pub dropped_after_retries: u64,
    /// The HTTP status of the last attempt that got one.
    #[cfg_attr(feature = "openapi", schema(maximum = 999))]
    pub last_status: Option<u16>,
    /// The fault of the last failed attempt.
    pub last_error: Option<String>,
    /// When an event was last delivered, ms since the epoch.
    pub last_delivered_ms: Option<u64>,
    /// The last events settled, oldest first.
    pub recent: Vec<Delivery>,
}

impl WebhookDeliveries {
    /// How many settled events `recent` keeps.
    pub const RECENT: usize = 50;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_are_written_as_their_feed_types() {
        for k in EventKind::ALL {
            let text = serde_json::to_string(&k).unwrap_or_default();
            assert_eq!(text, format!("\"{}\"", k.as_str()));
            assert_eq!(EventKind::parse(k.as_str()), Some(k));
        }
        assert_eq!(EventKind::parse("fix"), None);
        assert!(
            serde_json::from_str::<CreateWebhook>(r#"{"url":"http://h","events":["fix"]}"#)
                .is_err()
        );
    }
}
