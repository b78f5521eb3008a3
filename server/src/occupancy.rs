//! Zone and floor events of a building's users: each fix of the feed goes
//! through its user's [`Occupancy`] (the hysteresis of
//! `retroloc_core::occupancy`), and what changes becomes `zone_enter`,
//! `zone_exit` and `floor_change` messages on the feed. Every replica sees
//! every fix of the building in the same order per user, so every replica
//! makes the same events without telling the others; a replica that loads
//! a building late learns where its users are from their current fixes
//! without reporting it.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use retroloc_core::map::{BuildingMap, Zone};
use retroloc_core::occupancy::{Hysteresis, Occupancy, Transition};
use retroloc_proto::wire::{FixOut, FloorEvent, Occupant, ServerMessage, ZoneEvent, ZoneOut};

/// The floors and zones of one building's users.
#[derive(Debug)]
pub struct BuildingOccupancy {
    rule: Hysteresis,
    users: Mutex<HashMap<String, Occupancy>>,
}

/// A fix's user, floor and horizontal position, if it has them.
fn placed(fix: &FixOut) -> Option<(&str, &str, f64, f64)> {
    let user = fix.user.as_deref()?;
    let floor = fix.floor.as_ref()?;
    let [x, y, _] = fix.position_m?;
    Some((user, &floor.id, x, y))
}

/// The zones of `floor` in `map` (none without a map or such a floor).
fn zones_of<'m>(map: Option<&'m BuildingMap>, floor: &str) -> &'m [Zone] {
    map.and_then(|m| m.floors.iter().find(|f| f.id == floor))
        .map_or(&[], |f| f.zones.as_slice())
}

impl BuildingOccupancy {
    /// No user anywhere yet.
    pub fn new(rule: Hysteresis) -> Self {
        BuildingOccupancy {
            rule,
            users: Mutex::new(HashMap::new()),
        }
    }

    /// The events `fix` makes, in order, with `map`'s zones.
    pub fn observe(&self, fix: &FixOut, map: Option<&BuildingMap>) -> Vec<ServerMessage> {
        let Some((user, floor, x, y)) = placed(fix) else {
            return Vec::new();
        };
        let zones = zones_of(map, floor);
        let mut changes = Vec::new();
        {
            let Ok(mut users) = self.users.lock() else {
                return Vec::new();
            };
            let occupancy = users.entry(user.to_string()).or_default();
            occupancy.update(&self.rule, floor, x, y, fix.capture_ms, zones, &mut changes);
        }
        changes
            .into_iter()
            .map(|change| event(fix, user, map, change))
            .collect()
    }

    /// Learns where `fix` puts its user without reporting it.
    pub fn settle(&self, fix: &FixOut, map: Option<&BuildingMap>) {
        let Some((user, floor, x, y)) = placed(fix) else {
            return;
        };
        if let Ok(mut users) = self.users.lock() {
            users.entry(user.to_string()).or_default().settle(
                floor,
                x,
                y,
                fix.capture_ms,
                zones_of(map, floor),
            );
        }
    }

    /// Keeps only the users `keep` names (the current-fix table's: a user
    /// it forgot leaves no state here, so this map is bounded as it is).
    pub fn retain(&self, keep: impl Fn(&str) -> bool) {
        if let Ok(mut users) = self.users.lock() {
            users.retain(|u, _| keep(u));
        }
    }

    /// The users now in zone `zone` (of any floor), by name.
    pub fn occupants(&self, zone: &str) -> Vec<Occupant> {
        let Ok(users) = self.users.lock() else {
            return Vec::new();
        };
        let mut out: Vec<Occupant> = users
            .iter()
            .filter_map(|(user, o)| {
                let floor = o.floor()?;
                let (_, since_ms) = o.zones().find(|(id, _)| *id == zone)?;
                Some(Occupant {
                    user: user.clone(),
                    floor: floor.to_string(),
                    since_ms,
                })
            })
            .collect();
        out.sort_by(|a, b| a.user.cmp(&b.user));
        out
    }
}

/// The feed message of one change of `fix`'s user.
fn event(fix: &FixOut, user: &str, map: Option<&BuildingMap>, change: Transition) -> ServerMessage {
    let zone_out = |floor: &str, id: &str| ZoneOut {
        id: id.to_string(),
        name: zones_of(map, floor)
            .iter()
            .find(|z| z.id == id)
            .map(|z| z.name.clone())
            .unwrap_or_default(),
    };
    let zone_event = |floor: String, zone: String| {
        Arc::new(ZoneEvent {
            building: fix.building.clone(),
            user: user.to_string(),
            zone: zone_out(&floor, &zone),
            floor,
            capture_ms: fix.capture_ms,
            seq: fix.seq,
        })
    };
    match change {
        Transition::Enter { floor, zone } => ServerMessage::ZoneEnter(zone_event(floor, zone)),
        Transition::Exit { floor, zone } => ServerMessage::ZoneExit(zone_event(floor, zone)),
        Transition::Floor { from, to } => ServerMessage::FloorChange(Arc::new(FloorEvent {
            building: fix.building.clone(),
            user: user.to_string(),
            from,
            to,
            capture_ms: fix.capture_ms,
            seq: fix.seq,
        })),
    }
}
