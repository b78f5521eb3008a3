//! The load generator behind `retroloc loadgen`: K WebSocket wearables
//! sending observations at R Hz to a server (an in-process one on a
//! loopback port by default), and a [`Summary`] of what came back: fixes
//! per second, round-trip latency percentiles, errors and drops.
//!
//! The generator is meant to cost little next to the server it loads, so
//! that a run on one machine measures the server: one task per wearable,
//! all driven by tokio's shared timer wheel; messages prepared once (the
//! detections of each frame serialized at start, the frame pair encoded at
//! start) with only `seq` and `capture_ms` written per send; answers read
//! for the few fields the summary needs.
//!
//! Several servers (replicas of one service) may be loaded at once: the
//! wearables go round-robin over them. With `subscribe`, one live-feed
//! subscriber on each server tells how long a fix takes to reach each feed
//! (`feed.rs`).
//!
//! Two modes ([`Mode`]):
//! - detections: each wearable walks the `paper` scene's trajectory (ping
//!   pong over its frames, each wearable at its own phase); the detections
//!   of each frame are the map's marker corners projected through the
//!   scene's camera at that pose with 0.1 px noise, so every observation
//!   differs and the session tracker follows a moving wearer;
//! - pairs: the first [`WALK_PAIRS`] rendered frame pairs of the `paper`
//!   walk, encoded once (raw, PNG or thin), sent ping pong like the
//!   detections; the server runs the detector.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use retroloc_core::detect::{GrayFrame, ThinConfig};
use retroloc_core::pose::testing::{Rng, observe};
use retroloc_proto::frame::encode_png;
use retroloc_proto::wire::{
    ClientMessage, DetectionsPreencoded, FixSummary, Hello, PairFrames, PairMessage,
};
use retroloc_proto::{CameraFile, DetectionRecord};
use retroloc_server::Config;
use retroloc_server::engine::{Engine, LiveMap, Observation, ObservationData};
use retroloc_server::store::now_ms;
use serde::Serialize;
use tokio::sync::watch;

use crate::demo::LocalServer;
use crate::thin_wire::ThinWire;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;

mod feed;

pub use feed::{FeedLatency, FeedPair, FeedSubscriber};

/// The server's default of connections per token.
fn default_connections_per_token() -> usize {
    Config::local(std::env::temp_dir()).max_connections_per_token
}

/// The building of the in-process server (and the default of a running
/// one): its map must be the `paper` scene's.
pub const BUILDING: &str = "paper-lab";

/// Corner noise of the synthetic detections, pixels.
const NOISE_PX: f64 = 0.1;

/// How long a wearable may take to connect and be welcomed.
const OPEN_TIMEOUT: Duration = Duration::from_secs(10);

/// How long the generator waits for the answers still in flight at the end.
const DRAIN: Duration = Duration::from_secs(2);

/// What the wearables send.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Decoded detections as JSON (the wearable ran the detector).
    Detections,
    /// VGA frame pairs as binary messages (the server detects), encoded
    /// as [`LoadConfig::pair_encoding`] says.
    Pairs,
}

/// How pairs mode encodes its pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PairEncoding {
    /// Both frames raw, 614,428 bytes a message.
    Raw,
    /// Both frames as PNG files.
    Png,
    /// Thin: the wearable's candidates and the pixels around them.
    Thin,
    /// Compact thin: those pixels as one code a pixel of their difference.
    Compact,
}

/// A running server to load instead of the in-process one.
#[derive(Debug, Clone)]
pub struct Target {
    /// Base URL, `ws://host:port` (or `http://`, turned into `ws://`).
    pub url: String,
    /// A `submit` token of `building`.
    pub token: String,
    /// The building; its map must be the `paper` scene's.
    pub building: String,
    /// A `read` token of `building` (or the admin's) for its feed
    /// subscriber (`LoadConfig::subscribe`); `None`: `token`.
    pub read_token: Option<String>,
}

impl Target {
    /// A target whose feed is read with `token` too.
    pub fn new(url: &str, token: &str, building: &str) -> Target {
        Target {
            url: url.into(),
            token: token.into(),
            building: building.into(),
            read_token: None,
        }
    }
}

/// One load run.
#[derive(Debug, Clone)]
pub struct LoadConfig {
    /// Concurrent wearables (WebSocket sessions).
    pub wearables: usize,
    /// Observations per second per wearable.
    pub rate_hz: f64,
    /// Length of the measured window, seconds.
    pub seconds: f64,
    /// Sending before the measured window starts, seconds (sessions warm
    /// up: trackers start, buffers grow).
    pub warmup_s: f64,
    /// What to send.
    pub mode: Mode,
    /// Pairs mode: how the pair is encoded.
    pub pair_encoding: PairEncoding,
    /// Running servers (replicas of one service), loaded round-robin: the
    /// wearable `i` goes to `targets[i % len]`; none starts one in this
    /// process.
    pub targets: Vec<Target>,
    /// Open one live-feed subscriber on each server and tell how long the
    /// fixes take to reach each feed ([`Summary::feed_pairs`]).
    pub subscribe: bool,
    /// Pool size of the in-process server (0: one per core).
    pub pool_size: usize,
}

impl LoadConfig {
    /// `wearables` at `rate_hz` for `seconds`, detections, in-process
    /// server, one second of warm-up.
    pub fn new(wearables: usize, rate_hz: f64, seconds: f64) -> Self {
        LoadConfig {
            wearables,
            rate_hz,
            seconds,
            warmup_s: 1.0,
            mode: Mode::Detections,
            pair_encoding: PairEncoding::Raw,
            targets: Vec::new(),
            subscribe: false,
            pool_size: 0,
        }
    }
}

/// Round-trip latency percentiles, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Latency {
    /// Median.
    pub p50_ms: f64,
    /// 90th percentile.
    pub p90_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// 99.9th percentile.
    pub p999_ms: f64,
    /// Largest.
    pub max_ms: f64,
}

impl Latency {
    /// Percentiles of latencies in microseconds (sorted in place).
    pub fn of(us: &mut [u32]) -> Latency {
        us.sort_unstable();
        let at = |p: f64| {
            if us.is_empty() {
                return 0.0;
            }
            // Nearest rank.
            let rank = ((p * us.len() as f64).ceil() as usize).clamp(1, us.len());
            f64::from(us[rank - 1]) / 1000.0
        };
        Latency {
            p50_ms: at(0.5),
            p90_ms: at(0.9),
            p99_ms: at(0.99),
            p999_ms: at(0.999),
            max_ms: at(1.0),
        }
    }
}

/// What a run measured. Counts are over the measured window (sends
/// scheduled in it and their answers) unless said otherwise.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Summary {
    /// The mode.
    pub mode: Option<Mode>,
    /// Pairs mode: the pairs' encoding and their messages' mean bytes.
    pub pair: Option<(PairEncoding, usize)>,
    /// Wearables asked for.
    pub wearables: usize,
    /// Wearables whose session opened (connection, hello, welcome).
    pub connected: usize,
    /// Observations per second per wearable.
    pub rate_hz: f64,
    /// The measured window, seconds.
    pub seconds: f64,
    /// The server loaded: its URL (the first one, with several).
    pub url: String,
    /// Every server loaded, in the order the wearables were dealt to them.
    pub urls: Vec<String>,
    /// Observations sent in the window.
    pub sent: u64,
    /// Answers (fix messages) to them.
    pub answered: u64,
    /// Answers with a position.
    pub fixes: u64,
    /// Answers without a position (`reason` set): with this load's data
    /// they should not happen.
    pub no_fix: u64,
    /// Answers per second over the window.
    pub fixes_per_s: f64,
    /// Round trip, send to answer, of the answered observations.
    pub latency: Latency,
    /// Connections that failed or closed early, error messages and
    /// unexpected messages from the server (whole run).
    pub errors: u64,
    /// A few of the errors, for the report.
    pub error_samples: Vec<String>,
    /// Observations the server replaced by newer ones before solving them
    /// (the fixes' `observations_dropped`, whole run, all sessions).
    pub server_dropped: u64,
    /// Sends the generator could not make on time: scheduled ticks it was
    /// more than one period late for, skipped (window).
    pub late_sends: u64,
    /// 99th percentile of how late the sends that went out were, ms (the
    /// generator's own lag: large values mean the machine is saturated).
    pub send_lag_p99_ms: f64,
    /// Sent in the window but never answered (neither answered nor
    /// replaced by a newer observation that was).
    pub unanswered: u64,
    /// Cores of this machine (generator and in-process server share them).
    pub cores: usize,
    /// Pairs mode: answered pairs per second per core.
    pub pairs_per_s_per_core: Option<f64>,
    /// Each server's share: its wearables, answers and latency.
    pub per_server: Vec<ServerSummary>,
    /// With `subscribe`: each server's feed subscriber.
    pub feed_subscribers: Vec<FeedSubscriber>,
    /// With `subscribe`: for each server that answered wearables and each
    /// feed, how many of those fixes the feed showed, and how long after
    /// the wearable read them.
    pub feed_pairs: Vec<FeedPair>,
}

/// One server's share of a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ServerSummary {
    /// Its URL.
    pub url: String,
    /// Wearables dealt to it.
    pub wearables: usize,
    /// Of those, the ones whose session opened.
    pub connected: usize,
    /// Observations sent to it in the window.
    pub sent: u64,
    /// Answers to them.
    pub answered: u64,
    /// Round trip, send to answer.
    pub latency: Latency,
}

impl Summary {
    /// The summary as a few lines of text.
    pub fn to_text(&self) -> String {
        let mode = match (self.mode, self.pair) {
            (Some(Mode::Pairs), Some((e, bytes))) => {
                format!("pairs ({e:?}, {bytes} bytes a message on average)")
            }
            (Some(Mode::Pairs), None) => "pairs".to_string(),
            _ => "detections".to_string(),
        };
        let l = &self.latency;
        let mut s = format!(
            "{} wearables ({} connected) at {} Hz, {mode}, {} s measured, against {}\n\
             sent {} answered {} ({:.0} fixes/s), with position {}, without {}\n\
             latency ms: p50 {:.2} p90 {:.2} p99 {:.2} p99.9 {:.2} max {:.2}\n\
             errors {} | dropped by the server {} | late sends {} (send lag p99 {:.2} ms) | unanswered {}\n",
            self.wearables,
            self.connected,
            self.rate_hz,
            self.seconds,
            self.url,
            self.sent,
            self.answered,
            self.fixes_per_s,
            self.fixes,
            self.no_fix,
            l.p50_ms,
            l.p90_ms,
            l.p99_ms,
            l.p999_ms,
            l.max_ms,
            self.errors,
            self.server_dropped,
            self.late_sends,
            self.send_lag_p99_ms,
            self.unanswered,
        );
        if let Some(p) = self.pairs_per_s_per_core {
            s.push_str(&format!(
                "pairs: {p:.1} pairs/s per core ({} cores, generator included)\n",
                self.cores
            ));
        }
        if self.per_server.len() > 1 {
            for (i, v) in self.per_server.iter().enumerate() {
                s.push_str(&format!(
                    "server {i} {}: {} wearables ({} connected), sent {} answered {}, p50 {:.2} p99 {:.2} ms\n",
                    v.url, v.wearables, v.connected, v.sent, v.answered, v.latency.p50_ms, v.latency.p99_ms
                ));
            }
        }
        for (i, f) in self.feed_subscribers.iter().enumerate() {
            s.push_str(&format!(
                "feed of server {i} {}: {}, {} fixes read, {} skipped\n",
                f.url,
                f.error.as_deref().unwrap_or(if f.connected {
                    "read to the end"
                } else {
                    "not connected"
                }),
                f.fixes,
                f.skipped
            ));
        }
        for p in &self.feed_pairs {
            let latency = p.latency.map_or_else(String::new, |l| {
                format!(
                    "; wearable to feed ms: p50 {:.2} p99 {:.2} max {:.2}",
                    l.p50_ms, l.p99_ms, l.max_ms
                )
            });
            s.push_str(&format!(
                "fixes of server {} on the feed of server {}{}: {} of {} seen, {} missing{latency}\n",
                p.made_on,
                p.seen_on,
                if p.same_server { " (its own)" } else { "" },
                p.seen,
                p.answered,
                p.missing,
            ));
        }
        for e in &self.error_samples {
            s.push_str(&format!("error: {e}\n"));
        }
        s
    }
}

/// What can stop a run before it measures anything.
#[derive(Debug, thiserror::Error)]
pub enum LoadgenError {
    /// The options make no sense.
    #[error("{0}")]
    Options(String),
    /// The scene could not be prepared (rendering, detection).
    #[error("preparing the paper scene: {0}")]
    Scene(String),
    /// The in-process server could not start.
    #[error("starting the in-process server: {0}")]
    Server(String),
}

/// One server the wearables are dealt to.
#[derive(Debug, Clone)]
struct Server {
    /// `ws://host:port`.
    url: String,
    /// A `submit` token of the building.
    token: String,
    /// A token its feed subscriber may read the building's feed with.
    read_token: String,
    building: String,
}

impl Server {
    /// The server of a target, its URL as a WebSocket URL.
    fn of(t: &Target) -> Server {
        let url = t
            .url
            .trim_end_matches('/')
            .replacen("http://", "ws://", 1)
            .replacen("https://", "wss://", 1);
        Server {
            url,
            token: t.token.clone(),
            read_token: t.read_token.clone().unwrap_or_else(|| t.token.clone()),
            building: t.building.clone(),
        }
    }
}

/// Everything the wearables share: the servers, and the messages.
struct Plan {
    servers: Vec<Server>,
    /// Whether feeds are read: each wearable keeps when it read each fix.
    subscribe: bool,
    hello_camera: CameraFile,
    payload: Payload,
    period: Duration,
    wearables: usize,
    /// Sessions opening at once.
    connecting: tokio::sync::Semaphore,
    /// Every wearable and the conductor meet here once the sessions are
    /// open (or failed).
    opened: tokio::sync::Barrier,
}

/// Frame pairs of the walk that pairs mode renders and sends: enough that
/// consecutive observations differ as a moving wearer's do, few enough to
/// render in a few seconds at start.
pub const WALK_PAIRS: usize = 16;

/// The prepared observations.
enum Payload {
    /// The detections of each frame of the walk, serialized once.
    Detections(Vec<Box<serde_json::value::RawValue>>),
    /// The encoded pair message of each rendered frame of the walk; `seq`
    /// and `capture_ms` are patched.
    Pairs(Vec<Vec<u8>>),
}

/// Index `n` steps after `phase` of a ping pong over `len` frames, so the
/// walk never jumps.
fn ping_pong(len: usize, phase: usize, n: u64) -> usize {
    let cycle = (2 * len).saturating_sub(2).max(1);
    let k = (phase + n as usize) % cycle;
    let i = if k < len { k } else { cycle - k };
    i.min(len.saturating_sub(1))
}

impl Plan {
    /// The server wearable `index` is dealt to.
    fn server_of(&self, index: usize) -> &Server {
        &self.servers[index % self.servers.len()]
    }

    /// Message number `n` of a wearable at `phase` of the walk.
    fn message(&self, n: u64, phase: usize) -> Message {
        match &self.payload {
            Payload::Detections(frames) => {
                let message = DetectionsPreencoded {
                    seq: Some(n),
                    capture_ms: Some(now_ms()),
                    detections: &frames[ping_pong(frames.len(), phase, n)],
                };
                Message::Text(message.to_text().into())
            }
            Payload::Pairs(pairs) => {
                let mut b = pairs[ping_pong(pairs.len(), phase, n)].clone();
                b[4..12].copy_from_slice(&now_ms().to_le_bytes());
                b[12..20].copy_from_slice(&n.to_le_bytes());
                Message::Binary(b.into())
            }
        }
    }
}

/// One wearable's tally.
#[derive(Default)]
struct Tally {
    connected: bool,
    sent: u64,
    answered: u64,
    fixes: u64,
    no_fix: u64,
    latencies_us: Vec<u32>,
    lags_us: Vec<u32>,
    errors: u64,
    error_samples: Vec<String>,
    server_dropped: u64,
    late_sends: u64,
    unanswered: u64,
    /// With feeds read: each fix answered in the window, its `seq` and
    /// when it was read.
    fixes_at: Vec<(u64, Instant)>,
}

impl Tally {
    fn error(&mut self, e: String) {
        self.errors += 1;
        if self.error_samples.len() < 3 {
            self.error_samples.push(e);
        }
    }
}

/// When the run's phases start, set once every session is open.
#[derive(Debug, Clone, Copy)]
struct Clock {
    /// First sends (warm-up).
    start: Instant,
    /// Measured window.
    window: (Instant, Instant),
}

/// Runs one wearable: connect, hello, then send on its schedule until the
/// window ends; every answer is matched to its send by `seq`.
async fn wearable(
    plan: Arc<Plan>,
    index: usize,
    mut clock: watch::Receiver<Option<Clock>>,
) -> Tally {
    let mut tally = Tally::default();
    let permit = plan.connecting.acquire().await;
    let ws = match tokio::time::timeout(OPEN_TIMEOUT, open(&plan, index)).await {
        Ok(ws) => ws,
        Err(_) => Err(format!(
            "wearable {index}: no welcome within {OPEN_TIMEOUT:?}"
        )),
    };
    drop(permit);
    plan.opened.wait().await;
    let mut ws = match ws {
        Ok(ws) => ws,
        Err(e) => {
            tally.error(e);
            return tally;
        }
    };
    tally.connected = true;
    let Ok(Some(clock)) = clock.wait_for(Option::is_some).await.map(|c| *c) else {
        return tally;
    };
    // Spread the wearables evenly over one period, and over the walk.
    let phase = index;
    let offset = plan.period.mul_f64(index as f64 / plan.wearables as f64);
    let first = clock.start + offset;
    let (w0, w1) = clock.window;
    let mut n: u64 = 0;
    let due = |n: u64| first + plan.period.mul_f64(n as f64);
    let timer = tokio::time::sleep_until(due(0).into());
    tokio::pin!(timer);
    // (seq, sent at, in the window), oldest first.
    let mut in_flight: VecDeque<(u64, Instant, bool)> = VecDeque::new();
    let mut sending = true;
    loop {
        if !sending && in_flight.is_empty() {
            break;
        }
        tokio::select! {
            biased;
            m = ws.next() => {
                match m {
                    Some(Ok(Message::Text(t))) => {
                        let Ok(msg) = serde_json::from_str::<FixSummary>(t.as_str()) else {
                            tally.error(format!("wearable {index}: unreadable message: {}", cut(t.as_str())));
                            continue;
                        };
                        match msg.kind.as_ref() {
                            "fix" => {
                                if let Some(d) = msg.observations_dropped {
                                    tally.server_dropped = d;
                                }
                                let Some(seq) = msg.seq else { continue };
                                while in_flight.front().is_some_and(|f| f.0 < seq) {
                                    in_flight.pop_front(); // replaced by the server
                                }
                                if let Some((_, at, in_window)) = in_flight.front().copied().filter(|f| f.0 == seq) {
                                    in_flight.pop_front();
                                    if in_window {
                                        tally.answered += 1;
                                        let now = Instant::now();
                                        let us = now.duration_since(at).as_micros().min(u128::from(u32::MAX)) as u32;
                                        tally.latencies_us.push(us);
                                        if plan.subscribe {
                                            tally.fixes_at.push((seq, now));
                                        }
                                        if msg.position_m.is_some() {
                                            tally.fixes += 1;
                                        } else {
                                            tally.no_fix += 1;
                                        }
                                    }
                                }
                            }
                            "error" => tally.error(format!("wearable {index}: server error: {}", msg.message.unwrap_or_default())),
                            "map" => {}
                            other => tally.error(format!("wearable {index}: unexpected message type {other:?}")),
                        }
                    }
                    Some(Ok(Message::Close(f))) => {
                        tally.error(format!("wearable {index}: closed by the server: {f:?}"));
                        break;
                    }
                    Some(Ok(_)) => {}
                    Some(Err(e)) => {
                        tally.error(format!("wearable {index}: {e}"));
                        break;
                    }
                    None => {
                        tally.error(format!("wearable {index}: connection ended"));
                        break;
                    }
                }
            }
            () = &mut timer => {
                if !sending {
                    break; // the drain is over
                }
                let now = Instant::now();
                let mut at = due(n);
                if at >= w1 {
                    sending = false;
                    timer.as_mut().reset((now + DRAIN).into());
                    continue;
                }
                let lag = now.saturating_duration_since(at);
                if lag > plan.period {
                    // Too late for these ticks: skip them.
                    let missed = (lag.as_secs_f64() / plan.period.as_secs_f64()) as u64;
                    for k in 0..missed {
                        if due(n + k) >= w0 && due(n + k) < w1 {
                            tally.late_sends += 1;
                        }
                    }
                    n += missed;
                    at = due(n);
                    if at >= w1 {
                        continue;
                    }
                }
                let in_window = at >= w0;
                if in_window {
                    tally.sent += 1;
                    tally.lags_us.push(now.saturating_duration_since(at).as_micros().min(u128::from(u32::MAX)) as u32);
                }
                let msg = plan.message(n, phase);
                in_flight.push_back((n, Instant::now(), in_window));
                if let Err(e) = ws.send(msg).await {
                    tally.error(format!("wearable {index}: send: {e}"));
                    break;
                }
                n += 1;
                timer.as_mut().reset(due(n).into());
            }
        }
    }
    // What is left was sent and neither answered nor replaced.
    tally.unanswered = in_flight.iter().filter(|f| f.2).count() as u64;
    let _ = ws.close(None).await;
    tally
}

type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Connects wearable `index` and says hello; the open session after the
/// welcome, or what went wrong.
async fn open(plan: &Plan, index: usize) -> Result<Socket, String> {
    let config = WebSocketConfig::default().read_buffer_size(4 << 10);
    let server = plan.server_of(index);
    let url = format!("{}/v1/session?token={}", server.url, server.token);
    // A fleet connecting at once meets the server's per-token request
    // rate: wait as its 429 says and try again (within OPEN_TIMEOUT).
    let (mut ws, _) = loop {
        match tokio_tungstenite::connect_async_with_config(url.as_str(), Some(config), true).await {
            Ok(open) => break open,
            Err(tokio_tungstenite::tungstenite::Error::Http(res)) if res.status() == 429 => {
                let wait = res
                    .headers()
                    .get("retry-after")
                    .and_then(|v| v.to_str().ok()?.parse::<u64>().ok())
                    .unwrap_or(1);
                tokio::time::sleep(Duration::from_secs(wait)).await;
            }
            Err(e) => return Err(format!("wearable {index}: connect: {e}")),
        }
    };
    let hello = ClientMessage::Hello(Hello {
        building: server.building.clone(),
        user: feed::wearable_user(index),
        camera: Some(plan.hello_camera.clone()),
        record: false,
    });
    ws.send(Message::Text(hello.to_text().into()))
        .await
        .map_err(|e| format!("wearable {index}: hello: {e}"))?;
    loop {
        match ws.next().await {
            Some(Ok(Message::Text(t)))
                if serde_json::from_str::<FixSummary>(t.as_str())
                    .is_ok_and(|m| m.kind == "welcome") =>
            {
                return Ok(ws);
            }
            Some(Ok(Message::Text(t))) => {
                return Err(format!("wearable {index}: no welcome: {}", cut(t.as_str())));
            }
            Some(Ok(Message::Close(f))) => {
                return Err(format!("wearable {index}: closed at hello: {f:?}"));
            }
            Some(Ok(_)) => {}
            Some(Err(e)) => return Err(format!("wearable {index}: hello: {e}")),
            None => return Err(format!("wearable {index}: connection ended at hello")),
        }
    }
}

/// At most 200 characters of a message, for error samples.
fn cut(s: &str) -> &str {
    let mut end = s.len().min(200);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

/// The `paper` scene.
fn paper() -> Result<retroloc_sim::Scene, LoadgenError> {
    retroloc_sim::Scene::builtin("paper")
        .ok_or_else(|| LoadgenError::Scene("no built-in scene \"paper\"".into()))
}

/// The detections (as JSON arrays) of each frame of the scene's walk:
/// the map's markers projected at the frame's pose, with noise.
pub fn walk_detections(
    scene: &retroloc_sim::Scene,
) -> Result<Vec<Box<serde_json::value::RawValue>>, LoadgenError> {
    let mut rng = Rng::new(7);
    let mut frames = Vec::new();
    for i in 0..scene.default_frames().max(1) {
        let pose = scene
            .pose(i, 1)
            .map_err(|e| LoadgenError::Scene(e.to_string()))?;
        let dets = observe(
            &scene.map,
            &scene.camera,
            pose.floor_index,
            &pose.floor_from_camera,
            NOISE_PX,
            NOISE_PX,
            &mut rng,
        );
        // Thousandths of a pixel: what a wearable sends.
        let records: Vec<DetectionRecord> =
            dets.iter().map(DetectionRecord::from_detection).collect();
        if records.is_empty() {
            continue;
        }
        frames.push(
            serde_json::value::to_raw_value(&records)
                .map_err(|e| LoadgenError::Scene(e.to_string()))?,
        );
    }
    if frames.is_empty() {
        return Err(LoadgenError::Scene("the walk sees no marker".into()));
    }
    Ok(frames)
}

/// The frame-pair messages of the scene's first `count` frames, encoded as
/// `encoding` says (each render already runs on every core).
pub fn walk_pair_messages(
    scene: &retroloc_sim::Scene,
    encoding: PairEncoding,
    count: usize,
) -> Result<Vec<Vec<u8>>, LoadgenError> {
    (0..count)
        .map(|i| pair_message_of(scene, i, encoding))
        .collect()
}

/// The frame-pair message of frame 0 of the scene, encoded as `encoding`
/// says (thin: segmented by a detector with the scene's camera, as a
/// wearable's).
pub fn pair_message(
    scene: &retroloc_sim::Scene,
    encoding: PairEncoding,
) -> Result<Vec<u8>, LoadgenError> {
    pair_message_of(scene, 0, encoding)
}

/// The frame-pair message of frame `index` of the scene.
fn pair_message_of(
    scene: &retroloc_sim::Scene,
    index: usize,
    encoding: PairEncoding,
) -> Result<Vec<u8>, LoadgenError> {
    let fail = |e: &dyn std::fmt::Display| LoadgenError::Scene(e.to_string());
    let p = scene.render_pair(index, 1).map_err(|e| fail(&e))?;
    let frames = match encoding {
        PairEncoding::Raw => PairFrames::raw(p.on, p.off),
        PairEncoding::Png => {
            let (mut on, mut off) = (Vec::new(), Vec::new());
            encode_png(&p.on, p.width, p.height, &mut on).map_err(|e| fail(&e))?;
            encode_png(&p.off, p.width, p.height, &mut off).map_err(|e| fail(&e))?;
            PairFrames::files(on, off)
        }
        PairEncoding::Thin | PairEncoding::Compact => {
            let (w, h) = (p.width as usize, p.height as usize);
            let on = GrayFrame::packed(&p.on, w, h).map_err(|e| fail(&e))?;
            let off = GrayFrame::packed(&p.off, w, h).map_err(|e| fail(&e))?;
            let config = if encoding == PairEncoding::Compact {
                ThinConfig::compact()
            } else {
                ThinConfig::default()
            };
            return ThinWire::new(&scene.camera)
                .with_thin_config(config)
                .message(&on, &off)
                .map_err(|e| fail(&e));
        }
    };
    Ok(PairMessage {
        capture_ms: 0,
        seq: 0,
        width: p.width,
        height: p.height,
        frames,
    }
    .to_bytes())
}

/// Refuses options that make no sense.
fn check(config: &LoadConfig) -> Result<(), LoadgenError> {
    let fail = |m: &str| Err(LoadgenError::Options(m.into()));
    if config.wearables == 0 {
        return fail("--wearables must be at least 1");
    }
    if !(config.rate_hz.is_finite() && config.rate_hz > 0.0 && config.rate_hz <= 1000.0) {
        return fail("--rate must be in (0, 1000] Hz");
    }
    if !(config.seconds.is_finite() && config.seconds > 0.0) {
        return fail("--seconds must be positive");
    }
    if !(config.warmup_s.is_finite() && config.warmup_s >= 0.0) {
        return fail("the warm-up must be 0 or more seconds");
    }
    Ok(())
}

/// Starts the in-process server for `config` (the paper building, a
/// `submit` and a `read` token).
async fn start_local(
    config: &LoadConfig,
    scene: &retroloc_sim::Scene,
) -> Result<(LocalServer, Server), LoadgenError> {
    // The server's default rate cap, unless the load asks for more.
    let cap = Config::local(std::env::temp_dir())
        .max_messages_per_s
        .max(2.0 * config.rate_hz);
    let pool_size = config.pool_size;
    // Every simulated wearable shares the one submit token.
    let connections = config.wearables.max(default_connections_per_token());
    let s = LocalServer::start_with(SocketAddr::from(([127, 0, 0, 1], 0)), scene, |c| {
        c.max_messages_per_s = cap;
        c.pool_size = pool_size;
        c.max_connections_per_token = connections;
    })
    .await
    .map_err(|e| LoadgenError::Server(format!("{e:#}")))?;
    let server = Server {
        url: s.ws_url(),
        token: s.submit_token.clone(),
        read_token: s.read_token.clone(),
        building: s.building.clone(),
    };
    Ok((s, server))
}

/// What the wearables and the feed subscribers brought back.
struct Outcome {
    tallies: Vec<Tally>,
    feeds: Vec<feed::FeedTally>,
}

/// Opens the feed subscribers (if asked) and the wearables' sessions,
/// runs the load, and collects every tally.
async fn drive(config: &LoadConfig, plan: Arc<Plan>) -> Outcome {
    let mut subscribers = Vec::new();
    if plan.subscribe {
        for server in &plan.servers {
            subscribers.push(feed::Subscriber::open(server, &server.read_token).await);
        }
    }
    let (stop_tx, stop_rx) = watch::channel(false);
    let feeds: Vec<_> = subscribers
        .into_iter()
        .map(|s| tokio::spawn(s.run(stop_rx.clone())))
        .collect();
    let (clock_tx, clock_rx) = watch::channel(None);
    let tasks: Vec<_> = (0..config.wearables)
        .map(|i| tokio::spawn(wearable(Arc::clone(&plan), i, clock_rx.clone())))
        .collect();
    plan.opened.wait().await;
    let start = Instant::now() + Duration::from_millis(200);
    let w0 = start + Duration::from_secs_f64(config.warmup_s);
    let w1 = w0 + Duration::from_secs_f64(config.seconds);
    let _ = clock_tx.send(Some(Clock {
        start,
        window: (w0, w1),
    }));
    let mut tallies = Vec::with_capacity(tasks.len());
    for t in tasks {
        tallies.push(t.await.unwrap_or_default());
    }
    if !feeds.is_empty() {
        tokio::time::sleep(feed::FEED_DRAIN).await;
    }
    let _ = stop_tx.send(true);
    let mut out = Vec::with_capacity(feeds.len());
    for (f, server) in feeds.into_iter().zip(&plan.servers) {
        out.push(
            f.await
                .unwrap_or_else(|_| feed::FeedTally::lost(&server.url)),
        );
    }
    Outcome {
        tallies,
        feeds: out,
    }
}

/// Sums the wearables' tallies (all of them, or those of one server).
fn total<'a>(tallies: impl Iterator<Item = &'a Tally>) -> (Tally, usize) {
    let mut all = Tally::default();
    let mut connected = 0;
    for t in tallies {
        connected += usize::from(t.connected);
        all.sent += t.sent;
        all.answered += t.answered;
        all.fixes += t.fixes;
        all.no_fix += t.no_fix;
        all.latencies_us.extend_from_slice(&t.latencies_us);
        all.lags_us.extend_from_slice(&t.lags_us);
        all.errors += t.errors;
        for e in &t.error_samples {
            if all.error_samples.len() < 5 {
                all.error_samples.push(e.clone());
            }
        }
        all.server_dropped += t.server_dropped;
        all.late_sends += t.late_sends;
        all.unanswered += t.unanswered;
    }
    (all, connected)
}

/// Each server's share of the tallies (wearable `i` went to server
/// `i % servers.len()`).
fn per_server(servers: &[Server], tallies: &[Tally]) -> Vec<ServerSummary> {
    let n = servers.len();
    servers
        .iter()
        .enumerate()
        .map(|(k, server)| {
            let (mut t, connected) = total(tallies.iter().skip(k).step_by(n));
            ServerSummary {
                url: server.url.clone(),
                wearables: tallies.iter().skip(k).step_by(n).count(),
                connected,
                sent: t.sent,
                answered: t.answered,
                latency: Latency::of(&mut t.latencies_us),
            }
        })
        .collect()
}

/// Runs the load. On the current tokio runtime (multi-threaded: the
/// in-process server and the wearables share it).
pub async fn run(config: &LoadConfig) -> Result<Summary, LoadgenError> {
    check(config)?;
    let scene = paper()?;
    let payload = match config.mode {
        Mode::Detections => Payload::Detections(walk_detections(&scene)?),
        Mode::Pairs => Payload::Pairs(walk_pair_messages(
            &scene,
            config.pair_encoding,
            WALK_PAIRS,
        )?),
    };
    let pair = match &payload {
        Payload::Pairs(pairs) => Some((
            config.pair_encoding,
            pairs.iter().map(Vec::len).sum::<usize>() / pairs.len().max(1),
        )),
        Payload::Detections(_) => None,
    };
    let hello_camera = CameraFile::from_model(&scene.camera);
    let (local, servers) = if config.targets.is_empty() {
        let (local, server) = start_local(config, &scene).await?;
        (Some(local), vec![server])
    } else {
        (None, config.targets.iter().map(Server::of).collect())
    };
    let plan = Arc::new(Plan {
        servers,
        subscribe: config.subscribe,
        hello_camera,
        payload,
        period: Duration::from_secs_f64(1.0 / config.rate_hz),
        wearables: config.wearables,
        connecting: tokio::sync::Semaphore::new(256),
        opened: tokio::sync::Barrier::new(config.wearables + 1),
    });
    let outcome = drive(config, Arc::clone(&plan)).await;
    if let Some(s) = local {
        let _ = s.stop().await;
    }
    let mut summary = summarize(config, &plan.servers, outcome);
    summary.pair = pair;
    Ok(summary)
}

/// The summary of a run.
fn summarize(config: &LoadConfig, servers: &[Server], outcome: Outcome) -> Summary {
    let Outcome { mut tallies, feeds } = outcome;
    let (mut all, connected) = total(tallies.iter());
    let answered: Vec<feed::Answered> = tallies
        .iter_mut()
        .enumerate()
        .map(|(i, t)| feed::Answered {
            wearable: i,
            server: i % servers.len(),
            fixes: std::mem::take(&mut t.fixes_at),
        })
        .collect();
    let feed_pairs = feed::pairs(servers.len(), &answered, &feeds);
    let feed_subscribers: Vec<FeedSubscriber> = feeds.into_iter().map(|f| f.summary).collect();
    for f in &feed_subscribers {
        if let Some(e) = f.error.as_ref().filter(|_| !f.connected) {
            all.error(e.clone());
        }
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let fixes_per_s = all.answered as f64 / config.seconds;
    Summary {
        mode: Some(config.mode),
        pair: None,
        wearables: config.wearables,
        connected,
        rate_hz: config.rate_hz,
        seconds: config.seconds,
        url: servers[0].url.clone(),
        urls: servers.iter().map(|s| s.url.clone()).collect(),
        sent: all.sent,
        answered: all.answered,
        fixes: all.fixes,
        no_fix: all.no_fix,
        fixes_per_s,
        latency: Latency::of(&mut all.latencies_us),
        errors: all.errors,
        error_samples: all.error_samples,
        server_dropped: all.server_dropped,
        late_sends: all.late_sends,
        send_lag_p99_ms: Latency::of(&mut all.lags_us).p99_ms,
        unanswered: all.unanswered,
        cores,
        pairs_per_s_per_core: (config.mode == Mode::Pairs).then(|| fixes_per_s / cores as f64),
        per_server: per_server(servers, &tallies),
        feed_subscribers,
        feed_pairs,
    }
}

/// The CPU cost of one answer on one core, without sockets: the engine of
/// a session (tracker included) on the walk's detections, and on a raw
/// VGA pair (detector included).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SolveCost {
    /// Detections mode, microseconds per observation.
    pub detections_us: f64,
    /// Frame-pair mode, raw pair, milliseconds per pair.
    pub pair_ms: f64,
    /// Frame-pair mode, thin pair (its decoding included), milliseconds
    /// per pair.
    pub thin_ms: f64,
}

/// Measures [`SolveCost`] (about two seconds).
pub fn solve_cost() -> Result<SolveCost, LoadgenError> {
    let scene = paper()?;
    let live = LiveMap {
        building: BUILDING.into(),
        version: 1,
        map: Arc::new(scene.map.clone()),
    };
    let frames: Vec<Vec<DetectionRecord>> = walk_detections(&scene)?
        .iter()
        .map(|s| serde_json::from_str(s.get()))
        .collect::<Result<_, _>>()
        .map_err(|e| LoadgenError::Scene(e.to_string()))?;
    let mut engine = Engine::new(true);
    let fail = |e: &dyn std::fmt::Display| LoadgenError::Scene(e.to_string());
    let n: u32 = 4000;
    let t0 = Instant::now();
    for i in 0..n {
        let k = i as usize % (2 * frames.len() - 2).max(1);
        let f = if k < frames.len() {
            k
        } else {
            2 * frames.len() - 2 - k
        };
        let obs = Observation {
            seq: None,
            capture_ms: 1_000_000 + 67 * u64::from(i),
            data: ObservationData::Detections(frames[f].clone()),
        };
        engine
            .process(&live, &scene.camera, obs)
            .map_err(|e| fail(&e))?;
    }
    let detections_us = t0.elapsed().as_secs_f64() / f64::from(n) * 1e6;
    let raw =
        PairMessage::parse(&pair_message(&scene, PairEncoding::Raw)?).map_err(|e| fail(&e))?;
    let thin =
        PairMessage::parse(&pair_message(&scene, PairEncoding::Thin)?).map_err(|e| fail(&e))?;
    let pair_ms = pair_cost(&live, &scene.camera, &raw)?;
    let thin_ms = pair_cost(&live, &scene.camera, &thin)?;
    Ok(SolveCost {
        detections_us,
        pair_ms,
        thin_ms,
    })
}

/// Milliseconds a session's engine takes for `pair` (decoding, detection,
/// solve, track), on one core, after one pair to warm up.
fn pair_cost(
    live: &LiveMap,
    camera: &retroloc_core::CameraModel,
    pair: &PairMessage,
) -> Result<f64, LoadgenError> {
    let fail = |e: &dyn std::fmt::Display| LoadgenError::Scene(e.to_string());
    let n = 30;
    let mut engine = Engine::new(true);
    let mut total = Duration::ZERO;
    for i in 0..=n {
        let obs = Observation {
            seq: None,
            capture_ms: 1_000_000 + 67 * i,
            data: ObservationData::Pair(pair.clone()),
        };
        let t0 = Instant::now();
        engine.process(live, camera, obs).map_err(|e| fail(&e))?;
        if i > 0 {
            total += t0.elapsed();
        }
    }
    Ok(total.as_secs_f64() / n as f64 * 1e3)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_walk_goes_back_and_forth_without_a_jump() {
        let steps: Vec<usize> = (0..8).map(|n| ping_pong(3, 0, n)).collect();
        assert_eq!(steps, [0, 1, 2, 1, 0, 1, 2, 1]);
        assert_eq!(ping_pong(3, 2, 0), 2);
        assert_eq!(ping_pong(1, 5, 7), 0);
    }

    #[test]
    fn pairs_mode_sends_a_walk_of_different_pairs() {
        let scene = paper().unwrap();
        let pairs = walk_pair_messages(&scene, PairEncoding::Raw, 3).unwrap();
        assert_eq!(pairs.len(), 3);
        assert_eq!(pairs[0], pair_message(&scene, PairEncoding::Raw).unwrap());
        assert!(pairs[0] != pairs[1] && pairs[1] != pairs[2]);
    }
}
