//! The building on the Earth: `GET …/geojson`, its floors, zones and
//! markers as GeoJSON (RFC 7946) placed by the map's anchor
//! (docs/PROTOCOL.md, Geographic coordinates).

use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use retroloc_proto::geojson::building_geojson;

use crate::auth::Auth;
use crate::error::{AppError, ErrorBody};
use crate::state::AppState;

/// The latest map as a GeoJSON `FeatureCollection` (`application/geo+json`;
/// any token of the building): floors as `level`s with their IMDF
/// ordinal, zones as `unit`s, markers as `fixture`s.
#[utoipa::path(get, path = "/v1/buildings/{building}/geojson", tag = "maps",
    params(("building" = String, Path, description = "Building ID")),
    responses((status = 200, description = "application/geo+json FeatureCollection"),
        (status = 404, body = ErrorBody, description = "no such building, or no map yet"),
        (status = 409, body = ErrorBody, description = "the map has no anchor")))]
pub async fn geojson(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
) -> Result<Response, AppError> {
    p.require(&building, None)?;
    let hub = state.hub(&building).await?;
    let live = hub.map.borrow().clone();
    let Some(live) = live else {
        return Err(AppError::NotFound(format!(
            "building \"{building}\" has no map yet"
        )));
    };
    let Some(collection) = building_geojson(&live.map) else {
        return Err(AppError::Conflict(format!(
            "the map of \"{building}\" (version {}) has no anchor: add \"anchor\" \
             (latitude_deg, longitude_deg, height_m, bearing_deg) to place it on the Earth",
            live.version
        )));
    };
    Ok((
        [(header::CONTENT_TYPE, "application/geo+json")],
        collection.to_string(),
    )
        .into_response())
}
