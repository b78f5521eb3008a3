//! One wearable's WebSocket session: hello, then observations (JSON
//! detections or binary frame pairs), each answered with a fix from the
//! session's own tracker. The newest observation wins: while one is being
//! solved, a newer one replaces the waiting one (the replaced one is
//! counted as dropped). Solving runs in the bounded pool. The session
//! follows map pushes and closes on shutdown, deletion of the building,
//! rate abuse or a malformed message, with a reason naming the fault.
//!
//! Generic over `Sink`/`Stream` of axum messages, so that tests can drive
//! it through channels.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::ws::Message;
use futures_util::{Sink, Stream, StreamExt};
use retroloc_core::CameraModel;

use crate::auth::Principal;
use crate::engine::{Engine, LiveMap, Observation, ObservationData, ObservationError};
use crate::limits::{ConnectionGuard, RateLimit, until_revoked};
use crate::pool::PoolError;
use crate::recorder::Recorder;
use crate::state::{AppState, BuildingHub};
use crate::store::{Role, StoreError, now_ms, random_id};
use crate::wsio::{close, code, linger, read_fault, send, until_set};
use retroloc_proto::wire::PairMessage;
use retroloc_proto::wire::{ClientMessage, Detections, FixOut, Hello, ServerMessage, check_user};

type Job = Pin<
    Box<
        dyn Future<
                Output = Result<
                    (Box<Engine>, Result<FixOut, ObservationError>, Duration),
                    PoolError,
                >,
            > + Send,
    >,
>;

/// The session after a valid hello.
struct Greeted {
    building: String,
    user: String,
    hub: Arc<BuildingHub>,
    camera: Arc<CameraModel>,
    /// The hello asked for a recording.
    record: bool,
}

/// Reads and checks the hello; on a fault, the close code and reason.
async fn hello<R, E>(
    state: &AppState,
    principal: &Principal,
    stream: &mut R,
) -> Result<Greeted, (u16, String)>
where
    R: Stream<Item = Result<Message, E>> + Unpin,
    E: Into<axum::Error>,
{
    // One deadline for the hello, however many pings come before it.
    let limit = Duration::from_millis(state.config().hello_timeout_ms);
    let deadline = tokio::time::Instant::now() + limit;
    let first = loop {
        match tokio::time::timeout_at(deadline, stream.next()).await {
            Err(_) => {
                return Err((
                    code::POLICY,
                    format!("no hello within {} ms", limit.as_millis()),
                ));
            }
            Ok(Some(Err(e))) => return Err(read_fault(e)),
            Ok(None | Some(Ok(Message::Close(_)))) => {
                return Err((code::NORMAL, "closed before hello".into()));
            }
            Ok(Some(Ok(Message::Text(t)))) => break t,
            Ok(Some(Ok(Message::Binary(_)))) => {
                return Err((code::PROTOCOL, "expected a hello text message first".into()));
            }
            Ok(Some(Ok(_))) => {}
        }
    };
    let msg: ClientMessage = parse_text(first.as_str()).map_err(|e| (code::INVALID, e))?;
    let ClientMessage::Hello(Hello {
        building,
        user,
        camera,
        record,
    }) = msg
    else {
        return Err((code::PROTOCOL, "expected a hello message first".into()));
    };
    check_user(&user, "hello.user").map_err(|e| (code::INVALID, e.to_string()))?;
    principal
        .require(&building, Some(Role::Submit))
        .map_err(|e| (code::POLICY, format!("hello.building: {e}")))?;
    let hub = state
        .hub(&building)
        .await
        .map_err(|e| (code::POLICY, format!("hello.building: {e}")))?;
    let camera = match camera {
        Some(c) => Arc::new(
            state
                .config()
                .frame_limits()
                .camera_from_file(&c, "hello.camera")
                .map_err(|e| (code::INVALID, e))?,
        ),
        None => hub.default_camera().ok_or_else(|| {
            (
                code::INVALID,
                "hello.camera: required (the building has no default camera)".to_string(),
            )
        })?,
    };
    Ok(Greeted {
        building,
        user,
        hub,
        camera,
        record,
    })
}

/// Parses a text message, naming the offending place.
fn parse_text(text: &str) -> Result<ClientMessage, String> {
    ClientMessage::parse(text).map_err(|e| e.to_string())
}

fn no_map_answer(building: &str, user: &str, obs: &Observation) -> FixOut {
    let mut out = FixOut::without_fix(building, 0, obs.seq, obs.capture_ms);
    out.user = Some(user.to_string());
    out.reason = Some(format!("building \"{building}\" has no map yet"));
    out.answer_ms = now_ms();
    out
}

fn start(
    state: &AppState,
    mut engine: Box<Engine>,
    live: Arc<LiveMap>,
    camera: Arc<CameraModel>,
    obs: Observation,
) -> Job {
    let pool = state.pool().clone();
    Box::pin(async move {
        pool.run(move || {
            let t0 = Instant::now();
            let r = engine.process(&live, &camera, obs);
            (engine, r, t0.elapsed())
        })
        .await
    })
}

/// Runs one session until the peer leaves or a fault closes it; `_slot`
/// is its place among its token's connections, given back at the end.
pub async fn run<W, R, E>(
    state: AppState,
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
    let mut revoked = state.revocations().watch();
    let metrics = crate::metrics::global();
    let h = match hello(&state, &principal, &mut stream).await {
        Ok(h) => h,
        Err((c, reason)) => {
            if c != code::NORMAL {
                tracing::info!(reason = %reason, "session refused");
                close(&mut sink, c, &reason).await;
                linger(&mut stream).await;
            }
            return;
        }
    };
    metrics.sessions(1);
    let session_id = random_id("s_");
    tracing::info!(building = %h.building, user = %h.user, session = %session_id, "session opened");
    let mut recorder = if h.record {
        match Recorder::start(&state, &h.building, &h.user, &session_id).await {
            Ok(r) => Some(r),
            Err(e) => {
                let (c, reason) = match e {
                    StoreError::NotFound(m) => (code::POLICY, format!("hello.building: {m}")),
                    StoreError::Conflict(m) => (code::POLICY, format!("hello.record: {m}")),
                    e => (
                        code::TRY_AGAIN,
                        format!("hello.record: the server cannot keep a recording now: {e}"),
                    ),
                };
                tracing::warn!(reason = %reason, "session refused");
                close(&mut sink, c, &reason).await;
                linger(&mut stream).await;
                metrics.sessions(-1);
                return;
            }
        }
    } else {
        None
    };
    let mut map_rx = h.hub.map.subscribe();
    let mut live = map_rx.borrow_and_update().clone();
    let welcome = ServerMessage::Welcome {
        session: session_id.clone(),
        building: h.building.clone(),
        user: h.user.clone(),
        map_version: live.as_ref().map(|l| l.version),
        max_messages_per_s: Some(state.config().max_messages_per_s),
        recording: recorder.as_ref().map(|r| r.id().to_string()),
    };
    let mut shutdown = state.shutdown().subscribe();
    let mut deleted = h.hub.deleted.subscribe();
    // Boxed: the engine (some 3 KB) travels to the pool and back with
    // every observation.
    let mut engine = Some(Box::new(Engine::with_solver(
        true,
        state.config().solver_config(),
    )));
    if recorder.is_some() {
        if let Some(e) = engine.as_mut() {
            e.record();
        }
    }
    let mut inflight: Option<Job> = None;
    let mut pending: Option<Observation> = None;
    let mut dropped: u64 = 0;
    let mut rate = RateLimit::new(state.config().max_messages_per_s);
    let (mut close_code, mut close_reason) = (code::NORMAL, String::new());
    if !send(&mut sink, &welcome).await {
        close_reason = "peer gone".into();
    } else {
        loop {
            tokio::select! {
                biased;
                () = until_set(&mut shutdown) => {
                    (close_code, close_reason) = (code::GOING_AWAY, "server shutting down".into());
                    break;
                }
                () = until_set(&mut deleted) => {
                    (close_code, close_reason) = (code::POLICY, "building deleted".into());
                    break;
                }
                () = until_revoked(&principal, &mut revoked) => {
                    (close_code, close_reason) = (code::POLICY, "token revoked".into());
                    break;
                }
                changed = map_rx.changed() => {
                    if changed.is_err() {
                        break;
                    }
                    live = map_rx.borrow_and_update().clone();
                    if let Some(l) = &live {
                        if !send(&mut sink, &ServerMessage::Map { version: l.version }).await {
                            break;
                        }
                    }
                }
                done = async {
                    match inflight.as_mut() {
                        Some(job) => job.await,
                        None => std::future::pending().await,
                    }
                }, if inflight.is_some() => {
                    inflight = None;
                    let (mut eng, result, took) = match done {
                        Ok(v) => v,
                        Err(e) => {
                            tracing::error!(error = %e, "session solve failed");
                            (close_code, close_reason) = (code::INTERNAL, "internal error".into());
                            break;
                        }
                    };
                    metrics.solve_latency(took);
                    let mut fix = match result {
                        Ok(fix) => fix,
                        Err(e) => {
                            (close_code, close_reason) = (code::INVALID, e.to_string());
                            break;
                        }
                    };
                    fix.user = Some(h.user.clone());
                    fix.observations_dropped = Some(dropped);
                    if let (Some(r), Some(reads)) = (recorder.as_mut(), eng.take_recorded()) {
                        r.add(fix.seq, fix.capture_ms, reads);
                    }
                    metrics.answer(fix.position_m.is_some());
                    // One fix, shared by the answer, the feed and the
                    // current-fix table: no copies.
                    let fix = Arc::new(fix);
                    h.hub.publish(Arc::clone(&fix));
                    if !send(&mut sink, &ServerMessage::Fix(fix)).await {
                        break;
                    }
                    match (pending.take(), live.clone()) {
                        (Some(obs), Some(l)) => inflight = Some(start(&state, eng, l, Arc::clone(&h.camera), obs)),
                        _ => engine = Some(eng),
                    }
                }
                msg = stream.next() => {
                    let obs = match msg {
                        None | Some(Ok(Message::Close(_))) => break,
                        Some(Err(e)) => {
                            (close_code, close_reason) = read_fault(e);
                            break;
                        }
                        Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
                        Some(Ok(m)) => {
                            if !rate.allow(Instant::now()) {
                                (close_code, close_reason) = (
                                    code::POLICY,
                                    format!("rate limit: more than {} messages per second", state.config().max_messages_per_s),
                                );
                                break;
                            }
                            match observation(m) {
                                Ok(obs) => obs,
                                Err(reason) => {
                                    (close_code, close_reason) = reason;
                                    break;
                                }
                            }
                        }
                    };
                    metrics.observation();
                    let Some(l) = live.clone() else {
                        if !send(&mut sink, &ServerMessage::Fix(Arc::new(no_map_answer(&h.building, &h.user, &obs)))).await {
                            break;
                        }
                        continue;
                    };
                    match engine.take() {
                        Some(eng) => inflight = Some(start(&state, eng, l, Arc::clone(&h.camera), obs)),
                        None => {
                            if pending.replace(obs).is_some() {
                                dropped += 1;
                                metrics.dropped();
                            }
                        }
                    }
                }
            }
        }
    }
    if let Some(r) = recorder {
        r.finish();
    }
    if close_code != code::NORMAL {
        tracing::info!(building = %h.building, user = %h.user, code = close_code, reason = %close_reason, "session closed");
        close(&mut sink, close_code, &close_reason).await;
        if close_code != code::GOING_AWAY {
            linger(&mut stream).await;
        }
    } else {
        tracing::info!(building = %h.building, user = %h.user, "session ended");
    }
    metrics.sessions(-1);
}

/// Turns a client message into an observation, or the close it deserves.
fn observation(m: Message) -> Result<Observation, (u16, String)> {
    match m {
        Message::Text(t) => match parse_text(t.as_str()).map_err(|e| (code::INVALID, e))? {
            ClientMessage::Hello(_) => Err((code::PROTOCOL, "hello sent twice".into())),
            ClientMessage::Detections(Detections {
                seq,
                capture_ms,
                detections,
            }) => Ok(Observation {
                seq,
                capture_ms: capture_ms.unwrap_or_else(now_ms),
                data: ObservationData::Detections(detections),
            }),
        },
        Message::Binary(b) => {
            let p = PairMessage::parse(&b).map_err(|e| (code::INVALID, e.to_string()))?;
            Ok(Observation {
                seq: Some(p.seq),
                capture_ms: if p.capture_ms == 0 {
                    now_ms()
                } else {
                    p.capture_ms
                },
                data: ObservationData::Pair(p),
            })
        }
        _ => Err((code::PROTOCOL, "unexpected message".into())),
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use retroloc_proto::CameraFile;
    use retroloc_proto::wire::{ClientMessage, Detections, Hello};
    use serde_json::Value;
    use tokio::sync::mpsc;

    use super::*;
    use crate::store::SqliteStore;

    const MAP: &str = r#"{"building": "b", "name": "B",
        "marker_types": {"small": {"edge_m": 0.16, "frame_m": 0.01, "grid": 4, "cell_m": 0.01}},
        "floors": [{"id": "1F", "name": "First", "ordinal": 0, "elevation_m": 0.0,
            "markers": [{"id": 17, "type": "small", "position_m": [0.5, 0.3, 2.7], "rotation_wxyz": [0.0, 1.0, 0.0, 0.0]}]}]}"#;
    const CAMERA: &str =
        r#"{"width": 640, "height": 480, "fx": 382.0, "fy": 382.0, "cx": 319.5, "cy": 239.5}"#;

    /// A session driven through channels: what the client sends in, what
    /// the server sends back out.
    async fn session() -> (
        mpsc::Sender<Result<Message, axum::Error>>,
        mpsc::Receiver<Message>,
        AppState,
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
        state
            .store()
            .push_map("b".into(), MAP.into())
            .await
            .unwrap();
        let (in_tx, in_rx) = mpsc::channel::<Result<Message, axum::Error>>(16);
        let (out_tx, out_rx) = mpsc::channel::<Message>(16);
        let sink = Box::pin(futures_util::sink::unfold(
            out_tx,
            |tx, m: Message| async move {
                tx.send(m).await.map_err(|_| ())?;
                Ok::<_, ()>(tx)
            },
        ));
        let stream = Box::pin(futures_util::stream::unfold(in_rx, |mut rx| async move {
            rx.recv().await.map(|m| (m, rx))
        }));
        let slot = state.connections().acquire(&Principal::Admin).unwrap();
        tokio::spawn(run(state.clone(), Principal::Admin, slot, sink, stream));
        (in_tx, out_rx, state)
    }

    async fn text(tx: &mpsc::Sender<Result<Message, axum::Error>>, text: &str) {
        tx.send(Ok(Message::Text(text.into()))).await.unwrap();
    }

    async fn recv(rx: &mut mpsc::Receiver<Message>) -> Message {
        tokio::time::timeout(Duration::from_secs(5), rx.recv())
            .await
            .unwrap()
            .unwrap()
    }

    fn json_of(m: Message) -> Value {
        match m {
            Message::Text(t) => serde_json::from_str(t.as_str()).unwrap(),
            other => panic!("not text: {other:?}"),
        }
    }

    #[tokio::test]
    async fn hello_observation_fix_then_close_on_garbage() {
        let (tx, mut rx, _state) = session().await;
        let camera: CameraFile = serde_json::from_str(CAMERA).unwrap();
        let hello = ClientMessage::Hello(Hello {
            building: "b".into(),
            user: "u".into(),
            camera: Some(camera),
            record: false,
        });
        text(&tx, &hello.to_text()).await;
        let w = json_of(recv(&mut rx).await);
        assert_eq!(
            (w["type"].as_str(), w["map_version"].as_u64()),
            (Some("welcome"), Some(1))
        );
        let detections = ClientMessage::Detections(Detections {
            seq: Some(5),
            capture_ms: None,
            detections: vec![],
        });
        text(&tx, &detections.to_text()).await;
        let f = json_of(recv(&mut rx).await);
        assert_eq!(
            (f["type"].as_str(), f["seq"].as_u64()),
            (Some("fix"), Some(5))
        );
        assert_eq!(f["reason"], "no markers detected");
        text(&tx, r#"{"type": "frobnicate"}"#).await;
        let e = json_of(recv(&mut rx).await);
        assert_eq!(
            e["message"],
            "message.type: unknown type \"frobnicate\" (\"hello\" or \"detections\")"
        );
        let Message::Close(Some(frame)) = recv(&mut rx).await else {
            panic!("no close frame")
        };
        assert_eq!(frame.code, code::INVALID);
    }

    #[tokio::test]
    async fn no_camera_anywhere_is_refused_at_hello() {
        let (tx, mut rx, _state) = session().await;
        let hello = ClientMessage::Hello(Hello {
            building: "b".into(),
            user: "u".into(),
            camera: None,
            record: false,
        });
        text(&tx, &hello.to_text()).await;
        let e = json_of(recv(&mut rx).await);
        assert!(
            e["message"]
                .as_str()
                .unwrap()
                .starts_with("hello.camera: required"),
            "{e}"
        );
    }
}
