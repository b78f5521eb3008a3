//! Operations: liveness, readiness, Prometheus metrics, the OpenAPI
//! document.

use axum::Json;
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;

use crate::error::AppError;
use crate::state::AppState;
use crate::store::StoreError;

/// How long readiness waits for the store.
const PING_LIMIT: std::time::Duration = std::time::Duration::from_secs(2);

/// The process is up.
#[utoipa::path(get, path = "/livez", tag = "ops", responses((status = 200, description = "ok")))]
pub async fn livez() -> &'static str {
    "ok\n"
}

/// The server can answer: the store responds, NATS is connected (for a
/// replica) and no shutdown has begun. Otherwise 503 with the reason
/// (`shutting down`, `nats unavailable`, `store unavailable`).
#[utoipa::path(get, path = "/readyz", tag = "ops",
    responses((status = 200, description = "ready"), (status = 503, body = crate::error::ErrorBody, description = "not ready, with the reason")))]
pub async fn readyz(State(state): State<AppState>) -> Result<&'static str, AppError> {
    if state.shutdown().is_triggered() {
        return Err(AppError::Unavailable("shutting down".into()));
    }
    if state.bus().is_some_and(|bus| !bus.is_connected()) {
        return Err(AppError::Unavailable("nats unavailable".into()));
    }
    let ping = tokio::time::timeout(PING_LIMIT, state.store().ping()).await;
    match ping.unwrap_or_else(|_| Err(StoreError::Unavailable("no answer within 2 s".into()))) {
        Ok(()) => Ok("ready\n"),
        Err(e) => {
            tracing::warn!(error = %e, "store not ready");
            Err(AppError::Unavailable("store unavailable".into()))
        }
    }
}

/// Prometheus metrics, text exposition format.
#[utoipa::path(get, path = "/metrics", tag = "ops", responses((status = 200, description = "Prometheus text")))]
pub async fn metrics() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        crate::metrics::global().render(),
    )
}

/// This document.
#[utoipa::path(get, path = "/openapi.json", tag = "ops", responses((status = 200, description = "OpenAPI 3.1")))]
pub async fn openapi() -> Json<&'static serde_json::Value> {
    Json(crate::openapi::document())
}
