//! Current fixes of a building's users, over HTTP (`read`).

use axum::Json;
use axum::extract::{Path, State};

use crate::auth::Auth;
use crate::error::{AppError, ErrorBody};
use crate::state::AppState;
use crate::store::Role;
use retroloc_proto::wire::{FixOut, FixesOut};

/// The current fix of every user of the building, by user (fixes older
/// than the server's `--user-ttl-s` are forgotten).
#[utoipa::path(get, path = "/v1/buildings/{building}/fixes", tag = "fixes",
    params(("building" = String, Path, description = "Building ID")),
    responses((status = 200, body = FixesOut), (status = 403, body = ErrorBody)))]
pub async fn all(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
) -> Result<Json<FixesOut>, AppError> {
    p.require(&building, Some(Role::Read))?;
    let hub = state.hub(&building).await?;
    hub.wait_caught_up().await;
    let mut fixes: Vec<FixOut> = hub
        .current_fixes()?
        .iter()
        .map(|f| FixOut::clone(f))
        .collect();
    fixes.sort_by(|a, b| a.user.cmp(&b.user));
    Ok(Json(FixesOut { building, fixes }))
}

/// The current fix of one user.
#[utoipa::path(get, path = "/v1/buildings/{building}/fixes/{user}", tag = "fixes",
    params(("building" = String, Path, description = "Building ID"), ("user" = String, Path, description = "User ID")),
    responses((status = 200, body = FixOut), (status = 404, body = ErrorBody)))]
pub async fn one(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path((building, user)): Path<(String, String)>,
) -> Result<Json<FixOut>, AppError> {
    p.require(&building, Some(Role::Read))?;
    let hub = state.hub(&building).await?;
    hub.wait_caught_up().await;
    let fix = hub.current_fix(&user)?.map(|f| FixOut::clone(&f));
    fix.map(Json).ok_or_else(|| {
        AppError::NotFound(format!(
            "user \"{user}\" has no fix in building \"{building}\""
        ))
    })
}
