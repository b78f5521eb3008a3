//! The stateless locate endpoints: one observation in (detections as JSON,
//! or a frame pair in the binary layout of `frames`), one fix out.

use std::sync::Arc;
use std::time::Instant;

use axum::Json;
use axum::body::Bytes;
use axum::extract::{FromRequest, Multipart, Path, Query, Request, State};
use axum::http::header;
use retroloc_core::CameraModel;
use serde::Deserialize;

use crate::auth::Auth;
use crate::engine::{Engine, LiveMap, Observation, ObservationData};
use crate::error::{AppError, ErrorBody, parse_json};
use crate::limits::FrameLimits;
use crate::state::{AppState, BuildingHub};
use crate::store::{Role, now_ms};
use retroloc_proto::wire::{FixOut, LocateRequest, check_user};
use retroloc_proto::wire::{PairFrames, PairMessage};

fn live_map(hub: &BuildingHub, building: &str) -> Result<Arc<LiveMap>, AppError> {
    hub.map
        .borrow()
        .clone()
        .ok_or_else(|| AppError::Conflict(format!("building \"{building}\" has no map yet")))
}

async fn answer(
    state: &AppState,
    hub: &BuildingHub,
    live: Arc<LiveMap>,
    camera: Arc<CameraModel>,
    obs: Observation,
    user: Option<String>,
) -> Result<FixOut, AppError> {
    let started = Instant::now();
    let solver = state.config().solver_config();
    let result = state
        .pool()
        .run(move || Engine::with_solver(false, solver).process(&live, &camera, obs))
        .await
        .map_err(|e| AppError::Internal(e.to_string()))?;
    let metrics = crate::metrics::global();
    metrics.observation();
    metrics.solve_latency(started.elapsed());
    let mut fix = result.map_err(|e| AppError::Unprocessable(e.to_string()))?;
    metrics.answer(fix.position_m.is_some());
    if let Some(user) = user {
        fix.user = Some(user);
        hub.publish(Arc::new(fix.clone()));
    }
    Ok(fix)
}

/// Locates one observation given as detections (`submit`).
#[utoipa::path(post, path = "/v1/buildings/{building}/locate", tag = "locate",
    params(("building" = String, Path, description = "Building ID")),
    request_body = LocateRequest,
    responses((status = 200, body = FixOut), (status = 400, body = ErrorBody), (status = 409, body = ErrorBody, description = "no map yet"),
        (status = 422, body = ErrorBody)))]
pub async fn locate(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
    body: Bytes,
) -> Result<Json<FixOut>, AppError> {
    p.require(&building, Some(Role::Submit))?;
    let req: LocateRequest = parse_json("body", &body)?;
    let hub = state.hub(&building).await?;
    let live = live_map(&hub, &building)?;
    if let Some(user) = &req.user {
        check_user(user, "body.user").map_err(|e| AppError::BadRequest(e.to_string()))?;
    }
    let camera = match &req.camera {
        Some(c) => Arc::new(
            state
                .config()
                .frame_limits()
                .camera_from_file(c, "body.camera")
                .map_err(AppError::Unprocessable)?,
        ),
        None => hub.default_camera().ok_or_else(|| {
            AppError::Unprocessable(
                "body.camera: required (the building has no default camera)".into(),
            )
        })?,
    };
    let obs = Observation {
        seq: None,
        capture_ms: req.capture_ms.unwrap_or_else(now_ms),
        data: ObservationData::Detections(req.detections),
    };
    Ok(Json(
        answer(&state, &hub, live, camera, obs, req.user).await?,
    ))
}

/// Query of the frame-pair locate.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct PairQuery {
    /// If given, the fix becomes this user's current fix and goes to the
    /// live feed (1 to 128 bytes).
    #[param(min_length = 1, max_length = 128)]
    pub user: Option<String>,
}

/// Locates one frame pair (`submit`). The body is either a pair message
/// (`application/octet-stream`, see docs/PROTOCOL.md) or
/// `multipart/form-data` with the files `on` and `off` (PNG or PGM) and
/// optional fields `camera` (camera.json), `capture_ms`, `seq`. The camera
/// is the building's default unless the form carries one.
#[utoipa::path(post, path = "/v1/buildings/{building}/locate/pair", tag = "locate",
    params(("building" = String, Path, description = "Building ID"), PairQuery),
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "pair message (RLP1), or multipart/form-data with files on, off"),
    responses((status = 200, body = FixOut), (status = 400, body = ErrorBody), (status = 409, body = ErrorBody, description = "no map yet"), (status = 422, body = ErrorBody)))]
pub async fn locate_pair(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
    Query(q): Query<PairQuery>,
    req: Request,
) -> Result<Json<FixOut>, AppError> {
    p.require(&building, Some(Role::Submit))?;
    if let Some(user) = &q.user {
        check_user(user, "query.user").map_err(|e| AppError::BadRequest(e.to_string()))?;
    }
    let hub = state.hub(&building).await?;
    let live = live_map(&hub, &building)?;
    let multipart = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("multipart/form-data"));
    let (msg, camera) = if multipart {
        let form = Multipart::from_request(req, &state)
            .await
            .map_err(|e| AppError::BadRequest(format!("form: {}", e.body_text())))?;
        read_form(form, &hub, state.config().frame_limits()).await?
    } else {
        let body = Bytes::from_request(req, &state)
            .await
            .map_err(|e| AppError::PayloadTooLarge(format!("body: {}", e.body_text())))?;
        let msg = PairMessage::parse(&body).map_err(|e| AppError::BadRequest(e.to_string()))?;
        (msg, default_camera(&hub)?)
    };
    let obs = Observation {
        seq: Some(msg.seq),
        capture_ms: if msg.capture_ms == 0 {
            now_ms()
        } else {
            msg.capture_ms
        },
        data: ObservationData::Pair(msg),
    };
    Ok(Json(answer(&state, &hub, live, camera, obs, q.user).await?))
}

fn default_camera(hub: &BuildingHub) -> Result<Arc<CameraModel>, AppError> {
    hub.default_camera().ok_or_else(|| {
        AppError::Unprocessable(
            "camera: the building has no default camera (PUT .../camera)".into(),
        )
    })
}

/// Reads the multipart form of a frame pair.
async fn read_form(
    mut form: Multipart,
    hub: &BuildingHub,
    limits: FrameLimits,
) -> Result<(PairMessage, Arc<CameraModel>), AppError> {
    let (mut on, mut off, mut camera, mut capture_ms, mut seq) = (None, None, None, 0u64, 0u64);
    while let Some(field) = form
        .next_field()
        .await
        .map_err(|e| AppError::BadRequest(format!("form: {}", e.body_text())))?
    {
        let name = field.name().unwrap_or_default().to_string();
        let data = field
            .bytes()
            .await
            .map_err(|e| AppError::BadRequest(format!("form.{name}: {}", e.body_text())))?;
        let text = || String::from_utf8_lossy(&data).trim().to_string();
        let number = |what: &str| {
            text()
                .parse::<u64>()
                .map_err(|e| AppError::BadRequest(format!("form.{what}: {e}")))
        };
        match name.as_str() {
            "on" => on = Some(data.to_vec()),
            "off" => off = Some(data.to_vec()),
            "camera" => {
                let c = limits
                    .camera_from_text(&text(), "form.camera")
                    .map_err(AppError::Unprocessable)?;
                camera = Some(Arc::new(c));
            }
            "capture_ms" => capture_ms = number("capture_ms")?,
            "seq" => seq = number("seq")?,
            other => {
                return Err(AppError::BadRequest(format!(
                    "form.{other}: unknown field (on, off, camera, capture_ms, seq)"
                )));
            }
        }
    }
    let on =
        on.ok_or_else(|| AppError::BadRequest("form.on: missing (the LED-on frame)".into()))?;
    let off =
        off.ok_or_else(|| AppError::BadRequest("form.off: missing (the LED-off frame)".into()))?;
    let camera = match camera {
        Some(c) => c,
        None => default_camera(hub)?,
    };
    let msg = PairMessage {
        capture_ms,
        seq,
        width: camera.width,
        height: camera.height,
        frames: PairFrames::files(on, off),
    };
    Ok((msg, camera))
}
