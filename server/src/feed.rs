//! The live feed of a building's fixes for services. A subscriber that lags
//! behind the broadcast is skipped ahead and told how many fixes it missed
//! (`{"type": "skipped"}`), never disconnected for it, and never slows the
//! others (each subscriber reads the broadcast at its own pace). The same
//! feed is offered as Server-Sent Events ([`events`]). A subscriber may
//! ask for each user's fixes at most so many times a second (`?max_hz=`,
//! [`Throttle`]).

use std::collections::VecDeque;
use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::Message;
use axum::response::sse::Event;
use futures_util::{Sink, SinkExt, Stream, StreamExt};
use tokio::sync::broadcast::error::{RecvError, TryRecvError};

use crate::auth::Principal;
use crate::limits::{ConnectionGuard, until_revoked};
use crate::state::{AppState, BuildingHub};
use crate::throttle::{MAX_BATCH, Throttle};
use crate::wsio::{close, code, linger, queue, read_fault, send, until_set};
use retroloc_proto::wire::{FixOut, ServerMessage, SkippedEvent};

/// The ticks of `throttle`, or none (an interval that is never polled).
fn ticks(throttle: Option<&Throttle>) -> tokio::time::Interval {
    let period = throttle.map_or(Duration::from_secs(3600), Throttle::period);
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    tick
}

/// Runs one subscriber until it leaves, the building is deleted, its
/// token is revoked or the server shuts down; `_slot` is its place among
/// its token's connections. With `throttle`, each user's fixes go out at
/// its rate, batched in `fixes` messages if it says so (at most
/// [`MAX_BATCH`] fixes each).
pub async fn run<W, R, E>(
    state: AppState,
    hub: Arc<BuildingHub>,
    principal: Principal,
    _slot: ConnectionGuard,
    mut throttle: Option<Throttle>,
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
    let mut tick = ticks(throttle.as_ref());
    'feed: loop {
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
            _ = tick.tick(), if throttle.is_some() => {
                let batch = throttle.as_ref().is_some_and(Throttle::batch);
                let due = throttle.as_mut().map(Throttle::drain).unwrap_or_default();
                if batch {
                    for chunk in due.chunks(MAX_BATCH) {
                        let out = ServerMessage::Fixes { fixes: chunk.to_vec() };
                        if !send(&mut sink, &out).await {
                            break 'feed;
                        }
                    }
                } else {
                    for fix in due {
                        if !send(&mut sink, &ServerMessage::Fix(fix)).await {
                            break 'feed;
                        }
                    }
                }
            }
            item = rx.recv() => {
                // What else is waiting goes out in the same write: one
                // socket write per burst, not per fix.
                let mut next = Some(item);
                let mut queued = 0;
                while let Some(item) = next.take() {
                    match outgoing(item, throttle.as_mut()) {
                        Outgoing::Send(out) => {
                            if !queue(&mut sink, &out).await {
                                break 'feed;
                            }
                            queued += 1;
                        }
                        Outgoing::Nothing => {}
                        Outgoing::End => break 'feed,
                    }
                    if queued < WRITE_BURST {
                        next = match rx.try_recv() {
                            Ok(m) => Some(Ok(m)),
                            Err(TryRecvError::Lagged(count)) => Some(Err(RecvError::Lagged(count))),
                            Err(TryRecvError::Empty | TryRecvError::Closed) => None,
                        };
                    }
                }
                if queued > 0 && sink.flush().await.is_err() {
                    break;
                }
            }
        }
    }
    metrics.subscribers(-1);
}

/// At most this many messages of the feed go out in one write.
const WRITE_BURST: usize = 64;

/// What one item of the broadcast makes of a subscriber's feed.
enum Outgoing {
    /// A message to send.
    Send(ServerMessage),
    /// Nothing now (a fix the throttle holds).
    Nothing,
    /// The feed is over (the broadcast closed).
    End,
}

/// The message for `item` of the broadcast: a fix (through `throttle`,
/// when there is one), an event (never held back), or how many fixes a
/// lagging subscriber missed.
fn outgoing(item: Result<ServerMessage, RecvError>, throttle: Option<&mut Throttle>) -> Outgoing {
    match item {
        Ok(ServerMessage::Fix(fix)) => match throttle {
            Some(t) => t.offer(fix).map_or(Outgoing::Nothing, |fix| {
                Outgoing::Send(ServerMessage::Fix(fix))
            }),
            None => Outgoing::Send(ServerMessage::Fix(fix)),
        },
        Ok(event) => Outgoing::Send(event),
        Err(RecvError::Lagged(count)) => {
            crate::metrics::global().feed_skipped(count);
            Outgoing::Send(ServerMessage::Skipped { count })
        }
        Err(RecvError::Closed) => Outgoing::End,
    }
}

/// The feed as a stream of Server-Sent Events: `fix` events (a fix's
/// JSON) and `skipped` events (`{"count": n}`); it ends on shutdown,
/// deletion of the building or revocation of the token. With `throttle`,
/// each user's fixes go out at its rate.
pub fn events(
    state: &AppState,
    hub: &BuildingHub,
    principal: Principal,
    slot: ConnectionGuard,
    throttle: Option<Throttle>,
) -> impl Stream<Item = Result<Event, Infallible>> + Send + use<> {
    let metrics = crate::metrics::global();
    metrics.subscribers(1);
    let guard = Subscriber {
        _task: state.shutdown().task(),
        _slot: slot,
        principal,
        revoked: state.revocations().watch(),
    };
    let start = SseState {
        tick: ticks(throttle.as_ref()),
        rx: hub.feed.subscribe(),
        shutdown: state.shutdown().subscribe(),
        deleted: hub.deleted.subscribe(),
        guard,
        throttle,
        due: VecDeque::new(),
    };
    futures_util::stream::unfold(start, |mut s| async move {
        let event = loop {
            if let Some(fix) = s.due.pop_front() {
                break fix_event(&fix)?;
            }
            tokio::select! {
                biased;
                () = until_set(&mut s.shutdown) => return None,
                () = until_set(&mut s.deleted) => return None,
                () = until_revoked(&s.guard.principal, &mut s.guard.revoked) => return None,
                _ = s.tick.tick(), if s.throttle.is_some() => {
                    let due = s.throttle.as_mut().map(Throttle::drain).unwrap_or_default();
                    s.due.extend(due);
                }
                item = s.rx.recv() => match item {
                    Ok(ServerMessage::Fix(fix)) => match s.throttle.as_mut() {
                        Some(t) => {
                            if let Some(fix) = t.offer(fix) {
                                break fix_event(&fix)?;
                            }
                        }
                        None => break fix_event(&fix)?,
                    },
                    Ok(other) => {
                        if let Some(event) = user_event(&other) {
                            break event;
                        }
                    }
                    Err(RecvError::Lagged(count)) => {
                        crate::metrics::global().feed_skipped(count);
                        break Event::default().event("skipped").json_data(SkippedEvent { count }).ok()?;
                    }
                    Err(RecvError::Closed) => return None,
                },
            }
        };
        Some((Ok(event), s))
    })
}

/// A `fix` event.
fn fix_event(fix: &FixOut) -> Option<Event> {
    Event::default().event("fix").json_data(fix).ok()
}

/// A zone, floor or marker health event of the feed as an SSE event named
/// as its type (`None` for anything else).
fn user_event(message: &ServerMessage) -> Option<Event> {
    let (name, data) = match message {
        ServerMessage::ZoneEnter(e) => ("zone_enter", serde_json::to_value(&**e)),
        ServerMessage::ZoneExit(e) => ("zone_exit", serde_json::to_value(&**e)),
        ServerMessage::FloorChange(e) => ("floor_change", serde_json::to_value(&**e)),
        ServerMessage::MarkerHealth(e) => ("marker_health", serde_json::to_value(&**e)),
        _ => return None,
    };
    Event::default().event(name).json_data(data.ok()?).ok()
}

/// What an SSE subscriber's stream holds between two events.
struct SseState {
    rx: tokio::sync::broadcast::Receiver<ServerMessage>,
    shutdown: tokio::sync::watch::Receiver<bool>,
    deleted: tokio::sync::watch::Receiver<bool>,
    guard: Subscriber,
    throttle: Option<Throttle>,
    tick: tokio::time::Interval,
    due: VecDeque<Arc<FixOut>>,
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

    /// A feed subscriber of building `b` on a fresh in-memory server:
    /// what it sends arrives on the receiver, which holds `buffer` messages
    /// before the feed must wait. Returns once it is subscribed.
    async fn subscriber(
        buffer: usize,
        throttle: Option<Throttle>,
    ) -> (
        AppState,
        Arc<BuildingHub>,
        tokio::sync::mpsc::Receiver<Message>,
        tokio::task::JoinHandle<()>,
    ) {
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
        let (tx, rx) = tokio::sync::mpsc::channel::<Message>(buffer);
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
            throttle,
            sink,
            incoming,
        ));
        while hub.feed.receiver_count() == 0 {
            tokio::task::yield_now().await;
        }
        (state, hub, rx, task)
    }

    #[tokio::test]
    async fn lagging_subscriber_is_skipped_ahead_not_dropped() {
        // A subscriber that reads nothing until every fix is published.
        let (state, hub, mut rx, task) = subscriber(1, None).await;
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

    #[test]
    fn zone_and_floor_events_are_named_as_their_type_on_sse() {
        use retroloc_proto::wire::{FloorEvent, ZoneEvent, ZoneOut};
        let zone = Arc::new(ZoneEvent {
            building: "b".into(),
            user: "u".into(),
            floor: "1F".into(),
            zone: ZoneOut {
                id: "z".into(),
                name: "Z".into(),
            },
            capture_ms: 1,
            seq: None,
        });
        let floor = Arc::new(FloorEvent {
            building: "b".into(),
            user: "u".into(),
            from: None,
            to: "1F".into(),
            capture_ms: 1,
            seq: None,
        });
        for (m, name) in [
            (ServerMessage::ZoneEnter(Arc::clone(&zone)), "zone_enter"),
            (ServerMessage::ZoneExit(zone), "zone_exit"),
            (ServerMessage::FloorChange(floor), "floor_change"),
        ] {
            let text = format!("{:?}", user_event(&m).expect("an event"));
            assert!(text.contains(name), "{name}: {text}");
        }
        assert!(user_event(&ServerMessage::Map { version: 1 }).is_none());
    }

    #[tokio::test]
    async fn a_throttled_subscriber_gets_each_users_newest_fix_once_a_tick() {
        throttled(false).await;
    }

    #[tokio::test]
    async fn a_batched_subscriber_gets_a_ticks_fixes_in_one_message() {
        throttled(true).await;
    }

    /// 30 fixes of each of two users to a subscriber throttled to 2 Hz:
    /// the newest of each arrives once (in one `fixes` message if `batch`).
    async fn throttled(batch: bool) {
        let throttle = Throttle::new(2.0).unwrap().batched(batch);
        let (state, hub, mut rx, task) = subscriber(1024, Some(throttle)).await;
        // 30 fixes of each of two users at once, the way 15 Hz wearers
        // send them over two seconds.
        for seq in 0..30 {
            for user in ["alice", "bob"] {
                let mut fix = FixOut::without_fix("b", 1, Some(seq), seq);
                fix.user = Some(user.into());
                hub.publish(Arc::new(fix));
            }
        }
        let mut got = Vec::new();
        let mut messages = 0;
        while got.len() < 2 {
            let Ok(Some(Message::Text(t))) =
                tokio::time::timeout(Duration::from_secs(5), rx.recv()).await
            else {
                panic!("feed ended after {got:?}");
            };
            messages += 1;
            let fixes = match serde_json::from_str::<ServerMessage>(t.as_str()).unwrap() {
                ServerMessage::Fix(f) if !batch => vec![f],
                ServerMessage::Fixes { fixes } if batch => fixes,
                other => panic!("unexpected {other:?}"),
            };
            for f in fixes {
                got.push((f.user.clone().unwrap(), f.seq.unwrap()));
            }
        }
        assert_eq!(messages, if batch { 1 } else { 2 });
        got.sort();
        assert_eq!(
            got,
            [("alice".into(), 29), ("bob".into(), 29)],
            "the newest of each user"
        );
        // Nothing more until a new fix: no fix is sent twice.
        let more = tokio::time::timeout(Duration::from_millis(700), rx.recv()).await;
        assert!(more.is_err(), "sent again: {more:?}");
        state.shutdown().trigger();
        while rx.recv().await.is_some() {}
        task.await.unwrap();
    }
}
