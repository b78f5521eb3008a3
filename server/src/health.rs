//! The map health of a building: each fix of the feed goes through
//! `retroloc_core::health`'s [`MarkerHealth`] of every marker it speaks of
//! (used with its fit, dropped as an outlier, or expected and unseen), and
//! a marker whose state changes becomes a `marker_health` message on the
//! feed. Like the zone events, every replica sees every fix of the
//! building and judges alike, without telling the others.
//!
//! The counts are of the map version the fixes name: a fix of a newer
//! version starts them again, a fix of an older one is not counted. They
//! live in memory, from when the replica loaded the building.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use retroloc_core::health::{Health, HealthRules, MarkerHealth};
use retroloc_core::map::BuildingMap;
use retroloc_proto::wire::{
    FixOut, MapHealth, MarkerHealthEvent, MarkerHealthOut, MarkerStatus, ServerMessage,
};

/// The wire form of a state.
fn status(h: Health) -> MarkerStatus {
    match h {
        Health::Ok => MarkerStatus::Ok,
        Health::Moved => MarkerStatus::Moved,
        Health::Missing => MarkerStatus::Missing,
    }
}

#[derive(Debug, Default)]
struct Counts {
    /// The map version counted (0: none yet).
    version: u64,
    /// Fixes of that version counted.
    fixes: u64,
    /// By marker ID: its health, and when a fix last detected it.
    markers: HashMap<u64, (MarkerHealth, Option<u64>)>,
}

impl Counts {
    /// Forgets the counts (a new map version), taking the flagged markers
    /// off the metric.
    fn restart(&mut self, version: u64) {
        for (h, _) in self.markers.values() {
            crate::metrics::global().marker_status(status(h.status), MarkerStatus::Ok);
        }
        *self = Counts {
            version,
            ..Counts::default()
        };
    }
}

/// The map health of one building.
#[derive(Debug)]
pub struct BuildingHealth {
    rules: HealthRules,
    counts: Mutex<Counts>,
}

impl BuildingHealth {
    /// Nothing counted yet.
    pub fn new(rules: HealthRules) -> Self {
        BuildingHealth {
            rules,
            counts: Mutex::new(Counts::default()),
        }
    }

    /// Counts `fix` (of `map`, the building's current map); the
    /// `marker_health` messages of the markers whose state it changed.
    pub fn observe(&self, fix: &FixOut, map: Option<&BuildingMap>) -> Vec<ServerMessage> {
        let Some(map) = map else {
            return Vec::new();
        };
        let Ok(mut counts) = self.counts.lock() else {
            return Vec::new();
        };
        if fix.map_version > counts.version {
            counts.restart(fix.map_version);
        }
        if fix.map_version < counts.version || fix.position_m.is_none() {
            return Vec::new();
        }
        counts.fixes += 1;
        let rules = self.rules;
        let mut changed = Vec::new();
        let mut judge =
            |id: u64, what: &dyn Fn(&mut MarkerHealth) -> Option<Health>, seen: bool| {
                // Only the map's markers (a fix names no other, but a replica's
                // fix of a map this one has not loaded could).
                if map.marker(id).is_none() {
                    return;
                }
                let (h, last) = counts.markers.entry(id).or_default();
                let before = h.status;
                if seen {
                    *last = Some(fix.capture_ms);
                }
                if let Some(now) = what(h) {
                    changed.push((id, before, now));
                }
            };
        for (k, &id) in fix.markers.iter().enumerate() {
            let rms = fix.marker_rms_px.get(k).copied().unwrap_or(0.0);
            judge(id, &|h| h.used(rms, &rules), true);
        }
        for d in fix.dropped.iter().filter(|d| d.is_outlier()) {
            judge(d.id, &|h| h.outlier(&rules), true);
        }
        for &id in &fix.unseen {
            judge(id, &|h| h.unseen(&rules), false);
        }
        changed
            .into_iter()
            .map(|(id, before, now)| {
                let (before, now) = (status(before), status(now));
                crate::metrics::global().marker_status(before, now);
                let floor = map
                    .marker(id)
                    .map(|m| map.floor(m).id.clone())
                    .unwrap_or_default();
                tracing::info!(building = %fix.building, marker = id, ?before, ?now, "marker health changed");
                ServerMessage::MarkerHealth(Arc::new(MarkerHealthEvent {
                    building: fix.building.clone(),
                    map_version: fix.map_version,
                    marker: id,
                    floor,
                    status: now,
                    previous: before,
                    capture_ms: fix.capture_ms,
                    user: fix.user.clone(),
                }))
            })
            .collect()
    }

    /// Every marker of `map` (version `version`) with what the fixes said
    /// of it: moved first, then missing, then the others, by ID.
    pub fn report(&self, building: &str, map: &BuildingMap, version: u64) -> MapHealth {
        let counts = self.counts.lock().ok();
        let counted = counts.as_ref().filter(|c| c.version == version);
        let mut markers: Vec<MarkerHealthOut> = map
            .markers
            .iter()
            .map(|m| {
                let entry = counted.and_then(|c| c.markers.get(&m.id));
                let (h, last) = entry.cloned().unwrap_or_default();
                MarkerHealthOut {
                    id: m.id,
                    floor: map.floor(m).id.clone(),
                    status: status(h.status),
                    used: h.used,
                    outliers: h.outliers,
                    unseen: h.unseen,
                    unseen_streak: h.unseen_streak,
                    mean_rms_px: h
                        .mean_rms_px()
                        .map(|r| retroloc_proto::figures::round_decimals(r, 3)),
                    last_seen_ms: last,
                }
            })
            .collect();
        let rank = |s: MarkerStatus| match s {
            MarkerStatus::Moved => 0,
            MarkerStatus::Missing => 1,
            MarkerStatus::Ok => 2,
        };
        markers.sort_by_key(|m| (rank(m.status), m.id));
        let count = |s| markers.iter().filter(|m| m.status == s).count() as u64;
        MapHealth {
            building: building.to_string(),
            map_version: version,
            fixes: counted.map_or(0, |c| c.fixes),
            moved: count(MarkerStatus::Moved),
            missing: count(MarkerStatus::Missing),
            markers,
        }
    }
}

impl Drop for BuildingHealth {
    fn drop(&mut self) {
        if let Ok(mut counts) = self.counts.lock() {
            counts.restart(0);
        }
    }
}
