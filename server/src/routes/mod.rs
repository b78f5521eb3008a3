//! The HTTP surface: [`app`] builds the router with its layers (trace,
//! timeout, body limit); one module per group of routes.

pub mod buildings;
pub mod coverage;
pub mod fixes;
pub mod geo;
pub mod health;
pub mod inspect;
pub mod locate;
pub mod maps;
pub mod me;
pub mod ops;
pub mod plans;
pub mod recordings;
pub mod web;
pub mod webhooks;
pub mod ws;
pub mod zones;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::StatusCode;
use axum::routing::{get, post, put};
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;
use utoipa::OpenApi;

use crate::state::AppState;

/// The OpenAPI document of the HTTP routes, generated from the handlers.
#[derive(OpenApi)]
#[openapi(
    info(
        title = "retroloc-server",
        description = "Indoor localization from retro-reflective ceiling markers. \
Authenticate with `Authorization: Bearer <token>`: the admin token manages buildings, maps and tokens; \
building tokens (role `submit` or `read`) act on their building only. WebSocket routes and messages: docs/PROTOCOL.md."
    ),
    paths(
        ops::livez,
        ops::readyz,
        ops::metrics,
        ops::openapi,
        buildings::list,
        buildings::create,
        buildings::get,
        buildings::delete,
        buildings::put_camera,
        buildings::create_token,
        buildings::list_tokens,
        buildings::delete_token,
        maps::push,
        maps::push_post,
        maps::latest,
        maps::versions,
        maps::version,
        inspect::diff,
        inspect::warnings,
        coverage::coverage,
        health::health,
        plans::put,
        plans::get,
        plans::delete,
        plans::list,
        locate::locate,
        locate::locate_pair,
        fixes::all,
        fixes::one,
        me::me,
        zones::occupants,
        geo::geojson,
        webhooks::create,
        webhooks::list,
        webhooks::delete,
        webhooks::deliveries,
        recordings::list,
        recordings::get,
        recordings::delete,
        ws::session,
        ws::feed,
        ws::events,
        web::index,
        web::asset,
        web::favicon,
    )
)]
pub struct ApiDoc;

/// The span of a request: method and path, never the query (browsers
/// carry their token there, `?token=`).
fn request_span(req: &axum::http::Request<axum::body::Body>) -> tracing::Span {
    tracing::debug_span!("request", method = %req.method(), path = %req.uri().path())
}

/// The floor-plan routes, with their own body limit (`--max-plan-bytes`,
/// whatever `--max-body-bytes` is): the handler reads the body through
/// axum's limit and names the setting when a plan is over it.
fn plan_routes(max_plan_bytes: usize) -> Router<AppState> {
    Router::new()
        .route(
            "/v1/buildings/{building}/floors/{floor}/plan",
            put(plans::put).get(plans::get).delete(plans::delete),
        )
        .layer(DefaultBodyLimit::max(max_plan_bytes))
}

/// The router of the whole server over `state`.
pub fn app(state: AppState) -> Router {
    let config = state.config();
    let body_limit = config.max_body_bytes;
    let timeout = config.request_timeout();
    Router::new()
        .route("/", get(web::index))
        .route("/app/{file}", get(web::asset))
        .route("/favicon.ico", get(web::favicon))
        .route("/livez", get(ops::livez))
        .route("/readyz", get(ops::readyz))
        .route("/metrics", get(ops::metrics))
        .route("/openapi.json", get(ops::openapi))
        .route(
            "/v1/buildings",
            get(buildings::list).post(buildings::create),
        )
        .route(
            "/v1/buildings/{building}",
            get(buildings::get).delete(buildings::delete),
        )
        .route(
            "/v1/buildings/{building}/camera",
            put(buildings::put_camera),
        )
        .route(
            "/v1/buildings/{building}/tokens",
            get(buildings::list_tokens).post(buildings::create_token),
        )
        .route(
            "/v1/buildings/{building}/tokens/{id}",
            axum::routing::delete(buildings::delete_token),
        )
        .route(
            "/v1/buildings/{building}/map",
            get(maps::latest).put(maps::push).post(maps::push_post),
        )
        .route("/v1/buildings/{building}/maps", get(maps::versions))
        .route(
            "/v1/buildings/{building}/maps/{version}",
            get(maps::version),
        )
        .route(
            "/v1/buildings/{building}/maps/{from}/diff/{to}",
            get(inspect::diff),
        )
        .route(
            "/v1/buildings/{building}/map/warnings",
            get(inspect::warnings),
        )
        .route("/v1/buildings/{building}/map/health", get(health::health))
        .route(
            "/v1/buildings/{building}/floors/{floor}/coverage",
            get(coverage::coverage),
        )
        .route("/v1/buildings/{building}/plans", get(plans::list))
        .route("/v1/buildings/{building}/locate", post(locate::locate))
        .route(
            "/v1/buildings/{building}/locate/pair",
            post(locate::locate_pair),
        )
        .route("/v1/buildings/{building}/fixes", get(fixes::all))
        .route("/v1/buildings/{building}/fixes/{user}", get(fixes::one))
        .route(
            "/v1/buildings/{building}/zones/{zone}/occupants",
            get(zones::occupants),
        )
        .route("/v1/buildings/{building}/geojson", get(geo::geojson))
        .route(
            "/v1/buildings/{building}/webhooks",
            get(webhooks::list).post(webhooks::create),
        )
        .route(
            "/v1/buildings/{building}/webhooks/{id}",
            axum::routing::delete(webhooks::delete),
        )
        .route(
            "/v1/buildings/{building}/webhooks/{id}/deliveries",
            get(webhooks::deliveries),
        )
        .route("/v1/buildings/{building}/recordings", get(recordings::list))
        .route(
            "/v1/buildings/{building}/recordings/{id}",
            get(recordings::get).delete(recordings::delete),
        )
        .route("/v1/buildings/{building}/feed", get(ws::feed))
        .route("/v1/buildings/{building}/events", get(ws::events))
        .route("/v1/session", get(ws::session))
        .route("/v1/me", get(me::me))
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(RequestBodyLimitLayer::new(body_limit))
        .merge(plan_routes(config.max_plan_bytes))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            timeout,
        ))
        .layer(axum::middleware::map_response(crate::error::json_errors))
        .layer(TraceLayer::new_for_http().make_span_with(request_span))
        .with_state(state)
}
