//! retroloc-server: the localization service. Buildings and their maps in a
//! store, wearables in WebSocket sessions (or stateless locate calls),
//! positions for services over HTTP and a live feed.
//!
//! Layers: [`routes::app`] is the router over an [`AppState`] (drive it
//! with `tower::ServiceExt::oneshot`); [`session`] and [`feed`] are
//! generic over `Sink`/`Stream`; [`serve`] runs it all on a listener with
//! graceful shutdown. The wire protocol is documented in docs/PROTOCOL.md.

pub mod auth;
pub mod config;
pub mod engine;
pub mod error;
pub mod feed;
pub mod frames;
pub mod metrics;
pub mod pool;
pub mod routes;
pub mod session;
pub mod shutdown;
pub mod state;
pub mod store;
pub mod wire;
pub mod wsio;

use std::future::Future;
use std::time::Duration;

pub use config::Config;
pub use error::AppError;
pub use routes::app;
pub use state::AppState;

/// How long shutdown waits for WebSocket tasks to send their close frames.
pub const DRAIN_TIMEOUT: Duration = Duration::from_secs(5);

/// Serves `state` on `listener` until `signal` resolves; then closes every
/// WebSocket session and feed with a close frame (1001) and waits for them
/// (at most [`DRAIN_TIMEOUT`]).
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: AppState,
    signal: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let shutdown = state.shutdown().clone();
    let trigger = shutdown.clone();
    axum::serve(listener, app(state))
        .with_graceful_shutdown(async move {
            signal.await;
            tracing::info!("shutting down: closing sessions");
            trigger.trigger();
        })
        .await?;
    shutdown.drain(DRAIN_TIMEOUT).await;
    Ok(())
}
