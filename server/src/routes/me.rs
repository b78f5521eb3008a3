//! `GET /v1/me`: who the calling token is and which buildings it may read
//! (the web map signs in with it).

use axum::Json;
use axum::extract::State;
use retroloc_proto::wire::{Building, Me};

use crate::auth::{Auth, Principal};
use crate::error::{AppError, ErrorBody};
use crate::state::AppState;

/// The calling token: admin or its building's role, and the buildings it
/// may read.
#[utoipa::path(get, path = "/v1/me", tag = "buildings",
    responses((status = 200, body = Me), (status = 401, body = ErrorBody, description = "no token, or one that is wrong or revoked")))]
pub async fn me(State(state): State<AppState>, Auth(p): Auth) -> Result<Json<Me>, AppError> {
    let store = state.store();
    Ok(Json(match p {
        Principal::Admin => Me {
            admin: true,
            role: None,
            buildings: store
                .list_buildings()
                .await?
                .into_iter()
                .map(Building::from)
                .collect(),
        },
        Principal::Building { building, role, .. } => Me {
            admin: false,
            role: Some(role),
            buildings: vec![store.building(building).await?.into()],
        },
    }))
}
