//! Floor plans: the admin uploads one PNG or SVG image per floor with its
//! placement (metres per pixel, the floor point of its top-left corner, its
//! rotation); any token of the building lists them and reads the images,
//! which the web map draws under the markers. The image is checked whole
//! before it is stored ([`crate::plan`]) and stored with the building (both
//! stores), so every replica reads the same plans and nothing needs telling
//! them: no replica keeps plans in memory.

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use sha2::{Digest, Sha256};

use crate::auth::Auth;
use crate::error::{AppError, ErrorBody};
use crate::plan::{check_placement, check_plan};
use crate::state::AppState;
use crate::store::{PlanInfo, PlanMediaType, StoredPlan, now_ms};
use retroloc_proto::wire::PlanPlacement;

/// The policy a plan is answered with: an SVG opened on its own runs
/// nothing, loads nothing, and is sandboxed.
pub const PLAN_CSP: &str = "default-src 'none'; style-src 'unsafe-inline'; sandbox";

/// The placement of an uploaded plan, in the query.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct PlacementQuery {
    /// Metres per image pixel (required, > 0).
    pub m_per_px: Option<f64>,
    /// Floor `x` of the image's top-left corner, metres (default 0).
    pub x_m: Option<f64>,
    /// Floor `y` of the image's top-left corner, metres (default 0).
    pub y_m: Option<f64>,
    /// Counter-clockwise angle from the floor's `x` axis to the image's
    /// `u` axis, degrees (default 0).
    pub rotation_deg: Option<f64>,
}

/// Only the floor IDs of a stored map (the rest is skipped unread).
#[derive(Deserialize)]
struct FloorIds {
    floors: Vec<FloorId>,
}

#[derive(Deserialize)]
struct FloorId {
    id: String,
}

/// Refuses a floor that the building's latest map does not have.
async fn require_floor(state: &AppState, building: &str, floor: &str) -> Result<(), AppError> {
    let Some(latest) = state.store().latest_map(building.to_string()).await? else {
        return Err(AppError::Conflict(format!(
            "building \"{building}\" has no map yet: push one before its floor plans"
        )));
    };
    let floors: FloorIds = serde_json::from_str(&latest.body).map_err(|e| {
        AppError::Internal(format!("stored map of {building} no longer parses: {e}"))
    })?;
    if floors.floors.iter().any(|f| f.id == floor) {
        return Ok(());
    }
    let known: Vec<&str> = floors.floors.iter().map(|f| f.id.as_str()).collect();
    Err(AppError::NotFound(format!(
        "floor: building \"{building}\" has no floor \"{floor}\" in its latest map \
         (version {}; floors {known:?})",
        latest.info.version
    )))
}

/// Uploads (or replaces) a floor's plan (admin). The body is the image
/// (`Content-Type: image/png` or `image/svg+xml`), the query its
/// placement: the image's pixel `(u, v)` (from its top-left corner, `v`
/// down) lies at `(x_m, y_m) + R(rotation_deg) · (u · m_per_px, −v · m_per_px)`
/// on the floor. Bodies up to `--max-plan-bytes`, whatever
/// `--max-body-bytes` is.
#[utoipa::path(put, path = "/v1/buildings/{building}/floors/{floor}/plan", tag = "plans", operation_id = "put_plan",
    params(("building" = String, Path, description = "Building ID"),
        ("floor" = String, Path, description = "Floor ID of the latest map"), PlacementQuery),
    request_body(content = Vec<u8>, content_type = "image/png", description = "the image: image/png or image/svg+xml"),
    responses((status = 201, body = PlanInfo, description = "stored"), (status = 200, body = PlanInfo, description = "replaced the floor's plan"),
        (status = 400, body = ErrorBody, description = "placement missing or not a number"),
        (status = 403, body = ErrorBody), (status = 404, body = ErrorBody, description = "no such building or floor"),
        (status = 409, body = ErrorBody, description = "no map yet"),
        (status = 413, body = ErrorBody, description = "larger than --max-plan-bytes"),
        (status = 415, body = ErrorBody, description = "neither PNG nor SVG"),
        (status = 422, body = ErrorBody, description = "corrupt image, an SVG with script or external references, a bad placement")))]
pub async fn put(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path((building, floor)): Path<(String, String)>,
    query: Result<Query<PlacementQuery>, QueryRejection>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<PlanInfo>), AppError> {
    p.require_admin()?;
    let limit = state.config().max_plan_bytes;
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            AppError::PayloadTooLarge(format!(
                "plan: the image is larger than this server's {limit} bytes (--max-plan-bytes)"
            ))
        } else {
            AppError::BadRequest(format!("plan: {}", e.body_text()))
        }
    })?;
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let Some(media_type) = PlanMediaType::parse(content_type) else {
        return Err(AppError::UnsupportedMediaType(format!(
            "plan: Content-Type must be image/png or image/svg+xml, not {content_type:?}"
        )));
    };
    let Query(q) = query.map_err(|e| AppError::BadRequest(format!("plan: {}", e.body_text())))?;
    let Some(m_per_px) = q.m_per_px else {
        return Err(AppError::BadRequest(
            "plan: m_per_px: required (metres per image pixel, in the query)".into(),
        ));
    };
    let placement = PlanPlacement {
        m_per_px,
        x_m: q.x_m.unwrap_or(0.0),
        y_m: q.y_m.unwrap_or(0.0),
        rotation_deg: q.rotation_deg.unwrap_or(0.0),
    };
    require_floor(&state, &building, &floor).await?;
    // Decoding a large PNG takes a while: off the I/O threads.
    let (image, body, sha256) = tokio::task::spawn_blocking(move || {
        let image = check_plan(media_type, &body)?;
        let sha256 = hex::encode(Sha256::digest(&body));
        Ok::<_, crate::plan::PlanError>((image, body, sha256))
    })
    .await
    .map_err(|e| AppError::Internal(format!("plan check: {e}")))?
    .map_err(|e| AppError::Unprocessable(e.to_string()))?;
    check_placement(&placement, &image)
        .map_err(|e| AppError::Unprocessable(format!("plan: {e}")))?;
    let info = PlanInfo {
        building: building.clone(),
        floor: floor.clone(),
        media_type,
        width_px: image.width_px,
        height_px: image.height_px,
        m_per_px: placement.m_per_px,
        x_m: placement.x_m,
        y_m: placement.y_m,
        rotation_deg: placement.rotation_deg,
        size_bytes: body.len() as u64,
        sha256,
        created_ms: now_ms(),
    };
    let replaced = state
        .store()
        .put_plan(StoredPlan {
            info: info.clone(),
            body: body.to_vec(),
        })
        .await?;
    tracing::info!(building = %building, floor = %floor, media_type = media_type.as_str(),
        bytes = info.size_bytes, replaced, "floor plan stored");
    let status = if replaced {
        StatusCode::OK
    } else {
        StatusCode::CREATED
    };
    Ok((status, Json(info)))
}

/// The building's plans, without their images, by floor (any token of the
/// building).
#[utoipa::path(get, path = "/v1/buildings/{building}/plans", tag = "plans", operation_id = "list_plans",
    params(("building" = String, Path, description = "Building ID")),
    responses((status = 200, body = Vec<PlanInfo>), (status = 404, body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
) -> Result<Json<Vec<PlanInfo>>, AppError> {
    p.require(&building, None)?;
    Ok(Json(state.store().plans(building).await?))
}

/// A floor's plan image (any token of the building; `?token=` for an
/// `<img>`), with its `Content-Type`, an `ETag` (`If-None-Match` answers
/// 304) and a `Content-Security-Policy` under which an SVG runs nothing.
#[utoipa::path(get, path = "/v1/buildings/{building}/floors/{floor}/plan", tag = "plans", operation_id = "get_plan",
    params(("building" = String, Path, description = "Building ID"), ("floor" = String, Path, description = "Floor ID")),
    responses((status = 200, description = "the image (image/png or image/svg+xml); headers ETag, Content-Security-Policy, X-Content-Type-Options"),
        (status = 304, description = "If-None-Match named its ETag"), (status = 404, body = ErrorBody)))]
pub async fn get(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path((building, floor)): Path<(String, String)>,
    headers: HeaderMap,
) -> Result<Response, AppError> {
    p.require(&building, None)?;
    let plan = state.store().plan(building, floor).await?;
    let etag = plan.info.etag();
    let fresh = headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == etag || t.trim() == "*"));
    let mut response = if fresh {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        let mut r = plan.body.into_response();
        r.headers_mut().insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static(plan.info.media_type.as_str()),
        );
        r
    };
    let h = response.headers_mut();
    if let Ok(v) = HeaderValue::from_str(&etag) {
        h.insert(header::ETAG, v);
    }
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(PLAN_CSP),
    );
    // Behind a token: never in a shared cache, always revalidated.
    h.insert(
        header::CACHE_CONTROL,
        HeaderValue::from_static("private, no-cache"),
    );
    Ok(response)
}

/// Deletes a floor's plan (admin).
#[utoipa::path(delete, path = "/v1/buildings/{building}/floors/{floor}/plan", tag = "plans", operation_id = "delete_plan",
    params(("building" = String, Path, description = "Building ID"), ("floor" = String, Path, description = "Floor ID")),
    responses((status = 204), (status = 403, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn delete(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path((building, floor)): Path<(String, String)>,
) -> Result<StatusCode, AppError> {
    p.require_admin()?;
    state
        .store()
        .delete_plan(building.clone(), floor.clone())
        .await?;
    tracing::info!(building = %building, floor = %floor, "floor plan deleted");
    Ok(StatusCode::NO_CONTENT)
}
