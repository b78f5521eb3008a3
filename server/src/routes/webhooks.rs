//! A building's webhooks (admin): registration, listing, deletion, and
//! each hook's deliveries on the replica that answers (docs/PROTOCOL.md,
//! Webhooks).

use axum::Json;
use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::StatusCode;

use crate::auth::Auth;
use crate::bus::Control;
use crate::error::{AppError, ErrorBody, parse_json};
use crate::state::AppState;
use crate::store::{EventKind, WebhookRecord, now_ms};
use crate::webhooks::{MAX_HOOKS_PER_BUILDING, check_url};
use retroloc_proto::wire::{CreateWebhook, WebhookCreated, WebhookDeliveries, WebhookInfo};

/// A new hook's ID (`whk_` and 16 hex digits) and secret (`whs_` and 64).
fn new_hook() -> Result<(String, String), AppError> {
    let mut id = [0u8; 8];
    let mut secret = [0u8; 32];
    getrandom::fill(&mut id).map_err(|e| AppError::Internal(format!("random: {e}")))?;
    getrandom::fill(&mut secret).map_err(|e| AppError::Internal(format!("random: {e}")))?;
    Ok((
        format!("whk_{}", hex::encode(id)),
        format!("whs_{}", hex::encode(secret)),
    ))
}

/// Registers a webhook: `url` gets a signed POST for each event of the
/// kinds in `events`; the answer holds the only copy of the secret
/// (admin). `422` for a URL that is not `http`/`https` with a host and no
/// user info, at most 2048 bytes, for no event kind, or for a building
/// with 16 hooks already.
#[utoipa::path(post, path = "/v1/buildings/{building}/webhooks", tag = "webhooks", operation_id = "create_webhook",
    params(("building" = String, Path, description = "Building ID")),
    request_body = CreateWebhook,
    responses((status = 201, body = WebhookCreated), (status = 404, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
    body: Bytes,
) -> Result<(StatusCode, Json<WebhookCreated>), AppError> {
    p.require_admin()?;
    let req: CreateWebhook = parse_json("body", &body)?;
    check_url(&req.url).map_err(|e| AppError::Unprocessable(e.to_string()))?;
    // In the documented order, each once.
    let events: Vec<EventKind> = EventKind::ALL
        .into_iter()
        .filter(|k| req.events.contains(k))
        .collect();
    if events.is_empty() {
        return Err(AppError::Unprocessable(
            "events: empty; name at least one of zone_enter, zone_exit, floor_change".into(),
        ));
    }
    let existing = state.store().webhooks(building.clone()).await?;
    if existing.len() >= MAX_HOOKS_PER_BUILDING {
        return Err(AppError::Unprocessable(format!(
            "building \"{building}\" has {} webhooks, the most allowed ({MAX_HOOKS_PER_BUILDING}): delete one first",
            existing.len()
        )));
    }
    let (id, secret) = new_hook()?;
    let record = WebhookRecord {
        id: id.clone(),
        building: building.clone(),
        url: req.url,
        events,
        secret,
        created_ms: now_ms(),
    };
    state.store().create_webhook(record.clone()).await?;
    changed(&state, &building).await;
    tracing::info!(building = %building, hook = %id, "webhook created");
    Ok((
        StatusCode::CREATED,
        Json(WebhookCreated {
            id: record.id,
            building: record.building,
            url: record.url,
            events: record.events,
            secret: record.secret,
            created_ms: record.created_ms,
        }),
    ))
}

/// Lists a building's webhooks, without secrets (admin).
#[utoipa::path(get, path = "/v1/buildings/{building}/webhooks", tag = "webhooks", operation_id = "list_webhooks",
    params(("building" = String, Path, description = "Building ID")),
    responses((status = 200, body = Vec<WebhookInfo>), (status = 404, body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
) -> Result<Json<Vec<WebhookInfo>>, AppError> {
    p.require_admin()?;
    Ok(Json(
        state
            .store()
            .webhooks(building)
            .await?
            .into_iter()
            .map(WebhookInfo::from)
            .collect(),
    ))
}

/// Deletes a webhook; what its queue holds is not delivered (admin).
#[utoipa::path(delete, path = "/v1/buildings/{building}/webhooks/{id}", tag = "webhooks", operation_id = "delete_webhook",
    params(("building" = String, Path, description = "Building ID"), ("id" = String, Path, description = "Webhook ID")),
    responses((status = 204), (status = 404, body = ErrorBody)))]
pub async fn delete(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path((building, id)): Path<(String, String)>,
) -> Result<StatusCode, AppError> {
    p.require_admin()?;
    state
        .store()
        .delete_webhook(building.clone(), id.clone())
        .await?;
    changed(&state, &building).await;
    tracing::info!(building = %building, hook = %id, "webhook deleted");
    Ok(StatusCode::NO_CONTENT)
}

/// A webhook's deliveries on the replica that answers: its counters since
/// the replica loaded it, and its last 50 events (admin).
#[utoipa::path(get, path = "/v1/buildings/{building}/webhooks/{id}/deliveries", tag = "webhooks",
    params(("building" = String, Path, description = "Building ID"), ("id" = String, Path, description = "Webhook ID")),
    responses((status = 200, body = WebhookDeliveries), (status = 404, body = ErrorBody)))]
pub async fn deliveries(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path((building, id)): Path<(String, String)>,
) -> Result<Json<WebhookDeliveries>, AppError> {
    p.require_admin()?;
    let hub = state.hub(&building).await?;
    if let Some(d) = hub.webhooks.deliveries(&id) {
        return Ok(Json(d));
    }
    // Created on another replica since this one loaded the building.
    state.reload_webhooks(&building).await?;
    hub.webhooks.deliveries(&id).map(Json).ok_or_else(|| {
        AppError::NotFound(format!("building \"{building}\" has no webhook \"{id}\""))
    })
}

/// Reloads the building's hooks here and tells the other replicas.
async fn changed(state: &AppState, building: &str) {
    if let Err(e) = state.reload_webhooks(building).await {
        tracing::warn!(building = %building, error = %e, "webhooks not reloaded");
    }
    state.announce(&Control::WebhooksChanged {
        building: building.to_string(),
    });
}
