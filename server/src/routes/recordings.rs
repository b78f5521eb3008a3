//! A building's session recordings (admin): listing, download and
//! deletion (docs/PROTOCOL.md, "Recordings"). A session records when its
//! hello asks (`"record": true`); `retroloc survey` reads the download.

use axum::Json;
use axum::extract::{Path, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

use crate::auth::Auth;
use crate::error::{AppError, ErrorBody};
use crate::state::AppState;
use retroloc_proto::wire::RecordingList;

/// The media type of a recording's lines: one JSON object a line.
pub const NDJSON: &str = "application/x-ndjson";

/// The recordings of a building, oldest first, without their lines
/// (admin).
#[utoipa::path(get, path = "/v1/buildings/{building}/recordings", tag = "recordings", operation_id = "list_recordings",
    params(("building" = String, Path, description = "Building ID")),
    responses((status = 200, body = RecordingList), (status = 404, body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
) -> Result<Json<RecordingList>, AppError> {
    p.require_admin()?;
    Ok(Json(RecordingList {
        recordings: state.store().recordings(building).await?,
    }))
}

/// A recording's lines (admin): FORMATS.md §8 lines, one per observation
/// the session answered, in order; `retroloc survey FILE` reads them. The
/// headers say how far it is: `X-Recording-Observations`,
/// `X-Recording-Ended` (`true` once the session has ended) and
/// `X-Recording-Truncated`.
#[utoipa::path(get, path = "/v1/buildings/{building}/recordings/{id}", tag = "recordings", operation_id = "get_recording",
    params(("building" = String, Path, description = "Building ID"), ("id" = String, Path, description = "Recording ID")),
    responses((status = 200, content_type = "application/x-ndjson", body = String,
            description = "the lines; headers X-Recording-Observations, X-Recording-Ended, X-Recording-Truncated"),
        (status = 404, body = ErrorBody)))]
pub async fn get(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path((building, id)): Path<(String, String)>,
) -> Result<Response, AppError> {
    p.require_admin()?;
    let (info, lines) = state.store().recording(building, id).await?;
    let mut res = lines.into_response();
    let headers = res.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(NDJSON));
    headers.insert(
        "x-recording-observations",
        HeaderValue::from(info.observations),
    );
    let flag = |b: bool| HeaderValue::from_static(if b { "true" } else { "false" });
    headers.insert("x-recording-ended", flag(info.ended));
    headers.insert("x-recording-truncated", flag(info.truncated));
    Ok(res)
}

/// Deletes a recording with its lines (admin); a session still recording
/// into it stops storing lines.
#[utoipa::path(delete, path = "/v1/buildings/{building}/recordings/{id}", tag = "recordings", operation_id = "delete_recording",
    params(("building" = String, Path, description = "Building ID"), ("id" = String, Path, description = "Recording ID")),
    responses((status = 204), (status = 404, body = ErrorBody)))]
pub async fn delete(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path((building, id)): Path<(String, String)>,
) -> Result<StatusCode, AppError> {
    p.require_admin()?;
    state
        .store()
        .delete_recording(building.clone(), id.clone())
        .await?;
    tracing::info!(building = %building, recording = %id, "recording deleted");
    Ok(StatusCode::NO_CONTENT)
}
