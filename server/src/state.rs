//! The shared state of the server: configuration, store, pool, shutdown,
//! and one [`BuildingHub`] per building in use (its live map, its users'
//! current fixes, its fan-out of fixes to feed subscribers).

use std::collections::HashMap;
use std::sync::{Arc, Mutex, RwLock};

use retroloc_core::CameraModel;
use retroloc_proto::camera::parse_any_camera;
use retroloc_proto::parse_map;
use tokio::sync::{broadcast, watch};

use crate::auth::hash_token;
use crate::config::Config;
use crate::engine::LiveMap;
use crate::error::AppError;
use crate::limits::{ConnectionLimiter, RequestLimiter, Revocations};
use crate::pool::Pool;
use crate::shutdown::Shutdown;
use crate::store::{MapStore, now_ms};
use retroloc_proto::wire::FixOut;

/// Fixes a feed subscriber may lag behind before it skips ahead.
pub const FEED_CAPACITY: usize = 256;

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
    /// Every fix of the building, for the live feed.
    pub feed: broadcast::Sender<Arc<FixOut>>,
    /// The current fix of each user.
    pub current: Mutex<HashMap<String, Arc<FixOut>>>,
    /// Set when the building is deleted: sessions close.
    pub deleted: watch::Sender<bool>,
    /// What the current-fix table may hold.
    pub users: UserLimits,
}

impl BuildingHub {
    /// A hub with this map, default camera and user limits.
    pub fn new(
        map: Option<Arc<LiveMap>>,
        camera: Option<Arc<CameraModel>>,
        users: UserLimits,
    ) -> Self {
        BuildingHub {
            map: watch::channel(map).0,
            camera: RwLock::new(camera),
            feed: broadcast::channel(FEED_CAPACITY).0,
            current: Mutex::new(HashMap::new()),
            deleted: watch::channel(false).0,
            users,
        }
    }

    /// Records a user's fix as current and sends it to the feed. A new
    /// user in a full table first makes room: expired fixes go, then the
    /// oldest sixteenth.
    pub fn publish(&self, fix: Arc<FixOut>) {
        if let (Some(user), Ok(mut cur)) = (&fix.user, self.current.lock()) {
            match cur.get_mut(user) {
                Some(slot) => *slot = Arc::clone(&fix),
                None => {
                    if cur.len() >= self.users.max_users {
                        self.make_room(&mut cur);
                    }
                    cur.insert(user.clone(), Arc::clone(&fix));
                }
            }
        }
        // No subscriber is not an error.
        let _ = self.feed.send(fix);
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
}

/// The state every handler gets (cheap to clone).
#[derive(Clone)]
pub struct AppState {
    inner: Arc<Inner>,
}

impl AppState {
    /// The state of a server with this configuration and store.
    pub fn new(config: Config, store: Arc<dyn MapStore>) -> Self {
        let admin_hash = config
            .admin_token
            .as_deref()
            .filter(|t| !t.is_empty())
            .map(hash_token);
        let pool = Pool::new(config.pool_threads());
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
            }),
        }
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
            Some(stored) => {
                let map = parse_map(&stored.body).map_err(|e| {
                    AppError::Internal(format!("stored map of {building} no longer parses: {e}"))
                })?;
                Some(Arc::new(LiveMap {
                    building: building.to_string(),
                    version: stored.info.version,
                    map: Arc::new(map),
                }))
            }
            None => None,
        };
        let camera = match &b.camera_json {
            Some(text) => Some(Arc::new(parse_any_camera(text).map_err(|e| {
                AppError::Internal(format!("stored camera of {building} no longer parses: {e}"))
            })?)),
            None => None,
        };
        let hub = Arc::new(BuildingHub::new(map, camera, self.user_limits()));
        let mut hubs = self
            .inner
            .hubs
            .write()
            .map_err(|_| AppError::Internal("hub lock poisoned".into()))?;
        Ok(Arc::clone(hubs.entry(building.to_string()).or_insert(hub)))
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
        }
    }
}
