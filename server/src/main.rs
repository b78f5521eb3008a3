//! The `retroloc-server` binary: configuration from flags and environment,
//! logs, the store (SQLite in the data directory, or the PostgreSQL of
//! `--database-url`), NATS for replicas (`--nats-url`), serve until
//! SIGINT/SIGTERM.

use std::sync::Arc;

use anyhow::{Context, Result};
use clap::Parser;
use retroloc_server::bus::Bus;
use retroloc_server::store::{MapStore, PostgresStore, SqliteStore};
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
    let store = open_store(&config).await?;
    let bus = match config.nats_url.as_deref() {
        Some(url) => Some(Bus::connect(url).await?),
        None => None,
    };
    // Before the port opens: a SIGTERM from then on shuts down gracefully.
    let stop = shutdown::signal();
    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .with_context(|| format!("cannot listen on {}", config.listen))?;
    tracing::info!(
        listen = %listener.local_addr()?,
        store = if config.database_url.is_some() { "postgres" } else { "sqlite" },
        nats = bus.is_some(),
        pool = config.pool_threads(),
        "retroloc-server ready"
    );
    let state = AppState::with_bus(config, store, bus);
    state.start_replication();
    serve(listener, state, stop)
        .await
        .context("server failed")?;
    tracing::info!("stopped");
    Ok(())
}

/// How long the server waits at start for PostgreSQL to answer.
const DATABASE_WAIT: std::time::Duration = std::time::Duration::from_secs(60);

/// The store the configuration names: PostgreSQL (waited for, at most
/// [`DATABASE_WAIT`], so that replicas may start before the database) or
/// SQLite in the data directory.
async fn open_store(config: &Config) -> Result<Arc<dyn MapStore>> {
    let Some(url) = config.database_url.as_deref() else {
        let store = SqliteStore::open(&config.data_dir)
            .with_context(|| format!("cannot open the store in {}", config.data_dir.display()))?;
        return Ok(Arc::new(store));
    };
    let start = std::time::Instant::now();
    loop {
        match PostgresStore::connect(url).await {
            Ok(store) => return Ok(Arc::new(store)),
            Err(e @ retroloc_server::store::StoreError::Unavailable(_))
                if start.elapsed() < DATABASE_WAIT =>
            {
                tracing::warn!(error = %e, "database not answering yet; retrying");
                tokio::time::sleep(std::time::Duration::from_secs(1)).await;
            }
            Err(e) => return Err(e).context("cannot open the PostgreSQL store"),
        }
    }
}
