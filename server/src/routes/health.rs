//! `GET …/map/health`: whether each marker of the building's current map
//! is where the map says, as the feed's fixes tell it ([`crate::health`]).

use axum::Json;
use axum::extract::{Path, State};
use retroloc_proto::wire::MapHealth;

use crate::auth::Auth;
use crate::error::{AppError, ErrorBody};
use crate::state::AppState;
use crate::store::Role;

/// Every marker of the current map with how the fixes saw it since the
/// version was pushed, moved and missing ones first (admin, or a read
/// token of the building). The counts are this replica's, from when it
/// loaded the building.
#[utoipa::path(get, path = "/v1/buildings/{building}/map/health", tag = "maps",
    params(("building" = String, Path, description = "Building ID")),
    responses((status = 200, body = MapHealth),
        (status = 404, body = ErrorBody, description = "no such building, or no map yet")))]
pub async fn health(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
) -> Result<Json<MapHealth>, AppError> {
    p.require(&building, Some(Role::Read))?;
    let hub = state.hub(&building).await?;
    let Some(live) = hub.map.borrow().clone() else {
        return Err(AppError::NotFound(format!(
            "building \"{building}\" has no map yet"
        )));
    };
    Ok(Json(hub.health.report(&building, &live.map, live.version)))
}
