//! Zone and floor events: what a user's fixes mean for the building's
//! rooms (docs/PROTOCOL.md, Zone and floor events). They go out on the
//! live feed beside the fixes (`zone_enter`, `zone_exit`, `floor_change`),
//! and `GET …/zones/{zone}/occupants` answers who is in a zone now.

use serde::{Deserialize, Serialize};

use super::fix::ZoneOut;

/// A user entered or left a zone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ZoneEvent {
    /// The building.
    pub building: String,
    /// The user.
    pub user: String,
    /// The zone's floor.
    pub floor: String,
    /// The zone.
    pub zone: ZoneOut,
    /// Capture time of the fix that made the change, ms since the epoch.
    pub capture_ms: u64,
    /// That fix's `seq`, if it had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seq: Option<u64>,
}

/// A user's floor changed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FloorEvent {
    /// The building.
    pub building: String,
    /// The user.
    pub user: String,
    /// The floor before (`null`: the user's first floor).
    pub from: Option<String>,
    /// The floor now.
    pub to: String,
    /// Capture time of the fix that made the change, ms since the epoch.
    pub capture_ms: u64,
    /// That fix's `seq`, if it had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seq: Option<u64>,
}

/// Who is in a zone now (`GET …/zones/{zone}/occupants`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Occupants {
    /// The building.
    pub building: String,
    /// The zone's ID (zones of any floor with it).
    pub zone: String,
    /// The users in it, by name.
    pub occupants: Vec<Occupant>,
}

/// One user in a zone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Occupant {
    /// The user.
    pub user: String,
    /// The zone's floor.
    pub floor: String,
    /// Capture time of the fix that entered it, ms since the epoch.
    pub since_ms: u64,
}
