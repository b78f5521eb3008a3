//! The shared store of several replicas: PostgreSQL through
//! `tokio-postgres` with a `deadpool` connection pool. The schema is the
//! versioned migrations of `server/migrations/`, applied at start by
//! `refinery` under an advisory lock, so that replicas starting together
//! apply each migration once. A map push is one transaction that locks the
//! building's row: pushes to one building through any replica are numbered
//! one after the other, none lost, none repeated; a push is acknowledged
//! only once committed (PostgreSQL's default `synchronous_commit`).

use std::time::Duration;

use deadpool_postgres::{Manager, ManagerConfig, Pool, PoolError, RecyclingMethod, Runtime};
use futures_util::future::BoxFuture;
use tokio_postgres::error::SqlState;
use tokio_postgres::{NoTls, Row};

use super::{
    Building, MapStore, MapVersion, PlanInfo, PlanMediaType, RecordingAppend, RecordingInfo, Role,
    StoreError, StoreResult, StoredMap, StoredPlan, TokenRecord, WebhookRecord, events_of,
    events_text, no_plan, no_recording, no_webhook, now_ms,
};

mod embedded {
    refinery::embed_migrations!("migrations");
}

/// Connections the pool keeps at most.
const POOL_SIZE: usize = 16;

/// How long a call waits for a connection (from the pool, or a new one).
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

/// The advisory lock that serialises the replicas' migrations (any fixed
/// number; "retroloc" in ASCII).
const MIGRATION_LOCK: i64 = 0x7265_7472_6f6c_6f63;

/// The PostgreSQL store.
#[derive(Clone)]
pub struct PostgresStore {
    pool: Pool,
}

impl std::fmt::Debug for PostgresStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PostgresStore")
            .field("pool", &self.pool.status())
            .finish()
    }
}

/// A driver error as a store error: constraint violations are the
/// caller's, a lost connection is "unavailable", the rest the backend's.
fn db_error(e: tokio_postgres::Error) -> StoreError {
    match e.code() {
        Some(c) if *c == SqlState::UNIQUE_VIOLATION => StoreError::Conflict(e.to_string()),
        Some(c) if *c == SqlState::FOREIGN_KEY_VIOLATION => StoreError::NotFound(e.to_string()),
        Some(_) => StoreError::Backend(format!("postgres: {e}")),
        None => StoreError::Unavailable(format!("postgres: {e}")),
    }
}

fn pool_error(e: PoolError) -> StoreError {
    match e {
        PoolError::Backend(e) => db_error(e),
        other => StoreError::Unavailable(format!("postgres: {other}")),
    }
}

fn no_building(id: &str) -> StoreError {
    StoreError::NotFound(format!("no building \"{id}\""))
}

fn as_u64(v: i64) -> u64 {
    u64::try_from(v).unwrap_or(0)
}

const BUILDING_COLUMNS: &str = "b.id, b.name, b.created_ms, b.camera, \
     (SELECT MAX(version) FROM maps m WHERE m.building = b.id)";

fn row_building(r: &Row) -> Building {
    Building {
        id: r.get(0),
        name: r.get(1),
        created_ms: as_u64(r.get(2)),
        camera_json: r.get(3),
        map_version: r.get::<_, Option<i64>>(4).map(as_u64),
    }
}

fn row_token(r: &Row) -> TokenRecord {
    let role: String = r.get(3);
    TokenRecord {
        id: r.get(0),
        hash: r.get(1),
        building: r.get(2),
        role: Role::parse(&role).unwrap_or(Role::Read),
        label: r.get(4),
        created_ms: as_u64(r.get(5)),
    }
}

fn row_webhook(r: &Row) -> WebhookRecord {
    let events: String = r.get(3);
    WebhookRecord {
        id: r.get(0),
        building: r.get(1),
        url: r.get(2),
        events: events_of(&events),
        secret: r.get(4),
        created_ms: as_u64(r.get(5)),
    }
}

/// The columns of a recording, in [`row_recording`]'s order.
const RECORDING_COLUMNS: &str =
    "id, building, user_id, session, started_ms, updated_ms, ended, truncated, observations, bytes";

fn row_recording(r: &Row) -> RecordingInfo {
    RecordingInfo {
        id: r.get(0),
        building: r.get(1),
        user: r.get(2),
        session: r.get(3),
        started_ms: as_u64(r.get(4)),
        updated_ms: as_u64(r.get(5)),
        ended: r.get(6),
        truncated: r.get(7),
        observations: as_u64(r.get(8)),
        bytes: as_u64(r.get(9)),
    }
}

/// The columns of a plan before its size and image.
const PLAN_COLUMNS: &str = "building, floor, media_type, width_px, height_px, m_per_px, x_m, y_m, \
     rotation_deg, sha256, created_ms";

/// A plan's row: [`PLAN_COLUMNS`], then its size.
fn row_plan(r: &Row) -> PlanInfo {
    let media_type: String = r.get(2);
    PlanInfo {
        building: r.get(0),
        floor: r.get(1),
        media_type: PlanMediaType::parse(&media_type).unwrap_or(PlanMediaType::Png),
        width_px: r.get(3),
        height_px: r.get(4),
        m_per_px: r.get(5),
        x_m: r.get(6),
        y_m: r.get(7),
        rotation_deg: r.get(8),
        sha256: r.get(9),
        created_ms: as_u64(r.get(10)),
        size_bytes: as_u64(r.get(11)),
    }
}

fn row_map(r: &Row) -> StoredMap {
    let body: String = r.get(3);
    StoredMap {
        info: MapVersion {
            building: r.get(0),
            version: as_u64(r.get(1)),
            created_ms: as_u64(r.get(2)),
            size_bytes: body.len() as u64,
        },
        body,
    }
}

impl PostgresStore {
    /// Connects to the database at `url` (`postgres://…` or a key=value
    /// string), applies the migrations that are missing, and returns the
    /// store. Fails with a message naming the fault: a malformed URL, an
    /// unreachable server, refused credentials, a failed migration.
    pub async fn connect(url: &str) -> StoreResult<Self> {
        let config: tokio_postgres::Config = url.parse().map_err(|e| {
            StoreError::Backend(format!("--database-url is not a PostgreSQL URL: {e}"))
        })?;
        if config.get_ssl_mode() == tokio_postgres::config::SslMode::Require {
            return Err(StoreError::Backend(
                "--database-url asks for sslmode=require, but the server connects to PostgreSQL \
                 without TLS: reach it over a private network or a TLS proxy, and drop sslmode"
                    .into(),
            ));
        }
        migrate(&config).await?;
        let manager = Manager::from_config(
            config,
            NoTls,
            ManagerConfig {
                recycling_method: RecyclingMethod::Fast,
            },
        );
        let pool = Pool::builder(manager)
            .max_size(POOL_SIZE)
            .runtime(Runtime::Tokio1)
            .wait_timeout(Some(CONNECT_TIMEOUT))
            .create_timeout(Some(CONNECT_TIMEOUT))
            .recycle_timeout(Some(CONNECT_TIMEOUT))
            .build()
            .map_err(|e| StoreError::Backend(format!("postgres pool: {e}")))?;
        Ok(PostgresStore { pool })
    }

    async fn client(&self) -> StoreResult<deadpool_postgres::Object> {
        self.pool.get().await.map_err(pool_error)
    }

    /// Runs `f` with a pooled connection.
    fn run<'a, T, F>(&'a self, f: F) -> BoxFuture<'a, StoreResult<T>>
    where
        T: Send + 'a,
        F: for<'c> FnOnce(&'c mut deadpool_postgres::Object) -> BoxFuture<'c, StoreResult<T>>
            + Send
            + 'a,
    {
        Box::pin(async move {
            let mut client = self.client().await?;
            f(&mut client).await
        })
    }
}

/// Applies the missing migrations on a connection of its own, holding the
/// advisory lock so that replicas starting at once take turns.
async fn migrate(config: &tokio_postgres::Config) -> StoreResult<()> {
    let (mut client, connection) = tokio::time::timeout(CONNECT_TIMEOUT, config.connect(NoTls))
        .await
        .map_err(|_| StoreError::Unavailable("postgres: no answer within 5 s".into()))?
        .map_err(db_error)?;
    let driver = tokio::spawn(connection);
    client
        .execute("SELECT pg_advisory_lock($1)", &[&MIGRATION_LOCK])
        .await
        .map_err(db_error)?;
    let report = embedded::migrations::runner()
        .run_async(&mut client)
        .await
        .map_err(|e| StoreError::Backend(format!("postgres migration failed: {e}")));
    // Closing the connection releases the lock even if this fails.
    let _ = client
        .execute("SELECT pg_advisory_unlock($1)", &[&MIGRATION_LOCK])
        .await;
    drop(client);
    let _ = driver.await;
    for m in report?.applied_migrations() {
        tracing::info!(migration = %m, "postgres migration applied");
    }
    Ok(())
}

async fn building_row(c: &tokio_postgres::Client, id: &str) -> StoreResult<Building> {
    let sql = format!("SELECT {BUILDING_COLUMNS} FROM buildings b WHERE b.id = $1");
    c.query_opt(&sql, &[&id])
        .await
        .map_err(db_error)?
        .map(|r| row_building(&r))
        .ok_or_else(|| no_building(id))
}

impl MapStore for PostgresStore {
    fn ping(&self) -> BoxFuture<'_, StoreResult<()>> {
        self.run(|c| {
            Box::pin(async move {
                c.simple_query("SELECT 1").await.map_err(db_error)?;
                Ok(())
            })
        })
    }

    fn create_building(&self, id: String, name: String) -> BoxFuture<'_, StoreResult<Building>> {
        self.run(move |c| {
            Box::pin(async move {
                let n = c
                    .execute(
                        "INSERT INTO buildings (id, name, created_ms) VALUES ($1, $2, $3) \
                         ON CONFLICT (id) DO NOTHING",
                        &[&id, &name, &(now_ms() as i64)],
                    )
                    .await
                    .map_err(db_error)?;
                if n == 0 {
                    return Err(StoreError::Conflict(format!(
                        "building \"{id}\" exists already"
                    )));
                }
                building_row(c, &id).await
            })
        })
    }

    fn list_buildings(&self) -> BoxFuture<'_, StoreResult<Vec<Building>>> {
        self.run(|c| {
            Box::pin(async move {
                let sql = format!("SELECT {BUILDING_COLUMNS} FROM buildings b ORDER BY b.id");
                let rows = c.query(&sql, &[]).await.map_err(db_error)?;
                Ok(rows.iter().map(row_building).collect())
            })
        })
    }

    fn building(&self, id: String) -> BoxFuture<'_, StoreResult<Building>> {
        self.run(move |c| Box::pin(async move { building_row(c, &id).await }))
    }

    fn delete_building(&self, id: String) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            Box::pin(async move {
                let n = c
                    .execute("DELETE FROM buildings WHERE id = $1", &[&id])
                    .await
                    .map_err(db_error)?;
                if n == 0 {
                    Err(no_building(&id))
                } else {
                    Ok(())
                }
            })
        })
    }

    fn set_camera(
        &self,
        id: String,
        camera_json: Option<String>,
    ) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            Box::pin(async move {
                let n = c
                    .execute(
                        "UPDATE buildings SET camera = $2 WHERE id = $1",
                        &[&id, &camera_json],
                    )
                    .await
                    .map_err(db_error)?;
                if n == 0 {
                    Err(no_building(&id))
                } else {
                    Ok(())
                }
            })
        })
    }

    fn push_map(&self, building: String, body: String) -> BoxFuture<'_, StoreResult<MapVersion>> {
        self.run(move |c| {
            Box::pin(async move {
                let tx = c.transaction().await.map_err(db_error)?;
                // The row lock makes concurrent pushes to one building wait
                // for each other, on every replica.
                let locked = tx
                    .query_opt("SELECT 1 FROM buildings WHERE id = $1 FOR UPDATE", &[&building])
                    .await
                    .map_err(db_error)?;
                if locked.is_none() {
                    return Err(no_building(&building));
                }
                let next: i64 = tx
                    .query_one(
                        "SELECT COALESCE(MAX(version), 0) + 1 FROM maps WHERE building = $1",
                        &[&building],
                    )
                    .await
                    .map_err(db_error)?
                    .get(0);
                let created = now_ms();
                tx.execute(
                    "INSERT INTO maps (building, version, created_ms, body) VALUES ($1, $2, $3, $4)",
                    &[&building, &next, &(created as i64), &body],
                )
                .await
                .map_err(db_error)?;
                tx.commit().await.map_err(db_error)?;
                Ok(MapVersion {
                    building,
                    version: as_u64(next),
                    created_ms: created,
                    size_bytes: body.len() as u64,
                })
            })
        })
    }

    fn latest_map(&self, building: String) -> BoxFuture<'_, StoreResult<Option<StoredMap>>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &building).await?;
                let row = c
                    .query_opt(
                        "SELECT building, version, created_ms, body FROM maps \
                         WHERE building = $1 ORDER BY version DESC LIMIT 1",
                        &[&building],
                    )
                    .await
                    .map_err(db_error)?;
                Ok(row.map(|r| row_map(&r)))
            })
        })
    }

    fn map_version(&self, building: String, version: u64) -> BoxFuture<'_, StoreResult<StoredMap>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &building).await?;
                let v = i64::try_from(version).unwrap_or(i64::MAX);
                c.query_opt(
                    "SELECT building, version, created_ms, body FROM maps \
                     WHERE building = $1 AND version = $2",
                    &[&building, &v],
                )
                .await
                .map_err(db_error)?
                .map(|r| row_map(&r))
                .ok_or_else(|| {
                    StoreError::NotFound(format!(
                        "building \"{building}\" has no map version {version}"
                    ))
                })
            })
        })
    }

    fn map_versions(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<MapVersion>>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &building).await?;
                let rows = c
                    .query(
                        "SELECT building, version, created_ms, octet_length(body)::BIGINT FROM maps \
                         WHERE building = $1 ORDER BY version",
                        &[&building],
                    )
                    .await
                    .map_err(db_error)?;
                Ok(rows
                    .iter()
                    .map(|r| MapVersion {
                        building: r.get(0),
                        version: as_u64(r.get(1)),
                        created_ms: as_u64(r.get(2)),
                        size_bytes: as_u64(r.get(3)),
                    })
                    .collect())
            })
        })
    }

    fn create_token(&self, t: TokenRecord) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &t.building).await?;
                c.execute(
                    "INSERT INTO tokens (id, hash, building, role, label, created_ms) \
                     VALUES ($1, $2, $3, $4, $5, $6)",
                    &[
                        &t.id,
                        &t.hash,
                        &t.building,
                        &t.role.as_str(),
                        &t.label,
                        &(t.created_ms as i64),
                    ],
                )
                .await
                .map_err(db_error)?;
                Ok(())
            })
        })
    }

    fn token_by_hash(&self, hash: String) -> BoxFuture<'_, StoreResult<Option<TokenRecord>>> {
        self.run(move |c| {
            Box::pin(async move {
                let row = c
                    .query_opt(
                        "SELECT id, hash, building, role, label, created_ms FROM tokens WHERE hash = $1",
                        &[&hash],
                    )
                    .await
                    .map_err(db_error)?;
                Ok(row.map(|r| row_token(&r)))
            })
        })
    }

    fn tokens(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<TokenRecord>>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &building).await?;
                let rows = c
                    .query(
                        "SELECT id, hash, building, role, label, created_ms FROM tokens \
                         WHERE building = $1 ORDER BY created_ms, id",
                        &[&building],
                    )
                    .await
                    .map_err(db_error)?;
                Ok(rows.iter().map(row_token).collect())
            })
        })
    }

    fn delete_token(&self, building: String, id: String) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            Box::pin(async move {
                let n = c
                    .execute(
                        "DELETE FROM tokens WHERE building = $1 AND id = $2",
                        &[&building, &id],
                    )
                    .await
                    .map_err(db_error)?;
                if n == 0 {
                    Err(StoreError::NotFound(format!(
                        "building \"{building}\" has no token \"{id}\""
                    )))
                } else {
                    Ok(())
                }
            })
        })
    }

    fn existing_tokens(&self, ids: Vec<String>) -> BoxFuture<'_, StoreResult<Vec<String>>> {
        self.run(move |c| {
            Box::pin(async move {
                let rows = c
                    .query("SELECT id FROM tokens WHERE id = ANY($1)", &[&ids])
                    .await
                    .map_err(db_error)?;
                Ok(rows.iter().map(|r| r.get(0)).collect())
            })
        })
    }

    fn put_plan(&self, plan: StoredPlan) -> BoxFuture<'_, StoreResult<bool>> {
        self.run(move |c| {
            Box::pin(async move {
                let tx = c.transaction().await.map_err(db_error)?;
                let p = &plan.info;
                let exists = tx
                    .query_opt(
                        "SELECT 1 FROM buildings WHERE id = $1 FOR SHARE",
                        &[&p.building],
                    )
                    .await
                    .map_err(db_error)?;
                if exists.is_none() {
                    return Err(no_building(&p.building));
                }
                // xmax is 0 on a row this statement inserted, not on one it
                // updated.
                let row = tx
                    .query_one(
                        &format!(
                            "INSERT INTO plans ({PLAN_COLUMNS}, body) \
                             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12) \
                             ON CONFLICT (building, floor) DO UPDATE SET \
                             media_type = EXCLUDED.media_type, width_px = EXCLUDED.width_px, \
                             height_px = EXCLUDED.height_px, m_per_px = EXCLUDED.m_per_px, \
                             x_m = EXCLUDED.x_m, y_m = EXCLUDED.y_m, \
                             rotation_deg = EXCLUDED.rotation_deg, sha256 = EXCLUDED.sha256, \
                             created_ms = EXCLUDED.created_ms, body = EXCLUDED.body \
                             RETURNING (xmax <> 0) AS replaced"
                        ),
                        &[
                            &p.building,
                            &p.floor,
                            &p.media_type.as_str(),
                            &p.width_px,
                            &p.height_px,
                            &p.m_per_px,
                            &p.x_m,
                            &p.y_m,
                            &p.rotation_deg,
                            &p.sha256,
                            &(p.created_ms as i64),
                            &plan.body,
                        ],
                    )
                    .await
                    .map_err(db_error)?;
                tx.commit().await.map_err(db_error)?;
                Ok(row.get::<_, bool>(0))
            })
        })
    }

    fn plans(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<PlanInfo>>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &building).await?;
                let rows = c
                    .query(
                        &format!(
                            "SELECT {PLAN_COLUMNS}, octet_length(body)::BIGINT FROM plans \
                             WHERE building = $1 ORDER BY floor"
                        ),
                        &[&building],
                    )
                    .await
                    .map_err(db_error)?;
                Ok(rows.iter().map(row_plan).collect())
            })
        })
    }

    fn plan(&self, building: String, floor: String) -> BoxFuture<'_, StoreResult<StoredPlan>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &building).await?;
                c.query_opt(
                    &format!(
                        "SELECT {PLAN_COLUMNS}, octet_length(body)::BIGINT, body FROM plans \
                         WHERE building = $1 AND floor = $2"
                    ),
                    &[&building, &floor],
                )
                .await
                .map_err(db_error)?
                .map(|r| StoredPlan {
                    info: row_plan(&r),
                    body: r.get(12),
                })
                .ok_or_else(|| no_plan(&building, &floor))
            })
        })
    }

    fn delete_plan(&self, building: String, floor: String) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &building).await?;
                let n = c
                    .execute(
                        "DELETE FROM plans WHERE building = $1 AND floor = $2",
                        &[&building, &floor],
                    )
                    .await
                    .map_err(db_error)?;
                if n == 0 {
                    Err(no_plan(&building, &floor))
                } else {
                    Ok(())
                }
            })
        })
    }

    fn create_webhook(&self, w: WebhookRecord) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &w.building).await?;
                c.execute(
                    "INSERT INTO webhooks (id, building, url, events, secret, created_ms) \
                     VALUES ($1, $2, $3, $4, $5, $6)",
                    &[
                        &w.id,
                        &w.building,
                        &w.url,
                        &events_text(&w.events),
                        &w.secret,
                        &(w.created_ms as i64),
                    ],
                )
                .await
                .map_err(|e| {
                    if e.code() == Some(&SqlState::UNIQUE_VIOLATION) {
                        StoreError::Conflict(format!("webhook \"{}\" exists already", w.id))
                    } else {
                        db_error(e)
                    }
                })?;
                Ok(())
            })
        })
    }

    fn webhooks(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<WebhookRecord>>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &building).await?;
                let rows = c
                    .query(
                        "SELECT id, building, url, events, secret, created_ms FROM webhooks \
                         WHERE building = $1 ORDER BY created_ms, id",
                        &[&building],
                    )
                    .await
                    .map_err(db_error)?;
                Ok(rows.iter().map(row_webhook).collect())
            })
        })
    }

    fn delete_webhook(&self, building: String, id: String) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &building).await?;
                let n = c
                    .execute(
                        "DELETE FROM webhooks WHERE building = $1 AND id = $2",
                        &[&building, &id],
                    )
                    .await
                    .map_err(db_error)?;
                if n == 0 {
                    Err(no_webhook(&building, &id))
                } else {
                    Ok(())
                }
            })
        })
    }

    fn create_recording(&self, r: RecordingInfo) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &r.building).await?;
                c.execute(
                    &format!(
                        "INSERT INTO recordings ({RECORDING_COLUMNS}) \
                         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10)"
                    ),
                    &[
                        &r.id,
                        &r.building,
                        &r.user,
                        &r.session,
                        &(r.started_ms as i64),
                        &(r.updated_ms as i64),
                        &r.ended,
                        &r.truncated,
                        &(r.observations as i64),
                        &(r.bytes as i64),
                    ],
                )
                .await
                .map_err(|e| {
                    if e.code() == Some(&SqlState::UNIQUE_VIOLATION) {
                        StoreError::Conflict(format!("recording \"{}\" exists already", r.id))
                    } else {
                        db_error(e)
                    }
                })?;
                Ok(())
            })
        })
    }

    fn append_recording(
        &self,
        building: String,
        id: String,
        add: RecordingAppend,
    ) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            Box::pin(async move {
                let tx = c.transaction().await.map_err(db_error)?;
                // The row's update locks it: appends to one recording queue
                // behind each other, so their chunks' numbers do not clash.
                let n = tx
                    .execute(
                        "UPDATE recordings SET updated_ms = $3, observations = observations + $4, \
                         bytes = bytes + $5, ended = (ended OR $6), truncated = (truncated OR $7) \
                         WHERE building = $1 AND id = $2",
                        &[
                            &building,
                            &id,
                            &(add.updated_ms as i64),
                            &(add.observations as i64),
                            &(add.lines.len() as i64),
                            &add.ended,
                            &add.truncated,
                        ],
                    )
                    .await
                    .map_err(db_error)?;
                if n == 0 {
                    return Err(no_recording(&building, &id));
                }
                if !add.lines.is_empty() {
                    tx.execute(
                        "INSERT INTO recording_chunks (recording, seq, lines) VALUES ($1, \
                         (SELECT COALESCE(MAX(seq), 0) + 1 FROM recording_chunks WHERE recording = $1), $2)",
                        &[&id, &add.lines],
                    )
                    .await
                    .map_err(db_error)?;
                }
                tx.commit().await.map_err(db_error)
            })
        })
    }

    fn recordings(&self, building: String) -> BoxFuture<'_, StoreResult<Vec<RecordingInfo>>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &building).await?;
                let rows = c
                    .query(
                        &format!(
                            "SELECT {RECORDING_COLUMNS} FROM recordings WHERE building = $1 \
                             ORDER BY started_ms, id"
                        ),
                        &[&building],
                    )
                    .await
                    .map_err(db_error)?;
                Ok(rows.iter().map(row_recording).collect())
            })
        })
    }

    fn recording(
        &self,
        building: String,
        id: String,
    ) -> BoxFuture<'_, StoreResult<(RecordingInfo, String)>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &building).await?;
                // One snapshot: the lines and the counters agree.
                let tx = c
                    .build_transaction()
                    .isolation_level(tokio_postgres::IsolationLevel::RepeatableRead)
                    .read_only(true)
                    .start()
                    .await
                    .map_err(db_error)?;
                let row = tx
                    .query_opt(
                        &format!(
                            "SELECT {RECORDING_COLUMNS} FROM recordings WHERE building = $1 AND id = $2"
                        ),
                        &[&building, &id],
                    )
                    .await
                    .map_err(db_error)?
                    .ok_or_else(|| no_recording(&building, &id))?;
                let info = row_recording(&row);
                let chunks = tx
                    .query(
                        "SELECT lines FROM recording_chunks WHERE recording = $1 ORDER BY seq",
                        &[&id],
                    )
                    .await
                    .map_err(db_error)?;
                tx.commit().await.map_err(db_error)?;
                let mut lines = String::with_capacity(info.bytes as usize);
                for chunk in &chunks {
                    lines.push_str(chunk.get::<_, &str>(0));
                }
                Ok((info, lines))
            })
        })
    }

    fn delete_recording(&self, building: String, id: String) -> BoxFuture<'_, StoreResult<()>> {
        self.run(move |c| {
            Box::pin(async move {
                building_row(c, &building).await?;
                let n = c
                    .execute(
                        "DELETE FROM recordings WHERE building = $1 AND id = $2",
                        &[&building, &id],
                    )
                    .await
                    .map_err(db_error)?;
                if n == 0 {
                    Err(no_recording(&building, &id))
                } else {
                    Ok(())
                }
            })
        })
    }
}
