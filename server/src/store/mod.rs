//! Storage of buildings, map versions, tokens, floor plans, webhooks and
//! session recordings behind the
//! [`MapStore`] trait, so that the handlers never see the backend.
//!
//! Two backends: [`SqliteStore`], the embedded default (one file in the
//! data directory, its blocking calls on tokio's blocking threads), and
//! [`PostgresStore`], shared by several replicas (an async driver and a
//! connection pool, versioned migrations applied at start). The methods
//! return boxed futures so that the handlers hold a `dyn MapStore`.

mod postgres;
mod sqlite;

pub use postgres::PostgresStore;
pub use sqlite::SqliteStore;

use futures_util::future::BoxFuture;

/// A failure of the store.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StoreError {
    /// The named resource does not exist.
    #[error("{0}")]
    NotFound(String),
    /// The resource exists already.
    #[error("{0}")]
    Conflict(String),
    /// The backend failed (I/O, corruption): not the client's fault.
    #[error("{0}")]
    Backend(String),
    /// The backend cannot be reached now (the database server is down or
    /// every connection is busy): retry later.
    #[error("{0}")]
    Unavailable(String),
}

/// What the store answers.
pub type StoreResult<T> = Result<T, StoreError>;

/// A building as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct Building {
    /// Identifier, `[a-z0-9][a-z0-9_-]{0,63}`.
    pub id: String,
    /// Human name.
    pub name: String,
    /// Creation time, milliseconds since the epoch.
    pub created_ms: u64,
    /// The latest map version, if a map was pushed.
    pub map_version: Option<u64>,
    /// The building's default camera (camera.json text), used when a
    /// wearable names none.
    pub camera_json: Option<String>,
}

/// A stored map: its version and its `map.json` text as pushed.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredMap {
    /// Version information.
    pub info: MapVersion,
    /// The map file's text.
    pub body: String,
}

pub use retroloc_proto::wire::{
    EventKind, MapVersion, PlanInfo, PlanMediaType, RecordingInfo, Role,
};

/// A floor's plan as stored: its description and its image.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredPlan {
    /// Everything but the image (`size_bytes` is the image's length).
    pub info: PlanInfo,
    /// The image, as uploaded.
    pub body: Vec<u8>,
}

/// A building-scoped token as stored: never the secret, only its hash.
#[derive(Debug, Clone, PartialEq)]
pub struct TokenRecord {
    /// Public identifier of the token (for listing and revoking).
    pub id: String,
    /// SHA-256 of the secret, hex.
    pub hash: String,
    /// The building it is valid for.
    pub building: String,
    /// What it may do.
    pub role: Role,
    /// Free label (`"wearable 12"`).
    pub label: String,
    /// Creation time, milliseconds since the epoch.
    pub created_ms: u64,
}

/// A webhook as stored, with its secret (the server signs deliveries with
/// it, so it is kept, not hashed).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WebhookRecord {
    /// Public identifier (`whk_…`).
    pub id: String,
    /// The building whose events it gets.
    pub building: String,
    /// Where deliveries go (checked by the caller).
    pub url: String,
    /// The kinds of events delivered.
    pub events: Vec<EventKind>,
    /// The signing key (`whs_…`).
    pub secret: String,
    /// Creation time, milliseconds since the epoch.
    pub created_ms: u64,
}

/// The stored form of a webhook's event kinds: their names, comma-separated.
pub(crate) fn events_text(events: &[EventKind]) -> String {
    events
        .iter()
        .map(|k| k.as_str())
        .collect::<Vec<_>>()
        .join(",")
}

/// The event kinds of their stored form (unknown names are skipped).
pub(crate) fn events_of(text: &str) -> Vec<EventKind> {
    text.split(',').filter_map(EventKind::parse).collect()
}

/// The error of a webhook the building does not have.
pub(crate) fn no_webhook(building: &str, id: &str) -> StoreError {
    StoreError::NotFound(format!("building \"{building}\" has no webhook \"{id}\""))
}

impl From<WebhookRecord> for retroloc_proto::wire::WebhookInfo {
    fn from(w: WebhookRecord) -> Self {
        retroloc_proto::wire::WebhookInfo {
            id: w.id,
            building: w.building,
            url: w.url,
            events: w.events,
            created_ms: w.created_ms,
        }
    }
}

impl From<Building> for retroloc_proto::wire::Building {
    fn from(b: Building) -> Self {
        retroloc_proto::wire::Building {
            id: b.id,
            name: b.name,
            created_ms: b.created_ms,
            map_version: b.map_version,
        }
    }
}

impl From<TokenRecord> for retroloc_proto::wire::TokenInfo {
    fn from(t: TokenRecord) -> Self {
        retroloc_proto::wire::TokenInfo {
            id: t.id,
            building: t.building,
            role: t.role,
            label: t.label,
            created_ms: t.created_ms,
        }
    }
}

/// The storage of the server.
pub trait MapStore: Send + Sync + 'static {
    /// Checks the store answers (readiness).
    fn ping(&self) -> BoxFuture<'_, StoreResult<()>>;
    /// Creates a building; `Conflict` if the ID exists.
    fn create_building(&self, id: String, name: String) -> BoxFuture<'_, StoreResult<Building>>;
    /// Every building, by ID.
    fn list_buildings(&self) -> BoxFuture<'_, StoreResult<Vec<Building>>>;
    /// One building.
    fn building(&self, id: String) -> BoxFuture<'_, StoreResult<Building>>;
    /// Deletes a building with its maps, tokens, plans and webhooks.
    fn delete_building(&self, id: String) -> BoxFuture<'_, StoreResult<()>>;
    /// Sets (or clears) the building's default camera.
    fn set_camera(&self, id: String, camera_json: Option<String>)
    -> BoxFuture<'_, StoreResult<()>>;
    /// Stores a new map version atomically and durably; returns it. The
    /// caller has validated the map.
    fn push_map(&self, building: String, body: String) -> BoxFuture<'_, StoreResult<MapVersion>>;
    /// The latest map, `None` if none was pushed.
    fn latest_map(&self, building: String) -> BoxFuture<'_, StoreResult<Option<StoredMap>>>;
    /// One map version.
    fn map_version(&self, building: String, version: u64) -> BoxFuture<'_, StoreResult<StoredMap>>;
    /// Every map version of a building, oldest first.
    fn map_versions(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<MapVersion>>>;
    /// Stores a token.
    fn create_token(&self, token: TokenRecord) -> BoxFuture<'_, StoreResult<()>>;
    /// The token of this hash, if any.
    fn token_by_hash(&self, hash: String) -> BoxFuture<'_, StoreResult<Option<TokenRecord>>>;
    /// The tokens of a building.
    fn tokens(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<TokenRecord>>>;
    /// Revokes a token of a building.
    fn delete_token(&self, building: String, id: String) -> BoxFuture<'_, StoreResult<()>>;
    /// Which of these token IDs still exist (a replica that missed a
    /// revocation while cut off from the others checks its connections'
    /// tokens with it).
    fn existing_tokens(&self, ids: Vec<String>) -> BoxFuture<'_, StoreResult<Vec<String>>>;
    /// Stores the plan of `plan.info.floor`, replacing the floor's earlier
    /// plan if any (then answers `true`). The caller has checked the image
    /// and the floor.
    fn put_plan(&self, plan: StoredPlan) -> BoxFuture<'_, StoreResult<bool>>;
    /// The plans of a building, without their images, by floor ID.
    fn plans(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<PlanInfo>>>;
    /// One floor's plan with its image.
    fn plan(&self, building: String, floor: String) -> BoxFuture<'_, StoreResult<StoredPlan>>;
    /// Deletes one floor's plan.
    fn delete_plan(&self, building: String, floor: String) -> BoxFuture<'_, StoreResult<()>>;
    /// Stores a webhook; `NotFound` without its building, `Conflict` if
    /// the ID exists.
    fn create_webhook(&self, hook: WebhookRecord) -> BoxFuture<'_, StoreResult<()>>;
    /// The webhooks of a building, oldest first, with their secrets.
    fn webhooks(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<WebhookRecord>>>;
    /// Deletes a webhook of a building.
    fn delete_webhook(&self, building: String, id: String) -> BoxFuture<'_, StoreResult<()>>;
    /// Starts a recording (`info`'s counters 0); `NotFound` without its
    /// building, `Conflict` if the ID exists.
    fn create_recording(&self, info: RecordingInfo) -> BoxFuture<'_, StoreResult<()>>;
    /// Adds lines to a recording, after those added before, and its
    /// counters and flags with them, in one transaction.
    fn append_recording(
        &self,
        building: String,
        id: String,
        add: RecordingAppend,
    ) -> BoxFuture<'_, StoreResult<()>>;
    /// The recordings of a building, oldest first, without their lines.
    fn recordings(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<RecordingInfo>>>;
    /// One recording with its lines, in the order they were added.
    fn recording(
        &self,
        building: String,
        id: String,
    ) -> BoxFuture<'_, StoreResult<(RecordingInfo, String)>>;
    /// Deletes a recording with its lines.
    fn delete_recording(&self, building: String, id: String) -> BoxFuture<'_, StoreResult<()>>;
}

/// Lines added to a recording, and what they change in it.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RecordingAppend {
    /// FORMATS.md §8 lines, each ending in a newline (may be empty: the
    /// flags alone change).
    pub lines: String,
    /// Observations the lines hold.
    pub observations: u64,
    /// When they were stored, ms since the epoch.
    pub updated_ms: u64,
    /// The session has ended.
    pub ended: bool,
    /// Lines were left out before these.
    pub truncated: bool,
}

/// The error of a recording the building does not have.
pub(crate) fn no_recording(building: &str, id: &str) -> StoreError {
    StoreError::NotFound(format!("building \"{building}\" has no recording \"{id}\""))
}

/// The error of a floor without a plan.
pub(crate) fn no_plan(building: &str, floor: &str) -> StoreError {
    StoreError::NotFound(format!(
        "building \"{building}\" has no plan for floor \"{floor}\""
    ))
}

/// An identifier: `prefix` and 12 random hex digits (the clock's when the
/// system has no randomness to give).
pub fn random_id(prefix: &str) -> String {
    let mut id = [0u8; 6];
    match getrandom::fill(&mut id) {
        Ok(()) => format!("{prefix}{}", hex::encode(id)),
        Err(_) => format!("{prefix}{:012x}", now_ms()),
    }
}

/// Milliseconds since the epoch, now.
pub fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}
