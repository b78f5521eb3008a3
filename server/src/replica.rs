//! How a replica stays in step with the others over the [`Bus`]:
//!
//! - **fixes**: each building a replica has loaded follows
//!   `retroloc.v1.fix.<building>` (arrays of fixes, see [`crate::bus`]);
//!   the other replicas' fixes enter its
//!   table of current fixes and its feed as if made here. A replica that
//!   loads a building asks the others for their current fixes of it
//!   (`retroloc.v1.current.<building>`) and merges the answers that come
//!   within [`CATCH_UP_WINDOW`], and, in the same window, their counts of
//!   the markers its fixes used (`retroloc.v1.seen.<building>`,
//!   [`crate::seen`]), so that its map warnings are theirs;
//! - **control** (`retroloc.v1.ctl`): a pushed map version is read from the
//!   shared store and swapped into the live sessions; a deleted building
//!   closes its sessions and feeds; a revoked token closes its connections;
//! - **reconciliation**: every [`RECONCILE_EVERY`] and at each
//!   reconnection to NATS, the replica compares what it holds with the
//!   store (map versions, deleted buildings, revoked tokens), so that a
//!   message missed while NATS was away is made good.

use std::sync::{Arc, Weak};
use std::time::Duration;

use axum::body::Bytes;
use futures_util::StreamExt;
use retroloc_proto::wire::{FixOut, SeenReport};

use crate::bus::{Bus, Control, current_subject, fix_subject, seen_subject};
use crate::state::{AppState, BuildingHub};
use crate::store::StoreError;

/// How long a replica that loads a building collects the others' current
/// fixes of it.
pub const CATCH_UP_WINDOW: Duration = Duration::from_millis(250);

/// How often a replica compares what it holds with the store.
pub const RECONCILE_EVERY: Duration = Duration::from_secs(10);

/// Fixes per answer to a current-fixes request (well under NATS's 1 MB
/// message limit).
const FIXES_PER_ANSWER: usize = 200;

/// Starts the replica's control listener and its reconciliation loop.
pub fn start(state: &AppState, bus: &Bus) {
    tokio::spawn(listen_control(state.clone(), bus.clone()));
    tokio::spawn(reconcile_loop(state.clone(), bus.clone()));
}

async fn listen_control(state: AppState, bus: Bus) {
    let mut sub = match bus.subscribe(crate::bus::CONTROL_SUBJECT.into()).await {
        Ok(s) => s,
        Err(e) => {
            tracing::error!(error = %e, "replica control: not following the other replicas");
            return;
        }
    };
    while let Some(msg) = sub.next().await {
        match serde_json::from_slice::<Control>(&msg.payload) {
            Ok(control) => apply(&state, control).await,
            Err(e) => tracing::warn!(error = %e, "replica control: malformed message ignored"),
        }
    }
}

/// Applies another replica's change here.
pub async fn apply(state: &AppState, control: Control) {
    match control {
        Control::MapPushed { building, version } => {
            if let Err(e) = state.reload_map(&building, Some(version)).await {
                tracing::warn!(building = %building, version, error = %e,
                    "map pushed on another replica not loaded yet; reconciliation retries");
            }
        }
        Control::CameraSet { building } => {
            if let Err(e) = state.reload_camera(&building).await {
                tracing::warn!(building = %building, error = %e, "camera set on another replica not loaded");
            }
        }
        Control::BuildingDeleted { building } => {
            state.drop_hub(&building);
            tracing::info!(building = %building, "building deleted on another replica");
        }
        Control::WebhooksChanged { building } => {
            if let Err(e) = state.reload_webhooks(&building).await {
                tracing::warn!(building = %building, error = %e,
                    "webhooks changed on another replica not reloaded");
            }
        }
        Control::TokenRevoked { token } => {
            state.revocations().revoke(&token);
            tracing::info!(token = %token, "token revoked on another replica");
        }
    }
}

async fn reconcile_loop(state: AppState, bus: Bus) {
    let mut tick = tokio::time::interval(RECONCILE_EVERY);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            () = bus.reconnected() => {}
        }
        if state.shutdown().is_triggered() {
            return;
        }
        if let Err(e) = reconcile(&state).await {
            tracing::debug!(error = %e, "reconciliation postponed");
        }
    }
}

/// Compares the loaded buildings (their map versions and webhooks) and the
/// open connections' tokens with the store, and applies what differs.
pub async fn reconcile(state: &AppState) -> Result<(), StoreError> {
    for (building, loaded) in state.loaded_versions() {
        match state.store().building(building.clone()).await {
            Err(StoreError::NotFound(_)) => state.drop_hub(&building),
            Err(e) => return Err(e),
            Ok(b) => {
                if b.map_version.unwrap_or(0) > loaded.unwrap_or(0) {
                    if let Err(e) = state.reload_map(&building, b.map_version).await {
                        tracing::warn!(building = %building, error = %e, "map not reloaded");
                    }
                }
                // A webhook change missed while cut off from the others.
                if let Err(e) = state.reload_webhooks(&building).await {
                    tracing::warn!(building = %building, error = %e, "webhooks not reloaded");
                }
            }
        }
    }
    let open = state.connections().open_tokens();
    if !open.is_empty() {
        let existing = state.store().existing_tokens(open.clone()).await?;
        for token in open.iter().filter(|t| !existing.contains(t)) {
            state.revocations().revoke(token);
        }
    }
    Ok(())
}

/// Follows a building's fixes from the other replicas and answers their
/// requests for its current fixes and its marker counts, while its hub
/// lives; first asks them for theirs.
pub async fn follow(bus: Bus, building: String, hub: Weak<BuildingHub>) {
    let (fixes, asks, seen_asks) = match (
        bus.subscribe(fix_subject(&building)).await,
        bus.subscribe(current_subject(&building)).await,
        bus.subscribe(seen_subject(&building)).await,
    ) {
        (Ok(f), Ok(a), Ok(s)) => (f, a, s),
        (Err(e), _, _) | (_, Err(e), _) | (_, _, Err(e)) => {
            tracing::warn!(building = %building, error = %e, "not following the other replicas' fixes");
            mark_caught_up(&hub);
            return;
        }
    };
    let Some(deleted) = hub.upgrade().map(|h| h.deleted.subscribe()) else {
        return;
    };
    // The fixes are served while the others answer: a report of marker
    // counts merged on arrival then already holds the fixes received here
    // before it (a merge takes the larger count), not a backlog that would
    // be counted a second time after it.
    tokio::join!(
        serve(&bus, fixes, asks, seen_asks, Weak::clone(&hub), deleted),
        catch_up(&bus, &building, &hub),
    );
}

async fn serve(
    bus: &Bus,
    mut fixes: async_nats::Subscriber,
    mut asks: async_nats::Subscriber,
    mut seen_asks: async_nats::Subscriber,
    hub: Weak<BuildingHub>,
    mut deleted: tokio::sync::watch::Receiver<bool>,
) {
    loop {
        tokio::select! {
            () = crate::wsio::until_set(&mut deleted) => break,
            msg = fixes.next() => {
                let (Some(msg), Some(hub)) = (msg, hub.upgrade()) else { break };
                match serde_json::from_slice::<Vec<FixOut>>(&msg.payload) {
                    Ok(list) => {
                        for fix in list {
                            crate::metrics::global().bus_received();
                            hub.receive(Arc::new(fix));
                        }
                    }
                    Err(e) => tracing::warn!(error = %e, "malformed fixes from another replica ignored"),
                }
            }
            ask = asks.next() => {
                let (Some(ask), Some(hub)) = (ask, hub.upgrade()) else { break };
                if let Some(reply) = ask.reply {
                    answer_current(bus, reply.to_string(), &hub);
                }
            }
            ask = seen_asks.next() => {
                let (Some(ask), Some(hub)) = (ask, hub.upgrade()) else { break };
                if let (Some(reply), Ok(body)) = (ask.reply, serde_json::to_vec(&hub.seen.snapshot())) {
                    bus.send(reply.to_string(), Bytes::from(body));
                }
            }
        }
    }
    let _ = fixes.unsubscribe().await;
    let _ = asks.unsubscribe().await;
    let _ = seen_asks.unsubscribe().await;
}

/// Sends this replica's current fixes of a building, in chunks.
fn answer_current(bus: &Bus, reply: String, hub: &BuildingHub) {
    let Ok(current) = hub.current_fixes() else {
        return;
    };
    for chunk in current.chunks(FIXES_PER_ANSWER) {
        let list: Vec<&FixOut> = chunk.iter().map(|f| &**f).collect();
        if let Ok(body) = serde_json::to_vec(&list) {
            bus.send(reply.clone(), Bytes::from(body));
        }
    }
}

/// Asks every other replica on `subject` and hands each answer that comes
/// within [`CATCH_UP_WINDOW`] to `each`.
async fn ask_all(bus: &Bus, subject: String, mut each: impl FnMut(&[u8]) -> bool) {
    let client = bus.client();
    let inbox = client.new_inbox();
    let answers = client.subscribe(inbox.clone()).await;
    let asked = client
        .publish_with_reply(subject, inbox, Bytes::new())
        .await;
    if let (Ok(mut answers), Ok(())) = (answers, asked) {
        let deadline = tokio::time::Instant::now() + CATCH_UP_WINDOW;
        while let Ok(Some(msg)) = tokio::time::timeout_at(deadline, answers.next()).await {
            // A status (NATS's "no responders") is not an answer.
            if msg.status.is_some() {
                continue;
            }
            if !each(&msg.payload) {
                break;
            }
        }
        let _ = answers.unsubscribe().await;
    }
}

/// Asks the other replicas for their current fixes of a building and
/// their marker counts, and merges what arrives within
/// [`CATCH_UP_WINDOW`].
async fn catch_up(bus: &Bus, building: &str, hub: &Weak<BuildingHub>) {
    let current = ask_all(bus, current_subject(building), |payload| {
        let Some(hub) = hub.upgrade() else {
            return false;
        };
        if let Ok(list) = serde_json::from_slice::<Vec<FixOut>>(payload) {
            for fix in list {
                hub.merge(Arc::new(fix));
            }
        }
        true
    });
    let seen = ask_all(bus, seen_subject(building), |payload| {
        let Some(hub) = hub.upgrade() else {
            return false;
        };
        match serde_json::from_slice::<SeenReport>(payload) {
            Ok(report) => hub.seen.merge(&report),
            Err(e) => {
                tracing::warn!(error = %e, "malformed marker counts from another replica ignored")
            }
        }
        true
    });
    tokio::join!(current, seen);
    mark_caught_up(hub);
}

fn mark_caught_up(hub: &Weak<BuildingHub>) {
    if let Some(hub) = hub.upgrade() {
        hub.caught_up.send_replace(true);
    }
}
