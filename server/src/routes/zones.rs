//! Who is in a zone now (`read`), from the zone events' state
//! (docs/PROTOCOL.md, Zone and floor events).

use axum::Json;
use axum::extract::{Path, State};

use crate::auth::Auth;
use crate::error::{AppError, ErrorBody};
use crate::state::AppState;
use crate::store::Role;
use retroloc_proto::wire::Occupants;

/// The users in zone `zone` now (a zone of any floor with that ID), by
/// name, with the floor and the time each entered; `404` for a zone the
/// building's map does not have.
#[utoipa::path(get, path = "/v1/buildings/{building}/zones/{zone}/occupants", tag = "fixes",
    params(("building" = String, Path, description = "Building ID"), ("zone" = String, Path, description = "Zone ID")),
    responses((status = 200, body = Occupants), (status = 403, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn occupants(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path((building, zone)): Path<(String, String)>,
) -> Result<Json<Occupants>, AppError> {
    p.require(&building, Some(Role::Read))?;
    let hub = state.hub(&building).await?;
    let known = hub.map.borrow().as_ref().is_some_and(|live| {
        live.map
            .floors
            .iter()
            .any(|f| f.zones.iter().any(|z| z.id == zone))
    });
    if !known {
        return Err(AppError::NotFound(format!(
            "building \"{building}\" has no zone \"{zone}\" in its map"
        )));
    }
    hub.wait_caught_up().await;
    let occupants = hub.occupancy.occupants(&zone);
    Ok(Json(Occupants {
        building,
        zone,
        occupants,
    }))
}
