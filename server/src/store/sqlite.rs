//! The default store: one embedded SQLite file in the data directory, WAL
//! journal with `synchronous = FULL` so that an acknowledged push survives a
//! kill -9; every call runs on tokio's blocking threads.

use std::path::Path;
use std::sync::{Arc, Mutex};

use futures_util::future::BoxFuture;
use rusqlite::{Connection, OptionalExtension, TransactionBehavior, params};

use super::{
    Building, MapStore, MapVersion, PlanInfo, PlanMediaType, RecordingAppend, RecordingInfo, Role,
    StoreError, StoreResult, StoredMap, StoredPlan, TokenRecord, WebhookRecord, events_of,
    events_text, no_plan, no_recording, no_webhook, now_ms,
};

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS buildings (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    camera TEXT,
    created_ms INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS maps (
    building TEXT NOT NULL REFERENCES buildings(id) ON DELETE CASCADE,
    version INTEGER NOT NULL,
    created_ms INTEGER NOT NULL,
    body TEXT NOT NULL,
    PRIMARY KEY (building, version)
);
CREATE TABLE IF NOT EXISTS tokens (
    id TEXT PRIMARY KEY,
    hash TEXT NOT NULL UNIQUE,
    building TEXT NOT NULL REFERENCES buildings(id) ON DELETE CASCADE,
    role TEXT NOT NULL,
    label TEXT NOT NULL,
    created_ms INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS plans (
    building TEXT NOT NULL REFERENCES buildings(id) ON DELETE CASCADE,
    floor TEXT NOT NULL,
    media_type TEXT NOT NULL,
    width_px REAL NOT NULL,
    height_px REAL NOT NULL,
    m_per_px REAL NOT NULL,
    x_m REAL NOT NULL,
    y_m REAL NOT NULL,
    rotation_deg REAL NOT NULL,
    sha256 TEXT NOT NULL,
    created_ms INTEGER NOT NULL,
    body BLOB NOT NULL,
    PRIMARY KEY (building, floor)
);
CREATE TABLE IF NOT EXISTS webhooks (
    id TEXT PRIMARY KEY,
    building TEXT NOT NULL REFERENCES buildings(id) ON DELETE CASCADE,
    url TEXT NOT NULL,
    events TEXT NOT NULL,
    secret TEXT NOT NULL,
    created_ms INTEGER NOT NULL
);
CREATE INDEX IF NOT EXISTS webhooks_building ON webhooks (building);
CREATE TABLE IF NOT EXISTS recordings (
    id TEXT PRIMARY KEY,
    building TEXT NOT NULL REFERENCES buildings(id) ON DELETE CASCADE,
    user_id TEXT NOT NULL,
    session TEXT NOT NULL,
    started_ms INTEGER NOT NULL,
    updated_ms INTEGER NOT NULL,
    ended INTEGER NOT NULL DEFAULT 0,
    truncated INTEGER NOT NULL DEFAULT 0,
    observations INTEGER NOT NULL DEFAULT 0,
    bytes INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS recordings_building ON recordings (building);
CREATE TABLE IF NOT EXISTS recording_chunks (
    recording TEXT NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    seq INTEGER NOT NULL,
    lines TEXT NOT NULL,
    PRIMARY KEY (recording, seq)
);
";

/// The columns of a recording, in [`row_recording`]'s order.
const RECORDING_COLUMNS: &str =
    "id, building, user_id, session, started_ms, updated_ms, ended, truncated, observations, bytes";

/// The columns of a plan before its size and image.
const PLAN_COLUMNS: &str = "building, floor, media_type, width_px, height_px, m_per_px, x_m, y_m, \
     rotation_deg, sha256, created_ms";

/// The SQLite store.
#[derive(Clone)]
pub struct SqliteStore {
    conn: Arc<Mutex<Connection>>,
}

fn backend(e: impl std::fmt::Display) -> StoreError {
    StoreError::Backend(e.to_string())
}

fn no_building(id: &str) -> StoreError {
    StoreError::NotFound(format!("no building \"{id}\""))
}

impl SqliteStore {
    /// Opens (or creates) `retroloc.sqlite3` in `dir`, creating the
    /// directory if needed.
    pub fn open(dir: &Path) -> StoreResult<Self> {
        std::fs::create_dir_all(dir)
            .map_err(|e| StoreError::Backend(format!("cannot create {}: {e}", dir.display())))?;
        let path = dir.join("retroloc.sqlite3");
        let conn = Connection::open(&path)
            .map_err(|e| StoreError::Backend(format!("cannot open {}: {e}", path.display())))?;
        Self::init(conn)
    }

    /// A store in memory (tests).
    pub fn in_memory() -> StoreResult<Self> {
        Self::init(Connection::open_in_memory().map_err(backend)?)
    }

    fn init(conn: Connection) -> StoreResult<Self> {
        conn.pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get::<_, String>(0))
            .map_err(backend)?;
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(backend)?;
        conn.pragma_update(None, "foreign_keys", "ON")
            .map_err(backend)?;
        conn.busy_timeout(std::time::Duration::from_secs(5))
            .map_err(backend)?;
        conn.execute_batch(SCHEMA).map_err(backend)?;
        Ok(SqliteStore {
            conn: Arc::new(Mutex::new(conn)),
        })
    }

    /// Runs `f` with the connection on a blocking thread.
    fn run<T, F>(&self, f: F) -> BoxFuture<'_, StoreResult<T>>
    where
        T: Send + 'static,
        F: FnOnce(&mut Connection) -> StoreResult<T> + Send + 'static,
    {
        let conn = Arc::clone(&self.conn);
        Box::pin(async move {
            tokio::task::spawn_blocking(move || {
                let mut guard = conn.lock().map_err(|_| backend("store lock poisoned"))?;
                f(&mut guard)
            })
            .await
            .map_err(backend)?
        })
    }
}

fn building_row(conn: &Connection, id: &str) -> StoreResult<Building> {
    conn.query_row(
        "SELECT b.id, b.name, b.created_ms, b.camera, (SELECT MAX(version) FROM maps m WHERE m.building = b.id)
         FROM buildings b WHERE b.id = ?1",
        params![id],
        row_building,
    )
    .optional()
    .map_err(backend)?
    .ok_or_else(|| no_building(id))
}

fn row_building(r: &rusqlite::Row<'_>) -> rusqlite::Result<Building> {
    Ok(Building {
        id: r.get(0)?,
        name: r.get(1)?,
        created_ms: r.get::<_, i64>(2)? as u64,
        camera_json: r.get(3)?,
        map_version: r.get::<_, Option<i64>>(4)?.map(|v| v as u64),
    })
}

fn row_recording(r: &rusqlite::Row<'_>) -> rusqlite::Result<RecordingInfo> {
    Ok(RecordingInfo {
        id: r.get(0)?,
        building: r.get(1)?,
        user: r.get(2)?,
        session: r.get(3)?,
        started_ms: r.get::<_, i64>(4)? as u64,
        updated_ms: r.get::<_, i64>(5)? as u64,
        ended: r.get(6)?,
        truncated: r.get(7)?,
        observations: r.get::<_, i64>(8)? as u64,
        bytes: r.get::<_, i64>(9)? as u64,
    })
}

fn recording_row(c: &Connection, building: &str, id: &str) -> StoreResult<RecordingInfo> {
    c.query_row(
        &format!("SELECT {RECORDING_COLUMNS} FROM recordings WHERE building = ?1 AND id = ?2"),
        params![building, id],
        row_recording,
    )
    .optional()
    .map_err(backend)?
    .ok_or_else(|| no_recording(building, id))
}

fn row_token(r: &rusqlite::Row<'_>) -> rusqlite::Result<TokenRecord> {
    let role: String = r.get(3)?;
    Ok(TokenRecord {
        id: r.get(0)?,
        hash: r.get(1)?,
        building: r.get(2)?,
        role: Role::parse(&role).unwrap_or(Role::Read),
        label: r.get(4)?,
        created_ms: r.get::<_, i64>(5)? as u64,
    })
}

fn row_webhook(r: &rusqlite::Row<'_>) -> rusqlite::Result<WebhookRecord> {
    let events: String = r.get(3)?;
    Ok(WebhookRecord {
        id: r.get(0)?,
        building: r.get(1)?,
        url: r.get(2)?,
        events: events_of(&events),
        secret: r.get(4)?,
        created_ms: r.get::<_, i64>(5)? as u64,
    })
}

/// A plan's row: [`PLAN_COLUMNS`], then its size.
fn row_plan(r: &rusqlite::Row<'_>) -> rusqlite::Result<PlanInfo> {
    let media_type: String = r.get(2)?;
    Ok(PlanInfo {
        building: r.get(0)?,
        floor: r.get(1)?,
        media_type: PlanMediaType::parse(&media_type).unwrap_or(PlanMediaType::Png),
        width_px: r.get(3)?,
        height_px: r.get(4)?,
        m_per_px: r.get(5)?,
        x_m: r.get(6)?,
        y_m: r.get(7)?,
        rotation_deg: r.get(8)?,
        sha256: r.get(9)?,
        created_ms: r.get::<_, i64>(10)? as u64,
        size_bytes: r.get::<_, i64>(11)? as u64,
    })
}

fn row_map(r: &rusqlite::Row<'_>) -> rusqlite::Result<StoredMap> {
    let body: String = r.get(3)?;
    Ok(StoredMap {
        info: MapVersion {
            building: r.get(0)?,
            version: r.get::<_, i64>(1)? as u64,
            created_ms: r.get::<_, i64>(2)? as u64,
            size_bytes: body.len() as u64,
        },
        body,
    })
}

impl MapStore for SqliteStore {
    fn ping(&self) -> BoxFuture<'_, StoreResult<()>> {
        self.run(|c| c.query_row("SELECT 1", [], |_| Ok(())).map_err(backend))
    }

    fn create_building(&self, id: String, name: String) -> BoxFuture<'_, StoreResult<Building>> {
        self.run(move |c| {
            let created = now_ms();
            let n = c
                .execute(
                    "INSERT INTO buildings (id, name, created_ms) VALUES (?1, ?2, ?3) ON CONFLICT(id) DO NOTHING",
                    params![id, name, created as i64],
                )
                .map_err(backend)?;
            if n == 0 {
                return Err(StoreError::Conflict(format!("building \"{id}\" exists already")));
            }
            building_row(c, &id)
        })
    }

    fn list_buildings(&self) -> BoxFuture<'_, StoreResult<Vec<Building>>> {
        self.run(|c| {
            let mut st = c
                .prepare(
                    "SELECT b.id, b.name, b.created_ms, b.camera, (SELECT MAX(version) FROM maps m WHERE m.building = b.id)
                     FROM buildings b ORDER BY b.id",
                )
                .map_err(backend)?;
            let rows = st.query_map([], row_building).map_err(backend)?;
            rows.collect::<Result<Vec<_>, _>>().map_err(backend)
        })
    }

    fn building(&self, id: String) -> BoxFuture<'_, StoreResult<Building>> {
        self.run(move |c| building_row(c, &id))
    }

    fn delete_building(&self, id: String) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            let n = c
                .execute("DELETE FROM buildings WHERE id = ?1", params![id])
                .map_err(backend)?;
            if n == 0 {
                Err(no_building(&id))
            } else {
                Ok(())
            }
        })
    }

    fn set_camera(
        &self,
        id: String,
        camera_json: Option<String>,
    ) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            let n = c
                .execute(
                    "UPDATE buildings SET camera = ?2 WHERE id = ?1",
                    params![id, camera_json],
                )
                .map_err(backend)?;
            if n == 0 {
                Err(no_building(&id))
            } else {
                Ok(())
            }
        })
    }

    fn push_map(&self, building: String, body: String) -> BoxFuture<'_, StoreResult<MapVersion>> {
        self.run(move |c| {
            let tx = c
                .transaction_with_behavior(TransactionBehavior::Immediate)
                .map_err(backend)?;
            let exists: Option<i64> = tx
                .query_row(
                    "SELECT 1 FROM buildings WHERE id = ?1",
                    params![building],
                    |r| r.get(0),
                )
                .optional()
                .map_err(backend)?;
            if exists.is_none() {
                return Err(no_building(&building));
            }
            let last: Option<i64> = tx
                .query_row(
                    "SELECT MAX(version) FROM maps WHERE building = ?1",
                    params![building],
                    |r| r.get(0),
                )
                .map_err(backend)?;
            let version = last.unwrap_or(0) + 1;
            let created = now_ms();
            tx.execute(
                "INSERT INTO maps (building, version, created_ms, body) VALUES (?1, ?2, ?3, ?4)",
                params![building, version, created as i64, body],
            )
            .map_err(backend)?;
            tx.commit().map_err(backend)?;
            Ok(MapVersion {
                building,
                version: version as u64,
                created_ms: created,
                size_bytes: body.len() as u64,
            })
        })
    }

    fn latest_map(&self, building: String) -> BoxFuture<'_, StoreResult<Option<StoredMap>>> {
        self.run(move |c| {
            building_row(c, &building)?;
            c.query_row(
                "SELECT building, version, created_ms, body FROM maps WHERE building = ?1 ORDER BY version DESC LIMIT 1",
                params![building],
                row_map,
            )
            .optional()
            .map_err(backend)
        })
    }

    fn map_version(&self, building: String, version: u64) -> BoxFuture<'_, StoreResult<StoredMap>> {
        self.run(move |c| {
            building_row(c, &building)?;
            c.query_row(
                "SELECT building, version, created_ms, body FROM maps WHERE building = ?1 AND version = ?2",
                params![building, version as i64],
                row_map,
            )
            .optional()
            .map_err(backend)?
            .ok_or_else(|| StoreError::NotFound(format!("building \"{building}\" has no map version {version}")))
        })
    }

    fn map_versions(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<MapVersion>>> {
        self.run(move |c| {
            building_row(c, &building)?;
            let mut st = c
                .prepare(
                    "SELECT building, version, created_ms, length(CAST(body AS BLOB)) FROM maps WHERE building = ?1 ORDER BY version",
                )
                .map_err(backend)?;
            let rows = st
                .query_map(params![building], |r| {
                    Ok(MapVersion {
                        building: r.get(0)?,
                        version: r.get::<_, i64>(1)? as u64,
                        created_ms: r.get::<_, i64>(2)? as u64,
                        size_bytes: r.get::<_, i64>(3)? as u64,
                    })
                })
                .map_err(backend)?;
            rows.collect::<Result<Vec<_>, _>>().map_err(backend)
        })
    }

    fn create_token(&self, t: TokenRecord) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            building_row(c, &t.building)?;
            c.execute(
                "INSERT INTO tokens (id, hash, building, role, label, created_ms) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![t.id, t.hash, t.building, t.role.as_str(), t.label, t.created_ms as i64],
            )
            .map_err(|e| match e.sqlite_error_code() {
                Some(rusqlite::ErrorCode::ConstraintViolation) => {
                    StoreError::Conflict(format!("token \"{}\" exists already", t.id))
                }
                _ => backend(e),
            })?;
            Ok(())
        })
    }

    fn token_by_hash(&self, hash: String) -> BoxFuture<'_, StoreResult<Option<TokenRecord>>> {
        self.run(move |c| {
            c.query_row(
                "SELECT id, hash, building, role, label, created_ms FROM tokens WHERE hash = ?1",
                params![hash],
                row_token,
            )
            .optional()
            .map_err(backend)
        })
    }

    fn tokens(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<TokenRecord>>> {
        self.run(move |c| {
            building_row(c, &building)?;
            let mut st = c
                .prepare("SELECT id, hash, building, role, label, created_ms FROM tokens WHERE building = ?1 ORDER BY created_ms, id")
                .map_err(backend)?;
            let rows = st.query_map(params![building], row_token).map_err(backend)?;
            rows.collect::<Result<Vec<_>, _>>().map_err(backend)
        })
    }

    fn delete_token(&self, building: String, id: String) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            let n = c
                .execute(
                    "DELETE FROM tokens WHERE building = ?1 AND id = ?2",
                    params![building, id],
                )
                .map_err(backend)?;
            if n == 0 {
                Err(StoreError::NotFound(format!(
                    "building \"{building}\" has no token \"{id}\""
                )))
            } else {
                Ok(())
            }
        })
    }

    fn existing_tokens(&self, ids: Vec<String>) -> BoxFuture<'_, StoreResult<Vec<String>>> {
        self.run(move |c| {
            let mut st = c
                .prepare("SELECT 1 FROM tokens WHERE id = ?1")
                .map_err(backend)?;
            let mut found = Vec::new();
            for id in ids {
                if st.exists(params![id]).map_err(backend)? {
                    found.push(id);
                }
            }
            Ok(found)
        })
    }

    fn put_plan(&self, plan: StoredPlan) -> BoxFuture<'_, StoreResult<bool>> {
        self.run(move |c| {
            let tx = c
                .transaction_with_behavior(TransactionBehavior::Immediate)
                .map_err(backend)?;
            let p = &plan.info;
            building_row(&tx, &p.building)?;
            let replaced = tx
                .query_row(
                    "SELECT 1 FROM plans WHERE building = ?1 AND floor = ?2",
                    params![p.building, p.floor],
                    |_| Ok(()),
                )
                .optional()
                .map_err(backend)?
                .is_some();
            tx.execute(
                &format!(
                    "INSERT OR REPLACE INTO plans ({PLAN_COLUMNS}, body) \
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)"
                ),
                params![
                    p.building,
                    p.floor,
                    p.media_type.as_str(),
                    p.width_px,
                    p.height_px,
                    p.m_per_px,
                    p.x_m,
                    p.y_m,
                    p.rotation_deg,
                    p.sha256,
                    p.created_ms as i64,
                    plan.body,
                ],
            )
            .map_err(backend)?;
            tx.commit().map_err(backend)?;
            Ok(replaced)
        })
    }

    fn plans(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<PlanInfo>>> {
        self.run(move |c| {
            building_row(c, &building)?;
            let mut st = c
                .prepare(&format!(
                    "SELECT {PLAN_COLUMNS}, length(body) FROM plans WHERE building = ?1 ORDER BY floor"
                ))
                .map_err(backend)?;
            let rows = st.query_map(params![building], row_plan).map_err(backend)?;
            rows.collect::<Result<Vec<_>, _>>().map_err(backend)
        })
    }

    fn plan(&self, building: String, floor: String) -> BoxFuture<'_, StoreResult<StoredPlan>> {
        self.run(move |c| {
            building_row(c, &building)?;
            c.query_row(
                &format!(
                    "SELECT {PLAN_COLUMNS}, length(body), body FROM plans \
                     WHERE building = ?1 AND floor = ?2"
                ),
                params![building, floor],
                |r| {
                    Ok(StoredPlan {
                        info: row_plan(r)?,
                        body: r.get(12)?,
                    })
                },
            )
            .optional()
            .map_err(backend)?
            .ok_or_else(|| no_plan(&building, &floor))
        })
    }

    fn delete_plan(&self, building: String, floor: String) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            building_row(c, &building)?;
            let n = c
                .execute(
                    "DELETE FROM plans WHERE building = ?1 AND floor = ?2",
                    params![building, floor],
                )
                .map_err(backend)?;
            if n == 0 {
                Err(no_plan(&building, &floor))
            } else {
                Ok(())
            }
        })
    }

    fn create_webhook(&self, w: WebhookRecord) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            building_row(c, &w.building)?;
            c.execute(
                "INSERT INTO webhooks (id, building, url, events, secret, created_ms) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![
                    w.id,
                    w.building,
                    w.url,
                    events_text(&w.events),
                    w.secret,
                    w.created_ms as i64
                ],
            )
            .map_err(|e| match e.sqlite_error_code() {
                Some(rusqlite::ErrorCode::ConstraintViolation) => {
                    StoreError::Conflict(format!("webhook \"{}\" exists already", w.id))
                }
                _ => backend(e),
            })?;
            Ok(())
        })
    }

    fn webhooks(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<WebhookRecord>>> {
        self.run(move |c| {
            building_row(c, &building)?;
            let mut st = c
                .prepare(
                    "SELECT id, building, url, events, secret, created_ms FROM webhooks \
                     WHERE building = ?1 ORDER BY created_ms, id",
                )
                .map_err(backend)?;
            let rows = st
                .query_map(params![building], row_webhook)
                .map_err(backend)?;
            rows.collect::<Result<Vec<_>, _>>().map_err(backend)
        })
    }

    fn delete_webhook(&self, building: String, id: String) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            building_row(c, &building)?;
            let n = c
                .execute(
                    "DELETE FROM webhooks WHERE building = ?1 AND id = ?2",
                    params![building, id],
                )
                .map_err(backend)?;
            if n == 0 {
                Err(no_webhook(&building, &id))
            } else {
                Ok(())
            }
        })
    }

    fn create_recording(&self, r: RecordingInfo) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            building_row(c, &r.building)?;
            c.execute(
                &format!(
                    "INSERT INTO recordings ({RECORDING_COLUMNS}) \
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)"
                ),
                params![
                    r.id,
                    r.building,
                    r.user,
                    r.session,
                    r.started_ms as i64,
                    r.updated_ms as i64,
                    r.ended,
                    r.truncated,
                    r.observations as i64,
                    r.bytes as i64
                ],
            )
            .map_err(|e| match e.sqlite_error_code() {
                Some(rusqlite::ErrorCode::ConstraintViolation) => {
                    StoreError::Conflict(format!("recording \"{}\" exists already", r.id))
                }
                _ => backend(e),
            })?;
            Ok(())
        })
    }

    fn append_recording(
        &self,
        building: String,
        id: String,
        add: RecordingAppend,
    ) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            let tx = c
                .transaction_with_behavior(TransactionBehavior::Immediate)
                .map_err(backend)?;
            let n = tx
                .execute(
                    "UPDATE recordings SET updated_ms = ?3, observations = observations + ?4, \
                     bytes = bytes + ?5, ended = (ended OR ?6), truncated = (truncated OR ?7) \
                     WHERE building = ?1 AND id = ?2",
                    params![
                        building,
                        id,
                        add.updated_ms as i64,
                        add.observations as i64,
                        add.lines.len() as i64,
                        add.ended,
                        add.truncated
                    ],
                )
                .map_err(backend)?;
            if n == 0 {
                return Err(no_recording(&building, &id));
            }
            if !add.lines.is_empty() {
                tx.execute(
                    "INSERT INTO recording_chunks (recording, seq, lines) VALUES (?1, \
                     (SELECT COALESCE(MAX(seq), 0) + 1 FROM recording_chunks WHERE recording = ?1), ?2)",
                    params![id, add.lines],
                )
                .map_err(backend)?;
            }
            tx.commit().map_err(backend)
        })
    }

    fn recordings(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<RecordingInfo>>> {
        self.run(move |c| {
            building_row(c, &building)?;
            let mut st = c
                .prepare(&format!(
                    "SELECT {RECORDING_COLUMNS} FROM recordings WHERE building = ?1 \
                     ORDER BY started_ms, id"
                ))
                .map_err(backend)?;
            let rows = st
                .query_map(params![building], row_recording)
                .map_err(backend)?;
            rows.collect::<Result<Vec<_>, _>>().map_err(backend)
        })
    }

    fn recording(
        &self,
        building: String,
        id: String,
    ) -> BoxFuture<'_, StoreResult<(RecordingInfo, String)>> {
        self.run(move |c| {
            building_row(c, &building)?;
            // One read transaction: the lines and the counters agree.
            let tx = c.transaction().map_err(backend)?;
            let info = recording_row(&tx, &building, &id)?;
            let mut lines = String::with_capacity(info.bytes as usize);
            {
                let mut st = tx
                    .prepare("SELECT lines FROM recording_chunks WHERE recording = ?1 ORDER BY seq")
                    .map_err(backend)?;
                let mut rows = st.query(params![id]).map_err(backend)?;
                while let Some(row) = rows.next().map_err(backend)? {
                    lines.push_str(&row.get::<_, String>(0).map_err(backend)?);
                }
            }
            tx.commit().map_err(backend)?;
            Ok((info, lines))
        })
    }

    fn delete_recording(&self, building: String, id: String) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            building_row(c, &building)?;
            let n = c
                .execute(
                    "DELETE FROM recordings WHERE building = ?1 AND id = ?2",
                    params![building, id],
                )
                .map_err(backend)?;
            if n == 0 {
                Err(no_recording(&building, &id))
            } else {
                Ok(())
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn versions_are_kept_and_numbered() {
        let s = SqliteStore::in_memory().unwrap();
        s.create_building("b1".into(), "B one".into())
            .await
            .unwrap();
        assert!(matches!(
            s.create_building("b1".into(), "again".into()).await,
            Err(StoreError::Conflict(_))
        ));
        assert_eq!(
            s.push_map("b1".into(), "{\"a\":1}".into())
                .await
                .unwrap()
                .version,
            1
        );
        assert_eq!(
            s.push_map("b1".into(), "{\"a\":2}".into())
                .await
                .unwrap()
                .version,
            2
        );
        assert_eq!(
            s.map_version("b1".into(), 1).await.unwrap().body,
            "{\"a\":1}"
        );
        assert_eq!(
            s.latest_map("b1".into())
                .await
                .unwrap()
                .unwrap()
                .info
                .version,
            2
        );
        assert_eq!(s.map_versions("b1".into()).await.unwrap().len(), 2);
        assert_eq!(s.building("b1".into()).await.unwrap().map_version, Some(2));
        assert!(matches!(
            s.push_map("nope".into(), "{}".into()).await,
            Err(StoreError::NotFound(_))
        ));
        s.delete_building("b1".into()).await.unwrap();
        assert!(s.list_buildings().await.unwrap().is_empty());
    }

    #[tokio::test]
    async fn file_store_survives_reopen() {
        let dir = tempfile::tempdir().unwrap();
        {
            let s = SqliteStore::open(dir.path()).unwrap();
            s.create_building("b".into(), "B".into()).await.unwrap();
            s.push_map("b".into(), "{}".into()).await.unwrap();
        }
        let s = SqliteStore::open(dir.path()).unwrap();
        assert_eq!(
            s.latest_map("b".into())
                .await
                .unwrap()
                .unwrap()
                .info
                .version,
            1
        );
    }
}
