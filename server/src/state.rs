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
use crate::pool::Pool;
use crate::shutdown::Shutdown;
use crate::store::MapStore;
use crate::wire::FixOut;

/// Fixes a feed subscriber may lag behind before it skips ahead.
pub const FEED_CAPACITY: usize = 256;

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
}

impl BuildingHub {
    fn new(map: Option<Arc<LiveMap>>, camera: Option<Arc<CameraModel>>) -> Self {
        BuildingHub {
            map: watch::channel(map).0,
            camera: RwLock::new(camera),
            feed: broadcast::channel(FEED_CAPACITY).0,
            current: Mutex::new(HashMap::new()),
            deleted: watch::channel(false).0,
        }
    }

    /// Records a user's fix as current and sends it to the feed.
    pub fn publish(&self, fix: Arc<FixOut>) {
        if let (Some(user), Ok(mut cur)) = (&fix.user, self.current.lock()) {
            match cur.get_mut(user) {
                Some(slot) => *slot = Arc::clone(&fix),
                None => {
                    cur.insert(user.clone(), Arc::clone(&fix));
                }
            }
        }
        // No subscriber is not an error.
        let _ = self.feed.send(fix);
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
                config,
                store,
                admin_hash,
                pool,
                shutdown: Shutdown::default(),
                hubs: RwLock::new(HashMap::new()),
            }),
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
        let hub = Arc::new(BuildingHub::new(map, camera));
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
