//! The messages between replicas of the server on NATS (docs/PROTOCOL.md,
//! "Replicas"): fixes travel as [`FixOut`](super::FixOut); changes that
//! every replica applies as a [`Control`]; a replica's counts of the
//! markers its building's fixes used as a [`SeenReport`].

use serde::{Deserialize, Serialize};

use super::inspect::MarkerSeen;

/// What a replica counted of the markers a building's fixes used (the
/// answer to `retroloc.v1.seen.<building>`): a replica that loads the
/// building takes the others' counts, so that its map warnings are theirs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SeenReport {
    /// The map version counted (0: no fix counted yet).
    pub version: u64,
    /// Fixes of that version counted.
    pub fixes: u64,
    /// Since when the replica counts, milliseconds since the epoch.
    pub started_ms: u64,
    /// The markers used, in ID order.
    pub markers: Vec<MarkerSeen>,
}

/// A change that every replica applies.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Control {
    /// A map version was committed: live sessions move to it.
    MapPushed {
        /// The building.
        building: String,
        /// The committed version.
        version: u64,
    },
    /// The building's default camera changed.
    CameraSet {
        /// The building.
        building: String,
    },
    /// The building was deleted: its sessions and feeds close.
    BuildingDeleted {
        /// The building.
        building: String,
    },
    /// A webhook of the building was created or deleted: the replicas
    /// that have the building loaded reload its hooks.
    WebhooksChanged {
        /// The building.
        building: String,
    },
    /// A token was revoked: its connections close.
    TokenRevoked {
        /// The token's public ID.
        token: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_messages_are_written_as_documented() {
        let c = Control::MapPushed {
            building: "b".into(),
            version: 3,
        };
        let text = serde_json::to_string(&c).unwrap_or_default();
        assert_eq!(text, r#"{"type":"map_pushed","building":"b","version":3}"#);
        for c in [
            c,
            Control::CameraSet {
                building: "b".into(),
            },
            Control::BuildingDeleted {
                building: "b".into(),
            },
            Control::TokenRevoked {
                token: "tok_1".into(),
            },
            Control::WebhooksChanged {
                building: "b".into(),
            },
        ] {
            let text = serde_json::to_string(&c).unwrap_or_default();
            assert_eq!(serde_json::from_str::<Control>(&text).ok(), Some(c));
        }
        let seen = SeenReport {
            version: 2,
            fixes: 9,
            started_ms: 5,
            markers: vec![MarkerSeen {
                id: 17,
                fixes: 9,
                last_ms: 7,
            }],
        };
        let text = serde_json::to_string(&seen).unwrap_or_default();
        assert_eq!(
            text,
            r#"{"version":2,"fixes":9,"started_ms":5,"markers":[{"id":17,"fixes":9,"last_ms":7}]}"#
        );
        assert_eq!(serde_json::from_str::<SeenReport>(&text).ok(), Some(seen));
    }
}
