//! Integration tests of retroloc-server: the router through `oneshot`
//! (api), a real server on 127.0.0.1:0 with WebSocket clients (live), and
//! the binary killed with SIGKILL after a push (durability), one store
//! suite over SQLite and PostgreSQL (store_suite), replicas joined by NATS
//! (replicas); the web map's plans, map diff and warnings (inspector);
//! a floor's coverage (coverage); webhooks against real HTTP receivers (webhooks).

// Test helpers outside #[test] functions unwrap too.
#![allow(clippy::unwrap_used)]

mod api;
mod coverage;
mod durability;
mod failover;
mod geo;
mod health;
mod hostile;
mod inspector;
mod live;
mod mqtt;
mod recordings;
mod replicas;
mod services;
mod store_suite;
mod support;
mod webhooks;
mod zones;
