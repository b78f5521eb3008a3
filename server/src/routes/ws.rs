//! The WebSocket upgrades: a wearable's session and a building's live feed
//! (also as Server-Sent Events).
//! The token may come as `?token=` or a `bearer.<token>` protocol entry
//! (browsers cannot set headers); the server answers protocol
//! `retroloc.v1` when offered.

use axum::extract::ws::WebSocketUpgrade;
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::{Path, Query, State};
use axum::response::sse::{KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures_util::StreamExt;

use crate::auth::Auth;
use crate::error::{AppError, ErrorBody};
use crate::state::AppState;
use crate::store::Role;
use crate::throttle::Throttle;

/// The subprotocol the server speaks.
pub const PROTOCOL: &str = "retroloc.v1";

/// Read buffer of a socket. tungstenite zero-fills its read buffer up to
/// this size on every read, and keeps it per connection: its 128 KiB
/// default costs CPU and memory with many small messages (a larger frame
/// pair still grows the buffer as needed).
const READ_BUFFER_BYTES: usize = 16 << 10;

/// The upgrade, or a 400 naming what the request lacks (checked after
/// the token, so that refusals read the same on every route).
fn upgrade(
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<WebSocketUpgrade, AppError> {
    ws.map_err(|e| AppError::BadRequest(format!("not a WebSocket upgrade: {}", e.body_text())))
}

/// The query of a session: the building, optional, so that a load
/// balancer in front of several replicas can send a building's sessions to
/// the same few (docs/SCALING.md).
#[derive(Debug, serde::Deserialize)]
pub struct SessionQuery {
    /// The building the hello will name.
    pub building: Option<String>,
}

/// The query of a feed: each user's fixes at most `max_hz` times a second
/// (docs/PROTOCOL.md, Live feed).
#[derive(Debug, serde::Deserialize)]
pub struct FeedQuery {
    /// Fixes a second per user, 0.1 to 60; absent: every fix.
    pub max_hz: Option<f64>,
    /// WebSocket with `max_hz`: each tick's fixes in one `fixes` message.
    #[serde(default)]
    pub batch: bool,
}

impl FeedQuery {
    /// The throttle it asks for, or a 400 naming the fault.
    fn throttle(&self) -> Result<Option<Throttle>, AppError> {
        self.max_hz
            .map(Throttle::new)
            .transpose()
            .map_err(|e| AppError::BadRequest(format!("?max_hz: {e}")))
    }
}

/// Opens a wearable session (`submit` token of the building named in the
/// hello, and in `?building=` if given). Messages: docs/PROTOCOL.md.
#[utoipa::path(get, path = "/v1/session", tag = "websocket",
    params(("building" = Option<String>, Query, description = "The building of the hello, for load balancers")),
    responses((status = 101, description = "WebSocket session"), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody, description = "the token is not a submit token of ?building"),
        (status = 429, body = ErrorBody, description = "the token has the most connections open")))]
pub async fn session(
    State(state): State<AppState>,
    Auth(p): Auth,
    Query(query): Query<SessionQuery>,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, AppError> {
    if let Some(building) = &query.building {
        p.require(building, Some(Role::Submit))?;
    }
    let slot = state.connections().acquire(&p)?;
    let ws = upgrade(ws)?;
    let limit = state.config().max_message_bytes;
    Ok(ws
        .protocols([PROTOCOL])
        .read_buffer_size(READ_BUFFER_BYTES)
        .max_message_size(limit)
        .max_frame_size(limit)
        .on_upgrade(move |socket| async move {
            let (sink, stream) = socket.split();
            crate::session::run(state, p, slot, sink, stream).await;
        }))
}

/// Subscribes to the live feed of a building's fixes (`read`).
#[utoipa::path(get, path = "/v1/buildings/{building}/feed", tag = "websocket",
    params(("building" = String, Path, description = "Building ID"),
        ("max_hz" = Option<f64>, Query, description = "Each user's fixes at most this many times a second (0.1 to 60), the newest kept"),
        ("batch" = Option<bool>, Query, description = "With max_hz: each tick's fixes in one `fixes` message")),
    responses((status = 101, description = "WebSocket feed"), (status = 403, body = ErrorBody)))]
pub async fn feed(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
    Query(query): Query<FeedQuery>,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, AppError> {
    p.require(&building, Some(Role::Read))?;
    let throttle = query.throttle()?;
    if query.batch && throttle.is_none() {
        return Err(AppError::BadRequest(
            "?batch: batches are of a tick's fixes; give ?max_hz= too".into(),
        ));
    }
    let throttle = throttle.map(|t| t.batched(query.batch));
    let slot = state.connections().acquire(&p)?;
    let ws = upgrade(ws)?;
    let hub = state.hub(&building).await?;
    Ok(ws
        .protocols([PROTOCOL])
        .read_buffer_size(READ_BUFFER_BYTES)
        .max_message_size(64 << 10)
        .on_upgrade(move |socket| async move {
            let (sink, stream) = socket.split();
            crate::feed::run(state, hub, p, slot, throttle, sink, stream).await;
        }))
}

/// The live feed of a building's fixes as Server-Sent Events (`read`;
/// `?token=` works for `EventSource`, which cannot set headers).
#[utoipa::path(get, path = "/v1/buildings/{building}/events", tag = "websocket",
    params(("building" = String, Path, description = "Building ID"),
        ("max_hz" = Option<f64>, Query, description = "Each user's fixes at most this many times a second (0.1 to 60), the newest kept")),
    responses((status = 200, description = "text/event-stream of `fix` and `skipped` events"), (status = 403, body = ErrorBody)))]
pub async fn events(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
    Query(query): Query<FeedQuery>,
) -> Result<Response, AppError> {
    p.require(&building, Some(Role::Read))?;
    let throttle = query.throttle()?;
    let hub = state.hub(&building).await?;
    let slot = state.connections().acquire(&p)?;
    let stream = crate::feed::events(&state, &hub, p, slot, throttle);
    Ok(Sse::new(stream)
        .keep_alive(KeepAlive::default())
        .into_response())
}
