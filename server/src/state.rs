//! The shared state of the server: configuration, store, pool, shutdown,
//! and one [`BuildingHub`] per building in use (its live map, its users'
//! current fixes, its fan-out of fixes to feed subscribers).

use std::collections::HashMap;
use std::sync::{Arc, Mutex, RwLock};

use retroloc_core::CameraModel;
use retroloc_core::health::HealthRules;
use retroloc_core::occupancy::Hysteresis;
use retroloc_proto::camera::parse_any_camera;
use retroloc_proto::parse_map;
use tokio::sync::{broadcast, watch};

use crate::auth::hash_token;
use crate::bus::{Bus, Control};
use crate::config::Config;
use crate::engine::LiveMap;
use crate::error::AppError;
use crate::health::BuildingHealth;
use crate::limits::{ConnectionLimiter, RequestLimiter, Revocations};
use crate::mqtt::Mqtt;
use crate::occupancy::BuildingOccupancy;
use crate::pool::Pool;
use crate::seen::SeenCounts;
use crate::shutdown::Shutdown;
use crate::store::{MapStore, now_ms};
use retroloc_proto::wire::{FixOut, ServerMessage};

/// How long an answer about current fixes or marker counts waits, on a
/// replica that has just loaded the building, for the other replicas'.
pub const CATCH_UP_LIMIT: std::time::Duration = std::time::Duration::from_secs(1);

/// A stored map compiled for the live sessions.
fn live_map(building: &str, stored: crate::store::StoredMap) -> Result<Arc<LiveMap>, AppError> {
    let map = parse_map(&stored.body).map_err(|e| {
        AppError::Internal(format!("stored map of {building} no longer parses: {e}"))
    })?;
    Ok(Arc::new(LiveMap {
        building: building.to_string(),
        version: stored.info.version,
        map: Arc::new(map),
    }))
}

/// A stored camera text parsed for the live sessions.
fn parse_camera(building: &str, text: Option<&str>) -> Result<Option<Arc<CameraModel>>, AppError> {
    text.map(|t| {
        parse_any_camera(t).map(Arc::new).map_err(|e| {
            AppError::Internal(format!("stored camera of {building} no longer parses: {e}"))
        })
    })
    .transpose()
}

/// Fixes a feed subscriber may lag behind before it skips ahead: about a
/// quarter of a second of a building with 1,000 wearables at 15 Hz, so
/// that a subscriber's task that waits its turn on a busy server, or the
/// hundred fixes another replica's batch brings at once, cost it nothing.
/// The slots hold shared pointers to fixes the table keeps anyway.
pub const FEED_CAPACITY: usize = 4096;

/// A map's marker-ID pairs closer than a distance, kept by the building's
/// hub: the brute force is quadratic in the markers, so a map of thousands
/// computes them once per version and distance, not once per request.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosePairsCache {
    /// The map version.
    pub version: u64,
    /// The distance below which the pairs were listed.
    pub min_distance: u32,
    /// The pairs (at most `MapWarnings::MAX_PAIRS` listed) and each grid
    /// size's closest.
    pub close: crate::routes::inspect::MapClosePairs,
}

/// How many users' current fixes a building keeps, and for how long.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UserLimits {
    /// Users kept; past it the oldest fixes are forgotten first.
    pub max_users: usize,
    /// How long a fix stays current, milliseconds.
    pub ttl_ms: u64,
}

impl UserLimits {
    fn is_expired(&self, fix: &FixOut, now_ms: u64) -> bool {
        fix.answer_ms.saturating_add(self.ttl_ms) < now_ms
    }
}

/// The live side of one building.
#[derive(Debug)]
pub struct BuildingHub {
    /// The compiled map (`None` before the first push, or once deleted).
    pub map: watch::Sender<Option<Arc<LiveMap>>>,
    /// The default camera (`None`: wearables must send theirs).
    pub camera: RwLock<Option<Arc<CameraModel>>>,
    /// Every fix of the building and the zone and floor events they
    /// make, for the live feed.
    pub feed: broadcast::Sender<ServerMessage>,
    /// Where the users are: floors and zones, with hysteresis.
    pub occupancy: BuildingOccupancy,
    /// The current fix of each user.
    pub current: Mutex<HashMap<String, Arc<FixOut>>>,
    /// Set when the building is deleted: sessions close.
    pub deleted: watch::Sender<bool>,
    /// What the current-fix table may hold.
    pub users: UserLimits,
    /// Set once the current fixes and marker counts of the other replicas
    /// were merged in (at once without replicas).
    pub caught_up: watch::Sender<bool>,
    /// Which markers the feed's fixes used since the map version they
    /// name (the map warnings).
    pub seen: SeenCounts,
    /// Whether each marker is where the map says (moved, missing).
    pub health: BuildingHealth,
    /// The map warnings' close pairs of the latest version computed, for
    /// the version and distance they were computed for.
    pub close_pairs: tokio::sync::Mutex<Option<Arc<ClosePairsCache>>>,
    /// The floor coverage last computed, for the map version, camera,
    /// floor and viewing it was computed for.
    pub coverage: tokio::sync::Mutex<Option<crate::routes::coverage::CoverageCache>>,
    /// The building's webhooks: the events of the fixes made here go to
    /// them.
    pub webhooks: crate::webhooks::Webhooks,
    /// The MQTT broker the fixes made here and their events go to.
    pub mqtt: Option<Arc<Mqtt>>,
    /// The other replicas and this building's ID, if replicated.
    replicas: Option<(Bus, String)>,
}

impl BuildingHub {
    /// A hub with this map, default camera, user limits and zone
    /// hysteresis.
    pub fn new(
        map: Option<Arc<LiveMap>>,
        camera: Option<Arc<CameraModel>>,
        users: UserLimits,
        zones: Hysteresis,
    ) -> Self {
        BuildingHub {
            map: watch::channel(map).0,
            camera: RwLock::new(camera),
            feed: broadcast::channel(FEED_CAPACITY).0,
            occupancy: BuildingOccupancy::new(zones),
            current: Mutex::new(HashMap::new()),
            deleted: watch::channel(false).0,
            users,
            caught_up: watch::channel(true).0,
            seen: SeenCounts::new(now_ms()),
            health: BuildingHealth::new(HealthRules::default()),
            close_pairs: tokio::sync::Mutex::new(None),
            coverage: tokio::sync::Mutex::new(None),
            webhooks: crate::webhooks::Webhooks::default(),
            mqtt: None,
            replicas: None,
        }
    }

    /// The same hub joined to the other replicas through `bus`: its fixes
    /// are sent to them, and it is not caught up until their current
    /// fixes were merged.
    fn replicated(mut self, bus: Bus, building: &str) -> Self {
        self.replicas = Some((bus, building.to_string()));
        self.caught_up.send_replace(false);
        self
    }

    /// A fix made here: recorded as its user's current fix, sent to the
    /// feed and to the other replicas; the events it makes also go to the
    /// building's webhooks (only the replica that made a fix delivers its
    /// events, so that each is delivered once).
    pub fn publish(&self, fix: Arc<FixOut>) {
        if let Some((bus, building)) = &self.replicas {
            bus.send_fix(building, Arc::clone(&fix));
        }
        let mqtt = self.mqtt.as_ref().map(|m| (m, Arc::clone(&fix)));
        let events = self.take(fix);
        self.webhooks.offer(&events);
        if let Some((mqtt, fix)) = mqtt {
            mqtt.offer(&fix, &events);
        }
    }

    /// A fix made here or on another replica: recorded as its user's
    /// current fix, counted in [`BuildingHub::seen`] and sent to the feed
    /// with the zone and floor events it makes. A new user in a full table
    /// first makes room: expired fixes go, then the oldest sixteenth.
    pub fn receive(&self, fix: Arc<FixOut>) {
        let _ = self.take(fix);
    }

    /// [`BuildingHub::receive`], answering the events sent.
    fn take(&self, fix: Arc<FixOut>) -> Vec<ServerMessage> {
        self.record(&fix, false);
        self.seen.count(&fix);
        let map = self.map.borrow().clone();
        let events = self.occupancy.observe(&fix, map.as_ref().map(|l| &*l.map));
        let health = self.health.observe(&fix, map.as_ref().map(|l| &*l.map));
        // No subscriber is not an error.
        let _ = self.feed.send(ServerMessage::Fix(fix));
        for event in events.iter().chain(&health) {
            let _ = self.feed.send(event.clone());
        }
        events
    }

    /// A current fix another replica had before this one loaded the
    /// building: recorded unless a newer fix of its user is here already,
    /// and its user's zones learnt without events.
    pub fn merge(&self, fix: Arc<FixOut>) {
        if self.record(&fix, true) {
            let map = self.map.borrow().clone();
            self.occupancy.settle(&fix, map.as_ref().map(|l| &*l.map));
        }
    }

    /// Records `fix` as its user's current fix; whether it was.
    fn record(&self, fix: &Arc<FixOut>, only_if_newer: bool) -> bool {
        let (Some(user), Ok(mut cur)) = (&fix.user, self.current.lock()) else {
            return false;
        };
        match cur.get_mut(user) {
            Some(slot) => {
                if !only_if_newer || slot.answer_ms < fix.answer_ms {
                    *slot = Arc::clone(fix);
                    return true;
                }
                false
            }
            None => {
                if cur.len() >= self.users.max_users {
                    self.make_room(&mut cur);
                    // The users forgotten leave no zone state behind.
                    self.occupancy.retain(|u| cur.contains_key(u));
                }
                cur.insert(user.clone(), Arc::clone(fix));
                true
            }
        }
    }

    /// Waits (at most [`CATCH_UP_LIMIT`]) until the other replicas'
    /// current fixes and marker counts were merged in.
    pub async fn wait_caught_up(&self) {
        let mut rx = self.caught_up.subscribe();
        let _ = tokio::time::timeout(CATCH_UP_LIMIT, rx.wait_for(|done| *done)).await;
    }

    /// Swaps `live` into the sessions if it is newer than their map (a
    /// push here and the same push heard from another replica may arrive
    /// in either order).
    pub fn offer_map(&self, live: Arc<LiveMap>) {
        self.map.send_if_modified(|cur| {
            let newer = cur.as_ref().is_none_or(|c| c.version < live.version);
            if newer {
                *cur = Some(Arc::clone(&live));
            }
            newer
        });
    }

    /// The version of the live map, if any.
    pub fn map_version(&self) -> Option<u64> {
        self.map.borrow().as_ref().map(|m| m.version)
    }

    fn make_room(&self, cur: &mut HashMap<String, Arc<FixOut>>) {
        let now = now_ms();
        cur.retain(|_, f| !self.users.is_expired(f, now));
        if cur.len() < self.users.max_users {
            return;
        }
        let mut ages: Vec<u64> = cur.values().map(|f| f.answer_ms).collect();
        let cut = (self.users.max_users / 16).max(1).min(ages.len() - 1);
        let (_, &mut oldest_kept, _) = ages.select_nth_unstable(cut);
        cur.retain(|_, f| f.answer_ms >= oldest_kept);
        // Many fixes of one instant: drop by count.
        if cur.len() >= self.users.max_users {
            let extra: Vec<String> = cur
                .keys()
                .take(cur.len() + 1 - self.users.max_users)
                .cloned()
                .collect();
            for k in extra {
                cur.remove(&k);
            }
        }
    }

    /// The users' current fixes that have not expired, by user.
    pub fn current_fixes(&self) -> Result<Vec<Arc<FixOut>>, AppError> {
        let now = now_ms();
        let mut cur = self
            .current
            .lock()
            .map_err(|_| AppError::Internal("fix table lock poisoned".into()))?;
        cur.retain(|_, f| !self.users.is_expired(f, now));
        Ok(cur.values().cloned().collect())
    }

    /// One user's current fix, if it has not expired.
    pub fn current_fix(&self, user: &str) -> Result<Option<Arc<FixOut>>, AppError> {
        let now = now_ms();
        let cur = self
            .current
            .lock()
            .map_err(|_| AppError::Internal("fix table lock poisoned".into()))?;
        Ok(cur
            .get(user)
            .filter(|f| !self.users.is_expired(f, now))
            .cloned())
    }

    /// The default camera.
    pub fn default_camera(&self) -> Option<Arc<CameraModel>> {
        self.camera.read().ok().and_then(|c| c.clone())
    }
}

struct Inner {
    config: Config,
    store: Arc<dyn MapStore>,
    admin_hash: Option<String>,
    pool: Pool,
    shutdown: Shutdown,
    hubs: RwLock<HashMap<String, Arc<BuildingHub>>>,
    connections: ConnectionLimiter,
    requests: RequestLimiter,
    revocations: Revocations,
    bus: Option<Bus>,
    mqtt: Option<Arc<Mqtt>>,
}

/// The state every handler gets (cheap to clone).
#[derive(Clone)]
pub struct AppState {
    inner: Arc<Inner>,
}

impl AppState {
    /// The state of a single server with this configuration and store.
    pub fn new(config: Config, store: Arc<dyn MapStore>) -> Self {
        Self::with_bus(config, store, None)
    }

    /// The state of a replica joined to the others by `bus` (`None`: a
    /// single server). Start its replication with [`AppState::start_replication`].
    pub fn with_bus(config: Config, store: Arc<dyn MapStore>, bus: Option<Bus>) -> Self {
        let admin_hash = config
            .admin_token
            .as_deref()
            .filter(|t| !t.is_empty())
            .map(hash_token);
        let pool = Pool::new(config.pool_threads());
        let mqtt = config.mqtt().and_then(|settings| {
            Mqtt::start(settings)
                .map_err(|e| tracing::error!(error = %e, "mqtt disabled"))
                .ok()
        });
        AppState {
            inner: Arc::new(Inner {
                connections: ConnectionLimiter::new(config.max_connections_per_token),
                requests: RequestLimiter::new(config.max_requests_per_s),
                config,
                store,
                admin_hash,
                pool,
                shutdown: Shutdown::default(),
                hubs: RwLock::new(HashMap::new()),
                revocations: Revocations::default(),
                bus,
                mqtt,
            }),
        }
    }

    /// Starts following the other replicas (no-op for a single server).
    pub fn start_replication(&self) {
        if let Some(bus) = &self.inner.bus {
            crate::replica::start(self, bus);
        }
    }

    /// The replicas' NATS connection, if replicated.
    pub fn bus(&self) -> Option<&Bus> {
        self.inner.bus.as_ref()
    }

    /// Tells the other replicas of a change (no-op for a single server).
    pub fn announce(&self, control: &Control) {
        if let Some(bus) = &self.inner.bus {
            bus.control(control);
        }
    }

    /// The buildings loaded here with their live map versions.
    pub fn loaded_versions(&self) -> Vec<(String, Option<u64>)> {
        self.inner
            .hubs
            .read()
            .map(|h| {
                h.iter()
                    .map(|(b, hub)| (b.clone(), hub.map_version()))
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Reads a building's map from the store (`version`, or the latest) and
    /// swaps it into the live sessions if it is newer than theirs; nothing
    /// to do if the building is not loaded here.
    pub async fn reload_map(&self, building: &str, version: Option<u64>) -> Result<(), AppError> {
        let Some(hub) = self.cached_hub(building) else {
            return Ok(());
        };
        if let (Some(want), Some(have)) = (version, hub.map_version()) {
            if want <= have {
                return Ok(());
            }
        }
        let stored = match version {
            Some(v) => Some(self.store().map_version(building.to_string(), v).await?),
            None => self.store().latest_map(building.to_string()).await?,
        };
        if let Some(stored) = stored {
            hub.offer_map(live_map(building, stored)?);
        }
        Ok(())
    }

    /// Reads a building's default camera from the store into its hub.
    pub async fn reload_camera(&self, building: &str) -> Result<(), AppError> {
        let Some(hub) = self.cached_hub(building) else {
            return Ok(());
        };
        let b = self.store().building(building.to_string()).await?;
        let camera = parse_camera(building, b.camera_json.as_deref())?;
        if let Ok(mut c) = hub.camera.write() {
            *c = camera;
        }
        Ok(())
    }

    /// Reads a building's webhooks from the store into its hub (created or
    /// deleted here or on another replica); nothing to do if the building
    /// is not loaded here.
    pub async fn reload_webhooks(&self, building: &str) -> Result<(), AppError> {
        let Some(hub) = self.cached_hub(building) else {
            return Ok(());
        };
        let records = self.store().webhooks(building.to_string()).await?;
        hub.webhooks
            .replace(records, self.inner.config.webhook_queue);
        Ok(())
    }

    /// The open connections of each token.
    pub fn connections(&self) -> &ConnectionLimiter {
        &self.inner.connections
    }

    /// The HTTP request rate of each token.
    pub fn requests(&self) -> &RequestLimiter {
        &self.inner.requests
    }

    /// The tokens revoked while the server runs.
    pub fn revocations(&self) -> &Revocations {
        &self.inner.revocations
    }

    /// What each building's current-fix table may hold.
    pub fn user_limits(&self) -> UserLimits {
        UserLimits {
            max_users: self.inner.config.max_users_per_building,
            ttl_ms: self.inner.config.user_ttl_s.saturating_mul(1000),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.inner.config
    }

    /// The store.
    pub fn store(&self) -> &dyn MapStore {
        &*self.inner.store
    }

    /// SHA-256 of the admin token, if one is configured.
    pub fn admin_hash(&self) -> Option<&str> {
        self.inner.admin_hash.as_deref()
    }

    /// The compute pool.
    pub fn pool(&self) -> &Pool {
        &self.inner.pool
    }

    /// The shutdown switch.
    pub fn shutdown(&self) -> &Shutdown {
        &self.inner.shutdown
    }

    fn cached_hub(&self, building: &str) -> Option<Arc<BuildingHub>> {
        self.inner.hubs.read().ok()?.get(building).cloned()
    }

    /// The hub of a building, loaded from the store on first use (404 if the
    /// building does not exist).
    pub async fn hub(&self, building: &str) -> Result<Arc<BuildingHub>, AppError> {
        if let Some(h) = self.cached_hub(building) {
            return Ok(h);
        }
        let b = self.store().building(building.to_string()).await?;
        let map = match self.store().latest_map(building.to_string()).await? {
            Some(stored) => Some(live_map(building, stored)?),
            None => None,
        };
        let camera = parse_camera(building, b.camera_json.as_deref())?;
        let hooks = self.store().webhooks(building.to_string()).await?;
        let mut hub = BuildingHub::new(
            map,
            camera,
            self.user_limits(),
            self.inner.config.zone_hysteresis(),
        );
        // A hub that loses the race below is dropped, and its hooks stop.
        hub.webhooks.replace(hooks, self.inner.config.webhook_queue);
        hub.mqtt.clone_from(&self.inner.mqtt);
        if let Some(bus) = &self.inner.bus {
            hub = hub.replicated(bus.clone(), building);
        }
        let hub = Arc::new(hub);
        let kept = {
            let mut hubs = self
                .inner
                .hubs
                .write()
                .map_err(|_| AppError::Internal("hub lock poisoned".into()))?;
            Arc::clone(
                hubs.entry(building.to_string())
                    .or_insert_with(|| Arc::clone(&hub)),
            )
        };
        if let (Some(bus), true) = (&self.inner.bus, Arc::ptr_eq(&kept, &hub)) {
            tokio::spawn(crate::replica::follow(
                bus.clone(),
                building.to_string(),
                Arc::downgrade(&kept),
            ));
        }
        Ok(kept)
    }

    /// Forgets a deleted building's hub; its sessions and feeds close.
    pub fn drop_hub(&self, building: &str) {
        let hub = self
            .inner
            .hubs
            .write()
            .ok()
            .and_then(|mut h| h.remove(building));
        if let Some(hub) = hub {
            hub.deleted.send_replace(true);
            hub.webhooks.clear();
        }
    }
}
