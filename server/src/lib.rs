//! retroloc-server: the localization service. Buildings and their maps in a
//! store, wearables in WebSocket sessions (or stateless locate calls),
//! positions for services over HTTP and a live feed.
//!
//! Layers: [`routes::app`] is the router over an [`AppState`] (drive it
//! with `tower::ServiceExt::oneshot`); [`session`] and [`feed`] are
//! generic over `Sink`/`Stream`; [`serve`] runs it all on a listener with
//! graceful shutdown. The wire protocol is documented in docs/PROTOCOL.md.

pub mod auth;
pub mod bus;
pub mod config;
pub mod engine;
pub mod error;
pub mod feed;
pub mod health;
pub mod limits;
pub mod metrics;
pub mod mqtt;
pub mod occupancy;
pub mod openapi;
pub mod plan;
pub mod pool;
pub mod recorder;
pub mod replica;
pub mod routes;
pub mod seen;
pub mod session;
pub mod shutdown;
pub mod state;
pub mod store;
pub mod throttle;
pub mod webhooks;
pub mod wsio;

use std::future::{Future, IntoFuture};
use std::time::Duration;

pub use config::Config;
pub use error::AppError;
pub use routes::app;
pub use state::AppState;

/// How long shutdown waits for WebSocket tasks to send their close frames.
pub const DRAIN_TIMEOUT: Duration = Duration::from_secs(5);

/// Serves `state` on `listener` until `signal` resolves; then closes every
/// WebSocket session and feed with a close frame (1001) and waits for
/// them and for the HTTP requests under way, at most [`DRAIN_TIMEOUT`]:
/// a client that reads too slowly to finish (an SSE stream read a byte a
/// second) is cut off then, so shutdown always ends.
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: AppState,
    signal: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let shutdown = state.shutdown().clone();
    let trigger = shutdown.clone();
    let server = axum::serve(listener, app(state))
        .with_graceful_shutdown(async move {
            signal.await;
            tracing::info!("shutting down: closing sessions");
            trigger.trigger();
        })
        .into_future();
    let mut stopping = shutdown.subscribe();
    let deadline = async move {
        wsio::until_set(&mut stopping).await;
        tokio::time::sleep(DRAIN_TIMEOUT).await;
    };
    tokio::select! {
        served = server => served?,
        () = deadline => {
            tracing::warn!(
                "connections still open {} s after the shutdown began: cut off",
                DRAIN_TIMEOUT.as_secs()
            );
            return Ok(());
        }
    }
    shutdown.drain(DRAIN_TIMEOUT).await;
    Ok(())
}
