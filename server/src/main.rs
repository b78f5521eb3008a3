//! The `retroloc-server` binary: configuration from flags and environment,
//! logs, the SQLite store in the data directory, serve until SIGINT/SIGTERM.

use std::sync::Arc;

use anyhow::{Context, Result};
use clap::Parser;
use retroloc_server::store::SqliteStore;
use retroloc_server::{AppState, Config, serve, shutdown};
use tracing_subscriber::EnvFilter;

// Every observation is answered with a few dozen small allocations (parsed
// detections, the fix, JSON text) from many threads; glibc's allocator
// spent about a tenth of the I/O threads' time on them under load
// (docs/PERFORMANCE.md).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[tokio::main]
async fn main() -> Result<()> {
    let config = Config::parse();
    config.validate().map_err(anyhow::Error::msg)?;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    if std::env::var("RETROLOC_LOG_FORMAT").is_ok_and(|v| v == "json") {
        tracing_subscriber::fmt()
            .json()
            .with_env_filter(filter)
            .init();
    } else {
        tracing_subscriber::fmt().with_env_filter(filter).init();
    }
    if config.admin_token.as_deref().is_none_or(str::is_empty) {
        tracing::warn!(
            "no admin token (--admin-token or RETROLOC_ADMIN_TOKEN): the admin API refuses every call"
        );
    }
    let store = SqliteStore::open(&config.data_dir)
        .with_context(|| format!("cannot open the store in {}", config.data_dir.display()))?;
    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .with_context(|| format!("cannot listen on {}", config.listen))?;
    tracing::info!(
        listen = %listener.local_addr()?,
        data_dir = %config.data_dir.display(),
        pool = config.pool_threads(),
        "retroloc-server ready"
    );
    let state = AppState::new(config, Arc::new(store));
    serve(listener, state, shutdown::signal())
        .await
        .context("server failed")?;
    tracing::info!("stopped");
    Ok(())
}
