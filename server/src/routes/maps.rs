//! A building's map: push a new version (validated whole, stored
//! atomically, swapped into live sessions), read the latest or any version.

use std::sync::Arc;

use axum::Json;
use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{HeaderName, StatusCode, header};
use axum::response::{IntoResponse, Response};
use retroloc_proto::parse_map;
use retroloc_proto::wire::{ClosePair, MapPushed};

use crate::auth::Auth;
use crate::bus::Control;
use crate::engine::LiveMap;
use crate::error::{AppError, ErrorBody};
use crate::routes::inspect::close_pairs_of;
use crate::state::AppState;
use crate::store::{MapVersion, StoredMap};

/// Header naming the version of a map answer.
pub const MAP_VERSION_HEADER: HeaderName = HeaderName::from_static("x-map-version");

/// Pushes a new map version (admin). The map must name this building.
#[utoipa::path(put, path = "/v1/buildings/{building}/map", tag = "maps",
    params(("building" = String, Path, description = "Building ID")),
    request_body(content = Object, description = "map.json (FORMATS.md §4)"),
    responses((status = 201, body = MapPushed, description = "the version stored, with its warnings (marker IDs too alike); a warning never refuses"),
        (status = 400, body = ErrorBody, description = "not JSON"),
        (status = 422, body = ErrorBody, description = "breaks a rule; the message names the place")))]
pub async fn push(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
    body: Bytes,
) -> Result<(StatusCode, Json<MapPushed>), AppError> {
    p.require_admin()?;
    let text = std::str::from_utf8(&body)
        .map_err(|e| AppError::BadRequest(format!("map: not UTF-8: {e}")))?;
    if let Err(e) = serde_json::from_str::<serde::de::IgnoredAny>(text) {
        return Err(AppError::BadRequest(format!("map: not JSON: {e}")));
    }
    let map = parse_map(text).map_err(|e| AppError::Unprocessable(e.to_string()))?;
    if map.building != building {
        return Err(AppError::Unprocessable(format!(
            "building: the map is for \"{}\" but was pushed to \"{building}\"",
            map.building
        )));
    }
    let map = Arc::new(map);
    let checked = Arc::clone(&map);
    let close = tokio::task::spawn_blocking(move || {
        close_pairs_of(&checked, MapPushed::CLOSE_DISTANCE, MapPushed::MAX_PAIRS)
    })
    .await
    .map_err(|e| AppError::Internal(format!("map check: {e}")))?
    .map_err(|e| AppError::Unprocessable(format!("map: {e}")))?;
    let hub = state.hub(&building).await?;
    let version = state
        .store()
        .push_map(building.clone(), text.to_string())
        .await?;
    crate::metrics::global().map_push();
    let live = Arc::new(LiveMap {
        building: building.clone(),
        version: version.version,
        map,
    });
    hub.offer_map(live);
    state.announce(&Control::MapPushed {
        building: building.clone(),
        version: version.version,
    });
    let warnings = close_pair_warnings(&close.pairs, close.total);
    tracing::info!(building = %building, version = version.version,
        close_pairs = close.total, "map pushed");
    Ok((
        StatusCode::CREATED,
        Json(MapPushed {
            building: version.building,
            version: version.version,
            created_ms: version.created_ms,
            size_bytes: version.size_bytes,
            close_pairs: close.pairs,
            close_pairs_total: close.total,
            warnings,
        }),
    ))
}

/// The push answer's warnings about marker IDs too alike: one sentence a
/// listed pair, and one for the pairs left out.
fn close_pair_warnings(pairs: &[ClosePair], total: usize) -> Vec<String> {
    let mut warnings: Vec<String> = pairs
        .iter()
        .map(|p| {
            let cells = if p.distance == 1 { "cell" } else { "cells" };
            format!(
                "marker IDs {} and {} (grid {}) differ in {} {cells} in some rotation: \
                 a misread of {} reads one as the other \
                 (`retroloc ids --check` lists such pairs; `retroloc ids` chooses IDs {} or more apart)",
                p.a,
                p.b,
                p.grid,
                p.distance,
                if p.distance == 1 { "that cell" } else { "those cells" },
                MapPushed::CLOSE_DISTANCE
            )
        })
        .collect();
    if total > pairs.len() {
        warnings.push(format!(
            "{} more pairs of marker IDs closer than {} cells (GET …/map/warnings lists them)",
            total - pairs.len(),
            MapPushed::CLOSE_DISTANCE
        ));
    }
    warnings
}

fn map_response(m: StoredMap) -> Response {
    (
        [
            (header::CONTENT_TYPE, "application/json".to_string()),
            (MAP_VERSION_HEADER, m.info.version.to_string()),
        ],
        m.body,
    )
        .into_response()
}

/// The latest map, as pushed (any token of the building).
#[utoipa::path(get, path = "/v1/buildings/{building}/map", tag = "maps",
    params(("building" = String, Path, description = "Building ID")),
    responses((status = 200, description = "map.json; header x-map-version"), (status = 404, body = ErrorBody)))]
pub async fn latest(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
) -> Result<Response, AppError> {
    p.require(&building, None)?;
    match state.store().latest_map(building.clone()).await? {
        Some(m) => Ok(map_response(m)),
        None => Err(AppError::NotFound(format!(
            "building \"{building}\" has no map yet"
        ))),
    }
}

/// Every stored version, oldest first (any token of the building).
#[utoipa::path(get, path = "/v1/buildings/{building}/maps", tag = "maps",
    params(("building" = String, Path, description = "Building ID")),
    responses((status = 200, body = Vec<MapVersion>)))]
pub async fn versions(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
) -> Result<Json<Vec<MapVersion>>, AppError> {
    p.require(&building, None)?;
    Ok(Json(state.store().map_versions(building).await?))
}

/// One stored version (any token of the building).
#[utoipa::path(get, path = "/v1/buildings/{building}/maps/{version}", tag = "maps",
    params(("building" = String, Path, description = "Building ID"), ("version" = u64, Path, description = "Version")),
    responses((status = 200, description = "map.json; header x-map-version"), (status = 404, body = ErrorBody)))]
pub async fn version(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path((building, version)): Path<(String, u64)>,
) -> Result<Response, AppError> {
    p.require(&building, None)?;
    Ok(map_response(
        state.store().map_version(building, version).await?,
    ))
}

/// Same as `PUT` (admin).
#[utoipa::path(post, path = "/v1/buildings/{building}/map", tag = "maps",
    params(("building" = String, Path, description = "Building ID")),
    request_body(content = Object, description = "map.json (FORMATS.md §4)"),
    responses((status = 201, body = MapPushed), (status = 400, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn push_post(
    state: State<AppState>,
    auth: Auth,
    building: Path<String>,
    body: Bytes,
) -> Result<(StatusCode, Json<MapPushed>), AppError> {
    push(state, auth, building, body).await
}
