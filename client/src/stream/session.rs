//! The wearable's WebSocket session with the server: hello, then the
//! newest observation whenever the link can take one, fixes as they come
//! back; reconnection with back-off when the link or the server goes away.
//!
//! **Newest wins.** The capture side puts each observation in an
//! [`Outbox`] of one slot, replacing any that was not sent yet. The session
//! keeps at most [`IN_FLIGHT`] observations unanswered, so neither the
//! socket nor the server ever holds a backlog: what is sent is always the
//! newest pair.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use retroloc_proto::CameraFile;
use retroloc_proto::wire::{ClientMessage, FixOut, Hello, ServerMessage};
use tokio::sync::{Notify, mpsc};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;

use crate::stream::observe::{Outgoing, OutgoingMessage};

/// Observations sent and not yet answered, at most.
pub const IN_FLIGHT: usize = 2;

/// An unanswered observation older than this means the link is dead.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(5);

/// The share of the server's announced rate limit the session sends at
/// most: a margin for the clocks and the network bunching messages.
const RATE_SHARE: f64 = 0.9;

/// The least time between two observations under the server's announced
/// limit (`None`, or not a positive number: no pacing).
fn pacing_interval(max_messages_per_s: Option<f64>) -> Duration {
    match max_messages_per_s {
        Some(rate) if rate.is_finite() && rate > 0.0 => {
            Duration::from_secs_f64(1.0 / (RATE_SHARE * rate))
        }
        _ => Duration::ZERO,
    }
}

/// Where and as whom to connect.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    /// The servers, tried in turn: each `http://host:port`,
    /// `ws://host:port` (the session path `/v1/session` is added) or a
    /// full `ws://…/v1/session` URL. Several replicas of one service: when
    /// the link to one drops, the session goes on with the next at once.
    /// (One name with several addresses works too: each connection tries
    /// the addresses in turn.)
    pub servers: Vec<String>,
    /// A `submit` token of the building.
    pub token: String,
    /// The building's ID.
    pub building: String,
    /// The wearer's user name.
    pub user: String,
    /// The camera, sent in the hello (else the building's default).
    pub camera: Option<CameraFile>,
    /// Ask the server to record what the session reads (each connection
    /// records on its own).
    pub record: bool,
}

impl SessionConfig {
    /// The WebSocket URLs of the session route, one per server, naming the
    /// building (`?building=`) for load balancers that route by it.
    pub fn session_urls(&self) -> Vec<String> {
        self.servers
            .iter()
            .map(|s| {
                let url = session_url(s);
                let join = if url.contains('?') { '&' } else { '?' };
                format!("{url}{join}building={}", self.building)
            })
            .collect()
    }
}

/// The WebSocket URL of the session route of a server as a user types it.
pub fn session_url(server: &str) -> String {
    let s = server.trim_end_matches('/');
    let s = if let Some(rest) = s.strip_prefix("http://") {
        format!("ws://{rest}")
    } else if let Some(rest) = s.strip_prefix("https://") {
        format!("wss://{rest}")
    } else if s.contains("://") {
        s.to_string()
    } else {
        format!("ws://{s}")
    };
    let after_scheme = s.split_once("://").map_or("", |(_, r)| r);
    if after_scheme.contains('/') {
        s
    } else {
        format!("{s}/v1/session")
    }
}

/// A one-slot mailbox from the capture thread to the session: the newest
/// observation wins.
#[derive(Debug, Default)]
pub struct Outbox {
    slot: Mutex<Option<Outgoing>>,
    notify: Notify,
    replaced: AtomicU64,
    closed: AtomicBool,
}

impl Outbox {
    /// Puts `observation` in the slot, replacing (and counting) one that
    /// was not sent yet.
    pub fn put(&self, observation: Outgoing) {
        let old = self
            .slot
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .replace(observation);
        if old.is_some() {
            self.replaced.fetch_add(1, Ordering::Relaxed);
        }
        self.notify.notify_one();
    }

    /// No more observations will come: the session ends after the last.
    pub fn close(&self) {
        self.closed.store(true, Ordering::Release);
        self.notify.notify_one();
    }

    /// Whether the slot is empty: the last observation put was taken (a
    /// replay waits for it, so that it loses none).
    pub fn is_empty(&self) -> bool {
        self.slot
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .is_none()
    }

    /// Observations replaced before they could be sent.
    pub fn replaced(&self) -> u64 {
        self.replaced.load(Ordering::Relaxed)
    }

    fn take(&self) -> Option<Outgoing> {
        self.slot
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take()
    }

    fn is_closed(&self) -> bool {
        self.closed.load(Ordering::Acquire)
    }
}

/// What the session reports as it goes.
#[derive(Debug, Clone)]
pub enum SessionEvent {
    /// Connected and welcomed.
    Connected {
        /// The server's session ID.
        session: String,
        /// The building's map version.
        map_version: Option<u64>,
        /// The session's recording, when one was asked for.
        recording: Option<String>,
    },
    /// A fix, with the time from sending its observation to the answer.
    Fix {
        /// The fix.
        fix: std::sync::Arc<FixOut>,
        /// Send to answer.
        latency: Duration,
    },
    /// The building's map changed.
    Map {
        /// The new version.
        version: u64,
    },
    /// The link went away; the session reconnects after `retry_in`.
    Disconnected {
        /// Why.
        reason: String,
        /// When the next attempt is.
        retry_in: Duration,
        /// The session URL it goes to.
        next: String,
    },
}

/// How a session ended.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SessionSummary {
    /// Observations sent.
    pub sent: u64,
    /// Fixes received.
    pub fixes: u64,
    /// Connections made.
    pub connections: u64,
    /// Connections the server welcomed.
    pub welcomes: u64,
}

/// A fault that retrying will not cure.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The server refused the session (token, building, role, a malformed
    /// message): its reason.
    #[error("the server refused the session: {0}")]
    Refused(String),
    /// The URL or the token cannot form a request.
    #[error("bad server URL or token: {0}")]
    Request(String),
}

/// How one connection ended.
enum Ended {
    /// The outbox closed and every answer came back.
    Done,
    /// Retry.
    Lost(String),
}

/// The first wait after every server failed in a row.
const FIRST_BACKOFF: Duration = Duration::from_millis(250);

/// The longest wait between two rounds over the servers.
const MAX_BACKOFF: Duration = Duration::from_secs(8);

/// Runs the session until the outbox is closed (and drained). When the
/// link drops, it goes on with the next server at once; once every server
/// failed in a row, it waits (0.25 s doubling to 8 s) before the next
/// round. The back-off starts again after a connection that was welcomed.
pub async fn run(
    config: &SessionConfig,
    outbox: &Outbox,
    events: &mpsc::UnboundedSender<SessionEvent>,
) -> Result<SessionSummary, SessionError> {
    let urls = config.session_urls();
    if urls.is_empty() {
        return Err(SessionError::Request("no server given".into()));
    }
    let mut summary = SessionSummary::default();
    let mut backoff = FIRST_BACKOFF;
    let (mut at, mut failed_in_a_row) = (0usize, 0usize);
    loop {
        let url = &urls[at % urls.len()];
        let welcomed_before = summary.welcomes;
        let ended = connect_and_stream(config, url, outbox, events, &mut summary).await?;
        let Ended::Lost(reason) = ended else {
            return Ok(summary);
        };
        if outbox.is_closed() {
            return Ok(summary);
        }
        at += 1;
        if summary.welcomes > welcomed_before {
            (failed_in_a_row, backoff) = (0, FIRST_BACKOFF);
        }
        failed_in_a_row += 1;
        let retry_in = if failed_in_a_row < urls.len() {
            Duration::ZERO
        } else {
            failed_in_a_row = 0;
            let wait = backoff;
            backoff = (backoff * 2).min(MAX_BACKOFF);
            wait
        };
        let _ = events.send(SessionEvent::Disconnected {
            reason,
            retry_in,
            next: urls[at % urls.len()].clone(),
        });
        tokio::select! {
            () = tokio::time::sleep(retry_in) => {}
            () = wait_closed(outbox) => return Ok(summary),
        }
    }
}

async fn wait_closed(outbox: &Outbox) {
    while !outbox.is_closed() {
        outbox.notify.notified().await;
    }
}

/// Close codes after which reconnecting cannot help.
fn is_permanent(code: CloseCode) -> bool {
    matches!(
        code,
        CloseCode::Policy | CloseCode::Protocol | CloseCode::Invalid | CloseCode::Size
    )
}

async fn connect_and_stream(
    config: &SessionConfig,
    url: &str,
    outbox: &Outbox,
    events: &mpsc::UnboundedSender<SessionEvent>,
    summary: &mut SessionSummary,
) -> Result<Ended, SessionError> {
    let mut request = url
        .into_client_request()
        .map_err(|e| SessionError::Request(format!("{url}: {e}")))?;
    let bearer = HeaderValue::from_str(&format!("Bearer {}", config.token)).map_err(|_| {
        SessionError::Request("the token has characters a header cannot carry".into())
    })?;
    request.headers_mut().insert("authorization", bearer);
    let ws = match tokio_tungstenite::connect_async(request).await {
        Ok((ws, _)) => ws,
        Err(tokio_tungstenite::tungstenite::Error::Http(res)) => {
            let status = res.status();
            let body = res
                .body()
                .as_ref()
                .map(|b| String::from_utf8_lossy(b).into_owned())
                .unwrap_or_default();
            // 429 (the token's connections or requests are over the
            // server's limits, as when a fleet reconnects at once) and 408
            // pass: they are retried with the back-off.
            let transient = matches!(status.as_u16(), 408 | 429);
            if status.is_client_error() && !transient {
                return Err(SessionError::Refused(format!("{status}: {body}")));
            }
            return Ok(Ended::Lost(format!("{url}: {status}")));
        }
        Err(e) => return Ok(Ended::Lost(format!("{url}: {e}"))),
    };
    summary.connections += 1;
    let (mut tx, mut rx) = ws.split();
    let hello = ClientMessage::Hello(Hello {
        building: config.building.clone(),
        user: config.user.clone(),
        camera: config.camera.clone(),
        record: config.record,
    });
    if let Err(e) = tx.send(Message::Text(hello.to_text().into())).await {
        return Ok(Ended::Lost(format!("sending hello: {e}")));
    }
    let mut in_flight: VecDeque<(u64, Instant)> = VecDeque::new();
    let mut welcomed = false;
    // The server's announced rate limit, kept under: the earliest moment
    // the next observation may go.
    let mut min_interval = Duration::ZERO;
    let mut next_send = tokio::time::Instant::now();
    loop {
        let paced = tokio::time::Instant::now() >= next_send;
        let can_send = welcomed && in_flight.len() < IN_FLIGHT && paced;
        // Closed, and the last observation put has gone and been answered.
        if welcomed && outbox.is_closed() && outbox.is_empty() && in_flight.is_empty() {
            let _ = tx.send(Message::Close(None)).await;
            return Ok(Ended::Done);
        }
        if let Some(&(_, sent)) = in_flight.front() {
            if sent.elapsed() > ANSWER_TIMEOUT {
                return Ok(Ended::Lost("no answer from the server for 5 s".into()));
            }
        }
        tokio::select! {
            () = outbox.notify.notified(), if can_send => {
                if let Some(obs) = outbox.take() {
                    let seq = obs.seq;
                    let message = match obs.message {
                        OutgoingMessage::Text(t) => Message::Text(t.into()),
                        OutgoingMessage::Binary(b) => Message::Binary(b.into()),
                    };
                    if let Err(e) = tx.send(message).await {
                        return Ok(Ended::Lost(format!("sending: {e}")));
                    }
                    summary.sent += 1;
                    in_flight.push_back((seq, Instant::now()));
                    next_send = tokio::time::Instant::now() + min_interval;
                }
            }
            () = tokio::time::sleep(Duration::from_millis(500)) => {}
            () = tokio::time::sleep_until(next_send), if welcomed && !paced => {}
            incoming = rx.next() => {
                let message = match incoming {
                    None => return Ok(Ended::Lost("the server closed the connection".into())),
                    Some(Err(e)) => return Ok(Ended::Lost(format!("receiving: {e}"))),
                    Some(Ok(m)) => m,
                };
                match message {
                    Message::Text(text) => {
                        let parsed = match ServerMessage::parse(&text) {
                            Ok(p) => p,
                            Err(e) => return Ok(Ended::Lost(format!("a server message is not understood: {e}"))),
                        };
                        match parsed {
                            ServerMessage::Welcome { session, map_version, max_messages_per_s, recording, .. } => {
                                welcomed = true;
                                summary.welcomes += 1;
                                min_interval = pacing_interval(max_messages_per_s);
                                // Anything waiting in the outbox can go now.
                                outbox.notify.notify_one();
                                let _ = events.send(SessionEvent::Connected { session, map_version, recording });
                            }
                            ServerMessage::Fix(fix) => {
                                summary.fixes += 1;
                                let answered = fix.seq.unwrap_or(0);
                                let mut latency = Duration::ZERO;
                                while let Some(&(seq, sent)) = in_flight.front() {
                                    if seq > answered {
                                        break;
                                    }
                                    latency = sent.elapsed();
                                    in_flight.pop_front();
                                }
                                outbox.notify.notify_one();
                                let _ = events.send(SessionEvent::Fix { fix, latency });
                            }
                            ServerMessage::Map { version } => {
                                let _ = events.send(SessionEvent::Map { version });
                            }
                            ServerMessage::Error { message } => {
                                // The close frame follows; keep the full text.
                                return Err(SessionError::Refused(message));
                            }
                            // Feed-only messages; a session never gets them.
                            ServerMessage::Skipped { .. }
                            | ServerMessage::Fixes { .. }
                            | ServerMessage::ZoneEnter(_)
                            | ServerMessage::ZoneExit(_)
                            | ServerMessage::FloorChange(_)
                            | ServerMessage::MarkerHealth(_) => {}
                        }
                    }
                    Message::Close(frame) => {
                        let (code, reason) = frame
                            .map(|f| (f.code, f.reason.to_string()))
                            .unwrap_or((CloseCode::Normal, String::new()));
                        if is_permanent(code) {
                            return Err(SessionError::Refused(format!("{reason} (close code {code})")));
                        }
                        return Ok(Ended::Lost(format!("the server closed the session: {reason} ({code})")));
                    }
                    _ => {}
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(server: &str) -> SessionConfig {
        SessionConfig {
            servers: vec![server.into()],
            token: "t".into(),
            building: "b".into(),
            user: "u".into(),
            camera: None,
            record: false,
        }
    }

    #[test]
    fn session_urls_from_what_a_user_types() {
        assert_eq!(
            session_url("http://127.0.0.1:8700"),
            "ws://127.0.0.1:8700/v1/session"
        );
        assert_eq!(
            session_url("https://loc.example/"),
            "wss://loc.example/v1/session"
        );
        assert_eq!(
            session_url("127.0.0.1:8700"),
            "ws://127.0.0.1:8700/v1/session"
        );
        assert_eq!(session_url("ws://h:1/v1/session"), "ws://h:1/v1/session");
    }

    fn outgoing(seq: u64) -> Outgoing {
        Outgoing {
            seq,
            capture_ms: 0,
            frame_sequence: seq,
            on_sequence: seq,
            message: OutgoingMessage::Text(String::new()),
        }
    }

    /// A server that drops every connection: the session retries with
    /// growing back-off, and ends when the outbox closes.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_dropped_link_is_retried_with_back_off() {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let addr = listener.local_addr().expect("addr");
        tokio::spawn(async move {
            while let Ok((socket, _)) = listener.accept().await {
                drop(socket);
            }
        });
        let config = config(&format!("http://{addr}"));
        let outbox = std::sync::Arc::new(Outbox::default());
        let (tx, mut rx) = mpsc::unbounded_channel();
        let closer = std::sync::Arc::clone(&outbox);
        let watcher = tokio::spawn(async move {
            let mut waits = Vec::new();
            while let Some(event) = rx.recv().await {
                if let SessionEvent::Disconnected { retry_in, .. } = event {
                    waits.push(retry_in);
                    if waits.len() == 3 {
                        closer.close();
                    }
                }
            }
            waits
        });
        let summary = run(&config, &outbox, &tx).await.expect("ends cleanly");
        drop(tx);
        let waits = watcher.await.expect("watcher");
        assert_eq!(summary.connections, 0);
        assert_eq!(waits.len(), 3, "{waits:?}");
        assert!(waits[0] < waits[1] && waits[1] < waits[2], "{waits:?}");
    }

    #[test]
    fn the_pace_is_nine_tenths_of_the_announced_limit() {
        assert_eq!(pacing_interval(None), Duration::ZERO);
        assert_eq!(pacing_interval(Some(0.0)), Duration::ZERO);
        assert_eq!(pacing_interval(Some(f64::NAN)), Duration::ZERO);
        let d = pacing_interval(Some(60.0)).as_secs_f64();
        assert!((d - 1.0 / 54.0).abs() < 1e-9, "{d}");
    }

    #[test]
    fn the_outbox_keeps_only_the_newest() {
        let outbox = Outbox::default();
        outbox.put(outgoing(1));
        outbox.put(outgoing(2));
        outbox.put(outgoing(3));
        assert_eq!(outbox.take().map(|o| o.seq), Some(3));
        assert_eq!(outbox.replaced(), 2);
        assert!(outbox.take().is_none());
    }
}
