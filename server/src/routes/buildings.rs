//! Buildings, their default camera, and their tokens (admin).

use axum::Json;
use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use retroloc_proto::map::is_valid_building_id;

use crate::auth::{Auth, hash_token, new_token};
use crate::bus::Control;
use crate::error::{AppError, ErrorBody, parse_json};
use crate::state::AppState;
use crate::store::{TokenRecord, now_ms};
use retroloc_proto::wire::{Building, CreateBuilding, CreateToken, TokenCreated, TokenInfo};

/// Lists the buildings (admin).
#[utoipa::path(get, path = "/v1/buildings", tag = "buildings", operation_id = "list_buildings",
    responses((status = 200, body = Vec<Building>), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    Auth(p): Auth,
) -> Result<Json<Vec<Building>>, AppError> {
    p.require_admin()?;
    Ok(Json(
        state
            .store()
            .list_buildings()
            .await?
            .into_iter()
            .map(Building::from)
            .collect(),
    ))
}

/// Creates a building (admin).
#[utoipa::path(post, path = "/v1/buildings", tag = "buildings", operation_id = "create_building", request_body = CreateBuilding,
    responses((status = 201, body = Building), (status = 409, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    Auth(p): Auth,
    body: Bytes,
) -> Result<(StatusCode, Json<Building>), AppError> {
    p.require_admin()?;
    let req: CreateBuilding = parse_json("body", &body)?;
    if !is_valid_building_id(&req.id) {
        return Err(AppError::Unprocessable(format!(
            "id: \"{}\" is not a building identifier ([a-z0-9][a-z0-9_-]{{0,63}})",
            req.id
        )));
    }
    let b = state.store().create_building(req.id, req.name).await?;
    tracing::info!(building = %b.id, "building created");
    Ok((StatusCode::CREATED, Json(b.into())))
}

/// One building (admin, or any token of the building).
#[utoipa::path(get, path = "/v1/buildings/{building}", tag = "buildings", operation_id = "get_building",
    params(("building" = String, Path, description = "Building ID")),
    responses((status = 200, body = Building), (status = 404, body = ErrorBody)))]
pub async fn get(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
) -> Result<Json<Building>, AppError> {
    p.require(&building, None)?;
    Ok(Json(state.store().building(building).await?.into()))
}

/// Deletes a building with its maps and tokens; its sessions close (admin).
#[utoipa::path(delete, path = "/v1/buildings/{building}", tag = "buildings", operation_id = "delete_building",
    params(("building" = String, Path, description = "Building ID")),
    responses((status = 204), (status = 404, body = ErrorBody)))]
pub async fn delete(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
) -> Result<StatusCode, AppError> {
    p.require_admin()?;
    state.store().delete_building(building.clone()).await?;
    state.drop_hub(&building);
    state.announce(&Control::BuildingDeleted {
        building: building.clone(),
    });
    tracing::info!(building = %building, "building deleted");
    Ok(StatusCode::NO_CONTENT)
}

/// Sets the building's default camera: camera.json (FORMATS.md §3) or an
/// OpenCV calibration file (admin).
#[utoipa::path(put, path = "/v1/buildings/{building}/camera", tag = "buildings",
    params(("building" = String, Path, description = "Building ID")),
    request_body(content = Object, description = "camera.json"),
    responses((status = 204), (status = 422, body = ErrorBody)))]
pub async fn put_camera(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
    body: Bytes,
) -> Result<StatusCode, AppError> {
    p.require_admin()?;
    let text =
        std::str::from_utf8(&body).map_err(|_| AppError::BadRequest("camera: not UTF-8".into()))?;
    let camera = state
        .config()
        .frame_limits()
        .camera_from_text(text, "camera")
        .map_err(AppError::Unprocessable)?;
    state
        .store()
        .set_camera(building.clone(), Some(text.to_string()))
        .await?;
    let hub = state.hub(&building).await?;
    if let Ok(mut c) = hub.camera.write() {
        *c = Some(std::sync::Arc::new(camera));
    }
    state.announce(&Control::CameraSet {
        building: building.clone(),
    });
    Ok(StatusCode::NO_CONTENT)
}

/// Creates a building-scoped token; the answer holds the only copy of the
/// secret (admin).
#[utoipa::path(post, path = "/v1/buildings/{building}/tokens", tag = "tokens",
    params(("building" = String, Path, description = "Building ID")),
    request_body = CreateToken,
    responses((status = 201, body = TokenCreated), (status = 404, body = ErrorBody)))]
pub async fn create_token(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
    body: Bytes,
) -> Result<(StatusCode, Json<TokenCreated>), AppError> {
    p.require_admin()?;
    let req: CreateToken = parse_json("body", &body)?;
    let (secret, id) = new_token()?;
    state
        .store()
        .create_token(TokenRecord {
            id: id.clone(),
            hash: hash_token(&secret),
            building: building.clone(),
            role: req.role,
            label: req.label,
            created_ms: now_ms(),
        })
        .await?;
    tracing::info!(building = %building, token = %id, role = req.role.as_str(), "token created");
    Ok((
        StatusCode::CREATED,
        Json(TokenCreated {
            id,
            token: secret,
            building,
            role: req.role,
        }),
    ))
}

/// Lists a building's tokens, without secrets (admin).
#[utoipa::path(get, path = "/v1/buildings/{building}/tokens", tag = "tokens",
    params(("building" = String, Path, description = "Building ID")),
    responses((status = 200, body = Vec<TokenInfo>)))]
pub async fn list_tokens(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
) -> Result<Json<Vec<TokenInfo>>, AppError> {
    p.require_admin()?;
    Ok(Json(
        state
            .store()
            .tokens(building)
            .await?
            .into_iter()
            .map(TokenInfo::from)
            .collect(),
    ))
}

/// Revokes a token (admin).
#[utoipa::path(delete, path = "/v1/buildings/{building}/tokens/{id}", tag = "tokens",
    params(("building" = String, Path, description = "Building ID"), ("id" = String, Path, description = "Token ID")),
    responses((status = 204), (status = 404, body = ErrorBody)))]
pub async fn delete_token(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path((building, id)): Path<(String, String)>,
) -> Result<StatusCode, AppError> {
    p.require_admin()?;
    state
        .store()
        .delete_token(building.clone(), id.clone())
        .await?;
    // Open sessions and feeds of the token close too.
    state.revocations().revoke(&id);
    state.announce(&Control::TokenRevoked { token: id.clone() });
    tracing::info!(building = %building, token = %id, "token revoked");
    Ok(StatusCode::NO_CONTENT)
}
