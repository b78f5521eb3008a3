//! The live feed of a building's fixes for services. A subscriber that lags
//! behind the broadcast is skipped ahead and told how many fixes it missed
//! (`{"type": "skipped"}`), never disconnected for it, and never slows the
//! others (each subscriber reads the broadcast at its own pace). The same
//! feed is offered as Server-Sent Events ([`events`]).

use std::sync::Arc;

use std::convert::Infallible;

use axum::extract::ws::Message;
use axum::response::sse::Event;
use futures_util::{Sink, Stream, StreamExt};
use tokio::sync::broadcast::error::RecvError;

use crate::auth::Principal;
use crate::limits::{ConnectionGuard, until_revoked};
use crate::state::{AppState, BuildingHub};
use crate::wsio::{close, code, linger, read_fault, send, until_set};
use retroloc_proto::wire::{ServerMessage, SkippedEvent};

/// Runs one subscriber until it leaves, the building is deleted, its
/// token is revoked or the server shuts down; `_slot` is its place among
/// its token's connections.
pub async fn run<W, R, E>(
    state: AppState,
    hub: Arc<BuildingHub>,
    principal: Principal,
    _slot: ConnectionGuard,
    mut sink: W,
    mut stream: R,
) where
    W: Sink<Message> + Unpin,
    R: Stream<Item = Result<Message, E>> + Unpin,
    E: Into<axum::Error>,
{
    let _task = state.shutdown().task();
    let metrics = crate::metrics::global();
    metrics.subscribers(1);
    let mut shutdown = state.shutdown().subscribe();
    let mut deleted = hub.deleted.subscribe();
    let mut revoked = state.revocations().watch();
    let mut rx = hub.feed.subscribe();
    loop {
        tokio::select! {
            biased;
            () = until_set(&mut shutdown) => {
                close(&mut sink, code::GOING_AWAY, "server shutting down").await;
                break;
            }
            () = until_set(&mut deleted) => {
                close(&mut sink, code::POLICY, "building deleted").await;
                break;
            }
            () = until_revoked(&principal, &mut revoked) => {
                close(&mut sink, code::POLICY, "token revoked").await;
                break;
            }
            msg = stream.next() => match msg {
                None | Some(Ok(Message::Close(_))) => break,
                Some(Err(e)) => {
                    let (c, reason) = read_fault(e);
                    if c != code::NORMAL {
                        close(&mut sink, c, &reason).await;
                        linger(&mut stream).await;
                    }
                    break;
                }
                Some(Ok(_)) => {}
            },
            fix = rx.recv() => {
                let out = match fix {
                    Ok(fix) => ServerMessage::Fix(fix),
                    Err(RecvError::Lagged(count)) => {
                        metrics.feed_skipped(count);
                        ServerMessage::Skipped { count }
                    }
                    Err(RecvError::Closed) => break,
                };
                if !send(&mut sink, &out).await {
                    break;
                }
            }
        }
    }
    metrics.subscribers(-1);
}

/// The feed as a stream of Server-Sent Events: `fix` events (a fix's
/// JSON) and `skipped` events (`{"count": n}`); it ends on shutdown,
/// deletion of the building or revocation of the token.
pub fn events(
    state: &AppState,
    hub: &BuildingHub,
    principal: Principal,
    slot: ConnectionGuard,
) -> impl Stream<Item = Result<Event, Infallible>> + Send + use<> {
    let metrics = crate::metrics::global();
    metrics.subscribers(1);
    let guard = Subscriber {
        _task: state.shutdown().task(),
        _slot: slot,
        principal,
        revoked: state.revocations().watch(),
    };
    let start = (
        hub.feed.subscribe(),
        state.shutdown().subscribe(),
        hub.deleted.subscribe(),
        guard,
    );
    futures_util::stream::unfold(
        start,
        |(mut rx, mut shutdown, mut deleted, mut guard)| async move {
            let event = tokio::select! {
                biased;
                () = until_set(&mut shutdown) => return None,
                () = until_set(&mut deleted) => return None,
                () = until_revoked(&guard.principal, &mut guard.revoked) => return None,
                fix = rx.recv() => match fix {
                    Ok(fix) => Event::default().event("fix").json_data(&*fix).ok()?,
                    Err(RecvError::Lagged(count)) => {
                        crate::metrics::global().feed_skipped(count);
                        Event::default().event("skipped").json_data(SkippedEvent { count }).ok()?
                    }
                    Err(RecvError::Closed) => return None,
                },
            };
            Some((Ok(event), (rx, shutdown, deleted, guard)))
        },
    )
}

/// An SSE subscriber while its stream lives: counted, holding its
/// connection place, watching its token.
struct Subscriber {
    _task: crate::shutdown::TaskGuard,
    _slot: ConnectionGuard,
    principal: Principal,
    revoked: tokio::sync::watch::Receiver<Arc<std::collections::HashSet<String>>>,
}

impl Drop for Subscriber {
    fn drop(&mut self) {
        crate::metrics::global().subscribers(-1);
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::state::FEED_CAPACITY;
    use crate::store::SqliteStore;
    use retroloc_proto::wire::FixOut;

    #[tokio::test]
    async fn lagging_subscriber_is_skipped_ahead_not_dropped() {
        let state = AppState::new(
            crate::Config::local(std::env::temp_dir()),
            Arc::new(SqliteStore::in_memory().unwrap()),
        );
        state
            .store()
            .create_building("b".into(), "B".into())
            .await
            .unwrap();
        let hub = state.hub("b").await.unwrap();
        // A subscriber that reads nothing until every fix is published.
        let (tx, mut rx) = tokio::sync::mpsc::channel::<Message>(1);
        let sink = Box::pin(futures_util::sink::unfold(
            tx,
            |tx, m: Message| async move {
                tx.send(m).await.map_err(|_| ())?;
                Ok::<_, ()>(tx)
            },
        ));
        let incoming = futures_util::stream::pending::<Result<Message, axum::Error>>();
        let slot = state.connections().acquire(&Principal::Admin).unwrap();
        let task = tokio::spawn(run(
            state.clone(),
            Arc::clone(&hub),
            Principal::Admin,
            slot,
            sink,
            incoming,
        ));
        while hub.feed.receiver_count() == 0 {
            tokio::task::yield_now().await;
        }
        let total = 3 * FEED_CAPACITY as u64;
        for seq in 0..total {
            hub.publish(Arc::new(FixOut::without_fix("b", 1, Some(seq), 0)));
        }
        let (mut fixes, mut skipped, mut notices) = (0u64, 0u64, 0);
        while fixes + skipped < total {
            let Ok(Some(Message::Text(t))) =
                tokio::time::timeout(Duration::from_secs(5), rx.recv()).await
            else {
                panic!("feed ended after {fixes} fixes and {skipped} skipped");
            };
            match serde_json::from_str::<ServerMessage>(t.as_str()).unwrap() {
                ServerMessage::Fix(_) => fixes += 1,
                ServerMessage::Skipped { count } => {
                    skipped += count;
                    notices += 1;
                }
                other => panic!("unexpected {other:?}"),
            }
        }
        assert!(
            notices >= 1 && skipped > 0,
            "{fixes} fixes, {skipped} skipped"
        );
        // Still subscribed: a later fix arrives.
        hub.publish(Arc::new(FixOut::without_fix("b", 1, Some(total), 0)));
        let Some(Message::Text(t)) = rx.recv().await else {
            panic!("feed ended")
        };
        assert!(t.as_str().contains(&format!("\"seq\":{total}")));
        state.shutdown().trigger();
        let mut last = None;
        while let Some(m) = rx.recv().await {
            last = Some(m);
        }
        assert!(matches!(last, Some(Message::Close(Some(f))) if f.code == code::GOING_AWAY));
        task.await.unwrap();
    }
}
