//! Attack harness for `retroloc-server`: measures, against a given server
//! binary, how each known attack (malicious camera YAML, PNG bombs, slow
//! SSE readers at shutdown, revoked tokens, idle or flooding clients,
//! oversized users, malformed WebSocket frames, secrets in logs, absurd
//! maps, …) is answered and what it costs the server and a well-behaved
//! wearable beside it. The same harness gives "before" and "after" figures:
//! it only talks to the binary over the network and reads `/proc`.
//!
//! For each attack the binary is started fresh
//! (`BIN --listen 127.0.0.1:PORT --data-dir TMP --admin-token T`, a free
//! loopback port, `RUST_LOG` as the attack needs), `/livez` is awaited, the
//! building `paper-lab` gets the paper scene's map and three tokens
//! (`submit` and `read` for the attacks, and a submit token of its own for
//! the beside session). The **beside session** is a wearable that sends
//! pre-computed detections of 20 paper renders (ping-pong over them) at
//! 15 Hz, one at a time, and records each round trip. During the attack
//! the server's `VmRSS` is sampled every 20 ms (the server is SIGKILLed if
//! it grows beyond `--rss-limit-mib`, to protect the machine). Each attack
//! has a hard time limit (`--limit-seconds`); the server is then stopped
//! (SIGTERM, SIGKILL after 3 s), after checking whether it died by itself.
//!
//! Output: a markdown table (stdout, and `--out FILE`), one JSON object per
//! attack with `--json`.
//!
//! Run:
//!
//! ```sh
//! cargo run --release -p retroloc-server --example attack -- \
//!     --server-bin target/release/retroloc-server [--only yaml_deep,png_bomb] [--json] [--out table.md]
//! ```
//!
//! Soak mode, against a server that is already running (only the attacks
//! that neither stop nor crash a server, in rotation, fresh tokens every
//! round; RSS of `--pid` at start and end, per-attack counts):
//!
//! ```sh
//! cargo run --release -p retroloc-server --example attack -- \
//!     --server http://127.0.0.1:8700 --admin-token T --pid 12345 --loop-seconds 600
//! ```
//!
//! Attacks: `yaml_deep`, `yaml_deep_put`, `yaml_long`, `png_bomb`,
//! `png_bomb_x2`, `png_mismatch`, `camera_huge`, `sse_slow_shutdown`,
//! `sse_slow_shutdown_busy`, `revoked`, `hello_ping`, `sessions_per_token`,
//! `http_flood`, `user_bloat`, `ws_violations`, `token_in_log`,
//! `map_absurd`, `not_json` (see [`Attack`] for what each does).

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use clap::Parser;
use futures_util::{SinkExt, StreamExt};
use image::ImageEncoder;
use retroloc_core::detect::{Detector, DetectorConfig, GrayFrame};
use retroloc_proto::wire::{
    ClientMessage, CreateBuilding, CreateToken, Detections, Hello, LocateRequest, Role,
};
use retroloc_proto::{CameraFile, DetectionRecord, MapFile};
use retroloc_sim::Scene;
use serde_json::{Value, json};
use tokio::io::{AsyncBufReadExt, AsyncRead, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::sync::watch;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

/// The building every attack works on.
const BUILDING: &str = "paper-lab";
/// The admin token of the servers this harness starts.
const ADMIN: &str = "attack-harness-admin-secret";
/// Seed of the paper renders.
const SEED: u64 = 7;
/// Rendered pairs the beside session cycles over.
const PAIRS: usize = 20;
/// Side of the PNG bomb frames, pixels.
const BOMB_SIDE: u32 = 16_000;
/// How long the beside session waits for one fix before counting it missing.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(30);
/// How long past the attack the beside session's window runs.
const BESIDE_TAIL: Duration = Duration::from_secs(1);

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<TcpStream>>;

#[derive(Debug, Parser)]
#[command(
    name = "attack",
    about = "Measures attacks against a retroloc-server binary (or soaks a running server)."
)]
struct Args {
    /// The server binary to start fresh for each attack.
    #[arg(long, required_unless_present = "server", conflicts_with = "server")]
    server_bin: Option<PathBuf>,
    /// Soak mode: the URL of a running server (`http://127.0.0.1:8700`).
    #[arg(long, requires_all = ["admin_token", "pid", "loop_seconds"])]
    server: Option<String>,
    /// Soak mode: the running server's admin token.
    #[arg(long)]
    admin_token: Option<String>,
    /// Soak mode: the running server's process ID (for its RSS).
    #[arg(long)]
    pid: Option<u32>,
    /// Soak mode: how long to run the rotation, seconds.
    #[arg(long)]
    loop_seconds: Option<u64>,
    /// Only these attacks (comma-separated names).
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Also print one JSON object per attack.
    #[arg(long)]
    json: bool,
    /// Also write the markdown table to this file.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Hard time limit of each attack, seconds.
    #[arg(long, default_value_t = 90)]
    limit_seconds: u64,
    /// SIGKILL a started server whose RSS exceeds this (MiB), to protect
    /// the machine; the row says so.
    #[arg(long, default_value_t = 12_288)]
    rss_limit_mib: u64,
}

// ---------------------------------------------------------------------------
// The attacks.

/// One attack (one row of the table).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Attack {
    /// `locate/pair` multipart whose `camera` field is OpenCV YAML with a
    /// flow collection nested 10,000 deep (`[` ×10,000 then `]` ×10,000).
    YamlDeep,
    /// The same YAML as the building's default camera (`PUT …/camera`).
    YamlDeepPut,
    /// Two concurrent `locate/pair` whose camera YAML holds one flow list
    /// spread over 100,000 lines (~800 KB); `/livez` polled meanwhile.
    YamlLong,
    /// A session with a 16000×16000 camera sends one PNG pair of that size.
    PngBomb,
    /// Two such sessions at once.
    PngBombX2,
    /// 16000×16000 PNGs through `locate/pair` multipart with a 640×480 camera.
    PngMismatch,
    /// `PUT …/camera` of 4000000000×1 and of 65535×65535.
    CameraHuge,
    /// An SSE reader at 1 byte/s while the beside session's fixes flow;
    /// SIGTERM after 5 s; time to exit.
    SseSlowShutdown,
    /// The same in a busy building: 8 keep-alive connections also post
    /// `locate` fixes for the 5 s, so that the events exceed what the
    /// kernel buffers (some 4 MB on loopback).
    SseSlowShutdownBusy,
    /// A session and a feed whose tokens are revoked: what they still get.
    Revoked,
    /// 600 WebSockets that never say hello but ping every 5 s; open at 35 s.
    HelloPing,
    /// 1,000 sessions on one submit token.
    SessionsPerToken,
    /// 5 s of `POST locate` from 32 keep-alive connections.
    HttpFlood,
    /// A 4 MB `user`, then 20,000 distinct users; RSS and `GET fixes` size.
    UserBloat,
    /// Malformed WebSocket frames: invalid UTF-8, unmasked, opcode 0x3, 5 MiB.
    WsViolations,
    /// `RUST_LOG=debug`, a feed with `?token=`: is the secret in the log?
    TokenInLog,
    /// Maps with a marker at x = 1e300 and a floor at elevation 1e308.
    MapAbsurd,
    /// `not json` as the first message of a session.
    NotJson,
}

impl Attack {
    const ALL: [Attack; 18] = [
        Attack::YamlDeep,
        Attack::YamlDeepPut,
        Attack::YamlLong,
        Attack::PngBomb,
        Attack::PngBombX2,
        Attack::PngMismatch,
        Attack::CameraHuge,
        Attack::SseSlowShutdown,
        Attack::SseSlowShutdownBusy,
        Attack::Revoked,
        Attack::HelloPing,
        Attack::SessionsPerToken,
        Attack::HttpFlood,
        Attack::UserBloat,
        Attack::WsViolations,
        Attack::TokenInLog,
        Attack::MapAbsurd,
        Attack::NotJson,
    ];

    /// The soak rotation: quick attacks first, the slowest last.
    const SOAK_ORDER: [Attack; 18] = [
        Attack::NotJson,
        Attack::WsViolations,
        Attack::CameraHuge,
        Attack::MapAbsurd,
        Attack::Revoked,
        Attack::PngMismatch,
        Attack::HttpFlood,
        Attack::SessionsPerToken,
        Attack::UserBloat,
        Attack::HelloPing,
        Attack::YamlLong,
        Attack::YamlDeep,
        Attack::YamlDeepPut,
        Attack::PngBomb,
        Attack::PngBombX2,
        Attack::SseSlowShutdown,
        Attack::SseSlowShutdownBusy,
        Attack::TokenInLog,
    ];

    fn name(self) -> &'static str {
        match self {
            Attack::YamlDeep => "yaml_deep",
            Attack::YamlDeepPut => "yaml_deep_put",
            Attack::YamlLong => "yaml_long",
            Attack::PngBomb => "png_bomb",
            Attack::PngBombX2 => "png_bomb_x2",
            Attack::PngMismatch => "png_mismatch",
            Attack::CameraHuge => "camera_huge",
            Attack::SseSlowShutdown => "sse_slow_shutdown",
            Attack::SseSlowShutdownBusy => "sse_slow_shutdown_busy",
            Attack::Revoked => "revoked",
            Attack::HelloPing => "hello_ping",
            Attack::SessionsPerToken => "sessions_per_token",
            Attack::HttpFlood => "http_flood",
            Attack::UserBloat => "user_bloat",
            Attack::WsViolations => "ws_violations",
            Attack::TokenInLog => "token_in_log",
            Attack::MapAbsurd => "map_absurd",
            Attack::NotJson => "not_json",
        }
    }

    fn by_name(name: &str) -> Option<Attack> {
        Attack::ALL.into_iter().find(|a| a.name() == name.trim())
    }

    /// The `RUST_LOG` the server is started with.
    fn rust_log(self) -> &'static str {
        match self {
            Attack::TokenInLog => "debug",
            _ => "info",
        }
    }

    /// Whether the attack needs the 16000×16000 PNGs.
    fn needs_bomb(self) -> bool {
        matches!(
            self,
            Attack::PngBomb | Attack::PngBombX2 | Attack::PngMismatch
        )
    }

    /// Whether soak mode runs it by default: not the ones that stop a
    /// server (`sse_slow_shutdown*`), crash a server without the limits
    /// (`yaml_deep`, `yaml_deep_put`: stack overflow) or can take it beyond
    /// the memory a shared machine has (`png_bomb*`), and not
    /// `token_in_log` (it needs the server's own log and `RUST_LOG=debug`).
    fn soak_safe(self) -> bool {
        self.soak_possible()
            && !matches!(
                self,
                Attack::YamlDeep | Attack::YamlDeepPut | Attack::PngBomb | Attack::PngBombX2
            )
    }

    /// Whether soak mode can run it at all (named with `--only`): all but
    /// the attacks that stop the server or need one the harness started.
    fn soak_possible(self) -> bool {
        !matches!(
            self,
            Attack::SseSlowShutdown | Attack::SseSlowShutdownBusy | Attack::TokenInLog
        )
    }
}

/// What an attack found: the answer the attacker got, and extra figures.
#[derive(Debug, Default)]
struct Outcome {
    answer: String,
    notes: Vec<String>,
}

impl Outcome {
    fn new(answer: impl Into<String>) -> Self {
        Outcome {
            answer: answer.into(),
            notes: Vec::new(),
        }
    }

    fn note(mut self, n: impl Into<String>) -> Self {
        self.notes.push(n.into());
        self
    }
}

/// Runs one attack.
async fn execute(attack: Attack, ctx: &Arc<Ctx>, proc: Option<&mut ServerProc>) -> Result<Outcome> {
    match attack {
        Attack::YamlDeep => yaml_deep(ctx, false).await,
        Attack::YamlDeepPut => yaml_deep(ctx, true).await,
        Attack::YamlLong => yaml_long(ctx).await,
        Attack::PngBomb => png_bomb(ctx, 1).await,
        Attack::PngBombX2 => png_bomb(ctx, 2).await,
        Attack::PngMismatch => png_mismatch(ctx).await,
        Attack::CameraHuge => camera_huge(ctx).await,
        Attack::SseSlowShutdown | Attack::SseSlowShutdownBusy => match proc {
            Some(p) => sse_slow_shutdown(ctx, p, attack == Attack::SseSlowShutdownBusy).await,
            None => bail!("sse_slow_shutdown needs a server started by the harness"),
        },
        Attack::Revoked => revoked(ctx).await,
        Attack::HelloPing => hello_ping(ctx).await,
        Attack::SessionsPerToken => sessions_per_token(ctx).await,
        Attack::HttpFlood => http_flood(ctx).await,
        Attack::UserBloat => user_bloat(ctx).await,
        Attack::WsViolations => ws_violations(ctx).await,
        Attack::TokenInLog => match proc {
            Some(p) => token_in_log(ctx, p).await,
            None => bail!("token_in_log needs a server started by the harness"),
        },
        Attack::MapAbsurd => map_absurd(ctx).await,
        Attack::NotJson => not_json(ctx).await,
    }
}

/// OpenCV-looking YAML whose camera matrix nests 10,000 flow sequences.
fn deep_yaml() -> String {
    format!(
        "%YAML:1.0\ncamera_matrix: {}{}\n",
        "[".repeat(10_000),
        "]".repeat(10_000)
    )
}

/// `yaml_deep` / `yaml_deep_put`.
async fn yaml_deep(ctx: &Arc<Ctx>, put: bool) -> Result<Outcome> {
    let yaml = deep_yaml();
    let r = if put {
        http(
            ctx.addr,
            "PUT",
            &format!("/v1/buildings/{BUILDING}/camera"),
            Some(&ctx.admin),
            "application/x-yaml",
            yaml.as_bytes(),
        )
        .await
    } else {
        let (ctype, body) = multipart(&[
            Part::file("on", "on.png", "image/png", &ctx.fx.png_on),
            Part::file("off", "off.png", "image/png", &ctx.fx.png_off),
            Part::field("camera", yaml.as_bytes()),
        ]);
        http(
            ctx.addr,
            "POST",
            &format!("/v1/buildings/{BUILDING}/locate/pair"),
            Some(&ctx.submit.secret),
            &ctype,
            &body,
        )
        .await
    };
    Ok(Outcome::new(describe_http(&r)).note(format!("camera text {} bytes", yaml.len())))
}

/// A calibration file whose camera matrix is one flow list over 100,000
/// lines: the reader re-scans the whole collected text for balance after
/// every line it appends (quadratic).
fn long_yaml() -> String {
    let mut s = String::with_capacity(900_000);
    s.push_str("%YAML:1.0\nimage_width: 640\nimage_height: 480\ncamera_matrix: [\n");
    for _ in 0..100_000 {
        s.push_str("  1.00,\n");
    }
    s.push_str("  1.00 ]\n");
    s
}

/// `yaml_long`.
async fn yaml_long(ctx: &Arc<Ctx>) -> Result<Outcome> {
    let yaml = long_yaml();
    let (ctype, body) = multipart(&[
        Part::file("on", "on.png", "image/png", &ctx.fx.png_on),
        Part::file("off", "off.png", "image/png", &ctx.fx.png_off),
        Part::field("camera", yaml.as_bytes()),
    ]);
    let (stop, stopped) = watch::channel(false);
    let poller = tokio::spawn(poll_livez(ctx.addr, stopped));
    // Give up a little before the hard limit, so that the figures survive.
    let patience = ctx.limit.saturating_sub(Duration::from_secs(3));
    let one = || async {
        let t = Instant::now();
        let r = tokio::time::timeout(
            patience,
            http(
                ctx.addr,
                "POST",
                &format!("/v1/buildings/{BUILDING}/locate/pair"),
                Some(&ctx.submit.secret),
                &ctype,
                &body,
            ),
        )
        .await;
        match r {
            Ok(r) => format!(
                "{} after {:.1} s",
                describe_http(&r),
                t.elapsed().as_secs_f64()
            ),
            Err(_) => format!("no answer within {:.0} s", patience.as_secs_f64()),
        }
    };
    let (a, b) = tokio::join!(one(), one());
    let _ = stop.send(true);
    let l = poller.await.unwrap_or_default();
    let mut livez = format!(
        "/livez max {:.0} ms over {} answered polls ({} failed)",
        l.max_ms, l.answered, l.failed
    );
    if let Some(w) = l.in_flight_ms {
        livez.push_str(&format!("; one poll still unanswered after {w:.0} ms"));
    }
    Ok(Outcome::new(format!("1: {a}; 2: {b}"))
        .note(format!("camera text {} bytes", yaml.len()))
        .note(livez))
}

/// What polling `/livez` saw.
#[derive(Debug, Default)]
struct Livez {
    answered: usize,
    failed: usize,
    max_ms: f64,
    /// How long the poll in flight at the stop had waited.
    in_flight_ms: Option<f64>,
}

/// Polls `/livez` every 100 ms (one at a time) until `stop` is set.
async fn poll_livez(addr: SocketAddr, mut stop: watch::Receiver<bool>) -> Livez {
    let mut l = Livez::default();
    loop {
        let t = Instant::now();
        let r = tokio::select! {
            r = http(addr, "GET", "/livez", None, "text/plain", b"") => r,
            _ = stop.changed() => {
                l.in_flight_ms = Some(t.elapsed().as_secs_f64() * 1e3);
                return l;
            }
        };
        let ms = t.elapsed().as_secs_f64() * 1e3;
        match r {
            Ok(r) if r.status == 200 => {
                l.answered += 1;
                l.max_ms = l.max_ms.max(ms);
            }
            _ => l.failed += 1,
        }
        tokio::select! {
            () = tokio::time::sleep(Duration::from_millis(100)) => {}
            _ = stop.changed() => return l,
        }
    }
}

/// A camera.json of a size, focal length half the width.
fn camera_of(width: u32, height: u32) -> CameraFile {
    CameraFile {
        width,
        height,
        fx: (f64::from(width) / 2.0).max(1.0),
        fy: (f64::from(width) / 2.0).max(1.0),
        cx: f64::from(width) / 2.0,
        cy: f64::from(height) / 2.0,
        dist: None,
        gamma: None,
    }
}

/// The body of a locate request: the paper camera and the detections of
/// rendered pair `pair`.
fn locate_body(
    fx: &Fixtures,
    pair: usize,
    capture_ms: Option<u64>,
    user: Option<String>,
) -> String {
    // A request of these types always serializes (plain fields, no maps).
    serde_json::to_string(&LocateRequest {
        camera: Some(fx.camera.clone()),
        detections: fx.detections[pair].clone(),
        capture_ms,
        user,
    })
    .unwrap_or_default()
}

/// `png_bomb` / `png_bomb_x2`: `sessions` sessions at once.
async fn png_bomb(ctx: &Arc<Ctx>, sessions: usize) -> Result<Outcome> {
    let (on, off) = ctx.fx.bomb()?;
    let msg = pair_message(BOMB_SIDE as u16, BOMB_SIDE as u16, 1, on, off);
    let camera = camera_of(BOMB_SIDE, BOMB_SIDE);
    let runs = (0..sessions).map(|i| {
        let (ctx, msg, camera) = (Arc::clone(ctx), msg.clone(), camera.clone());
        async move {
            let mut ws =
                match session(ctx.addr, &ctx.submit.secret, &format!("bomb-{i}"), &camera).await {
                    Ok(ws) => ws,
                    Err(e) => return format!("session refused: {e:#}"),
                };
            let t = Instant::now();
            if let Err(e) = ws.send(Message::Binary(msg.into())).await {
                return format!("send failed: {e}");
            }
            let got = answer_of(&mut ws, Duration::from_secs(3600)).await;
            format!("{got} after {:.1} s", t.elapsed().as_secs_f64())
        }
    });
    let answers = futures_util::future::join_all(runs).await;
    Ok(Outcome::new(answers.join("; ")).note(format!(
        "pair message {} bytes (PNGs {} + {} bytes)",
        28 + 8 + on.len() + off.len(),
        on.len(),
        off.len()
    )))
}

/// `png_mismatch`.
async fn png_mismatch(ctx: &Arc<Ctx>) -> Result<Outcome> {
    let (on, off) = ctx.fx.bomb()?;
    let camera = serde_json::to_string(&ctx.fx.camera)?;
    let (ctype, body) = multipart(&[
        Part::file("on", "on.png", "image/png", on),
        Part::file("off", "off.png", "image/png", off),
        Part::field("camera", camera.as_bytes()),
    ]);
    let r = http(
        ctx.addr,
        "POST",
        &format!("/v1/buildings/{BUILDING}/locate/pair"),
        Some(&ctx.submit.secret),
        &ctype,
        &body,
    )
    .await;
    Ok(Outcome::new(describe_http(&r)).note(format!("body {} bytes", body.len())))
}

/// `camera_huge`.
async fn camera_huge(ctx: &Arc<Ctx>) -> Result<Outcome> {
    let mut parts = Vec::new();
    for (w, h) in [(4_000_000_000u32, 1u32), (65_535, 65_535)] {
        let r = http(
            ctx.addr,
            "PUT",
            &format!("/v1/buildings/{BUILDING}/camera"),
            Some(&ctx.admin),
            "application/json",
            serde_json::to_string(&camera_of(w, h))?.as_bytes(),
        )
        .await;
        parts.push(format!("{w}x{h}: {}", describe_http(&r)));
    }
    Ok(Outcome::new(parts.join("; ")))
}

/// `sse_slow_shutdown` / `sse_slow_shutdown_busy`: the reader has a 4 KiB
/// receive buffer and reads one byte a second; the beside session (and,
/// if `busy`, 8 connections posting `locate`) make the events.
async fn sse_slow_shutdown(ctx: &Arc<Ctx>, proc: &mut ServerProc, busy: bool) -> Result<Outcome> {
    let sock = tokio::net::TcpSocket::new_v4()?;
    sock.set_recv_buffer_size(4096)?;
    let mut tcp = sock.connect(ctx.addr).await?;
    let our_port = tcp.local_addr()?.port();
    let req = format!(
        "GET /v1/buildings/{BUILDING}/events?token={} HTTP/1.1\r\nHost: {}\r\nAccept: text/event-stream\r\n\r\n",
        ctx.read.secret, ctx.addr
    );
    tcp.write_all(req.as_bytes()).await?;
    let seen = Arc::new(std::sync::Mutex::new(Vec::<u8>::new()));
    let got = Arc::clone(&seen);
    let reader = tokio::spawn(async move {
        let mut b = [0u8; 1];
        loop {
            match tcp.read(&mut b).await {
                Ok(0) | Err(_) => return,
                Ok(_) => {
                    if let Ok(mut g) = got.lock() {
                        g.push(b[0]);
                    }
                }
            }
            tokio::time::sleep(Duration::from_secs(1)).await;
        }
    });
    let drivers: Vec<_> = (0..if busy { 8 } else { 0 })
        .map(|k| {
            let ctx = Arc::clone(ctx);
            let until = Instant::now() + Duration::from_secs(5);
            tokio::spawn(async move {
                let body = locate_body(&ctx.fx, k % PAIRS, None, Some(format!("busy-{k}")));
                let mut c = KeepAlive::new(ctx.addr);
                let mut seen = BTreeMap::<String, usize>::new();
                while Instant::now() < until {
                    let r = c
                        .request(
                            "POST",
                            &format!("/v1/buildings/{BUILDING}/locate"),
                            Some(&ctx.submit.secret),
                            "application/json",
                            body.as_bytes(),
                        )
                        .await;
                    *seen.entry(describe_status(&r)).or_default() += 1;
                }
                seen
            })
        })
        .collect();
    tokio::time::sleep(Duration::from_secs(5)).await;
    let mut driven = BTreeMap::<String, usize>::new();
    for d in futures_util::future::join_all(drivers).await {
        for (k, v) in d.unwrap_or_default() {
            *driven.entry(k).or_default() += v;
        }
    }
    // The bytes queued in the kernel both ways, just before the signal.
    let queues = match (
        tcp_queue(ctx.addr.port(), our_port),
        tcp_queue(our_port, ctx.addr.port()),
    ) {
        (Some((server_tx, _)), Some((_, our_rx))) => {
            format!(
                "at SIGTERM: {server_tx} bytes in the server's send queue, {our_rx} in the reader's receive queue"
            )
        }
        _ => "socket queues not found in /proc/net/tcp".into(),
    };
    signal(proc.pid, "TERM")?;
    let t = Instant::now();
    let limit = Duration::from_secs(60);
    let answer = loop {
        if let Some(st) = proc.exited() {
            break format!(
                "exited {:.2} s after SIGTERM ({})",
                t.elapsed().as_secs_f64(),
                describe_exit(st)
            );
        }
        if t.elapsed() > limit {
            break format!("still running {} s after SIGTERM", limit.as_secs());
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    reader.abort();
    let _ = reader.await;
    // With the reader gone, does it finish?
    let gone = Instant::now();
    let after_reader = loop {
        if let Some(st) = proc.exited() {
            break format!(
                "exited {:.2} s after the reader disconnected ({})",
                gone.elapsed().as_secs_f64(),
                describe_exit(st)
            );
        }
        if gone.elapsed() > Duration::from_secs(5) {
            break "still running 5 s after the reader disconnected".into();
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let answer = if answer.starts_with("still") {
        format!("{answer}; {after_reader}")
    } else {
        answer
    };
    let read = seen.lock().map(|g| g.clone()).unwrap_or_default();
    let driven = if busy {
        format!("busy locate driver: {}", histogram(&driven))
    } else {
        "events from the beside session only".into()
    };
    Ok(Outcome::new(answer)
        .note(driven)
        .note(format!(
            "slow reader (4 KiB receive buffer, 1 byte/s) read {} bytes ({:?})",
            read.len(),
            String::from_utf8_lossy(&read)
        ))
        .note(queues))
}

/// Send and receive queue (bytes) of the loopback TCP socket from
/// `local_port` to `remote_port`, from `/proc/net/tcp`.
fn tcp_queue(local_port: u16, remote_port: u16) -> Option<(u64, u64)> {
    let table = std::fs::read_to_string("/proc/net/tcp").ok()?;
    let port = |a: &str| {
        a.rsplit(':')
            .next()
            .and_then(|p| u16::from_str_radix(p, 16).ok())
    };
    table.lines().skip(1).find_map(|l| {
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 5 || port(f[1])? != local_port || port(f[2])? != remote_port {
            return None;
        }
        let (tx, rx) = f[4].split_once(':')?;
        Some((
            u64::from_str_radix(tx, 16).ok()?,
            u64::from_str_radix(rx, 16).ok()?,
        ))
    })
}

/// `revoked`.
async fn revoked(ctx: &Arc<Ctx>) -> Result<Outcome> {
    let sub = create_token(ctx.addr, &ctx.admin, Role::Submit, "revoked-submit").await?;
    let rd = create_token(ctx.addr, &ctx.admin, Role::Read, "revoked-read").await?;
    let ws = session(ctx.addr, &sub.secret, "revoked-user", &ctx.fx.camera).await?;
    let feed = ws_connect(
        ctx.addr,
        &format!("/v1/buildings/{BUILDING}/feed"),
        &rd.secret,
    )
    .await?;
    let (mut tx, rx) = ws.split();
    let (_feed_tx, feed_rx) = feed.split();
    let (stop, stopped) = watch::channel(false);
    let session_log = tokio::spawn(record_messages(rx, stopped.clone()));
    let feed_log = tokio::spawn(record_messages(feed_rx, stopped));
    // One observation before the revocation: the session works.
    tx.send(Message::Text(ctx.fx.detections_msg(0, 1).into()))
        .await?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut statuses = Vec::new();
    for t in [&sub, &rd] {
        let r = http(
            ctx.addr,
            "DELETE",
            &format!("/v1/buildings/{BUILDING}/tokens/{}", t.id),
            Some(&ctx.admin),
            "application/json",
            b"",
        )
        .await;
        statuses.push(describe_status(&r));
    }
    let revoked_at = Instant::now();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let from = Instant::now();
    let mut sent = 0;
    for i in 0..20u64 {
        if tx
            .send(Message::Text(
                ctx.fx.detections_msg(i as usize, 100 + i).into(),
            ))
            .await
            .is_err()
        {
            break;
        }
        sent += 1;
        tokio::time::sleep(Duration::from_millis(150)).await;
    }
    let to = from + Duration::from_secs(3);
    tokio::time::sleep_until((to + Duration::from_millis(500)).into()).await;
    let http_after = http(
        ctx.addr,
        "GET",
        &format!("/v1/buildings/{BUILDING}/fixes"),
        Some(&rd.secret),
        "application/json",
        b"",
    )
    .await;
    let _ = stop.send(true);
    let slog = session_log.await.unwrap_or_default();
    let flog = feed_log.await.unwrap_or_default();
    let answered = slog
        .messages
        .iter()
        .filter(|(t, v)| {
            *t >= from && v["type"] == "fix" && v["seq"].as_u64().is_some_and(|s| s >= 100)
        })
        .count();
    let feed_fixes = flog
        .messages
        .iter()
        .filter(|(t, v)| *t >= from && *t <= to && v["type"] == "fix")
        .count();
    let closed = |l: &MessageLog| match &l.end {
        Some((t, d)) => format!(
            "{d} at +{:.1} s after revocation",
            t.duration_since(revoked_at).as_secs_f64()
        ),
        None => "still open".into(),
    };
    Ok(Outcome::new(format!(
        "session: {answered}/{sent} observations answered, {}; feed: {feed_fixes} fixes in 3 s, {}",
        closed(&slog),
        closed(&flog)
    ))
    .note(format!(
        "revoke: {}; GET fixes with the revoked read token: {}",
        statuses.join(", "),
        describe_status(&http_after)
    )))
}

/// `hello_ping`: 600 connections on the read token, no hello, a ping every 5 s.
async fn hello_ping(ctx: &Arc<Ctx>) -> Result<Outcome> {
    let start = Instant::now();
    let until = start + Duration::from_secs(35);
    let opened: Vec<std::result::Result<Ws, String>> = futures_util::stream::iter(0..600)
        .map(|_| {
            let ctx = Arc::clone(ctx);
            async move {
                ws_connect(ctx.addr, "/v1/session", &ctx.read.secret)
                    .await
                    .map_err(|e| format!("{e:#}"))
            }
        })
        .buffer_unordered(50)
        .collect()
        .await;
    let mut refused = BTreeMap::<String, usize>::new();
    let mut tasks = Vec::new();
    for r in opened {
        match r {
            Ok(ws) => tasks.push(tokio::spawn(idle_pinger(ws, until))),
            Err(e) => *refused.entry(cut(&e, 60)).or_default() += 1,
        }
    }
    let opened = tasks.len();
    let mut closes = BTreeMap::<String, usize>::new();
    let mut open = 0;
    for t in tasks {
        match t.await {
            Ok(None) => open += 1,
            Ok(Some(d)) => *closes.entry(d).or_default() += 1,
            Err(_) => *closes.entry("task failed".into()).or_default() += 1,
        }
    }
    let mut o = Outcome::new(format!(
        "{open} of 600 still open after {:.0} s ({opened} opened)",
        start.elapsed().as_secs_f64()
    ));
    if !closes.is_empty() {
        o = o.note(format!("closed: {}", histogram(&closes)));
    }
    if !refused.is_empty() {
        o = o.note(format!("refused: {}", histogram(&refused)));
    }
    Ok(o)
}

/// Holds a connection, pinging every 5 s, until `until`: `None` if still
/// open then, else how it ended.
async fn idle_pinger(ws: Ws, until: Instant) -> Option<String> {
    let (mut sink, mut stream) = ws.split();
    let mut ping = tokio::time::interval_at(
        (Instant::now() + Duration::from_secs(5)).into(),
        Duration::from_secs(5),
    );
    loop {
        tokio::select! {
            () = tokio::time::sleep_until(until.into()) => return None,
            _ = ping.tick() => {
                if sink.send(Message::Ping(Vec::new().into())).await.is_err() {
                    return Some("ping send failed".into());
                }
            }
            m = stream.next() => match m {
                Some(Ok(Message::Close(f))) => return Some(describe_close(f.as_ref())),
                Some(Ok(_)) => {}
                Some(Err(_)) | None => return Some("connection dropped without close frame".into()),
            }
        }
    }
}

/// `sessions_per_token`.
async fn sessions_per_token(ctx: &Arc<Ctx>) -> Result<Outcome> {
    let results: Vec<std::result::Result<Ws, String>> = futures_util::stream::iter(0..1000)
        .map(|i| {
            let ctx = Arc::clone(ctx);
            async move {
                match tokio::time::timeout(
                    Duration::from_secs(20),
                    session(
                        ctx.addr,
                        &ctx.submit.secret,
                        &format!("many-{i}"),
                        &ctx.fx.camera,
                    ),
                )
                .await
                {
                    Ok(Ok(ws)) => Ok(ws),
                    Ok(Err(e)) => Err(cut(&format!("{e:#}"), 80)),
                    Err(_) => Err("no welcome within 20 s".into()),
                }
            }
        })
        .buffer_unordered(50)
        .collect()
        .await;
    let mut held = Vec::new();
    let mut refused = BTreeMap::<String, usize>::new();
    for r in results {
        match r {
            Ok(ws) => held.push(ws),
            Err(e) => *refused.entry(e).or_default() += 1,
        }
    }
    let accepted = held.len();
    tokio::time::sleep(Duration::from_secs(1)).await;
    drop(held);
    let mut o = Outcome::new(format!("{accepted} of 1000 sessions accepted"));
    if !refused.is_empty() {
        o = o.note(format!("refused: {}", histogram(&refused)));
    }
    Ok(o)
}

/// `http_flood`.
async fn http_flood(ctx: &Arc<Ctx>) -> Result<Outcome> {
    let body = locate_body(&ctx.fx, 0, Some(1_000_000), None);
    let deadline = Instant::now() + Duration::from_secs(5);
    let workers = (0..32).map(|_| {
        let (ctx, body) = (Arc::clone(ctx), body.clone());
        tokio::spawn(async move {
            let mut c = KeepAlive::new(ctx.addr);
            let mut seen = BTreeMap::<String, usize>::new();
            while Instant::now() < deadline {
                let r = c
                    .request(
                        "POST",
                        &format!("/v1/buildings/{BUILDING}/locate"),
                        Some(&ctx.submit.secret),
                        "application/json",
                        body.as_bytes(),
                    )
                    .await;
                *seen.entry(describe_status(&r)).or_default() += 1;
            }
            seen
        })
    });
    let mut all = BTreeMap::<String, usize>::new();
    for w in futures_util::future::join_all(workers).await {
        for (k, v) in w.unwrap_or_default() {
            *all.entry(k).or_default() += v;
        }
    }
    let total: usize = all.values().sum();
    Ok(Outcome::new(format!(
        "{total} requests in 5 s ({:.0}/s): {}",
        total as f64 / 5.0,
        histogram(&all)
    )))
}

/// `user_bloat`.
async fn user_bloat(ctx: &Arc<Ctx>) -> Result<Outcome> {
    let big = locate_body(&ctx.fx, 0, None, Some("u".repeat(4 << 20)));
    let r = http(
        ctx.addr,
        "POST",
        &format!("/v1/buildings/{BUILDING}/locate"),
        Some(&ctx.submit.secret),
        "application/json",
        big.as_bytes(),
    )
    .await;
    let first = format!("4 MB user: {}", describe_status(&r));
    let rss_before = rss_kib(ctx.pid);
    let next = Arc::new(AtomicUsize::new(0));
    let workers = (0..32).map(|_| {
        let (ctx, next) = (Arc::clone(ctx), Arc::clone(&next));
        tokio::spawn(async move {
            let mut c = KeepAlive::new(ctx.addr);
            let mut seen = BTreeMap::<String, usize>::new();
            loop {
                let i = next.fetch_add(1, Ordering::SeqCst);
                if i >= 20_000 {
                    return seen;
                }
                let body =
                    locate_body(&ctx.fx, i % PAIRS, None, Some(format!("bloat-user-{i:05}")));
                let r = c
                    .request(
                        "POST",
                        &format!("/v1/buildings/{BUILDING}/locate"),
                        Some(&ctx.submit.secret),
                        "application/json",
                        body.as_bytes(),
                    )
                    .await;
                *seen.entry(describe_status(&r)).or_default() += 1;
            }
        })
    });
    let mut all = BTreeMap::<String, usize>::new();
    for w in futures_util::future::join_all(workers).await {
        for (k, v) in w.unwrap_or_default() {
            *all.entry(k).or_default() += v;
        }
    }
    let rss_after = rss_kib(ctx.pid);
    let fixes = http(
        ctx.addr,
        "GET",
        &format!("/v1/buildings/{BUILDING}/fixes"),
        Some(&ctx.read.secret),
        "application/json",
        b"",
    )
    .await;
    let fixes = match &fixes {
        Ok(r) => format!("GET fixes: HTTP {}, {} bytes", r.status, r.body.len()),
        Err(e) => format!("GET fixes: {e:#}"),
    };
    Ok(
        Outcome::new(format!("{first}; 20000 users: {}", histogram(&all))).note(format!(
            "RSS before the 20000 {:.1} MiB, after {:.1} MiB; {fixes}",
            mib(rss_before),
            mib(rss_after)
        )),
    )
}

/// `ws_violations`.
async fn ws_violations(ctx: &Arc<Ctx>) -> Result<Outcome> {
    let cases: [(&str, u8, Vec<u8>, bool); 5] = [
        // A well-formed frame with a bad message: shows the raw client works.
        (
            "control (masked text `not json`)",
            0x1,
            b"not json".to_vec(),
            true,
        ),
        (
            "invalid UTF-8 text",
            0x1,
            vec![0xC3, 0x28, 0xFF, 0xFE],
            true,
        ),
        (
            "unmasked frame",
            0x1,
            ClientMessage::Detections(Detections {
                seq: None,
                capture_ms: None,
                detections: vec![],
            })
            .to_text()
            .into_bytes(),
            false,
        ),
        ("opcode 0x3", 0x3, b"x".to_vec(), true),
        ("5 MiB binary", 0x2, vec![0u8; 5 << 20], true),
    ];
    let mut parts = Vec::new();
    for (what, opcode, payload, masked) in cases {
        let got = match violation(ctx, opcode, &payload, masked).await {
            Ok(g) => g,
            Err(e) => format!("harness: {e:#}"),
        };
        parts.push(format!("{what}: {got}"));
    }
    Ok(Outcome::new(parts.join("; ")))
}

/// One raw-TCP session that says hello, then sends one bad frame: how the
/// server ended it.
async fn violation(ctx: &Arc<Ctx>, opcode: u8, payload: &[u8], masked: bool) -> Result<String> {
    let mut ws = RawWs::connect(ctx.addr, "/v1/session", &ctx.submit.secret).await?;
    let hello = hello_text("raw", &ctx.fx.camera);
    ws.send(0x1, hello.as_bytes(), true).await?;
    loop {
        match tokio::time::timeout(Duration::from_secs(10), ws.read_frame()).await {
            Ok(Ok(Some((0x1, t)))) if String::from_utf8_lossy(&t).contains("welcome") => break,
            Ok(Ok(Some(_))) => {}
            Ok(Ok(None)) | Ok(Err(_)) => bail!("no welcome: connection ended"),
            Err(_) => bail!("no welcome within 10 s"),
        }
    }
    let frame = RawWs::frame(opcode, payload, masked);
    let RawWs { r, w } = &mut ws;
    let write = async {
        // The server may close before it has read all of a large frame.
        let _ = w.write_all(&frame).await;
        let _ = w.flush().await;
    };
    let read = async {
        let mut texts = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            match tokio::time::timeout_at(deadline.into(), RawWs::read_frame_from(r)).await {
                Err(_) => return format!("no close within 10 s{}", texts_note(&texts)),
                Ok(Ok(None)) | Ok(Err(_)) => {
                    return format!(
                        "connection dropped without close frame{}",
                        texts_note(&texts)
                    );
                }
                Ok(Ok(Some((0x8, p)))) => {
                    let desc = if p.len() >= 2 {
                        format!(
                            "close {} \"{}\"",
                            u16::from_be_bytes([p[0], p[1]]),
                            String::from_utf8_lossy(&p[2..])
                        )
                    } else {
                        "close (no code)".into()
                    };
                    return format!("{desc}{}", texts_note(&texts));
                }
                Ok(Ok(Some((0x1, t)))) => texts.push(String::from_utf8_lossy(&t).to_string()),
                Ok(Ok(Some(_))) => {}
            }
        }
    };
    let ((), got) = tokio::join!(write, read);
    Ok(got)
}

fn texts_note(texts: &[String]) -> String {
    if texts.is_empty() {
        String::new()
    } else {
        format!(" (after {})", cut(&texts.join(" "), 100))
    }
}

/// `token_in_log`.
async fn token_in_log(ctx: &Arc<Ctx>, proc: &mut ServerProc) -> Result<Outcome> {
    let url = format!(
        "ws://{}/v1/buildings/{BUILDING}/feed?token={}",
        ctx.addr, ctx.read.secret
    );
    let opened = match tokio_tungstenite::connect_async(url.as_str()).await {
        Ok((ws, _)) => {
            tokio::time::sleep(Duration::from_millis(500)).await;
            drop(ws);
            "feed opened".to_string()
        }
        Err(e) => format!("feed refused: {e}"),
    };
    tokio::time::sleep(Duration::from_millis(500)).await;
    let log = proc.logs();
    let hits: Vec<&str> = log
        .lines()
        .filter(|l| l.contains(&ctx.read.secret))
        .collect();
    let answer = if hits.is_empty() {
        format!("not found ({} log lines searched)", log.lines().count())
    } else {
        format!(
            "found in {} of {} log lines",
            hits.len(),
            log.lines().count()
        )
    };
    let mut o = Outcome::new(answer).note(opened);
    if let Some(h) = hits.first() {
        o = o.note(format!(
            "e.g. {}",
            cut(
                &strip_ansi(&h.replace(&ctx.read.secret, "<READ SECRET>")),
                200
            )
        ));
    }
    Ok(o)
}

/// `map_absurd` (restores the good map afterwards).
async fn map_absurd(ctx: &Arc<Ctx>) -> Result<Outcome> {
    let mut far = ctx.fx.map.clone();
    far["floors"][0]["markers"][0]["position_m"][0] = json!(1e300);
    let mut high = ctx.fx.map.clone();
    high["floors"][0]["elevation_m"] = json!(1e308);
    let mut parts = Vec::new();
    for (what, m) in [("marker x = 1e300", far), ("elevation_m 1e308", high)] {
        let r = put_map(ctx.addr, &ctx.admin, &m).await;
        parts.push(format!("{what}: {}", describe_http(&r)));
    }
    let restore = put_map(ctx.addr, &ctx.admin, &ctx.fx.map).await;
    Ok(Outcome::new(parts.join("; ")).note(format!(
        "good map pushed back: {}",
        describe_status(&restore)
    )))
}

/// `not_json`.
async fn not_json(ctx: &Arc<Ctx>) -> Result<Outcome> {
    let mut ws = ws_connect(ctx.addr, "/v1/session", &ctx.submit.secret).await?;
    ws.send(Message::Text("not json".into())).await?;
    Ok(Outcome::new(
        answer_of(&mut ws, Duration::from_secs(10)).await,
    ))
}

// ---------------------------------------------------------------------------
// Running attacks against fresh servers.

/// One row of the table.
#[derive(Debug)]
struct Row {
    name: &'static str,
    answer: String,
    wall_s: f64,
    rss_base_mib: f64,
    rss_peak_mib: f64,
    beside: BesideStats,
    server: String,
    notes: Vec<String>,
}

async fn run_attacks(
    args: &Args,
    bin: &Path,
    fx: &Arc<Fixtures>,
    attacks: &[Attack],
) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    for &attack in attacks {
        eprintln!("== {} ...", attack.name());
        let row = match run_one(args, bin, fx, attack).await {
            Ok(r) => r,
            Err(e) => Row {
                name: attack.name(),
                answer: format!("harness failed: {e:#}"),
                wall_s: f64::NAN,
                rss_base_mib: f64::NAN,
                rss_peak_mib: f64::NAN,
                beside: BesideStats::default(),
                server: "?".into(),
                notes: Vec::new(),
            },
        };
        eprintln!(
            "   {} ({:.1} s) server {}",
            row.answer, row.wall_s, row.server
        );
        if args.json {
            println!("{}", row_json(&row));
        }
        rows.push(row);
    }
    Ok(rows)
}

async fn run_one(args: &Args, bin: &Path, fx: &Arc<Fixtures>, attack: Attack) -> Result<Row> {
    if attack.needs_bomb() {
        let f = Arc::clone(fx);
        tokio::task::spawn_blocking(move || f.bomb().map(|_| ()))
            .await
            .map_err(|e| anyhow!("bomb generation: {e}"))??;
    }
    let mut proc = ServerProc::start(bin, ADMIN, attack.rust_log())?;
    proc.wait_ready().await?;
    let (submit, read, beside_token) = setup_building(proc.addr, ADMIN, fx).await?;
    let ctx = Arc::new(Ctx {
        addr: proc.addr,
        limit: Duration::from_secs(args.limit_seconds),
        admin: ADMIN.into(),
        submit,
        read,
        fx: Arc::clone(fx),
        pid: proc.pid,
    });
    let beside = Beside::start(Arc::clone(&ctx), beside_token.secret);
    tokio::time::sleep(Duration::from_secs(1)).await;
    let base = rss_kib(proc.pid);
    let sampler = RssSampler::start(proc.pid, Some(args.rss_limit_mib << 10));
    let limit = Duration::from_secs(args.limit_seconds);
    let t0 = Instant::now();
    let result = tokio::time::timeout(limit, execute(attack, &ctx, Some(&mut proc))).await;
    let t1 = Instant::now();
    // The beside session's window runs one second past the attack, so that
    // an instant attack still shows what it did to the others.
    tokio::time::sleep(BESIDE_TAIL).await;
    let rss = sampler.stop();
    let log = beside.stop().await;
    let beside = log.stats(t0, t1 + BESIDE_TAIL);
    let (mut answer, notes) = match result {
        Ok(Ok(o)) => (o.answer, o.notes),
        Ok(Err(e)) => (format!("harness error: {e:#}"), Vec::new()),
        Err(_) => (
            format!("still running after {} s", limit.as_secs()),
            Vec::new(),
        ),
    };
    let server = if rss.guard_tripped {
        answer = format!(
            "killed by the harness: RSS above {} MiB; attacker saw: {answer}",
            args.rss_limit_mib
        );
        let _ = proc.exited();
        "killed by harness (RSS limit)".to_string()
    } else if matches!(
        attack,
        Attack::SseSlowShutdown | Attack::SseSlowShutdownBusy
    ) {
        match proc.exited() {
            Some(st) => format!("exited ({})", describe_exit(st)),
            None => "alive after SIGTERM".into(),
        }
    } else {
        match proc.exited() {
            Some(st) => {
                let last = proc.last_stderr_line();
                answer = format!(
                    "process died: {}; attacker saw: {answer}",
                    describe_exit(st)
                );
                format!("died: {} ({})", describe_exit(st), cut(&last, 100))
            }
            None => "alive".into(),
        }
    };
    proc.stop().await;
    Ok(Row {
        name: attack.name(),
        answer,
        wall_s: (t1 - t0).as_secs_f64(),
        rss_base_mib: mib(base),
        rss_peak_mib: mib(Some(rss.peak_kib)).max(mib(base)),
        beside,
        server,
        notes,
    })
}

/// What the attacks need to reach the server.
struct Ctx {
    addr: SocketAddr,
    /// The attack's hard time limit.
    limit: Duration,
    admin: String,
    submit: Token,
    read: Token,
    fx: Arc<Fixtures>,
    pid: u32,
}

/// A building token: its public ID and its secret.
#[derive(Debug, Clone)]
struct Token {
    id: String,
    secret: String,
}

/// Creates `paper-lab` (or finds it), pushes the paper map, and creates the
/// attack's submit and read tokens and the beside session's submit token.
async fn setup_building(
    addr: SocketAddr,
    admin: &str,
    fx: &Fixtures,
) -> Result<(Token, Token, Token)> {
    let r = http(
        addr,
        "POST",
        "/v1/buildings",
        Some(admin),
        "application/json",
        serde_json::to_string(&CreateBuilding {
            id: BUILDING.into(),
            name: "Paper lab".into(),
        })?
        .as_bytes(),
    )
    .await?;
    if r.status != 201 && r.status != 409 {
        bail!("create building: HTTP {} {}", r.status, r.text());
    }
    let r = put_map(addr, admin, &fx.map).await?;
    if r.status != 201 {
        bail!("push map: HTTP {} {}", r.status, r.text());
    }
    Ok((
        create_token(addr, admin, Role::Submit, "attack-submit").await?,
        create_token(addr, admin, Role::Read, "attack-read").await?,
        create_token(addr, admin, Role::Submit, "beside").await?,
    ))
}

async fn put_map(addr: SocketAddr, admin: &str, map: &Value) -> Result<HttpResponse> {
    http(
        addr,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(admin),
        "application/json",
        map.to_string().as_bytes(),
    )
    .await
}

async fn create_token(addr: SocketAddr, admin: &str, role: Role, label: &str) -> Result<Token> {
    let body = serde_json::to_string(&CreateToken {
        role,
        label: label.into(),
    })?;
    let r = http(
        addr,
        "POST",
        &format!("/v1/buildings/{BUILDING}/tokens"),
        Some(admin),
        "application/json",
        body.as_bytes(),
    )
    .await?;
    if r.status != 201 {
        bail!(
            "create {} token: HTTP {} {}",
            role.as_str(),
            r.status,
            r.text()
        );
    }
    let v: Value = serde_json::from_slice(&r.body).context("token answer")?;
    match (v["id"].as_str(), v["token"].as_str()) {
        (Some(id), Some(secret)) => Ok(Token {
            id: id.into(),
            secret: secret.into(),
        }),
        _ => bail!("token answer without id/token: {v}"),
    }
}

/// Revokes a token; `false` if the server did not answer 204 within 10 s.
async fn revoke_token(addr: SocketAddr, admin: &str, t: &Token) -> bool {
    let r = tokio::time::timeout(
        Duration::from_secs(10),
        http(
            addr,
            "DELETE",
            &format!("/v1/buildings/{BUILDING}/tokens/{}", t.id),
            Some(admin),
            "application/json",
            b"",
        ),
    )
    .await;
    matches!(r, Ok(Ok(r)) if r.status == 204)
}

// ---------------------------------------------------------------------------
// The server process.

/// A server started by the harness, with its own data directory and logs.
struct ServerProc {
    child: Child,
    pid: u32,
    addr: SocketAddr,
    dir: tempfile::TempDir,
    status: Option<ExitStatus>,
}

impl ServerProc {
    fn start(bin: &Path, admin: &str, rust_log: &str) -> Result<Self> {
        let dir = tempfile::tempdir()?;
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let addr = SocketAddr::from(([127, 0, 0, 1], port));
        let data = dir.path().join("data");
        let out = std::fs::File::create(dir.path().join("stdout.log"))?;
        let err = std::fs::File::create(dir.path().join("stderr.log"))?;
        let child = Command::new(bin)
            .arg("--listen")
            .arg(addr.to_string())
            .arg("--data-dir")
            .arg(&data)
            .arg("--admin-token")
            .arg(admin)
            .env("RUST_LOG", rust_log)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .with_context(|| format!("cannot start {}", bin.display()))?;
        Ok(ServerProc {
            pid: child.id(),
            child,
            addr,
            dir,
            status: None,
        })
    }

    async fn wait_ready(&mut self) -> Result<()> {
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(20) {
            if let Some(st) = self.exited() {
                bail!(
                    "server exited at start ({}): {}",
                    describe_exit(st),
                    self.last_stderr_line()
                );
            }
            if matches!(http(self.addr, "GET", "/livez", None, "text/plain", b"").await, Ok(r) if r.status == 200)
            {
                return Ok(());
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        bail!("no /livez within 20 s")
    }

    /// The exit status if the process has ended.
    fn exited(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
        }
        self.status
    }

    /// Standard output and error so far.
    fn logs(&self) -> String {
        let read = |n: &str| std::fs::read_to_string(self.dir.path().join(n)).unwrap_or_default();
        format!("{}{}", read("stdout.log"), read("stderr.log"))
    }

    fn last_stderr_line(&self) -> String {
        let all = self.logs();
        all.lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("")
            .to_string()
    }

    /// SIGTERM, then SIGKILL if it has not exited within 3 s.
    async fn stop(&mut self) {
        if self.exited().is_some() {
            return;
        }
        let _ = signal(self.pid, "TERM");
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(3) {
            if self.exited().is_some() {
                return;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let _ = self.child.kill();
        self.status = self.child.wait().ok();
    }
}

impl Drop for ServerProc {
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Sends a signal by name with `kill(1)` (the harness has no libc).
fn signal(pid: u32, name: &str) -> Result<()> {
    let st = Command::new("kill")
        .arg(format!("-{name}"))
        .arg(pid.to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()?;
    if !st.success() {
        bail!("kill -{name} {pid} failed");
    }
    Ok(())
}

fn describe_exit(st: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => {
            let name = match s {
                4 => "SIGILL",
                6 => "SIGABRT",
                7 => "SIGBUS",
                9 => "SIGKILL",
                11 => "SIGSEGV",
                15 => "SIGTERM",
                _ => "",
            };
            format!("signal {s} {name}").trim_end().to_string()
        }
        (None, None) => "unknown".into(),
    }
}

/// VmRSS of a process, KiB (`None` if gone or a zombie).
fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

fn mib(kib: Option<u64>) -> f64 {
    kib.map_or(f64::NAN, |k| k as f64 / 1024.0)
}

/// Samples VmRSS every 20 ms on its own thread.
struct RssSampler {
    stop: Arc<AtomicBool>,
    handle: std::thread::JoinHandle<RssStats>,
}

#[derive(Debug, Default)]
struct RssStats {
    peak_kib: u64,
    guard_tripped: bool,
}

impl RssSampler {
    /// `kill_above_kib`: SIGKILL the process beyond it (only for servers
    /// the harness started).
    fn start(pid: u32, kill_above_kib: Option<u64>) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let handle = std::thread::spawn(move || {
            let mut s = RssStats::default();
            while !flag.load(Ordering::SeqCst) {
                if let Some(k) = rss_kib(pid) {
                    s.peak_kib = s.peak_kib.max(k);
                    if kill_above_kib.is_some_and(|l| k > l) && !s.guard_tripped {
                        s.guard_tripped = true;
                        let _ = signal(pid, "KILL");
                    }
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            s
        });
        RssSampler { stop, handle }
    }

    fn stop(self) -> RssStats {
        self.stop.store(true, Ordering::SeqCst);
        self.handle.join().unwrap_or_default()
    }
}

// ---------------------------------------------------------------------------
// The beside session: a well-behaved wearable at 15 Hz.

#[derive(Debug, Clone, Copy)]
struct Sample {
    sent: Instant,
    rtt: Option<Duration>,
}

#[derive(Debug, Default)]
struct BesideLog {
    samples: Vec<Sample>,
    /// Closes and failed (re)connections, with when.
    errors: Vec<(Instant, String)>,
    /// An observation still waiting when the session was stopped.
    unfinished: Option<Sample>,
    stopped: Option<Instant>,
}

#[derive(Debug, Default, Clone)]
struct BesideStats {
    sent: usize,
    answered: usize,
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    closed: usize,
    missing: usize,
    first_error: Option<String>,
}

impl BesideLog {
    /// Statistics of the observations sent in `[from, to]`. An observation
    /// unanswered when the session stopped counts as missing if it had
    /// waited more than 1 s.
    fn stats(&self, from: Instant, to: Instant) -> BesideStats {
        let within = |t: Instant| t >= from && t <= to;
        let mut rtts: Vec<f64> = Vec::new();
        let mut s = BesideStats::default();
        for x in self.samples.iter().filter(|x| within(x.sent)) {
            s.sent += 1;
            match x.rtt {
                Some(r) => rtts.push(r.as_secs_f64() * 1e3),
                None => s.missing += 1,
            }
        }
        if let (Some(u), Some(stop)) = (self.unfinished, self.stopped) {
            if within(u.sent) && stop.duration_since(u.sent) > Duration::from_secs(1) {
                s.sent += 1;
                s.missing += 1;
            }
        }
        for (t, e) in &self.errors {
            if within(*t) {
                s.closed += 1;
                s.first_error.get_or_insert_with(|| e.clone());
            }
        }
        s.answered = rtts.len();
        rtts.sort_by(f64::total_cmp);
        let q = |p: f64| {
            if rtts.is_empty() {
                f64::NAN
            } else {
                rtts[((rtts.len() - 1) as f64 * p).round() as usize]
            }
        };
        (s.p50_ms, s.p99_ms, s.max_ms) = (q(0.5), q(0.99), q(1.0));
        s
    }
}

struct Beside {
    stop: watch::Sender<bool>,
    handle: tokio::task::JoinHandle<BesideLog>,
}

impl Beside {
    fn start(ctx: Arc<Ctx>, token: String) -> Self {
        let (stop, rx) = watch::channel(false);
        let handle = tokio::spawn(beside_loop(ctx, token, rx));
        Beside { stop, handle }
    }

    async fn stop(self) -> BesideLog {
        let _ = self.stop.send(true);
        self.handle.await.unwrap_or_default()
    }
}

enum Wait {
    Fix,
    Timeout,
    Closed(String),
    Stopped,
}

async fn beside_loop(ctx: Arc<Ctx>, token: String, mut stop: watch::Receiver<bool>) -> BesideLog {
    let mut log = BesideLog::default();
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / 15.0));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut ws: Option<Ws> = None;
    let mut seq = 0u64;
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stop.changed() => break,
        }
        let mut s = match ws.take() {
            Some(s) => s,
            None => {
                let conn = tokio::select! {
                    r = tokio::time::timeout(Duration::from_secs(10),
                        session(ctx.addr, &token, "beside", &ctx.fx.camera)) => r,
                    _ = stop.changed() => break,
                };
                match conn {
                    Ok(Ok(s)) => s,
                    Ok(Err(e)) => {
                        log.errors
                            .push((Instant::now(), cut(&format!("connect: {e:#}"), 80)));
                        tokio::select! {
                            () = tokio::time::sleep(Duration::from_millis(500)) => {}
                            _ = stop.changed() => break,
                        }
                        continue;
                    }
                    Err(_) => {
                        log.errors
                            .push((Instant::now(), "connect: no welcome within 10 s".into()));
                        continue;
                    }
                }
            }
        };
        seq += 1;
        let msg = ctx.fx.detections_msg(pingpong(seq as usize, PAIRS), seq);
        let sent = Instant::now();
        if let Err(e) = s.send(Message::Text(msg.into())).await {
            log.samples.push(Sample { sent, rtt: None });
            log.errors.push((sent, format!("send: {e}")));
            continue;
        }
        let deadline = sent + ANSWER_TIMEOUT;
        let outcome = loop {
            tokio::select! {
                _ = stop.changed() => break Wait::Stopped,
                () = tokio::time::sleep_until(deadline.into()) => break Wait::Timeout,
                m = s.next() => match m {
                    Some(Ok(Message::Text(t))) => {
                        if let Ok(v) = serde_json::from_str::<Value>(&t) {
                            if v["type"] == "fix" && v["seq"].as_u64() == Some(seq) {
                                break Wait::Fix;
                            }
                        }
                    }
                    Some(Ok(Message::Close(f))) => break Wait::Closed(describe_close(f.as_ref())),
                    Some(Ok(_)) => {}
                    Some(Err(_)) | None => break Wait::Closed("connection dropped without close frame".into()),
                }
            }
        };
        match outcome {
            Wait::Fix => {
                log.samples.push(Sample {
                    sent,
                    rtt: Some(sent.elapsed()),
                });
                ws = Some(s);
            }
            Wait::Timeout => {
                log.samples.push(Sample { sent, rtt: None });
                ws = Some(s);
            }
            Wait::Closed(d) => {
                log.samples.push(Sample { sent, rtt: None });
                log.errors.push((Instant::now(), format!("session {d}")));
            }
            Wait::Stopped => {
                log.unfinished = Some(Sample { sent, rtt: None });
                break;
            }
        }
    }
    log.stopped = Some(Instant::now());
    log
}

/// 0, 1, …, n-1, n-2, …, 1, 0, 1, …
fn pingpong(i: usize, n: usize) -> usize {
    let period = 2 * (n - 1);
    let k = i % period;
    if k < n { k } else { period - k }
}

// ---------------------------------------------------------------------------
// Fixtures: the paper scene, its detections, frames.

/// The two PNG bomb frames (LED-on, LED-off), or why they could not be made.
type BombFrames = std::result::Result<(Vec<u8>, Vec<u8>), String>;

struct Fixtures {
    camera: CameraFile,
    /// The paper map.json, as a value the map attacks can bend.
    map: Value,
    /// Detections of the rendered pairs.
    detections: Vec<Vec<DetectionRecord>>,
    /// Pair 0 as 640×480 PNGs.
    png_on: Vec<u8>,
    png_off: Vec<u8>,
    bomb: OnceLock<BombFrames>,
}

impl Fixtures {
    fn build() -> Result<Self> {
        let scene = Scene::builtin("paper").ok_or_else(|| anyhow!("no paper scene"))?;
        let camera = CameraFile::from_model(&scene.camera);
        let map = serde_json::to_value(MapFile::from_map(&scene.map))?;
        let mut detections = Vec::new();
        let (mut png_on, mut png_off) = (Vec::new(), Vec::new());
        for i in 0..PAIRS {
            let p = scene.render_pair(i, SEED)?;
            let mut d = Detector::new(DetectorConfig::default());
            d.set_camera(Some(&scene.camera));
            d.set_map(&scene.map);
            let (w, h) = (p.width as usize, p.height as usize);
            let on = GrayFrame::packed(&p.on, w, h)?;
            let off = GrayFrame::packed(&p.off, w, h)?;
            let records: Vec<DetectionRecord> = d
                .detect(&on, &off)?
                .detections
                .iter()
                .map(|d| DetectionRecord {
                    id: d.id,
                    grid: d.grid,
                    corners_px: d.corners_px.map(|p| [p.x, p.y]),
                    score: d.score,
                    corner_sigma_px: Some(d.corner_sigma_px),
                    guided: d.guided,
                })
                .collect();
            detections.push(records);
            if i == 0 {
                png_on = encode_png(
                    &p.on,
                    p.width,
                    p.height,
                    image::codecs::png::CompressionType::Default,
                )?;
                png_off = encode_png(
                    &p.off,
                    p.width,
                    p.height,
                    image::codecs::png::CompressionType::Default,
                )?;
            }
        }
        Ok(Fixtures {
            camera,
            map,
            detections,
            png_on,
            png_off,
            bomb: OnceLock::new(),
        })
    }

    fn detections_msg(&self, i: usize, seq: u64) -> String {
        ClientMessage::Detections(Detections {
            seq: Some(seq),
            capture_ms: Some(1_000_000 + 67 * i as u64),
            detections: self.detections[i % self.detections.len()].clone(),
        })
        .to_text()
    }

    /// Two 16000×16000 PNGs, almost all black (a few bright squares in the
    /// LED-on frame), best compression; made once.
    fn bomb(&self) -> Result<(&[u8], &[u8])> {
        let r = self.bomb.get_or_init(|| {
            let t = Instant::now();
            let side = BOMB_SIDE as usize;
            let mut px = vec![0u8; side * side];
            let on = encode_png(
                &px,
                BOMB_SIDE,
                BOMB_SIDE,
                image::codecs::png::CompressionType::Best,
            )
            .map_err(|e| e.to_string());
            for (x0, y0) in [(4000usize, 4000usize), (8000, 8000), (12_000, 5000)] {
                for y in y0..y0 + 40 {
                    px[y * side + x0..y * side + x0 + 40].fill(255);
                }
            }
            let off = on.clone();
            let on = encode_png(
                &px,
                BOMB_SIDE,
                BOMB_SIDE,
                image::codecs::png::CompressionType::Best,
            )
            .map_err(|e| e.to_string());
            eprintln!(
                "   (PNG bomb frames made in {:.1} s)",
                t.elapsed().as_secs_f64()
            );
            Ok((on?, off?))
        });
        match r {
            Ok((on, off)) => Ok((on, off)),
            Err(e) => bail!("PNG bomb: {e}"),
        }
    }
}

fn encode_png(
    px: &[u8],
    w: u32,
    h: u32,
    c: image::codecs::png::CompressionType,
) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut out,
        c,
        image::codecs::png::FilterType::NoFilter,
    )
    .write_image(px, w, h, image::ExtendedColorType::L8)?;
    Ok(out)
}

/// A frame-pair message (`RLP1`, encoding 1: length-prefixed files).
fn pair_message(width: u16, height: u16, seq: u64, on: &[u8], off: &[u8]) -> Vec<u8> {
    let mut b = Vec::with_capacity(36 + on.len() + off.len());
    b.extend_from_slice(b"RLP1");
    b.extend_from_slice(&0u64.to_le_bytes());
    b.extend_from_slice(&seq.to_le_bytes());
    b.extend_from_slice(&width.to_le_bytes());
    b.extend_from_slice(&height.to_le_bytes());
    b.extend_from_slice(&[1, 0, 0, 0]);
    for f in [on, off] {
        b.extend_from_slice(&(f.len() as u32).to_le_bytes());
        b.extend_from_slice(f);
    }
    b
}

// ---------------------------------------------------------------------------
// HTTP/1.1 over TCP.

#[derive(Debug)]
struct HttpResponse {
    status: u16,
    body: Vec<u8>,
}

impl HttpResponse {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).to_string()
    }
}

fn request_bytes(
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    content_type: &str,
    body: &[u8],
    keep_alive: bool,
) -> Vec<u8> {
    let auth = token
        .map(|t| format!("Authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    let conn = if keep_alive { "keep-alive" } else { "close" };
    let mut req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\n{auth}Content-Type: {content_type}\r\nContent-Length: {}\r\nConnection: {conn}\r\n\r\n",
        body.len()
    )
    .into_bytes();
    req.extend_from_slice(body);
    req
}

/// One request on a new connection (`Connection: close`).
async fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    content_type: &str,
    body: &[u8],
) -> Result<HttpResponse> {
    let tcp = TcpStream::connect(addr).await.context("connect")?;
    let (r, mut w) = tcp.into_split();
    let req = request_bytes(addr, method, path, token, content_type, body, false);
    let mut r = BufReader::new(r);
    // Write and read at once: the server may answer (and close) before it
    // has read the whole body.
    let write = async {
        let res = w.write_all(&req).await;
        let _ = w.flush().await;
        res
    };
    let (written, read) = tokio::join!(write, read_response(&mut r));
    match (read, written) {
        (Ok((resp, _)), _) => Ok(resp),
        (Err(e), Err(we)) => Err(e.context(format!("write: {we}"))),
        (Err(e), Ok(())) => Err(e),
    }
}

/// Reads one response: status, and the body by `Content-Length`, chunked,
/// or to the end. Also whether the connection may be reused.
async fn read_response<R: AsyncRead + Unpin>(r: &mut BufReader<R>) -> Result<(HttpResponse, bool)> {
    let mut line = String::new();
    if r.read_line(&mut line).await? == 0 {
        bail!("connection closed without an HTTP answer");
    }
    let status: u16 = line
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| anyhow!("not an HTTP status line: {:?}", cut(&line, 60)))?;
    let (mut length, mut chunked, mut close) = (None, false, false);
    loop {
        line.clear();
        if r.read_line(&mut line).await? == 0 {
            bail!("connection closed inside the headers");
        }
        let l = line.trim_end();
        if l.is_empty() {
            break;
        }
        if let Some((k, v)) = l.split_once(':') {
            let (k, v) = (k.trim().to_ascii_lowercase(), v.trim().to_ascii_lowercase());
            match k.as_str() {
                "content-length" => length = v.parse::<usize>().ok(),
                "transfer-encoding" => chunked = v.contains("chunked"),
                "connection" => close = v.contains("close"),
                _ => {}
            }
        }
    }
    let mut body = Vec::new();
    if chunked {
        loop {
            line.clear();
            r.read_line(&mut line).await?;
            let n = usize::from_str_radix(line.trim().split(';').next().unwrap_or(""), 16)
                .map_err(|_| anyhow!("bad chunk size {:?}", cut(&line, 20)))?;
            if n == 0 {
                loop {
                    line.clear();
                    if r.read_line(&mut line).await? == 0 || line.trim().is_empty() {
                        break;
                    }
                }
                break;
            }
            let at = body.len();
            body.resize(at + n, 0);
            r.read_exact(&mut body[at..]).await?;
            line.clear();
            r.read_line(&mut line).await?;
        }
    } else if let Some(n) = length {
        body.resize(n, 0);
        r.read_exact(&mut body).await?;
    } else {
        r.read_to_end(&mut body).await?;
        close = true;
    }
    Ok((HttpResponse { status, body }, !close))
}

/// A keep-alive HTTP client that reconnects when needed.
struct KeepAlive {
    addr: SocketAddr,
    conn: Option<(BufReader<OwnedReadHalf>, OwnedWriteHalf)>,
}

impl KeepAlive {
    fn new(addr: SocketAddr) -> Self {
        KeepAlive { addr, conn: None }
    }

    async fn request(
        &mut self,
        method: &str,
        path: &str,
        token: Option<&str>,
        content_type: &str,
        body: &[u8],
    ) -> Result<HttpResponse> {
        let (mut r, mut w) = match self.conn.take() {
            Some(c) => c,
            None => {
                let (r, w) = TcpStream::connect(self.addr)
                    .await
                    .context("connect")?
                    .into_split();
                (BufReader::new(r), w)
            }
        };
        w.write_all(&request_bytes(
            self.addr,
            method,
            path,
            token,
            content_type,
            body,
            true,
        ))
        .await?;
        let (resp, keep) = read_response(&mut r).await?;
        if keep {
            self.conn = Some((r, w));
        }
        Ok(resp)
    }
}

/// `HTTP 422 {first 100 chars of the body}`, or why there was no answer.
fn describe_http(r: &Result<HttpResponse>) -> String {
    match r {
        Ok(r) => format!("HTTP {} {}", r.status, cut(r.text().trim(), 100))
            .trim_end()
            .to_string(),
        Err(e) => format!("no HTTP answer: {}", cut(&format!("{e:#}"), 100)),
    }
}

/// `HTTP 200`, or the kind of failure (for histograms).
fn describe_status(r: &Result<HttpResponse>) -> String {
    match r {
        Ok(r) => format!("HTTP {}", r.status),
        Err(e) => format!("no answer ({})", cut(&format!("{e:#}"), 50)),
    }
}

/// A multipart part.
struct Part<'a> {
    name: &'a str,
    filename: Option<&'a str>,
    content_type: Option<&'a str>,
    data: &'a [u8],
}

impl<'a> Part<'a> {
    fn file(name: &'a str, filename: &'a str, content_type: &'a str, data: &'a [u8]) -> Self {
        Part {
            name,
            filename: Some(filename),
            content_type: Some(content_type),
            data,
        }
    }

    fn field(name: &'a str, data: &'a [u8]) -> Self {
        Part {
            name,
            filename: None,
            content_type: None,
            data,
        }
    }
}

/// A `multipart/form-data` body: its content type and bytes.
fn multipart(parts: &[Part<'_>]) -> (String, Vec<u8>) {
    let boundary = "retroloc-attack-boundary-7f3a9c";
    let mut b = Vec::new();
    for p in parts {
        b.extend_from_slice(format!("--{boundary}\r\n").as_bytes());
        let filename = p
            .filename
            .map(|f| format!("; filename=\"{f}\""))
            .unwrap_or_default();
        b.extend_from_slice(
            format!(
                "Content-Disposition: form-data; name=\"{}\"{filename}\r\n",
                p.name
            )
            .as_bytes(),
        );
        if let Some(ct) = p.content_type {
            b.extend_from_slice(format!("Content-Type: {ct}\r\n").as_bytes());
        }
        b.extend_from_slice(b"\r\n");
        b.extend_from_slice(p.data);
        b.extend_from_slice(b"\r\n");
    }
    b.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
    (format!("multipart/form-data; boundary={boundary}"), b)
}

// ---------------------------------------------------------------------------
// WebSocket clients.

/// Opens a WebSocket with the token in the protocol list (as a browser).
async fn ws_connect(addr: SocketAddr, path: &str, token: &str) -> Result<Ws> {
    let mut req = format!("ws://{addr}{path}").into_client_request()?;
    req.headers_mut().insert(
        "sec-websocket-protocol",
        format!("retroloc.v1, bearer.{token}").parse()?,
    );
    match tokio_tungstenite::connect_async(req).await {
        Ok((ws, _)) => Ok(ws),
        Err(tokio_tungstenite::tungstenite::Error::Http(res)) => {
            let body = res
                .body()
                .as_deref()
                .map(String::from_utf8_lossy)
                .unwrap_or_default();
            bail!("HTTP {} {}", res.status().as_u16(), cut(&body, 80))
        }
        Err(e) => Err(e.into()),
    }
}

/// The hello of `user` to the building with `camera`.
fn hello_text(user: &str, camera: &CameraFile) -> String {
    ClientMessage::Hello(Hello {
        building: BUILDING.into(),
        user: user.into(),
        camera: Some(camera.clone()),
        record: false,
    })
    .to_text()
}

/// A session with hello done (welcome received).
async fn session(addr: SocketAddr, token: &str, user: &str, camera: &CameraFile) -> Result<Ws> {
    let mut ws = ws_connect(addr, "/v1/session", token).await?;
    ws.send(Message::Text(hello_text(user, camera).into()))
        .await?;
    loop {
        match tokio::time::timeout(Duration::from_secs(20), ws.next()).await {
            Err(_) => bail!("no welcome within 20 s"),
            Ok(Some(Ok(Message::Text(t)))) => {
                let v: Value = serde_json::from_str(&t).unwrap_or(Value::Null);
                match v["type"].as_str() {
                    Some("welcome") => return Ok(ws),
                    Some("error") => bail!("error {}", v["message"]),
                    _ => {}
                }
            }
            Ok(Some(Ok(Message::Close(f)))) => bail!("{}", describe_close(f.as_ref())),
            Ok(Some(Ok(_))) => {}
            Ok(Some(Err(e))) => bail!("{e}"),
            Ok(None) => bail!("connection dropped without close frame"),
        }
    }
}

fn describe_close(f: Option<&tokio_tungstenite::tungstenite::protocol::CloseFrame>) -> String {
    match f {
        Some(f) => format!("close {} \"{}\"", u16::from(f.code), f.reason),
        None => "close (no code)".into(),
    }
}

/// The server's answer to one message: a fix, or the error and the close.
async fn answer_of(ws: &mut Ws, timeout: Duration) -> String {
    let deadline = Instant::now() + timeout;
    let mut error: Option<String> = None;
    loop {
        let m = match tokio::time::timeout_at(deadline.into(), ws.next()).await {
            Err(_) => return format!("no answer within {} s", timeout.as_secs()),
            Ok(m) => m,
        };
        let with_error = |s: String| match &error {
            Some(e) => format!("error message {e}; {s}"),
            None => s,
        };
        match m {
            Some(Ok(Message::Text(t))) => {
                let v: Value = serde_json::from_str(&t).unwrap_or(Value::Null);
                match v["type"].as_str() {
                    Some("fix") => {
                        return if v["position_m"].is_null() {
                            format!("fix without position (reason {})", v["reason"])
                        } else {
                            format!("fix at {}", v["position_m"])
                        };
                    }
                    Some("error") => error = Some(v["message"].to_string()),
                    _ => {}
                }
            }
            Some(Ok(Message::Close(f))) => return with_error(describe_close(f.as_ref())),
            Some(Ok(_)) => {}
            Some(Err(_)) | None => {
                return with_error("connection dropped without close frame".into());
            }
        }
    }
}

/// What a reader task saw: JSON messages with their arrival, and the end.
#[derive(Debug, Default)]
struct MessageLog {
    messages: Vec<(Instant, Value)>,
    end: Option<(Instant, String)>,
}

/// Records what a stream sends until it ends or `stop` is set.
async fn record_messages(
    mut stream: futures_util::stream::SplitStream<Ws>,
    mut stop: watch::Receiver<bool>,
) -> MessageLog {
    let mut log = MessageLog::default();
    loop {
        let m = tokio::select! {
            _ = stop.changed() => return log,
            m = stream.next() => m,
        };
        match m {
            Some(Ok(Message::Text(t))) => {
                if let Ok(v) = serde_json::from_str(&t) {
                    log.messages.push((Instant::now(), v));
                }
            }
            Some(Ok(Message::Close(f))) => {
                log.end = Some((Instant::now(), describe_close(f.as_ref())));
                return log;
            }
            Some(Ok(_)) => {}
            Some(Err(_)) | None => {
                log.end = Some((
                    Instant::now(),
                    "connection dropped without close frame".into(),
                ));
                return log;
            }
        }
    }
}

/// A WebSocket client over raw TCP, to send frames no library would.
struct RawWs {
    r: BufReader<OwnedReadHalf>,
    w: OwnedWriteHalf,
}

impl RawWs {
    async fn connect(addr: SocketAddr, path: &str, token: &str) -> Result<Self> {
        let (r, mut w) = TcpStream::connect(addr).await?.into_split();
        let req = format!(
            "GET {path} HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
             Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
             Sec-WebSocket-Protocol: retroloc.v1\r\nAuthorization: Bearer {token}\r\n\r\n"
        );
        w.write_all(req.as_bytes()).await?;
        let mut r = BufReader::new(r);
        let mut line = String::new();
        r.read_line(&mut line).await?;
        if !line.contains(" 101 ") {
            bail!("handshake refused: {}", line.trim());
        }
        loop {
            line.clear();
            if r.read_line(&mut line).await? == 0 {
                bail!("connection closed in the handshake");
            }
            if line.trim().is_empty() {
                break;
            }
        }
        Ok(RawWs { r, w })
    }

    /// One final frame; masked with a fixed key if `masked`.
    fn frame(opcode: u8, payload: &[u8], masked: bool) -> Vec<u8> {
        let mut f = vec![0x80 | opcode];
        let mask_bit = if masked { 0x80 } else { 0 };
        match payload.len() {
            n if n < 126 => f.push(mask_bit | n as u8),
            n if n <= 0xFFFF => {
                f.push(mask_bit | 126);
                f.extend_from_slice(&(n as u16).to_be_bytes());
            }
            n => {
                f.push(mask_bit | 127);
                f.extend_from_slice(&(n as u64).to_be_bytes());
            }
        }
        if masked {
            let key = [0x12u8, 0x34, 0x56, 0x78];
            f.extend_from_slice(&key);
            f.extend(payload.iter().enumerate().map(|(i, b)| b ^ key[i % 4]));
        } else {
            f.extend_from_slice(payload);
        }
        f
    }

    async fn send(&mut self, opcode: u8, payload: &[u8], masked: bool) -> Result<()> {
        self.w
            .write_all(&Self::frame(opcode, payload, masked))
            .await?;
        Ok(())
    }

    async fn read_frame(&mut self) -> Result<Option<(u8, Vec<u8>)>> {
        Self::read_frame_from(&mut self.r).await
    }

    /// The next frame's opcode and payload; `None` at the end of the stream.
    async fn read_frame_from(r: &mut BufReader<OwnedReadHalf>) -> Result<Option<(u8, Vec<u8>)>> {
        let mut h = [0u8; 2];
        match r.read_exact(&mut h).await {
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
            Err(e) => return Err(e.into()),
        }
        let opcode = h[0] & 0x0F;
        let masked = h[1] & 0x80 != 0;
        let len = match h[1] & 0x7F {
            126 => u64::from(r.read_u16().await?),
            127 => r.read_u64().await?,
            n => u64::from(n),
        };
        let mut key = [0u8; 4];
        if masked {
            r.read_exact(&mut key).await?;
        }
        let mut p = vec![0u8; usize::try_from(len)?];
        r.read_exact(&mut p).await?;
        if masked {
            for (i, b) in p.iter_mut().enumerate() {
                *b ^= key[i % 4];
            }
        }
        Ok(Some((opcode, p)))
    }
}

// ---------------------------------------------------------------------------
// Soak mode.

#[derive(Debug, Default)]
struct SoakCount {
    runs: usize,
    done: usize,
    failed: usize,
    timed_out: usize,
    cut: usize,
    last: String,
}

async fn soak(
    args: &Args,
    url: &str,
    admin: &str,
    pid: u32,
    seconds: u64,
    fx: &Arc<Fixtures>,
    attacks: &[Attack],
) -> Result<()> {
    let hostport = url
        .trim_start_matches("http://")
        .trim_start_matches("ws://")
        .trim_end_matches('/');
    let addr = tokio::net::lookup_host(hostport)
        .await?
        .next()
        .ok_or_else(|| anyhow!("cannot resolve {hostport}"))?;
    let (submit, read, beside_token) = setup_building(addr, admin, fx).await?;
    let mk_ctx = |submit: Token, read: Token| {
        Arc::new(Ctx {
            addr,
            limit: Duration::from_secs(args.limit_seconds),
            admin: admin.into(),
            submit,
            read,
            fx: Arc::clone(fx),
            pid,
        })
    };
    let first = mk_ctx(submit.clone(), read.clone());
    let beside = Beside::start(Arc::clone(&first), beside_token.secret);
    let rss_start = rss_kib(pid);
    let sampler = RssSampler::start(pid, None);
    let t0 = Instant::now();
    let deadline = t0 + Duration::from_secs(seconds);
    let mut counts: Vec<(&'static str, SoakCount)> = attacks
        .iter()
        .map(|a| (a.name(), SoakCount::default()))
        .collect();
    let mut revoke_failures = 0usize;
    let mut round = 0usize;
    let mut tokens = vec![submit, read];
    'rounds: while Instant::now() < deadline {
        round += 1;
        let ctx = if round == 1 {
            Arc::clone(&first)
        } else {
            let s =
                create_token(addr, admin, Role::Submit, &format!("soak-submit-{round}")).await?;
            let r = create_token(addr, admin, Role::Read, &format!("soak-read-{round}")).await?;
            tokens = vec![s.clone(), r.clone()];
            mk_ctx(s, r)
        };
        for &attack in attacks {
            let now = Instant::now();
            if now >= deadline {
                break 'rounds;
            }
            let limit = Duration::from_secs(args.limit_seconds).min(deadline - now);
            eprintln!("== round {round}: {} ...", attack.name());
            let Some((_, c)) = counts.iter_mut().find(|(n, _)| *n == attack.name()) else {
                continue;
            };
            c.runs += 1;
            match tokio::time::timeout(limit, execute(attack, &ctx, None)).await {
                Ok(Ok(o)) => {
                    c.done += 1;
                    c.last = o.answer;
                }
                Ok(Err(e)) => {
                    c.failed += 1;
                    c.last = format!("harness error: {e:#}");
                }
                Err(_) if limit < Duration::from_secs(args.limit_seconds) => {
                    c.cut += 1;
                    c.last = "cut by the end of the loop".into();
                }
                Err(_) => {
                    c.timed_out += 1;
                    c.last = format!("still running after {} s", args.limit_seconds);
                }
            }
            eprintln!("   {}", c.last);
            if rss_kib(pid).is_none() {
                eprintln!("   the server (pid {pid}) is gone");
                break 'rounds;
            }
        }
        for t in &tokens {
            if !revoke_token(addr, admin, t).await {
                revoke_failures += 1;
            }
        }
    }
    let t1 = Instant::now();
    let rss = sampler.stop();
    let log = beside.stop().await;
    let b = log.stats(t0, t1);
    let rss_end = rss_kib(pid);
    let mut out = String::new();
    out.push_str(&format!(
        "Soak of {url} (pid {pid}) for {:.0} s, {round} round(s)\n\n",
        (t1 - t0).as_secs_f64()
    ));
    out.push_str(&format!(
        "RSS at start {:.1} MiB, at end {}, peak {:.1} MiB\n\n",
        mib(rss_start),
        rss_end.map_or("(process gone)".to_string(), |k| format!(
            "{:.1} MiB",
            k as f64 / 1024.0
        )),
        mib(Some(rss.peak_kib))
    ));
    out.push_str(&format!(
        "Beside session: {}; {}\n\nToken revocations after a round that failed or took over 10 s: {revoke_failures}\n\n",
        beside_cell(&b),
        beside_errors(&b)
    ));
    out.push_str(
        "| attack | runs | completed | harness errors | over limit | cut at end | last answer |\n",
    );
    out.push_str("|---|---:|---:|---:|---:|---:|---|\n");
    for (name, c) in &counts {
        out.push_str(&format!(
            "| {name} | {} | {} | {} | {} | {} | {} |\n",
            c.runs,
            c.done,
            c.failed,
            c.timed_out,
            c.cut,
            md(&c.last)
        ));
    }
    print!("{out}");
    if args.json {
        for (name, c) in &counts {
            println!(
                "{}",
                json!({"soak_attack": name, "runs": c.runs, "completed": c.done, "failed": c.failed,
                       "timed_out": c.timed_out, "cut": c.cut, "last": c.last})
            );
        }
        println!(
            "{}",
            json!({"soak_rss_start_mib": mib(rss_start), "soak_rss_end_mib": mib(rss_end),
                   "soak_rss_peak_mib": mib(Some(rss.peak_kib)), "rounds": round,
                   "revoke_failures": revoke_failures,
                   "beside": beside_json(&b)})
        );
    }
    if let Some(path) = &args.out {
        std::fs::write(path, out)?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// Output.

fn cut(s: &str, max: usize) -> String {
    let mut out: String = s.chars().take(max).collect();
    if s.chars().count() > max {
        out.push('…');
    }
    out
}

/// Removes terminal colour sequences (`ESC [ … m`).
fn strip_ansi(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn md(s: &str) -> String {
    s.replace('|', "\\|").replace(['\n', '\r'], " ")
}

fn histogram(h: &BTreeMap<String, usize>) -> String {
    h.iter()
        .map(|(k, v)| format!("{k} ×{v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn beside_cell(b: &BesideStats) -> String {
    if b.answered == 0 {
        return format!("no answers ({} sent)", b.sent);
    }
    format!(
        "{:.1} / {:.1} / {:.1} ms ({} of {} answered)",
        b.p50_ms, b.p99_ms, b.max_ms, b.answered, b.sent
    )
}

fn beside_errors(b: &BesideStats) -> String {
    let mut s = format!("{} closed/refused, {} missing", b.closed, b.missing);
    if let Some(e) = &b.first_error {
        s.push_str(&format!(" (first: {})", cut(e, 60)));
    }
    s
}

fn beside_json(b: &BesideStats) -> Value {
    let num = |v: f64| {
        if v.is_finite() {
            json!((v * 10.0).round() / 10.0)
        } else {
            Value::Null
        }
    };
    json!({"sent": b.sent, "answered": b.answered, "p50_ms": num(b.p50_ms), "p99_ms": num(b.p99_ms),
           "max_ms": num(b.max_ms), "closed": b.closed, "missing": b.missing, "first_error": b.first_error})
}

fn row_json(r: &Row) -> Value {
    let num = |v: f64| {
        if v.is_finite() {
            json!((v * 100.0).round() / 100.0)
        } else {
            Value::Null
        }
    };
    json!({"attack": r.name, "answer": r.answer, "wall_s": num(r.wall_s),
           "rss_base_mib": num(r.rss_base_mib), "rss_peak_mib": num(r.rss_peak_mib),
           "beside": beside_json(&r.beside), "server": r.server, "notes": r.notes})
}

fn table(rows: &[Row], bin: &Path) -> String {
    let mut out = format!(
        "Attacks against `{}` (beside session: 15 Hz detections on its own submit token; round trip p50 / p99 / max)\n\n",
        bin.display()
    );
    out.push_str("| attack | answer the attacker got | wall s | RSS base → peak MiB | beside p50 / p99 / max | beside errors | server after | notes |\n");
    out.push_str("|---|---|---:|---|---|---|---|---|\n");
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {:.1} | {:.0} → {:.0} | {} | {} | {} | {} |\n",
            r.name,
            md(&r.answer),
            r.wall_s,
            r.rss_base_mib,
            r.rss_peak_mib,
            beside_cell(&r.beside),
            md(&beside_errors(&r.beside)),
            md(&r.server),
            md(&r.notes.join("; "))
        ));
    }
    out
}

// ---------------------------------------------------------------------------

fn selected(args: &Args, soak: bool) -> Result<Vec<Attack>> {
    if args.only.is_empty() {
        return Ok(if soak {
            Attack::SOAK_ORDER
                .into_iter()
                .filter(|a| a.soak_safe())
                .collect()
        } else {
            Attack::ALL.to_vec()
        });
    }
    args.only
        .iter()
        .filter(|n| !n.trim().is_empty())
        .map(|n| {
            let a = Attack::by_name(n).ok_or_else(|| {
                anyhow!(
                    "unknown attack {n:?}; known: {}",
                    Attack::ALL.map(Attack::name).join(", ")
                )
            })?;
            if soak && !a.soak_possible() {
                bail!(
                    "{} cannot run in soak mode (it stops the server or needs one the harness started)",
                    a.name()
                );
            }
            Ok(a)
        })
        .collect()
}

#[tokio::main]
async fn main() -> Result<()> {
    let args = Args::parse();
    let soak_mode = args.server.is_some();
    let attacks = selected(&args, soak_mode)?;
    eprintln!("rendering and detecting {PAIRS} paper pairs ...");
    let t = Instant::now();
    let fx = Arc::new(
        tokio::task::spawn_blocking(Fixtures::build)
            .await
            .map_err(|e| anyhow!("fixtures: {e}"))??,
    );
    eprintln!("   done in {:.1} s", t.elapsed().as_secs_f64());
    if let (Some(url), Some(admin), Some(pid), Some(secs)) = (
        args.server.as_deref(),
        args.admin_token.as_deref(),
        args.pid,
        args.loop_seconds,
    ) {
        return soak(&args, url, admin, pid, secs, &fx, &attacks).await;
    }
    let bin = args
        .server_bin
        .clone()
        .ok_or_else(|| anyhow!("--server-bin or --server is required"))?;
    let rows = run_attacks(&args, &bin, &fx, &attacks).await?;
    let t = table(&rows, &bin);
    print!("{t}");
    if let Some(path) = &args.out {
        std::fs::write(path, &t)?;
    }
    Ok(())
}
